"""Uncertainty augmentations: turn one :class:`~offline.problem.Model` into another
(thesis §5.4, §5.5, §6.2, §6.3).

Multi-model problems are built from a nominal model and augmented copies, never written
by hand:

* :func:`with_input_filter` / :func:`with_robot_input_filter` — every input passes a
  2nd-order low-pass (eq. 5.47, 6.29), optionally acting on the deviation from the
  gravity torque;
* :func:`with_input_delay` — every input passes a Padé approximation of e^{−sτ};
* :func:`with_parameter_offsets` — the same robot with another θ structure;
* :func:`with_theta_signal` / :func:`with_parameter_signal` — θ replaced by a fixed
  signal θ(t), the "true plant" models of §5.5.

An augmentation of a :class:`~offline.models.robot.RobotModel` keeps a Pinocchio-based
numeric twin of its right-hand side, so robot solutions still re-simulate independently.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import casadi as ca
import numpy as np

from offline.models.robot import (
    ParamOffset, PinGravity, RobotModel, as_robot, input_gravity, robot_model,
)
from offline.problem import Model, SpecError


def _with_twin(base: Model, numeric: Callable) -> RobotModel:
    """``base`` as a :class:`RobotModel` whose numeric right-hand side is ``numeric``."""
    return RobotModel(**{f: getattr(base, f) for f in Model.__dataclass_fields__}, numeric=numeric)


def lowpass_matrices(cutoff_hz: float, zeta: float, fields: tuple[str, str] = ("cutoff_hz", "zeta"),
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous 2nd-order low-pass G(s) = ω²/(s² + 2ζωs + ω²), ω = 2π·cutoff (thesis eq. 5.47).

    State ξ = (y, ẏ) with ξ̇ = A ξ + B u, y = C ξ:
    A = [[0, 1], [−ω², −2ζω]], B = [0, ω²]ᵀ, C = [1, 0]. Unit DC gain. ``fields`` are the
    caller's names of the two settings, used in the error for a value ≤ 0.
    """
    if not cutoff_hz > 0:
        raise SpecError(f"{fields[0]}: must be > 0, got {cutoff_hz}")
    if not zeta > 0:
        raise SpecError(f"{fields[1]}: must be > 0, got {zeta}")
    om = 2.0 * math.pi * cutoff_hz
    a = np.array([[0.0, 1.0], [-(om**2), -2.0 * zeta * om]])
    b = np.array([0.0, om**2])
    c = np.array([1.0, 0.0])
    return a, b, c


def with_input_filter(model: Model, cutoff_hz: float, zeta: float = 1.0, name: str | None = None,
                      hold: Callable | None = None) -> Model:
    """The model driven through a 2nd-order low-pass filter on every control input.

    Two filter states per input are appended after the model's states; they start
    at zero and carry no terminal weight. With ``hold(x, θ)`` (CasADi-traceable, one
    value per input) the plant gets hold + LPF(u − hold): the filter acts on the
    deviation from a held input, e.g. gravity compensation, so it starts held.
    """
    a, b, c = lowpass_matrices(cutoff_hz, zeta)
    nu = int(model.f.size1_in(1))
    nx = model.nx
    x = ca.SX.sym("x", nx + 2 * nu)
    u = ca.SX.sym("u", nu)
    w = ca.SX.sym("w", model.f.size1_in(2))
    th = ca.SX.sym("theta", model.f.size1_in(3))
    t = ca.SX.sym("t")
    xp, xi = x[:nx], ca.reshape(x[nx:], 2, nu)
    held = 0 if hold is None else hold(xp, th)
    uf = held + ca.mtimes(ca.DM(c).T, xi).T  # filtered inputs, nu × 1
    xidot = ca.mtimes(ca.DM(a), xi) + ca.mtimes(ca.DM(b), (u - held).T)
    xdot = ca.vertcat(model.f(xp, uf, w, th, t), ca.reshape(xidot, 2 * nu, 1))
    f = ca.Function("f", [x, u, w, th, t], [xdot], ["x", "u", "w", "theta", "t"], ["xdot"])
    xh = ca.SX.sym("x", nx + 2 * nu)
    h = ca.Function("h", [xh], [model.h(xh[:nx])], ["x"], ["z"])
    names = model.state_names + tuple(f"filt{j}_{k}" for j in range(nu) for k in ("y", "ydot"))
    big = np.full(2 * nu, np.inf)
    p = np.zeros((nx + 2 * nu, nx + 2 * nu))
    p[:nx, :nx] = model.P
    lift = np.vstack([model.lift, np.zeros((2 * nu, model.lift.shape[1]))])
    return Model(
        name=name or f"{model.name}+lowpass{cutoff_hz:g}Hz",
        f=f,
        h=h,
        state_names=names,
        x_lb=np.concatenate([model.x_lb, -big]),
        x_ub=np.concatenate([model.x_ub, big]),
        P=p,
        lift=lift,
        uses_theta=model.uses_theta,
    )


