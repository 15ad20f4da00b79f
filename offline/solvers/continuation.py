"""Continuation in the initial state: reach a hard point from a solved neighbour.

Thesis §6.5 builds a library by continuation from solved neighbours. A warm start from a
neighbour is the first step; when that solve fails, the segment from the neighbour's
initial state to the target is walked in 2, then 4, … equal steps, each solve started
from the one before, so every step starts close to its own solution.
"""

from __future__ import annotations

import numpy as np

from offline.solution import Solution


def _step_solve(solver, x0: np.ndarray, warm: Solution) -> Solution:
    """An intermediate solve, without the certificate when the solver can skip it."""
    once = getattr(solver, "solve_once", None)
    if once is None:
        return solver.solve(x0, warm_start=warm)
    sol = once(x0, warm, with_certificate=False)
    if sol.success and "theta_signals" in warm.extras:
        sol.extras["theta_signals"] = warm.extras["theta_signals"]  # hand the θ(t) signals on
    return sol


def solve_by_continuation(solver, x0, start: Solution | None, splits: tuple[int, ...] = (2, 4),
                          sensitivity: bool = False) -> Solution:
    """Solve ``x0`` warm from ``start``; on failure walk from ``start.x0`` to ``x0``.

    Parameters
    ----------
    solver : a built solver (``solve(x0, warm_start=…, sensitivity=…)``).
    start : a solved neighbour, or ``None`` for the solver's own cold start.
    splits : numbers of equal steps tried in turn after the direct warm start fails;
        the last step is the full solve (with the certificate) at ``x0``.

    Returns the first successful solution, or the last failed one. ``extras["continuation"]``
    records the steps of the attempt that ended it and the IPOPT iterations of all tries.
    """
    x0 = np.asarray(x0, float)
    sol = solver.solve(x0, warm_start=start, sensitivity=sensitivity)
    total = sol.iterations
    tries = [{"steps": 1, "status": sol.status}]
    if sol.success or start is None:
        sol.extras["continuation"] = {"steps": 1, "tries": tries, "iterations": total}
        return sol
    a = np.asarray(start.x0, float)
    for n in splits:
        warm, ok = start, True
        for k in range(1, n):
            step = _step_solve(solver, a + (x0 - a) * k / n, warm)
            total += step.iterations
            if not step.success:
                ok = False
                break
            warm = step
        if ok:
            sol = solver.solve(x0, warm_start=warm, sensitivity=sensitivity)
            total += sol.iterations
        tries.append({"steps": n, "status": sol.status if ok else f"step {k} of {n} failed"})
        if ok and sol.success:
            break
    sol.extras["continuation"] = {"steps": tries[-1]["steps"], "tries": tries, "iterations": total}
    if not sol.success:
        sol.message = f"continuation from {np.round(a, 4).tolist()} failed in {[t['steps'] for t in tries]} steps ({sol.message})"
    return sol


__all__ = ["solve_by_continuation"]
