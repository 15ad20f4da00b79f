"""Robot models from symbolic rigid-body dynamics, and the uncertainty augmentations
that turn one model into another (thesis §1.3.2, §5.4, §6.2, §6.3).

* :func:`robot_model` — ẋ = (q̇, q̈) with q̈ from the articulated-body algorithm of a
  Pinocchio model (:mod:`offline.dynamics`), controls and disturbances entering as joint
  torques, and θ entering as offsets on named inertial parameters, gravity or a
  mass-matrix scale (:class:`ParamOffset`).
* :func:`with_parameter_offsets` — the same robot with another θ structure.
* :func:`with_input_delay` — every input passes a Padé approximation of e^{−sτ}.
* :func:`with_robot_input_filter` — the 2nd-order low-pass of :mod:`offline.augment`
  (eq. 5.47/6.29), keeping a Pinocchio-based numeric right-hand side for re-simulation.
* :func:`with_parameter_signal` — θ replaced by a fixed vector signal θ(t) ("true plant").
* :func:`multi_model` — a checked set of models with the rule that combines their costs.

Every model built here is a :class:`RobotModel`: a :class:`~offline.problem.Model` that
also carries ``numeric(x, u, w, theta, t)``, the same right-hand side computed with
``pinocchio.aba`` instead of CasADi, so solutions re-simulate independently of the
expressions the optimiser used (:mod:`offline.robot_sim`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import casadi as ca
import numpy as np

from offline.augment import lowpass_matrices, with_input_filter, with_theta_signal
from offline.dynamics import RigidBodyDynamics
from offline.problem import Model, SpecError


@dataclass(frozen=True)
class ParamOffset:
    """One component of θ and where it enters the dynamics.

    ``param`` is a parameter name of :mod:`offline.dynamics` (``gravity``, ``mass:<body>``,
    ``com:<body>``, ``inertia:<body>``), whose component ``index`` becomes
    ``nominal + scale·θ``; or ``mass_matrix``, meaning M(q) → (1 + scale·θ)·M(q)
    (a uniform mass-matrix variation as in thesis §6.3, after Peters).
    """

    param: str
    index: int = 0
    scale: float = 1.0


@dataclass(frozen=True)
class RobotDescription:
    """Everything needed to (re)build a robot model; kept on the model for augmentations.

    Coordinates: the model's generalised coordinates q map to the URDF's joint positions
    by ``q_joint = coords @ q`` (velocities likewise); controls and disturbances are
    joint torques in the model's input order, ``tau_joint = input_map @ (u + w)``.
    ``output(x, q_joint, v_joint)`` builds h(x) (CasADi). With ``clock`` the state ends
    with a time variable τ, τ̇ = 1, for time-varying references.
    """

    dynamics: RigidBodyDynamics
    name: str
    state_names: tuple[str, ...]
    coords: np.ndarray
    input_map: np.ndarray
    output: Callable
    x_lb: np.ndarray
    x_ub: np.ndarray
    P: np.ndarray
    theta: tuple[ParamOffset, ...] = ()
    ntheta: int = 0
    clock: bool = False


@dataclass(frozen=True)
class RobotModel(Model):
    """A :class:`Model` with a Pinocchio-based numeric right-hand side (``numeric``)."""

    numeric: Callable | None = field(default=None, compare=False)
    robot: RobotDescription | None = field(default=None, compare=False)


def _check_offsets(dyn: RigidBodyDynamics, offsets: Sequence[ParamOffset], ntheta: int) -> None:
    if len(offsets) > ntheta:
        raise SpecError(f"theta: {len(offsets)} offsets need at least {len(offsets)} parameters, got ntheta={ntheta}")
    for k, o in enumerate(offsets):
        if o.param == "mass_matrix":
            continue
        size = dyn.param_size(o.param)
        if not 0 <= o.index < size:
            raise SpecError(f"theta[{k}].index: {o.index} is out of range for {o.param!r} (size {size})")


def _substitutions(dyn: RigidBodyDynamics, offsets: Sequence[ParamOffset], th):
    """Parameter values with θ offsets (CasADi or numpy θ), and the mass-matrix factor."""
    vals: dict[str, object] = {}
    factor = 1.0
    for k, o in enumerate(offsets):
        if o.param == "mass_matrix":
            factor = factor + o.scale * th[k]
            continue
        if o.param not in vals:
            nom = dyn.nominal_value(o.param)
            vals[o.param] = [float(v) for v in nom]
        vals[o.param][o.index] = vals[o.param][o.index] + o.scale * th[k]
    out = {}
    for name, comps in vals.items():
        out[name] = comps[0] if len(comps) == 1 else ca.vertcat(*comps)
    return out, factor


def robot_model(desc: RobotDescription) -> RobotModel:
    """Build the CasADi model and its Pinocchio twin from a :class:`RobotDescription`."""
    dyn = desc.dynamics
    n = dyn.nv
    T = np.asarray(desc.coords, dtype=float)
    E = np.asarray(desc.input_map, dtype=float)
    if T.shape != (n, n):
        raise SpecError(f"coords: expected a {n}×{n} matrix, got shape {T.shape}")
    if E.shape[0] != n:
        raise SpecError(f"input_map: expected {n} rows (one per joint), got shape {E.shape}")
    _check_offsets(dyn, desc.theta, desc.ntheta)
    Tinv = np.linalg.inv(T)
    nu = E.shape[1]
    nx = 2 * n + (1 if desc.clock else 0)
    if len(desc.state_names) != nx:
        raise SpecError(f"state_names: expected {nx} names, got {len(desc.state_names)}")

    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    w = ca.SX.sym("w", nu)
    th = ca.SX.sym("theta", desc.ntheta)
    t = ca.SX.sym("t")
    q, qd = x[:n], x[n:2 * n]
    qj, vj = ca.mtimes(ca.DM(T), q), ca.mtimes(ca.DM(T), qd)
    vals, factor = _substitutions(dyn, desc.theta, th)
    aj = dyn.aba(qj, vj, ca.mtimes(ca.DM(E), u + w), vals) / factor
    parts = [qd, ca.mtimes(ca.DM(Tinv), aj)]
    if desc.clock:
        parts.append(ca.DM.ones(1))
    f = ca.Function("f", [x, u, w, th, t], [ca.vertcat(*parts)], ["x", "u", "w", "theta", "t"], ["xdot"])
    xh = ca.SX.sym("x", nx)
    qh = ca.mtimes(ca.DM(T), xh[:n])
    vh = ca.mtimes(ca.DM(T), xh[n:2 * n])
    h = ca.Function("h", [xh], [desc.output(xh, qh, vh)], ["x"], ["z"])

    numeric = _PinRHS(desc)
    return RobotModel(
        name=desc.name, f=f, h=h, state_names=tuple(desc.state_names),
        x_lb=np.asarray(desc.x_lb, float), x_ub=np.asarray(desc.x_ub, float), P=np.asarray(desc.P, float),
        lift=np.eye(nx), uses_theta=desc.ntheta > 0 and len(desc.theta) > 0, numeric=numeric, robot=desc,
    )


class _PinRHS:
    """ẋ from ``pinocchio.aba`` on a model copy whose inertias/gravity carry the θ offsets."""

    def __init__(self, desc: RobotDescription) -> None:
        import pinocchio as pin

        self.pin = pin
        self.desc = desc
        self.T = np.asarray(desc.coords, float)
        self.Tinv = np.linalg.inv(self.T)
        self.E = np.asarray(desc.input_map, float)
        self._cache: dict[tuple, tuple] = {}

    def _model(self, theta: np.ndarray):
        key = tuple(np.round(np.asarray(theta, float).ravel(), 15))
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        pin, dyn = self.pin, self.desc.dynamics
        vals, factor = _substitutions(dyn, self.desc.theta, np.asarray(theta, float).ravel())
        model = pin.Model(dyn.model)
        for name, value in vals.items():
            value = np.asarray(ca.DM(value), float).ravel() if not np.isscalar(value) else np.array([value])
            kind = name.split(":", 1)[0]
            if kind == "gravity":
                model.gravity = pin.Motion(np.concatenate([value, np.zeros(3)]))
                continue
            jid = dyn.body_index(name.split(":", 1)[1]) + 1
            Y = model.inertias[jid]
            m, c, I = float(Y.mass), np.array(Y.lever), np.array(Y.inertia)
            if kind == "mass":
                m = float(value[0])
            elif kind == "com":
                c = value
            else:
                v = value
                I = np.array([[v[0], v[1], v[3]], [v[1], v[2], v[4]], [v[3], v[4], v[5]]])
            model.inertias[jid] = pin.Inertia(m, c, I)
        hit = (model, model.createData(), float(factor))
        if len(self._cache) < 4096:
            self._cache[key] = hit
        return hit

    def __call__(self, x, u, w, theta, t=0.0) -> np.ndarray:
        x = np.asarray(x, float).ravel()
        n = self.desc.dynamics.nv
        model, data, factor = self._model(np.asarray(theta, float).ravel()[: self.desc.ntheta])
        qj, vj = self.T @ x[:n], self.T @ x[n:2 * n]
        tau = self.E @ (np.asarray(u, float).ravel() + np.asarray(w, float).ravel())
        a = self.pin.aba(model, data, qj, vj, tau) / factor
        out = [x[n:2 * n], self.Tinv @ a]
        if self.desc.clock:
            out.append(np.ones(1))
        return np.concatenate(out)


def _as_robot(model: Model, what: str) -> RobotModel:
    if not isinstance(model, RobotModel) or model.numeric is None:
        raise SpecError(f"model: {what} needs a robot model from offline.augment_robot.robot_model, got {type(model).__name__}")
    return model


def with_parameter_offsets(model: Model, offsets: Sequence[ParamOffset], ntheta: int | None = None,
                           name: str | None = None) -> RobotModel:
    """The same robot with θ entering as ``offsets`` (e.g. a torso-mass or gravity offset)."""
    rm = _as_robot(model, "with_parameter_offsets")
    if rm.robot is None:
        raise SpecError("model: with_parameter_offsets needs the un-augmented robot model (apply it before filters or delays)")
    offsets = tuple(offsets)
    desc = replace(rm.robot, theta=offsets, ntheta=len(offsets) if ntheta is None else ntheta,
                   name=name or f"{rm.robot.name}+theta[{','.join(o.param for o in offsets)}]")
    return robot_model(desc)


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
    """:func:`offline.augment.with_input_filter`, plus the Pinocchio twin of its right-hand side.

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
        rm = _as_robot(model, "with_robot_input_filter(hold_gravity=True)")
        if rm.robot is None:
            raise SpecError("model: hold_gravity needs the un-augmented robot model (apply it before other augmentations)")
        base = _gravity_held_filter(rm, cutoff_hz, zeta, name)
    a, b, c = lowpass_matrices(cutoff_hz, zeta)
    nx, inner = model.nx, model.numeric
    nu = int(model.f.size1_in(1))
    gravity_u = _PinGravity(model.robot) if hold_gravity else None

    def numeric(xx, uu, ww, th, t_=0.0):
        xx = np.asarray(xx, float).ravel()
        uu = np.asarray(uu, float).ravel()
        xi = xx[nx:].reshape(2, nu, order="F")
        g = gravity_u(xx[:nx], th) if gravity_u is not None else 0.0
        return np.concatenate([inner(xx[:nx], g + c @ xi, ww, th, t_), (a @ xi + np.outer(b, uu - g)).ravel(order="F")])

    return RobotModel(**{f: getattr(base, f) for f in Model.__dataclass_fields__}, numeric=numeric)


