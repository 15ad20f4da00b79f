"""SQLAlchemy 2.0 ORM schema of a trajectory library.

Three tables:

* ``libraries`` — one row per named library, pinned to the canonical config (problem
  spec + solver spec, :mod:`library_db.identity`) and its SHA-256 hash. What a reader
  needs to use the stored plans is in typed columns: the LGL mesh (``horizon``,
  ``nodes`` per interval, ``intervals``), the control bounds ``u_lb``/``u_ub`` (empty:
  unknown) and the domain box. ``revision`` is bumped by the writer on every committed
  batch so readers (the server's hot reload) can poll one cheap integer.
* ``trajectories`` — one stored solve per grid point (unique ``(library_id,
  grid_index)``): scalars as columns, node arrays as float64 little-endian blobs with a
  JSON shape (:mod:`library_db.codec`). States of all models share one blob ``x`` with
  per-model shapes ``x_shapes``; model 0 is the nominal model.
* ``jobs`` — the precompute queue (pending → running → done/failed) from which a killed
  run resumes; also unique per ``(library_id, grid_index)``.

Alembic owns the schema (:mod:`library_db.migrate`); these classes must stay in step
with the migration scripts, which a test checks.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone

from sqlalchemy import (
    JSON,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

#: Solution statuses that count as a usable trajectory (``Solution.success``).
OK_STATUSES = ("optimal", "certified", "not_certified")
TRAJECTORY_STATUSES = (*OK_STATUSES, "failed")
#: What a server serves unless asked for more: a not_certified trajectory (its certificate's
#: worst case exceeds the claimed cost by more than the solver's gap tolerance) is left out.
SERVED_STATUSES = ("optimal", "certified")
JOB_STATES = ("pending", "running", "done", "failed")


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class Bounds(TypeDecorator):
    """A JSON list of control bounds; ``unbounded`` (−inf for lower, +inf for upper bounds)
    is written as null outside SQLite, whose JSON alone accepts infinities (PostgreSQL's
    refuses them). A null always reads back as ``unbounded``.
    """

    impl = JSON
    cache_ok = True

    def __init__(self, unbounded: float) -> None:
        super().__init__()
        self.unbounded = unbounded

    def process_bind_param(self, value, dialect):
        if value is None or dialect.name == "sqlite":
            return value
        return [None if isinstance(v, float) and math.isinf(v) and v == self.unbounded else v for v in value]

    def process_result_value(self, value, dialect):
        return None if value is None else [self.unbounded if v is None else v for v in value]


class Base(DeclarativeBase):
    pass


class Library(Base):
    __tablename__ = "libraries"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True, nullable=False)
    system: Mapped[str] = mapped_column(String(100), nullable=False)
    variant: Mapped[str] = mapped_column(String(100), nullable=False, default="single")
    solver: Mapped[str] = mapped_column(String(50), nullable=False)
    config_json: Mapped[str] = mapped_column(Text, nullable=False)
    config_hash: Mapped[str] = mapped_column(String(64), nullable=False, index=True)
    horizon: Mapped[float] = mapped_column(Float, nullable=False)
    nodes: Mapped[int | None] = mapped_column(Integer, nullable=True)  # LGL nodes per interval; None: unknown
    intervals: Mapped[int] = mapped_column(Integer, nullable=False, default=1)
    u_lb: Mapped[list] = mapped_column(Bounds(-math.inf), nullable=False, default=list)
    u_ub: Mapped[list] = mapped_column(Bounds(math.inf), nullable=False, default=list)
    n_models: Mapped[int] = mapped_column(Integer, nullable=False, default=1)
    state_names: Mapped[list] = mapped_column(JSON, nullable=False)
    control_names: Mapped[list] = mapped_column(JSON, nullable=False)
    disturbance_names: Mapped[list] = mapped_column(JSON, nullable=False, default=list)
    theta_names: Mapped[list] = mapped_column(JSON, nullable=False, default=list)
    domain_low: Mapped[list] = mapped_column(JSON, nullable=False)
    domain_high: Mapped[list] = mapped_column(JSON, nullable=False)
    grid_spec: Mapped[str | None] = mapped_column(String(500), nullable=True)
    # distance scale per state of the nearest-neighbour search: (x − centre) / state_scale
    state_scale: Mapped[list] = mapped_column(JSON, nullable=False, default=list)
    revision: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), nullable=False, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), nullable=False, default=utcnow)
    code_version: Mapped[str] = mapped_column(String(100), nullable=False, default="")

    trajectories: Mapped[list["Trajectory"]] = relationship(back_populates="library", cascade="all, delete-orphan", passive_deletes=True)
    jobs: Mapped[list["Job"]] = relationship(back_populates="library", cascade="all, delete-orphan", passive_deletes=True)


class Trajectory(Base):
    __tablename__ = "trajectories"
    __table_args__ = (
        UniqueConstraint("library_id", "grid_index", name="uq_trajectories_library_grid"),
        Index("ix_trajectories_library_status", "library_id", "status"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    library_id: Mapped[int] = mapped_column(ForeignKey("libraries.id", ondelete="CASCADE"), nullable=False)
    grid_index: Mapped[int] = mapped_column(Integer, nullable=False)
    status: Mapped[str] = mapped_column(String(20), nullable=False)
    cost: Mapped[float | None] = mapped_column(Float, nullable=True)
    worst_case_cost: Mapped[float | None] = mapped_column(Float, nullable=True)
    gap: Mapped[float | None] = mapped_column(Float, nullable=True)
    defect: Mapped[float | None] = mapped_column(Float, nullable=True)
    solve_time_s: Mapped[float] = mapped_column(Float, nullable=False, default=0.0)
    iterations: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    attempts: Mapped[int] = mapped_column(Integer, nullable=False, default=1)
    message: Mapped[str] = mapped_column(Text, nullable=False, default="")
    n_models: Mapped[int] = mapped_column(Integer, nullable=False, default=1)
    # node arrays: <f8 bytes + JSON shape (library_db.codec)
    x0: Mapped[bytes] = mapped_column(LargeBinary, nullable=False)
    x0_shape: Mapped[list] = mapped_column(JSON, nullable=False)
    t: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    t_shape: Mapped[list | None] = mapped_column(JSON, nullable=True)
    x: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    x_shapes: Mapped[list | None] = mapped_column(JSON, nullable=True)
    u: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    u_shape: Mapped[list | None] = mapped_column(JSON, nullable=True)
    w: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    w_shape: Mapped[list | None] = mapped_column(JSON, nullable=True)
    theta: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    theta_shape: Mapped[list | None] = mapped_column(JSON, nullable=True)
    sensitivity: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    sensitivity_shape: Mapped[list | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), nullable=False, default=utcnow)

    library: Mapped[Library] = relationship(back_populates="trajectories")


class Job(Base):
    __tablename__ = "jobs"
    __table_args__ = (
        UniqueConstraint("library_id", "grid_index", name="uq_jobs_library_grid"),
        Index("ix_jobs_library_state", "library_id", "state"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    library_id: Mapped[int] = mapped_column(ForeignKey("libraries.id", ondelete="CASCADE"), nullable=False)
    grid_index: Mapped[int] = mapped_column(Integer, nullable=False)
    x0: Mapped[bytes] = mapped_column(LargeBinary, nullable=False)
    x0_shape: Mapped[list] = mapped_column(JSON, nullable=False)
    state: Mapped[str] = mapped_column(String(20), nullable=False, default="pending")
    attempts: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    last_error: Mapped[str | None] = mapped_column(Text, nullable=True)
    trajectory_id: Mapped[int | None] = mapped_column(ForeignKey("trajectories.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), nullable=False, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)

    library: Mapped[Library] = relationship(back_populates="jobs")


__all__ = ["Base", "Library", "Trajectory", "Job", "OK_STATUSES", "SERVED_STATUSES", "TRAJECTORY_STATUSES", "JOB_STATES", "utcnow"]
