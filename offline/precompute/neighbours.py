"""Initial guesses for a grid point: the nearest solved neighbour, or a decaying guess.

Thesis §6.5 builds its library by continuation from solved neighbours; here a point's
warm start is the solution of its nearest solved point, with distances measured in the
domain scaled to [-1, 1] so that no state's units dominate.
"""

from __future__ import annotations

import numpy as np

from library_db.read import TrajectoryRecord
from offline.solution import Solution


class Neighbours:
    """Solved points for warm starts: brute-force nearest in the box scaled to [-1, 1]."""

    def __init__(self, low: np.ndarray, high: np.ndarray) -> None:
        self.centre = (low + high) / 2
        self.scale = np.where(high > low, (high - low) / 2, 1.0)
        self.keys: list[np.ndarray] = []
        self.solutions: list[Solution] = []

    def z(self, x0) -> np.ndarray:
        """``x0`` in scaled coordinates (the domain's corners at ±1)."""
        return (np.asarray(x0, float) - self.centre) / self.scale

    def add(self, sol: Solution) -> None:
        self.keys.append(self.z(sol.x0))
        self.solutions.append(sol)

    def nearest(self, x0) -> Solution | None:
        """The solution whose ``x0`` is nearest in scaled distance; ``None`` before any ``add``."""
        if not self.keys:
            return None
        d = np.linalg.norm(np.asarray(self.keys) - self.z(x0), axis=1)
        return self.solutions[int(np.argmin(d))]


def solution_from_record(rec: TrajectoryRecord, solver: str) -> Solution:
    """A :class:`Solution` rebuilt from a stored trajectory (warm starts after a resume)."""
    return Solution(
        solver=solver,
        x0=rec.x0,
        t=rec.t,
        x=rec.x,
        u=rec.u,
        w=rec.w,
        theta=rec.theta,
        cost=rec.cost,
        worst_case_cost=rec.worst_case_cost,
        gap=rec.gap,
        status=rec.status,
        iterations=rec.iterations,
        solve_time_s=rec.solve_time_s,
        message=rec.message,
    )


def decay_guess(x0: np.ndarray, t: np.ndarray, problem) -> Solution:
    """A guess that is neither cold nor a neighbour: states decaying linearly to the origin."""
    fade = (1.0 - t / t[-1])[:, None]
    n = len(t)
    return Solution(
        solver="guess",
        x0=x0,
        t=t,
        x=[(m.lift @ x0)[None, :] * fade for m in problem.models],
        u=np.zeros((n, problem.nu)),
        w=np.zeros((n, problem.nw)),
        theta=np.tile(problem.theta_nominal, (n, 1)),
        cost=float("nan"),
    )


__all__ = ["Neighbours", "solution_from_record", "decay_guess"]
