"""Independent re-simulation of a solution (house style 3: a result that does not
re-simulate is not a result).

A fine classical RK4 (default ≥ 2000 steps over the horizon) in one CasADi
``mapaccum`` call: step boundaries include every requested output time and every
break point of piecewise-constant signals, so no step straddles a jump. Signals are
functions of time evaluated at the RK4 stage times, nudged inside the step so that a
piecewise-constant signal is read on the correct side of its jump.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from offline.problem import Model

Signal = Callable[[np.ndarray], np.ndarray]  # times (k,) -> values (k, dim)


def _step_function(model: Model) -> ca.Function:
    nx = model.nx
    nu, nw, nq = (int(model.f.size1_in(i)) for i in (1, 2, 3))
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu, 3)
    w = ca.SX.sym("w", nw, 3)
    th = ca.SX.sym("th", nq, 3)
    t = ca.SX.sym("t")
    h = ca.SX.sym("h")
    k1 = model.f(x, u[:, 0], w[:, 0], th[:, 0], t)
    k2 = model.f(x + h / 2 * k1, u[:, 1], w[:, 1], th[:, 1], t + h / 2)
    k3 = model.f(x + h / 2 * k2, u[:, 1], w[:, 1], th[:, 1], t + h / 2)
    k4 = model.f(x + h * k3, u[:, 2], w[:, 2], th[:, 2], t + h)
    xn = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4", [x, ca.vec(u), ca.vec(w), ca.vec(th), t, h], [xn])


_CACHE: dict[int, tuple[ca.Function, ca.Function]] = {}  # id(f) -> (f kept alive, step)


def simulate(
    model: Model,
    x0: np.ndarray,
    horizon: float,
    u: Signal,
    w: Signal,
    theta: Signal,
    times: np.ndarray,
    breaks: np.ndarray | None = None,
    steps: int = 2000,
) -> np.ndarray:
    """States of ``model`` at ``times`` (sorted, within [0, horizon]) from ``x0``.

    ``breaks`` are times where a signal may jump; steps never cross them.
    """
    times = np.asarray(times, dtype=float)
    events = np.union1d(np.union1d(times, [0.0, horizon]), [] if breaks is None else np.asarray(breaks, float))
    events = events[(events >= 0.0) & (events <= horizon)]
    h_target = horizon / steps
    starts, hs = [], []
    for a, b in zip(events[:-1], events[1:]):
        n = max(1, int(np.ceil((b - a) / h_target - 1e-9)))
        h = (b - a) / n
        starts.append(a + h * np.arange(n))
        hs.append(np.full(n, h))
    t0 = np.concatenate(starts)
    h = np.concatenate(hs)
    nudge = 1e-9 * h
    stage = np.stack([t0 + nudge, t0 + h / 2, t0 + h - nudge], axis=1).ravel()  # (3·n,)

    def arrange(sig: Signal) -> np.ndarray:
        vals = np.asarray(sig(stage), dtype=float).reshape(len(t0), 3, -1)  # (n, stage, dim)
        return vals.reshape(len(t0), -1).T  # column k = vec(dim × 3): stage-major, dim fastest

    key = id(model.f)
    if key not in _CACHE:
        _CACHE[key] = (model.f, _step_function(model))
    step = _CACHE[key][1]
    acc = step.mapaccum(len(t0))
    xs = acc(np.asarray(x0, float), arrange(u), arrange(w), arrange(theta), t0[None, :], h[None, :]).full().T
    xs = np.vstack([np.asarray(x0, float)[None, :], xs])
    grid = np.append(t0, horizon)
    idx = np.searchsorted(grid, times - 1e-12 * max(horizon, 1.0))
    idx = np.clip(idx, 0, len(grid) - 1)
    return xs[idx]
