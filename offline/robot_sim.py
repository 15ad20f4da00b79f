"""Re-simulation of robot solutions with ``pinocchio.aba`` (house style 3).

The optimiser sees the CasADi expressions of :mod:`offline.dynamics`; this module
integrates the same controls, disturbances and parameters through Pinocchio's C++
articulated-body algorithm instead, so a wrong expression cannot certify itself.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from library_db.trajectory import interpolate
from offline.problem import RobustProblem, SpecError
from offline.solution import Solution


def resimulate_pin(problem: RobustProblem, sol: Solution, model_index: int = 0, rtol: float = 1e-10,
                   t_eval: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Integrate model ``model_index`` under the solution's (u, w, θ) interpolants
    (u saturated at its bounds, as applied).

    Returns ``(t, x, defect)``: the node times (or ``t_eval``), the re-simulated states
    and the max-norm difference to the solution's collocated states at the nodes.
    """
    model = problem.models[model_index]
    numeric = getattr(model, "numeric", None)
    if numeric is None:
        raise SpecError(f"model_index: model {model.name!r} has no Pinocchio right-hand side")

    k = problem.spec.intervals
    u_lo, u_hi = problem.bounds("u")  # the applied control is saturated, as in Solution.at

    def rhs(tt, xx):
        u = np.clip(interpolate(sol.t, sol.u, tt, intervals=k), u_lo, u_hi)
        w = interpolate(sol.t, sol.w, tt, intervals=k)
        th = interpolate(sol.t, sol.theta, tt, intervals=k)
        return numeric(xx, u.ravel(), w.ravel(), th.ravel(), tt)

    x0 = model.lift @ np.asarray(sol.x0, float)
    tt = sol.t if t_eval is None else np.asarray(t_eval, float)
    r = solve_ivp(rhs, (sol.t[0], sol.t[-1]), x0, t_eval=tt, rtol=rtol, atol=rtol, method="DOP853")
    if not r.success:
        return tt, np.full((len(tt), model.nx), np.nan), float("inf")
    x = r.y.T
    ref = interpolate(sol.t, sol.x[model_index], tt, intervals=k)
    return tt, x, float(np.max(np.abs(x - ref)))


def relative_pin_defect(problem: RobustProblem, sol: Solution, model_index: int | None = None) -> float:
    """:func:`resimulate_pin`'s error per state over max(1, the state's largest value), the
    max over states (and over all models with a Pinocchio twin when ``model_index`` is None).

    A filter's torque rates run to thousands of N·m/s and joint angles stay below one
    radian, so the absolute max of :func:`pin_defect` mostly measures the filter."""
    indices = [model_index] if model_index is not None else [
        a for a, m in enumerate(problem.models) if getattr(m, "numeric", None) is not None]
    worst = 0.0
    for a in indices:
        _, x, _ = resimulate_pin(problem, sol, a)
        ref = sol.x[a]
        worst = max(worst, float(np.max(np.abs(x - ref).max(axis=0) / np.maximum(1.0, np.abs(ref).max(axis=0)))))
    return worst


def pin_defect(problem: RobustProblem, sol: Solution, rtol: float = 1e-10) -> float:
    """Max over all models with a Pinocchio twin of :func:`resimulate_pin`'s defect."""
    worst = 0.0
    for a, m in enumerate(problem.models):
        if getattr(m, "numeric", None) is not None:
            worst = max(worst, resimulate_pin(problem, sol, a, rtol)[2])
    return worst