def _input_gravity(desc: RobotDescription, x, th):
    """G(q) in the model's input coordinates (least squares through ``input_map``), CasADi."""
    dyn = desc.dynamics
    n = dyn.nv
    qj = ca.mtimes(ca.DM(np.asarray(desc.coords, float)), x[:n])
    vals, _ = _substitutions(dyn, desc.theta, th)
    return ca.mtimes(ca.DM(np.linalg.pinv(np.asarray(desc.input_map, float))), dyn.generalized_gravity(qj, vals))


class _PinGravity:
    """The same input-coordinate gravity torque from ``pinocchio.computeGeneralizedGravity``."""

    def __init__(self, desc: RobotDescription) -> None:
        self.rhs = _PinRHS(desc)
        self.Einv = np.linalg.pinv(np.asarray(desc.input_map, float))

    def __call__(self, x, theta) -> np.ndarray:
        r = self.rhs
        n = r.desc.dynamics.nv
        model, data, _ = r._model(np.asarray(theta, float).ravel()[: r.desc.ntheta])
        return self.Einv @ r.pin.computeGeneralizedGravity(model, data, r.T @ np.asarray(x, float).ravel()[:n])


def _gravity_held_filter(model: RobotModel, cutoff_hz: float, zeta: float, name: str | None) -> Model:
    desc = model.robot
    return with_input_filter(model, cutoff_hz, zeta, name or f"{model.name}+lowpass{cutoff_hz:g}Hz(gravity held)",
                             hold=lambda xp, th: _input_gravity(desc, xp, th))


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

    return RobotModel(**{f: getattr(base, f) for f in Model.__dataclass_fields__}, numeric=numeric)


