"""Read API of the library database (what the server uses; no CasADi, no solvers).

* :func:`list_libraries` — one :class:`LibrarySummary` per library.
* :func:`load_library` — a library's metadata and its usable trajectories stacked into
  numpy arrays (:class:`LibraryData`), read in one snapshot transaction.
* :func:`get_trajectory` — one stored trajectory, all models, any status.
* :func:`solved_trajectories` — every usable trajectory of a library as records
  (the precompute's warm starts after a resume).
* :func:`trajectory_ids`, :func:`job_counts`, :func:`failure_messages` — what an
  inspection of a library lists.
* :func:`max_trajectory_id`, :func:`library_revision`, :func:`change_token` — cheap
  polling for hot reload: the writer bumps ``libraries.revision`` in every committed batch.

Lookups of unknown names or ids raise :class:`NotFound` (a ``LookupError``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import datetime

import numpy as np
from sqlalchemy import Engine, Text, cast, func, select
from sqlalchemy.orm import Session

from library_db.codec import DTYPE, CodecError, decode, decode_many, none_to_nan
from library_db.models import OK_STATUSES, Job, Library, Trajectory
from library_db.scale import state_scale


class NotFound(LookupError):
    """Unknown library name or trajectory id; the message names which."""


@dataclass(frozen=True)
class LibrarySummary:
    name: str
    system: str
    variant: str
    solver: str
    state_dim: int
    control_dim: int
    n_trajectories: int  # usable ones (status in OK_STATUSES)
    n_failed: int
    horizon: float
    config_hash: str
    revision: int


@dataclass
class LibraryData:
    """A library in memory: metadata plus stacked arrays of its usable trajectories.

    Arrays (n = number of usable trajectories, N nodes, nx nominal states, m controls):
    ``ids`` (n,), ``grid_index`` (n,), ``x0`` (n, nx), ``t`` (N,), ``u`` (n, N, m),
    ``x`` nominal states (n, N, nx), ``w`` (n, N, p), ``theta`` (n, N, q),
    ``sensitivity`` ∂u/∂x₀ (n, N, m, nx) or ``None`` unless every trajectory has one,
    ``cost``, ``worst_case_cost``, ``gap``, ``defect`` (n,) with NaN where unknown,
    ``status`` (n,) strings. Rows are ordered by trajectory id.

    The mesh of the node times ``t`` is ``intervals`` equal LGL intervals of ``nodes``
    nodes each (``nodes`` None: not recorded); ``u_lb``/``u_ub`` (m,) are the control
    bounds, empty when not recorded.
    """

    id: int
    name: str
    system: str
    variant: str
    solver: str
    config: dict
    config_hash: str
    horizon: float
    nodes: int | None
    intervals: int
    u_lb: np.ndarray
    u_ub: np.ndarray
    n_models: int
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    theta_names: tuple[str, ...]
    domain_low: np.ndarray
    domain_high: np.ndarray
    state_scale: np.ndarray  # distance scale per state of the neighbour search (the domain's half-widths unless set)
    created_at: datetime
    revision: int
    code_version: str
    ids: np.ndarray
    grid_index: np.ndarray
    x0: np.ndarray
    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    w: np.ndarray
    theta: np.ndarray
    sensitivity: np.ndarray | None
    cost: np.ndarray
    worst_case_cost: np.ndarray
    gap: np.ndarray
    defect: np.ndarray
    status: np.ndarray
    status_counts: dict[str, int] = field(default_factory=dict)

    @property
    def n_trajectories(self) -> int:
        return int(self.ids.size)

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def control_dim(self) -> int:
        return len(self.control_names)


@dataclass
class TrajectoryRecord:
    """One stored trajectory. Arrays are ``None`` only for failed solves that kept none."""

    id: int
    library: str
    grid_index: int
    status: str
    x0: np.ndarray
    t: np.ndarray | None
    x: list[np.ndarray] | None  # per model, x[0] nominal (N, nx_α)
    u: np.ndarray | None
    w: np.ndarray | None
    theta: np.ndarray | None
    sensitivity: np.ndarray | None
    cost: float
    worst_case_cost: float
    gap: float
    defect: float
    solve_time_s: float
    iterations: int
    attempts: int
    message: str
    n_models: int
    created_at: datetime

    @property
    def success(self) -> bool:
        return self.status in OK_STATUSES


def _library(session: Session, name: str) -> Library:
    lib = session.scalars(select(Library).where(Library.name == name)).one_or_none()
    if lib is None:
        known = session.scalars(select(Library.name).order_by(Library.name)).all()
        raise NotFound(f"library: unknown library {name!r}; known: {', '.join(known) or '(none)'}")
    return lib


def _opt(data, shape, field: str) -> np.ndarray | None:
    return None if data is None else decode(data, shape, field)


def _record(row: Trajectory, library_name: str) -> TrajectoryRecord:
    tag = f"trajectory {row.id}"
    return TrajectoryRecord(
        id=row.id,
        library=library_name,
        grid_index=row.grid_index,
        status=row.status,
        x0=decode(row.x0, row.x0_shape, f"{tag}.x0"),
        t=_opt(row.t, row.t_shape, f"{tag}.t"),
        x=None if row.x is None else decode_many(row.x, row.x_shapes, f"{tag}.x"),
        u=_opt(row.u, row.u_shape, f"{tag}.u"),
        w=_opt(row.w, row.w_shape, f"{tag}.w"),
        theta=_opt(row.theta, row.theta_shape, f"{tag}.theta"),
        sensitivity=_opt(row.sensitivity, row.sensitivity_shape, f"{tag}.sensitivity"),
        cost=none_to_nan(row.cost),
        worst_case_cost=none_to_nan(row.worst_case_cost),
        gap=none_to_nan(row.gap),
        defect=none_to_nan(row.defect),
        solve_time_s=float(row.solve_time_s),
        iterations=int(row.iterations),
        attempts=int(row.attempts),
        message=row.message or "",
        n_models=int(row.n_models),
        created_at=row.created_at,
    )


def _counts(session: Session, library_id: int) -> dict[str, int]:
    rows = session.execute(
        select(Trajectory.status, func.count()).where(Trajectory.library_id == library_id).group_by(Trajectory.status)
    ).all()
    return {status: int(n) for status, n in rows}


_ARRAYS = ("x0", "t", "x", "u", "w", "theta", "sensitivity")
# shapes as their stored JSON text (no per-row JSON parsing); CAST works on SQLite and PostgreSQL alike
_FAST_COLUMNS = (
    Trajectory.id, Trajectory.grid_index, Trajectory.status, Trajectory.cost, Trajectory.worst_case_cost, Trajectory.gap, Trajectory.defect,
    *(getattr(Trajectory, a) for a in _ARRAYS),
    *(cast(getattr(Trajectory, "x_shapes" if a == "x" else f"{a}_shape"), Text) for a in _ARRAYS),
)


def _stack_uniform(rows, nx: int, m: int, p: int, q: int) -> dict | None:
    """Stacked arrays of :class:`LibraryData` when every row is uniform, else None.

    Uniform: one shape text per array over all rows, the shapes the library's dimensions
    ask for, byte counts that match, identical node-time bytes and a sensitivity in every
    row or in none. Anything else returns None and the caller decodes row by row, which
    names the offending trajectory (or accepts node times equal to rounding).
    """
    n = len(rows)
    if n == 0:
        return None
    k = len(_ARRAYS)
    blobs = {a: [r[7 + i] for r in rows] for i, a in enumerate(_ARRAYS)}
    shape_text = {a: {r[7 + k + i] for r in rows} for i, a in enumerate(_ARRAYS)}
    shapes = {}
    for a in _ARRAYS:
        if len(shape_text[a]) != 1:
            return None
        (text,) = shape_text[a]
        shapes[a] = None if text is None else json.loads(text)
    if shapes["t"] is None or len(shapes["t"]) != 1:
        return None
    N = shapes["t"][0]
    want = {"x0": [nx], "u": [N, m], "w": [N, p], "theta": [N, q]}
    if any(shapes[a] != s for a, s in want.items()) or not shapes["x"] or shapes["x"][0] != [N, nx]:
        return None
    if shapes["sensitivity"] is not None and shapes["sensitivity"] != [N, m, nx]:
        return None
    t0 = blobs["t"][0]
    if t0 is None or any(b != t0 for b in blobs["t"]):
        return None
    x_bytes = sum(math.prod(s) for s in shapes["x"]) * DTYPE.itemsize

    def stack(a: str, shape: list, nbytes: int | None = None) -> np.ndarray | None:
        nbytes = nbytes or math.prod(shape) * DTYPE.itemsize
        if any(b is None or len(b) != nbytes for b in blobs[a]):
            return None
        return np.frombuffer(b"".join(blobs[a]), dtype=DTYPE).reshape(n, nbytes // DTYPE.itemsize).astype(np.float64, copy=True)

    out = {a: stack(a, want[a]) for a in want}
    x_all = stack("x", shapes["x"][0], x_bytes)
    sens = None if shapes["sensitivity"] is None else stack("sensitivity", shapes["sensitivity"])
    if any(v is None for v in out.values()) or x_all is None or (shapes["sensitivity"] is not None and sens is None):
        return None
    return dict(
        ids=np.array([r[0] for r in rows], dtype=np.int64),
        grid_index=np.array([r[1] for r in rows], dtype=np.int64),
        x0=out["x0"],
        t=np.frombuffer(t0, dtype=DTYPE).astype(np.float64),
        u=out["u"].reshape(n, N, m),
        x=np.ascontiguousarray(x_all[:, : N * nx]).reshape(n, N, nx),
        w=out["w"].reshape(n, N, p),
        theta=out["theta"].reshape(n, N, q),
        sensitivity=None if sens is None else sens.reshape(n, N, m, nx),
        cost=np.array([none_to_nan(r[3]) for r in rows]),
        worst_case_cost=np.array([none_to_nan(r[4]) for r in rows]),
        gap=np.array([none_to_nan(r[5]) for r in rows]),
        defect=np.array([none_to_nan(r[6]) for r in rows]),
        status=np.array([r[2] for r in rows], dtype=object),
    )


def list_libraries(engine: Engine) -> list[LibrarySummary]:
    """All libraries, by name, with counts of usable and failed trajectories."""
    with Session(engine) as s, s.begin():
        out = []
        for lib in s.scalars(select(Library).order_by(Library.name)):
            counts = _counts(s, lib.id)
            out.append(
                LibrarySummary(
                    name=lib.name,
                    system=lib.system,
                    variant=lib.variant,
                    solver=lib.solver,
                    state_dim=len(lib.state_names),
                    control_dim=len(lib.control_names),
                    n_trajectories=sum(n for st, n in counts.items() if st in OK_STATUSES),
                    n_failed=counts.get("failed", 0),
                    horizon=float(lib.horizon),
                    config_hash=lib.config_hash,
                    revision=int(lib.revision),
                )
            )
        return out


def load_library(engine: Engine, name: str, *, statuses: tuple[str, ...] = OK_STATUSES) -> LibraryData:
    """Load library ``name`` with its trajectories whose status is in ``statuses``.

    All trajectories of a library share the node times (one config); a row whose ``t``
    differs, or whose arrays do not match the library's dimensions, raises
    :class:`library_db.codec.CodecError` naming the trajectory.
    """
    with Session(engine) as s, s.begin():  # one snapshot: metadata and rows agree
        lib = _library(s, name)
        nx, m = len(lib.state_names), len(lib.control_names)
        p, q = len(lib.disturbance_names), len(lib.theta_names)
        where = (Trajectory.library_id == lib.id, Trajectory.status.in_(statuses), Trajectory.u.is_not(None))
        counts = _counts(s, lib.id)
        stacked = _stack_uniform(s.execute(select(*_FAST_COLUMNS).where(*where).order_by(Trajectory.id)).all(), nx, m, p, q)
        recs = [] if stacked is not None else [_record(r, lib.name) for r in s.scalars(select(Trajectory).where(*where).order_by(Trajectory.id))]
        meta = dict(
            id=lib.id,
            name=lib.name,
            system=lib.system,
            variant=lib.variant,
            solver=lib.solver,
            config=json.loads(lib.config_json),
            config_hash=lib.config_hash,
            horizon=float(lib.horizon),
            nodes=None if lib.nodes is None else int(lib.nodes),
            intervals=int(lib.intervals),
            u_lb=np.asarray(lib.u_lb, dtype=float),
            u_ub=np.asarray(lib.u_ub, dtype=float),
            n_models=int(lib.n_models),
            state_names=tuple(lib.state_names),
            control_names=tuple(lib.control_names),
            disturbance_names=tuple(lib.disturbance_names),
            theta_names=tuple(lib.theta_names),
            domain_low=np.asarray(lib.domain_low, dtype=float),
            domain_high=np.asarray(lib.domain_high, dtype=float),
            state_scale=state_scale(lib.domain_low, lib.domain_high, lib.state_scale),
            created_at=lib.created_at,
            revision=int(lib.revision),
            code_version=lib.code_version,
            status_counts=counts,
        )

    if stacked is not None:
        return LibraryData(**meta, **stacked)
    n = len(recs)
    if n == 0:
        return LibraryData(
            **meta,
            ids=np.zeros(0, dtype=np.int64),
            grid_index=np.zeros(0, dtype=np.int64),
            x0=np.zeros((0, nx)),
            t=np.zeros(0),
            u=np.zeros((0, 0, m)),
            x=np.zeros((0, 0, nx)),
            w=np.zeros((0, 0, p)),
            theta=np.zeros((0, 0, q)),
            sensitivity=None,
            cost=np.zeros(0),
            worst_case_cost=np.zeros(0),
            gap=np.zeros(0),
            defect=np.zeros(0),
            status=np.zeros(0, dtype=object),
        )
    t = recs[0].t
    N = t.shape[0]
    for r in recs:
        tag = f"trajectory {r.id}"
        if r.t is None or r.t.shape != t.shape or not np.allclose(r.t, t, rtol=0, atol=1e-12):
            raise CodecError(f"{tag}.t: node times differ from the rest of library {name!r}")
        expect = {"x0": (r.x0, (nx,)), "u": (r.u, (N, m)), "x[0]": (r.x[0], (N, nx)), "w": (r.w, (N, p)), "theta": (r.theta, (N, q))}
        for fld, (arr, shape) in expect.items():
            if arr is None or arr.shape != shape:
                got = None if arr is None else arr.shape
                raise CodecError(f"{tag}.{fld}: shape {got} does not match the library's {shape}")
    sens = None
    if all(r.sensitivity is not None for r in recs):
        for r in recs:
            if r.sensitivity.shape != (N, m, nx):
                raise CodecError(f"trajectory {r.id}.sensitivity: shape {r.sensitivity.shape} is not {(N, m, nx)}")
        sens = np.stack([r.sensitivity for r in recs])
    return LibraryData(
        **meta,
        ids=np.array([r.id for r in recs], dtype=np.int64),
        grid_index=np.array([r.grid_index for r in recs], dtype=np.int64),
        x0=np.stack([r.x0 for r in recs]),
        t=t,
        u=np.stack([r.u for r in recs]),
        x=np.stack([r.x[0] for r in recs]),
        w=np.stack([r.w for r in recs]),
        theta=np.stack([r.theta for r in recs]),
        sensitivity=sens,
        cost=np.array([r.cost for r in recs]),
        worst_case_cost=np.array([r.worst_case_cost for r in recs]),
        gap=np.array([r.gap for r in recs]),
        defect=np.array([r.defect for r in recs]),
        status=np.array([r.status for r in recs], dtype=object),
    )


def get_trajectory(engine: Engine, name: str, trajectory_id: int) -> TrajectoryRecord:
    """Trajectory ``trajectory_id`` of library ``name`` (any status); :class:`NotFound` otherwise."""
    with Session(engine) as s, s.begin():
        lib = _library(s, name)
        row = s.scalars(select(Trajectory).where(Trajectory.library_id == lib.id, Trajectory.id == int(trajectory_id))).one_or_none()
        if row is None:
            raise NotFound(f"id: library {name!r} has no trajectory {trajectory_id}")
        return _record(row, lib.name)


def solved_trajectories(engine: Engine, library_id: int) -> list[TrajectoryRecord]:
    """Usable trajectories (status in ``OK_STATUSES``, arrays stored) of library ``library_id``, by id."""
    with Session(engine) as s, s.begin():
        lib = s.get(Library, int(library_id))
        if lib is None:
            raise NotFound(f"library_id: no library with id {library_id}")
        rows = s.scalars(
            select(Trajectory)
            .where(Trajectory.library_id == lib.id, Trajectory.status.in_(OK_STATUSES), Trajectory.u.is_not(None))
            .order_by(Trajectory.id)
        ).all()
        return [_record(r, lib.name) for r in rows]


def trajectory_ids(engine: Engine, name: str, *, include_failed: bool = True) -> list[int]:
    """Ids of library ``name``'s trajectories, ascending (failed ones only when asked)."""
    with Session(engine) as s, s.begin():
        lib = _library(s, name)
        q = select(Trajectory.id).where(Trajectory.library_id == lib.id).order_by(Trajectory.id)
        if not include_failed:
            q = q.where(Trajectory.status != "failed")
        return [int(i) for i in s.scalars(q)]


