"""Uncertainty augmentations: turn one :class:`Model` into another (thesis §5.4, §6.2).

Multi-model problems are built from a nominal model and augmented copies, never
written by hand: an input low-pass filter (eq. 5.47, 6.29) or a fixed, time-varying
parameter signal for a "true plant" model (§5.5).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import casadi as ca
import numpy as np

from offline.problem import Model, SpecError


def lowpass_matrices(cutoff_hz: float, zeta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous 2nd-order low-pass G(s) = ω²/(s² + 2ζωs + ω²), ω = 2π·cutoff.

    State ξ = (y, ẏ) with ξ̇ = A ξ + B u, y = C ξ:
    A = [[0, 1], [−ω², −2ζω]], B = [0, ω²]ᵀ, C = [1, 0]. Unit DC gain.
    """
    if not cutoff_hz > 0:
        raise SpecError(f"cutoff_hz: must be > 0, got {cutoff_hz}")
    if not zeta > 0:
        raise SpecError(f"zeta: must be > 0, got {zeta}")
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
