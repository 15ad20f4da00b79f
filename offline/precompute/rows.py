"""From a worker's result to a stored point, and the batched writer that commits them."""

from __future__ import annotations

import time

import numpy as np

from library_db.precompute_api import TrajectoryData, commit_points
from offline.precompute.settings import PrecomputeSettings
from offline.precompute.worker import TaskResult


def _finite_or_none(a):
    return a if a is not None and np.all(np.isfinite(a)) else None


def trajectory_data(grid_index: int, x0, res: TaskResult, attempts: int, sensitivity: bool) -> TrajectoryData:
    """What is stored for one finished point.

    A failed solve keeps its arrays only when they are all finite (a guess for a later
    retry); a worker that raised keeps its error text as the message. A retry that did
    not start from a neighbour says which guess it used.
    """
    sol = res.solution
    if sol is None:
        return TrajectoryData(grid_index, x0, status="failed", attempts=attempts, message=res.error or "unknown error")
    arrays = {}
    if sol.success or all(np.all(np.isfinite(a)) for a in (sol.u, sol.w, sol.theta, *sol.x)):
        arrays = dict(t=sol.t, x=sol.x, u=sol.u, w=sol.w, theta=sol.theta)
        if sensitivity and sol.sensitivity is not None:
            arrays["sensitivity"] = _finite_or_none(sol.sensitivity)
    msg = sol.message if res.guess == "neighbour" or not sol.message else f"{sol.message} (guess: {res.guess})"
    return TrajectoryData(
        grid_index, x0, status=sol.status, attempts=attempts, message=msg, cost=sol.cost, worst_case_cost=sol.worst_case_cost,
        gap=sol.gap, defect=sol.defect, solve_time_s=sol.solve_time_s, iterations=sol.iterations, **arrays,
    )


class BatchWriter:
    """The coordinator's only path to the database: batched, one transaction per batch.

    A batch marks the points handed out since the last one as running and stores the
    finished ones with their jobs' final state, so a killed run loses no committed point
    and stores none twice.
    """

    def __init__(self, engine, library_id: int, settings: PrecomputeSettings) -> None:
        self.engine, self.library_id, self.settings = engine, library_id, settings
        self.running: list[int] = []
        self.finished: list[TrajectoryData] = []
        self.last = time.monotonic()

    def started(self, grid_index: int) -> None:
        self.running.append(grid_index)

    def finish(self, grid_index: int, x0, res: TaskResult, attempts: int) -> None:
        self.finished.append(trajectory_data(grid_index, x0, res, attempts, self.settings.sensitivity))

    def maybe_flush(self) -> None:
        """Commit when ``batch_size`` points are finished or ``commit_interval_s`` has passed."""
        due = len(self.finished) >= self.settings.batch_size or time.monotonic() - self.last >= self.settings.commit_interval_s
        if due and (self.finished or self.running):
            self.flush()

    def flush(self) -> None:
        commit_points(self.engine, self.library_id, self.running, self.finished)
        self.running.clear()
        self.finished.clear()
        self.last = time.monotonic()


__all__ = ["trajectory_data", "BatchWriter"]
