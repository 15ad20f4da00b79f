"""Re-simulation: integrate a model independently of the transcription that solved it.

A result that does not re-simulate is not a result, so every solution is integrated
again here, apart from the collocation equations:

* :func:`rk4_step` — one classical RK4 step, for CasADi expressions and numpy arrays
  alike; the fine-grid pieces of the certificate (:mod:`offline.finegrid`), the CasADi
  re-simulation below and :func:`rk4_numeric` are all built from it.
* :func:`signal_time` — where a signal is read for a stage: held strictly inside the
  step or segment, so a piecewise-constant signal is read on the correct side of a jump.
* :func:`simulate` — a fine RK4 of a CasADi model in one ``mapaccum`` call, whose steps
  never straddle an output time or a signal's break point.
* :func:`rk4_numeric` — plain numpy RK4 of a numpy right-hand side (the harness's true
  plants).
* :func:`resimulate_pin` — a robot solution integrated through ``pinocchio.aba``
  (adaptive DOP853) instead of the CasADi expressions the optimiser saw.
* :func:`relative_defect` — the per-state error measure of a re-simulation.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from library_db.trajectory import interpolate
from offline.problem import Model, RobustProblem, SpecError
from offline.solution import Solution

Signal = Callable[[np.ndarray], np.ndarray]  # times (k,) -> values (k, dim)

#: relative nudge of a stage time inside its step, for :func:`simulate`
STAGE_NUDGE = 1e-9


def rk4_step(rhs: Callable, x, t, h):
    """One classical RK4 step from (t, x) of size h, CasADi or numpy.

    ``rhs(x, t, stage)`` gives ẋ, or a pair (ẋ, ℓ) whose running cost ℓ is integrated
    by the same weights; ``stage`` is 0 at the step's start, 1 at its midpoint (both
    middle stages) and 2 at its end, so inputs may be sampled per stage. Returns
    x(t + h), or (x(t + h), ∫ℓ dt) for a pair.
    """
    r1 = rhs(x, t, 0)
    paired = isinstance(r1, (tuple, list))
    k1, l1 = r1 if paired else (r1, None)
    r2 = rhs(x + h / 2 * k1, t + h / 2, 1)
    k2, l2 = r2 if paired else (r2, None)
    r3 = rhs(x + h / 2 * k2, t + h / 2, 1)
    k3, l3 = r3 if paired else (r3, None)
    r4 = rhs(x + h * k3, t + h, 2)
    k4, l4 = r4 if paired else (r4, None)
    xn = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    if not paired:
        return xn
    return xn, h / 6 * (l1 + 2 * l2 + 2 * l3 + l4)


def rk4_numeric(rhs: Callable[[float, np.ndarray], np.ndarray], t: float, y: np.ndarray, h: float,
                substeps: int = 1) -> np.ndarray:
    """``substeps`` classical RK4 steps of size h from (t, y) for ẏ = rhs(t, y) (numpy).

    The caller keeps its signals piecewise constant over the whole span and reads them
    at :func:`signal_time` of the span, so no stage sees the value past a jump.
    """
    for i in range(substeps):
        y = rk4_step(lambda yy, s, _stage: rhs(s, yy), y, t + i * h, h)
    return y


def signal_time(t, a, b, rel: float):
    """``t`` held inside [a + rel·(b − a), b − rel·(b − a)]: the time at which a stage at t
    of the span [a, b] reads its signals (at b a piecewise-constant signal already holds
    its next value, which would cost an O(h) error per jump)."""
    span = rel * (b - a)
    return np.minimum(np.maximum(t, a + span), b - span)


def step_function(model: Model) -> ca.Function:
    """``rk4(x, vec(u), vec(w), vec(θ), t, h) -> x⁺``: one RK4 step of ``model`` with the
    inputs given at its three stage times (columns start, midpoint, end)."""
    nx = model.nx
    nu, nw, nq = (int(model.f.size1_in(i)) for i in (1, 2, 3))
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu, 3)
    w = ca.SX.sym("w", nw, 3)
    th = ca.SX.sym("th", nq, 3)
    t = ca.SX.sym("t")
    h = ca.SX.sym("h")
    xn = rk4_step(lambda xx, tt, k: model.f(xx, u[:, k], w[:, k], th[:, k], tt), x, t, h)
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

    About ``steps`` RK4 steps over the horizon; step boundaries include every output
    time and every time in ``breaks`` (where a signal may jump). Signals are functions of
    time read at the stage times (:func:`signal_time`).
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
    t0c, t1c = t0[:, None], (t0 + h)[:, None]
    stage = signal_time(np.stack([t0, t0 + h / 2, t0 + h], axis=1), t0c, t1c, STAGE_NUDGE).ravel()  # (3·n,)

    def arrange(sig: Signal) -> np.ndarray:
        vals = np.asarray(sig(stage), dtype=float).reshape(len(t0), 3, -1)  # (n, stage, dim)
        return vals.reshape(len(t0), -1).T  # column k = vec(dim × 3): stage-major, dim fastest

    key = id(model.f)
    if key not in _CACHE:
        _CACHE[key] = (model.f, step_function(model))
    step = _CACHE[key][1]
    acc = step.mapaccum(len(t0))
    xs = acc(np.asarray(x0, float), arrange(u), arrange(w), arrange(theta), t0[None, :], h[None, :]).full().T
    xs = np.vstack([np.asarray(x0, float)[None, :], xs])
    grid = np.append(t0, horizon)
    idx = np.searchsorted(grid, times - 1e-12 * max(horizon, 1.0))
    idx = np.clip(idx, 0, len(grid) - 1)
    return xs[idx]


def solution_signals(problem: RobustProblem, sol: Solution, intervals: int | None = None) -> tuple[Signal, Signal, Signal]:
    """(u, w, θ) of a solution as functions of time: its mesh interpolants, u saturated at
    its bounds as an actuator applies it (``intervals=None`` reads the mesh off the times)."""
    u_lo, u_hi = problem.bounds("u")

    def sig_u(tt):
        return np.clip(interpolate(sol.t, sol.u, tt, intervals=intervals), u_lo, u_hi)

    def sig_w(tt):
        return interpolate(sol.t, sol.w, tt, intervals=intervals)

    def sig_th(tt):
        return interpolate(sol.t, sol.theta, tt, intervals=intervals)

    return sig_u, sig_w, sig_th


def relative_defect(x: np.ndarray, ref: np.ndarray) -> float:
    """Max over states of max_t |x − ref| / max(1, max_t |ref|), for (times, states) arrays.

    States of very different scales (filter torques against joint angles) each count
    on their own scale, and states below one count absolutely. A failed re-simulation
    (non-finite x) has an infinite defect."""
    x, ref = np.asarray(x, float), np.asarray(ref, float)
    if not np.all(np.isfinite(x)):
        return float("inf")
    return float(np.max(np.abs(x - ref).max(axis=0) / np.maximum(1.0, np.abs(ref).max(axis=0))))


def resimulate_pin(problem: RobustProblem, sol: Solution, model_index: int = 0, rtol: float = 1e-10,
                   t_eval: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Integrate model ``model_index`` through its Pinocchio twin (``numeric``) under the
    solution's :func:`solution_signals`.

    Returns ``(t, x, defect)``: the node times (or ``t_eval``), the re-simulated states
    and the max-norm difference to the solution's collocated states at those times.
    """
    model = problem.models[model_index]
    numeric = getattr(model, "numeric", None)
    if numeric is None:
        raise SpecError(f"model_index: model {model.name!r} has no Pinocchio right-hand side")
    k = problem.spec.intervals
    sig_u, sig_w, sig_th = solution_signals(problem, sol, intervals=k)

    def rhs(tt, xx):
        return numeric(xx, sig_u(tt).ravel(), sig_w(tt).ravel(), sig_th(tt).ravel(), tt)

    x0 = model.lift @ np.asarray(sol.x0, float)
    tt = sol.t if t_eval is None else np.asarray(t_eval, float)
    r = solve_ivp(rhs, (sol.t[0], sol.t[-1]), x0, t_eval=tt, rtol=rtol, atol=rtol, method="DOP853")
    if not r.success:
        return tt, np.full((len(tt), model.nx), np.nan), float("inf")
    x = r.y.T
    ref = interpolate(sol.t, sol.x[model_index], tt, intervals=k)
    return tt, x, float(np.max(np.abs(x - ref)))


def _pin_models(problem: RobustProblem) -> list[int]:
    return [a for a, m in enumerate(problem.models) if getattr(m, "numeric", None) is not None]


def relative_pin_defect(problem: RobustProblem, sol: Solution, model_index: int | None = None) -> float:
    """:func:`relative_defect` of :func:`resimulate_pin` at the nodes, the max over all
    models with a Pinocchio twin when ``model_index`` is None."""
    indices = [model_index] if model_index is not None else _pin_models(problem)
    return max((relative_defect(resimulate_pin(problem, sol, a)[1], sol.x[a]) for a in indices), default=0.0)


def pin_defect(problem: RobustProblem, sol: Solution, rtol: float = 1e-10) -> float:
    """Max over all models with a Pinocchio twin of :func:`resimulate_pin`'s defect."""
    return max((resimulate_pin(problem, sol, a, rtol)[2] for a in _pin_models(problem)), default=0.0)
