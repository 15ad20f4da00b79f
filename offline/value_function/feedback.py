"""Feedback controller from an approximate value function, and a small RK4 closed loop.

:class:`ValueFunctionController` is the callable ``state -> u`` the simulation harness
wraps (thesis §3.4.3, Fig. 3.2–3.3, and the §6.2 baseline).  :func:`simulate` is a fixed-
step RK4 loop in numpy used by the tests and the toy2d report; the harness has its own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from offline.problem import SpecError
from offline.value_function.galerkin import ValueFunction


class ValueFunctionController:
    """u(x) = u*(x) of eq. 3.19 from Ṽ, optionally clipped to [u_lb, u_ub].

    Parameters
    ----------
    vf
        A solved :class:`ValueFunction`.
    u_lb, u_ub
        Optional control bounds (the thesis's value-function controller is unbounded).
    """

    name = "value_function"

    def __init__(self, vf: ValueFunction, *, u_lb=None, u_ub=None):
        m = vf.game.n_controls
        self.vf = vf
        self.u_lb = np.full(m, -np.inf) if u_lb is None else np.broadcast_to(np.asarray(u_lb, float), (m,)).copy()
        self.u_ub = np.full(m, np.inf) if u_ub is None else np.broadcast_to(np.asarray(u_ub, float), (m,)).copy()
        if np.any(self.u_lb > self.u_ub):
            raise SpecError("u_lb: must not exceed u_ub")

    @property
    def n_states(self) -> int:
        return self.vf.game.n_states

    def __call__(self, x: np.ndarray, t: float | None = None) -> np.ndarray:
        """Control for one state (n,) -> (m,) or a batch (Q, n) -> (Q, m); ``t`` is ignored."""
        x = np.asarray(x, float)
        if x.shape[-1] != self.n_states:
            raise SpecError(f"x: expected {self.n_states} states, got shape {x.shape}")
        return np.clip(self.vf.u(x), self.u_lb, self.u_ub)

    # duck-typed to the harness's Controller interface (reset / control(t, x) / close)
    def reset(self, t0: float, x0: np.ndarray) -> None:
        """Stateless: nothing to reset."""

    def control(self, t: float, x: np.ndarray) -> np.ndarray:
        """``control(t, x) -> u`` as the simulation harness calls it."""
        return self(x)

    def close(self) -> None:
        """No resources to release."""

    def disturbance(self, x: np.ndarray) -> np.ndarray:
        """The worst-case disturbance w*(x) of eq. 3.19 (for 'optimal disturbance' tests)."""
        return self.vf.w(np.asarray(x, float))


@dataclass(frozen=True)
class Trajectory:
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    w: np.ndarray


def simulate(
    plant: Callable[[np.ndarray, np.ndarray, np.ndarray, float], np.ndarray],
    controller: Callable[[np.ndarray], np.ndarray],
    disturbance: Callable[[float, np.ndarray], np.ndarray],
    x0,
    *,
    duration: float = 10.0,
    dt: float = 0.01,
    theta: Callable[[float], float] = lambda t: 0.0,
) -> Trajectory:
    """Fixed-step RK4 closed loop: u and w are evaluated at every RK4 stage.

    ``plant(x, u, w, theta) -> xdot``, ``controller(x) -> u``, ``disturbance(t, x) -> w``.
    """
    if dt <= 0 or duration <= 0:
        raise SpecError("dt: dt and duration must be positive")
    steps = int(round(duration / dt))
    x = np.asarray(x0, float).copy()

    def rhs(t, x):
        u = np.atleast_1d(controller(x))
        w = np.atleast_1d(disturbance(t, x))
        return plant(x, u.item() if u.size == 1 else u, w.item() if w.size == 1 else w, theta(t)), u, w

    ts, xs, us, ws = [0.0], [x.copy()], [], []
    for k in range(steps):
        t = k * dt
        k1, u, w = rhs(t, x)
        k2 = rhs(t + dt / 2, x + dt / 2 * k1)[0]
        k3 = rhs(t + dt / 2, x + dt / 2 * k2)[0]
        k4 = rhs(t + dt, x + dt * k3)[0]
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ts.append(t + dt)
        xs.append(x.copy())
        us.append(u)
        ws.append(w)
        if not np.all(np.isfinite(x)):
            break
    return Trajectory(np.array(ts), np.array(xs), np.array(us), np.array(ws))
