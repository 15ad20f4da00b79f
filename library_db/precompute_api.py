"""What the precompute coordinator needs from the store, as plain functions and data.

The coordinator never touches the ORM or SQLAlchemy: it opens a library (create or
check it, queue the grid, read back the pending points), reads the solved trajectories
it warm starts from (:func:`library_db.read.solved_trajectories`), and commits finished points in batches. Each function takes an
engine and runs its own transaction; data goes in and out as dataclasses and arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from sqlalchemy import Engine

from library_db import jobs
from library_db.engine import writer_session
from library_db.write import ConfigMismatch, ensure_library, trajectory_row



@dataclass(frozen=True)
class LibraryMeta:
    """Descriptive columns of a new library (an existing one keeps its own)."""

    system: str
    solver: str
    horizon: float
    state_names: Sequence[str]
    control_names: Sequence[str]
    domain_low: np.ndarray
    domain_high: np.ndarray
    variant: str = "single"
    n_models: int = 1
    disturbance_names: Sequence[str] = ()
    theta_names: Sequence[str] = ()
    grid_spec: str | None = None
    code_version: str = ""
    nodes: int | None = None  # LGL nodes per interval of the stored mesh
    intervals: int | None = None
    u_lb: Sequence[float] | None = None
    u_ub: Sequence[float] | None = None
    state_scale: Sequence[float] | None = None  # distance scale per state; None: the domain's half-widths


@dataclass(frozen=True)
class OpenedLibrary:
    """A library ready for a run: its id, what was queued, and what is left to solve."""

    id: int
    created: bool
    new_points: int  # grid points queued by this call
    already_done: int  # jobs in state ``done`` before the run
    pending: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (grid_index, x0), by grid index


@dataclass(frozen=True)
class TrajectoryData:
    """One finished grid point as plain arrays (``x``: one array per model, nominal first).

    Arrays are ``None`` for a failed solve that kept none; ``attempts`` is how many
    solves this run spent on the point.
    """

    grid_index: int
    x0: np.ndarray
    status: str
    attempts: int = 1
    message: str = ""
    t: np.ndarray | None = None
    x: Sequence[np.ndarray] | None = None
    u: np.ndarray | None = None
    w: np.ndarray | None = None
    theta: np.ndarray | None = None
    sensitivity: np.ndarray | None = None
    cost: float | None = None
    worst_case_cost: float | None = None
    gap: float | None = None
    defect: float | None = None
    solve_time_s: float = 0.0
    iterations: int = 0


def open_library(
    engine: Engine, name: str, config: dict, meta: LibraryMeta, points: np.ndarray, *, retry_failed: bool = False
) -> OpenedLibrary:
    """Get or create library ``name``, queue ``points`` and return the pending work.

    In one transaction: an existing library must have the same config hash and domain
    (otherwise :class:`library_db.write.ConfigMismatch` lists the differing fields);
    every point gets a job (points already queued keep theirs); jobs left ``running``
    by a killed run, and ``failed`` ones when ``retry_failed``, go back to ``pending``.
    """
    low = np.asarray(meta.domain_low, dtype=float).ravel()
    high = np.asarray(meta.domain_high, dtype=float).ravel()
    with writer_session(engine) as s, s.begin():
        lib, created = ensure_library(
            s, name, system=meta.system, variant=meta.variant, solver=meta.solver, config=config, horizon=meta.horizon,
            n_models=meta.n_models, state_names=meta.state_names, control_names=meta.control_names,
            disturbance_names=meta.disturbance_names, theta_names=meta.theta_names, domain_low=low, domain_high=high,
            grid_spec=meta.grid_spec, code_version=meta.code_version, nodes=meta.nodes, intervals=meta.intervals,
            u_lb=meta.u_lb, u_ub=meta.u_ub, state_scale=meta.state_scale,
        )
        if not created and (not np.allclose(lib.domain_low, low) or not np.allclose(lib.domain_high, high)):
            raise ConfigMismatch(
                f"name: library {name!r} exists with a different domain; differing fields:\n"
                f"  domain.low: stored {lib.domain_low}, requested {low.tolist()}\n"
                f"  domain.high: stored {lib.domain_high}, requested {high.tolist()}"
            )
        if not created and meta.state_scale is not None and lib.state_scale and not np.allclose(lib.state_scale, meta.state_scale):
            raise ConfigMismatch(
                f"name: library {name!r} exists with a different distance scale; differing fields:\n"
                f"  state_scale: stored {lib.state_scale}, requested {list(map(float, meta.state_scale))}"
            )
        _index, new = jobs.register_points(s, lib.id, points)
        jobs.requeue(s, lib.id, failed=retry_failed)
        already = jobs.counts(s, lib.id).get("done", 0)
        return OpenedLibrary(id=lib.id, created=created, new_points=new, already_done=already, pending=jobs.pending(s, lib.id))



def commit_points(engine: Engine, library_id: int, started: Sequence[int], finished: Sequence[TrajectoryData]) -> None:
    """Commit one batch in one transaction (see :func:`library_db.jobs.commit_batch`).

    ``started`` jobs become ``running``; each finished point replaces any earlier row of
    its grid index and moves its job to ``done``, or ``failed`` with its message.
    """
    rows = []
    for p in finished:
        row = trajectory_row(
            library_id, p.grid_index, p.x0, status=p.status, t=p.t, x=p.x, u=p.u, w=p.w, theta=p.theta,
            sensitivity=p.sensitivity, cost=p.cost, worst_case_cost=p.worst_case_cost, gap=p.gap, defect=p.defect,
            solve_time_s=p.solve_time_s, iterations=p.iterations, attempts=p.attempts, message=p.message,
        )
        rows.append((row, p.attempts))
    with writer_session(engine) as s, s.begin():
        jobs.commit_batch(s, library_id, list(started), rows)


__all__ = [
    "LibraryMeta",
    "OpenedLibrary",
    "TrajectoryData",
    "open_library",
    "commit_points",
]