@dataclass(frozen=True)
class ModelSet:
    """Checked models (nominal first) and how their costs combine (thesis §5.4)."""

    models: tuple[Model, ...]
    aggregate: Literal["max", "sum"]

    @property
    def nominal(self) -> Model:
        return self.models[0]

    @property
    def nx_total(self) -> int:
        return sum(m.nx for m in self.models)


def multi_model(nominal: Model, augmented: Sequence[Model] = (), aggregate: Literal["max", "sum"] = "max") -> ModelSet:
    """A multi-model set: shared u, w, θ sizes, lifts from the nominal state, unique names."""
    if aggregate not in ("max", "sum"):
        raise SpecError(f"aggregate: must be 'max' or 'sum', got {aggregate!r}")
    models = (nominal, *augmented)
    sizes = [(int(m.f.size1_in(1)), int(m.f.size1_in(2)), int(m.f.size1_in(3))) for m in models]
    for k, (m, s) in enumerate(zip(models, sizes)):
        if s != sizes[0]:
            raise SpecError(f"augmented[{k - 1}]: model {m.name!r} has (nu, nw, ntheta) = {s}, "
                            f"the nominal has {sizes[0]}")
        if m.lift.shape != (m.nx, nominal.nx):
            raise SpecError(f"augmented[{k - 1}]: lift of {m.name!r} has shape {m.lift.shape}, expected {(m.nx, nominal.nx)}")
    names = [m.name for m in models]
    if len(set(names)) != len(names):
        raise SpecError(f"augmented: model names must be unique, got {names}")
    return ModelSet(models=models, aggregate=aggregate)