def job_counts(engine: Engine, name: str) -> dict[str, int]:
    """``{state: count}`` of library ``name``'s precompute jobs (pending, running, done, failed)."""
    with Session(engine) as s, s.begin():
        lib = _library(s, name)
        rows = s.execute(select(Job.state, func.count()).where(Job.library_id == lib.id).group_by(Job.state)).all()
        return {str(state): int(n) for state, n in rows}


def failure_messages(engine: Engine, name: str) -> list[str]:
    """The stored message of every failed trajectory of library ``name``, by id."""
    with Session(engine) as s, s.begin():
        lib = _library(s, name)
        q = select(Trajectory.message).where(Trajectory.library_id == lib.id, Trajectory.status == "failed").order_by(Trajectory.id)
        return [m or "" for m in s.scalars(q)]


def max_trajectory_id(engine: Engine, name: str) -> int:
    """Largest trajectory id of library ``name`` (0 when empty); grows with every insert."""
    with Session(engine) as s, s.begin():
        lib = _library(s, name)
        return int(s.scalar(select(func.coalesce(func.max(Trajectory.id), 0)).where(Trajectory.library_id == lib.id)))


def library_revision(engine: Engine, name: str) -> int:
    """``libraries.revision``: bumped by every committed write batch of that library."""
    with Session(engine) as s, s.begin():
        return int(_library(s, name).revision)


def change_token(engine: Engine) -> tuple[tuple[str, int, int], ...]:
    """``((name, revision, max_trajectory_id), ...)`` for every library, in one query.

    Compare successive tokens to learn whether any library was added, removed or written.
    """
    with Session(engine) as s, s.begin():
        sub = (
            select(Trajectory.library_id, func.max(Trajectory.id).label("mx"))
            .group_by(Trajectory.library_id)
            .subquery()
        )
        rows = s.execute(
            select(Library.name, Library.revision, func.coalesce(sub.c.mx, 0))
            .outerjoin(sub, sub.c.library_id == Library.id)
            .order_by(Library.name)
        ).all()
        return tuple((str(n), int(r), int(mx)) for n, r, mx in rows)


__all__ = [
    "NotFound",
    "LibrarySummary",
    "LibraryData",
    "TrajectoryRecord",
    "list_libraries",
    "load_library",
    "get_trajectory",
    "solved_trajectories",
    "trajectory_ids",
    "job_counts",
    "failure_messages",
    "max_trajectory_id",
    "library_revision",
    "change_token",
]