def pade_matrices(delay: float, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """State-space form of the [n/n] Padé approximant of e^{−sτ}.

    e^{−sτ} ≈ P(−sτ)/P(sτ), P(s) = Σₖ cₖ sᵏ, cₖ = (2n−k)! n! / ((2n)! k! (n−k)!).
    Realised in controllable canonical form in the scaled variable s' = sτ and mapped
    back (A = A'/τ, B = B'/τ), which keeps the numbers of order 1/τ. The direct term is
    D = (−1)ⁿ; the DC gain is 1. Returns (A, B, C, D) for one input.
    """
    if not delay > 0:
        raise SpecError(f"delay: must be > 0 seconds, got {delay}")
    if not (isinstance(order, int) and 1 <= order <= 10):
        raise SpecError(f"order: Padé order must be an integer in 1..10, got {order!r}")
    n = order
    c = np.array([math.factorial(2 * n - k) * math.factorial(n) / (math.factorial(2 * n) * math.factorial(k) * math.factorial(n - k))
                  for k in range(n + 1)])
    a = c / c[n]  # denominator Q(s') = Σ cₖ s'ᵏ, made monic
    b = c * (-1.0) ** np.arange(n + 1) / c[n]  # numerator P(−s')
    d = b[n]
    A = np.zeros((n, n))
    A[:-1, 1:] = np.eye(n - 1)
    A[-1, :] = -a[:n]
    B = np.zeros(n)
    B[-1] = 1.0
    C = b[:n] - d * a[:n]
    return A / delay, B / delay, C, float(d)


def with_input_delay(model: Model, delay: float, order: int = 3, name: str | None = None) -> Model:
    """The model whose every control input arrives ``delay`` seconds late (Padé order ``order``).

    ``order`` states per input are appended; they start at zero (the plant saw u = 0
    before t₀) and carry no terminal weight. The approximation is exact at DC and its
    phase error grows with ωτ; for a step, the delayed output's 50 % crossing and the
    mismatch integral improve with the order (tests/offline/test_augment.py).
    """
    A, B, C, D = pade_matrices(delay, order)
    nu = int(model.f.size1_in(1))
    nx, k = model.nx, order
    x = ca.SX.sym("x", nx + k * nu)
    u = ca.SX.sym("u", nu)
    w = ca.SX.sym("w", model.f.size1_in(2))
    th = ca.SX.sym("theta", model.f.size1_in(3))
    t = ca.SX.sym("t")
    xp, xi = x[:nx], ca.reshape(x[nx:], k, nu)
    ud = (ca.mtimes(ca.DM(C).T, xi).T + D * u)
    xidot = ca.mtimes(ca.DM(A), xi) + ca.mtimes(ca.DM(B), u.T)
    xdot = ca.vertcat(model.f(xp, ud, w, th, t), ca.reshape(xidot, k * nu, 1))
    f = ca.Function("f", [x, u, w, th, t], [xdot], ["x", "u", "w", "theta", "t"], ["xdot"])
    xh = ca.SX.sym("x", nx + k * nu)
    h = ca.Function("h", [xh], [model.h(xh[:nx])], ["x"], ["z"])
    p = np.zeros((nx + k * nu, nx + k * nu))
    p[:nx, :nx] = model.P
    big = np.full(k * nu, np.inf)
    numeric = None
    if isinstance(model, RobotModel) and model.numeric is not None:
        inner = model.numeric

        def numeric(xx, uu, ww, tt_, t_=0.0):
            xx = np.asarray(xx, float).ravel()
            uu = np.asarray(uu, float).ravel()
            X = xx[nx:].reshape(k, nu, order="F")
            udel = C @ X + D * uu
            return np.concatenate([inner(xx[:nx], udel, ww, tt_, t_), (A @ X + np.outer(B, uu)).ravel(order="F")])

    return RobotModel(
        name=name or f"{model.name}+delay{delay * 1e3:g}ms(pade{order})", f=f, h=h,
        state_names=model.state_names + tuple(f"delay{j}_{i}" for j in range(nu) for i in range(k)),
        x_lb=np.concatenate([model.x_lb, -big]), x_ub=np.concatenate([model.x_ub, big]), P=p,
        lift=np.vstack([model.lift, np.zeros((k * nu, model.lift.shape[1]))]), uses_theta=model.uses_theta,
        numeric=numeric,
    )


def with_robot_input_filter(model: Model, cutoff_hz: float, zeta: float = 1.0, name: str | None = None,
                            hold_gravity: bool = False) -> Model:
    """:func:`with_input_filter`, plus the Pinocchio twin of its right-hand side.

    The filter states start at zero, as if the plant had seen u = 0 before t₀. For an arm
    under gravity that start is a free fall: with ``hold_gravity`` the filter instead acts on
    the deviation of u from the gravity torque, u_applied = G(q) + LPF(u − G(q)) (in input
    coordinates, with θ's gravity or inertial offsets), so at t₀ the actuator holds the arm
    (u_applied = G(q₀), as a filter at rest under its holding torque would) and at steady
    state u_applied = u. It differs from the plain filter LPF(u) only by the high-pass part
    G(q) − LPF(G(q)), which is small while the joints move slower than the cutoff.
    Needs the un-augmented robot model from :func:`robot_model`.
    """
    if not hold_gravity:
        base = with_input_filter(model, cutoff_hz, zeta, name)
        if not (isinstance(model, RobotModel) and model.numeric is not None):
            return base
    else:
        rm = as_robot(model, "with_robot_input_filter(hold_gravity=True)")
        if rm.robot is None:
            raise SpecError("model: hold_gravity needs the un-augmented robot model (apply it before other augmentations)")
        base = _gravity_held_filter(rm, cutoff_hz, zeta, name)
    a, b, c = lowpass_matrices(cutoff_hz, zeta)
    nx, inner = model.nx, model.numeric
    nu = int(model.f.size1_in(1))
    gravity_u = PinGravity(model.robot) if hold_gravity else None

    def numeric(xx, uu, ww, th, t_=0.0):
        xx = np.asarray(xx, float).ravel()
        uu = np.asarray(uu, float).ravel()
        xi = xx[nx:].reshape(2, nu, order="F")
        g = gravity_u(xx[:nx], th) if gravity_u is not None else 0.0
        return np.concatenate([inner(xx[:nx], g + c @ xi, ww, th, t_), (a @ xi + np.outer(b, uu - g)).ravel(order="F")])

    return _with_twin(base, numeric)


def _gravity_held_filter(model: RobotModel, cutoff_hz: float, zeta: float, name: str | None) -> Model:
    desc = model.robot
    return with_input_filter(model, cutoff_hz, zeta, name or f"{model.name}+lowpass{cutoff_hz:g}Hz(gravity held)",
                             hold=lambda xp, th: input_gravity(desc, xp, th))


def with_theta_signal(model: Model, signal: Callable, name: str) -> Model:
    """The model with θ replaced by a fixed signal θ(t) (CasADi-traceable callable)."""
    x = ca.SX.sym("x", model.nx)
    u = ca.SX.sym("u", model.f.size1_in(1))
    w = ca.SX.sym("w", model.f.size1_in(2))
    th = ca.SX.sym("theta", model.f.size1_in(3))
    t = ca.SX.sym("t")
    xdot = model.f(x, u, w, signal(t), t)
    f = ca.Function("f", [x, u, w, th, t], [xdot], ["x", "u", "w", "theta", "t"], ["xdot"])
    return Model(
        name=name, f=f, h=model.h, state_names=model.state_names, x_lb=model.x_lb, x_ub=model.x_ub,
        P=model.P, lift=model.lift, uses_theta=False,
    )


def with_parameter_signal(model: Model, signals: Sequence[Callable] | Callable, name: str) -> Model:
    """θ replaced by the fixed signal θ(t) = (s₁(t), …) (CasADi-traceable callables).

    The model then ignores the shared θ (``uses_theta=False``), as the "true plant"
    models of thesis §5.5 and the sinusoidal torso-mass variation of §6.2 (S3/S4).
    """
    fns = list(signals) if isinstance(signals, Sequence) else [signals]
    nth = int(model.f.size1_in(3))
    if len(fns) != nth:
        raise SpecError(f"signals: expected {nth} signals (one per θ component), got {len(fns)}")

    def vec(t):
        return ca.vertcat(*[s(t) for s in fns])

    base = with_theta_signal(model, vec, name)
    if not (isinstance(model, RobotModel) and model.numeric is not None):
        return base
    inner = model.numeric

    def numeric(xx, uu, ww, th, t_=0.0):
        return inner(xx, uu, ww, np.array([float(s(t_)) for s in fns]), t_)

    return _with_twin(base, numeric)


def with_parameter_offsets(model: Model, offsets: Sequence[ParamOffset], ntheta: int | None = None,
                           name: str | None = None) -> RobotModel:
    """The same robot with θ entering as ``offsets`` (e.g. a torso-mass or gravity offset)."""
    rm = as_robot(model, "with_parameter_offsets")
    if rm.robot is None:
        raise SpecError("model: with_parameter_offsets needs the un-augmented robot model (apply it before filters or delays)")
    offsets = tuple(offsets)
    desc = replace(rm.robot, theta=offsets, ntheta=len(offsets) if ntheta is None else ntheta,
                   name=name or f"{rm.robot.name}+theta[{','.join(o.param for o in offsets)}]")
    return robot_model(desc)
