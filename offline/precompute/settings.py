"""Settings of one precompute run and the report it returns."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class PrecomputeSettings(BaseModel):
    """How to run one precompute (the problem and solver are passed separately)."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, description="Library name; re-using a name resumes/extends that library.")
    db: str = Field(min_length=1, description="SQLAlchemy URL or SQLite file path.")
    grid: str | None = Field(description="Grid spelling, e.g. 'tensor:11', 'sobol:256', 'points:x0.csv'; None resumes the queued points only.")
    low: list[float] | None = Field(None, description="Domain lower corner (default: the system's).")
    high: list[float] | None = Field(None, description="Domain upper corner (default: the system's).")
    seed: int = Field(0, description="Scrambling seed of Sobol/Halton grids.")
    state_scale: list[float] | None = Field(None, description="Distance scale per state of the library's neighbour "
                                            "search, recorded with it; None: the domain's half-widths.")
    workers: int = Field(1, ge=1, le=1024, description="Worker processes.")
    backend: Literal["local", "dask"] = Field("local", description="Process pool or dask.distributed.")
    scheduler: str | None = Field(None, description="Dask scheduler address (tcp://host:port); None starts a LocalCluster.")
    warm_start: bool = Field(True, description="Warm start each point from its nearest solved neighbour.")
    sensitivity: bool = Field(False, description="Also store ∂u/∂x₀ at the nodes.")
    retry_failed: bool = Field(False, description="On resume, queue points stored as failed again.")
    batch_size: int = Field(16, ge=1, description="Commit after this many finished points …")
    commit_interval_s: float = Field(2.0, gt=0, description="… or after this many seconds, whichever first.")
    in_flight_per_worker: int = Field(2, ge=1, le=64, description="Points queued per worker (more hides latency, fewer keeps warm starts fresh).")
    limit: int | None = Field(None, ge=0, description="Stop after this many points (testing, chunked runs).")
    point_cpu_budget_s: float | None = Field(
        None, gt=0, description="CPU seconds a point's solve attempts may use together (local backend); a point "
        "still unsolved then is stored as failed. None: no limit.")


@dataclass
class PrecomputeReport:
    """What a run did; ``iterations_*`` hold the IPOPT iterations of every finished first attempt."""

    library: str
    grid_points: int
    new_points: int
    already_done: int
    done: int = 0
    failed: int = 0
    retried: int = 0
    budget_spent: int = 0  # attempts stopped by point_cpu_budget_s
    warm_started: int = 0
    wall_time_s: float = 0.0
    iterations_warm: list[int] = field(default_factory=list)
    iterations_cold: list[int] = field(default_factory=list)
    solve_time_s: float = 0.0
    worker_cpu_s: float = 0.0
    worker_wall_s: float = 0.0

    @property
    def rate(self) -> float:
        """Finished points per second of wall time."""
        return (self.done + self.failed) / self.wall_time_s if self.wall_time_s > 0 else float("nan")

    def summary(self) -> str:
        """The one-line summary the command prints at the end of a run."""
        it = self.iterations_warm + self.iterations_cold
        mean = f"{np.mean(it):.1f}" if it else "n/a"
        return (
            f"library {self.library!r}: {self.done} done, {self.failed} failed ({self.retried} retried, "
            f"{self.budget_spent} out of CPU budget) in "
            f"{self.wall_time_s:.1f} s ({self.rate:.2f} points/s); {self.already_done} were already done; "
            f"{self.warm_started} warm started; mean IPOPT iterations {mean}"
        )


__all__ = ["PrecomputeSettings", "PrecomputeReport"]
