"""Read queries behind the web pages: overviews and per-point scalars, no node arrays.

* :func:`library_overviews` — one :class:`LibraryOverview` per library: metadata,
  trajectory counts by status, build date.
* :func:`library_overview` — the same for one library by name.
* :func:`library_points` — every stored point of a library (any status) with its x₀,
  status, costs, gap and solver message, as :class:`LibraryPoints`.

Only scalar columns and the small ``x0`` blob are read, so a page over a large library
never decodes its node arrays. Unknown names raise :class:`library_db.read.NotFound`.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

import numpy as np
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session

from library_db.codec import decode, none_to_nan
from library_db.models import OK_STATUSES, Library, Trajectory
from library_db.read import NotFound


@dataclass(frozen=True)
class LibraryOverview:
    """A library as the overview page lists it; ``status_counts`` maps status → count."""

    name: str
    system: str
    variant: str
    solver: str
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    theta_names: tuple[str, ...]
    horizon: float
    config_hash: str
    revision: int
    created_at: datetime
    updated_at: datetime
    status_counts: dict[str, int]

    @property
    def n_points(self) -> int:
        """Stored points of every status."""
        return sum(self.status_counts.values())

    @property
    def n_usable(self) -> int:
        return sum(n for st, n in self.status_counts.items() if st in OK_STATUSES)


@dataclass(frozen=True)
class LibraryPoints:
    """Every stored point of one library, ordered by trajectory id.

    ``ids`` (n,), ``x0`` (n, nx), ``status`` (n,) strings, ``cost``, ``worst_case_cost``,
    ``gap`` (n,) with NaN where unknown, ``message`` (n,) the solver's messages.
    """

    name: str
    state_names: tuple[str, ...]
    domain_low: np.ndarray
    domain_high: np.ndarray
    ids: np.ndarray
    x0: np.ndarray
    status: tuple[str, ...]
    cost: np.ndarray
    worst_case_cost: np.ndarray
    gap: np.ndarray
    message: tuple[str, ...]

    @property
    def n_points(self) -> int:
        return int(self.ids.size)


def library_overviews(engine: Engine) -> list[LibraryOverview]:
    """All libraries by name, each with its counts of trajectories per status."""
    with Session(engine) as s, s.begin():
        counts: dict[int, dict[str, int]] = {}
        for lib_id, status, n in s.execute(
            select(Trajectory.library_id, Trajectory.status, func.count()).group_by(Trajectory.library_id, Trajectory.status)
        ):
            counts.setdefault(lib_id, {})[status] = int(n)
        return [
            LibraryOverview(
                name=lib.name,
                system=lib.system,
                variant=lib.variant,
                solver=lib.solver,
                state_names=tuple(lib.state_names),
                control_names=tuple(lib.control_names),
                disturbance_names=tuple(lib.disturbance_names or ()),
                theta_names=tuple(lib.theta_names or ()),
                horizon=float(lib.horizon),
                config_hash=lib.config_hash,
                revision=int(lib.revision),
                created_at=lib.created_at,
                updated_at=lib.updated_at,
                status_counts=dict(sorted(counts.get(lib.id, {}).items())),
            )
            for lib in s.scalars(select(Library).order_by(Library.name))
        ]


def library_overview(engine: Engine, name: str) -> LibraryOverview:
    """The overview of library ``name``; :class:`NotFound` when there is none."""
    overviews = library_overviews(engine)
    for o in overviews:
        if o.name == name:
            return o
    raise NotFound(f"library: unknown library {name!r}; known: {', '.join(o.name for o in overviews) or '(none)'}")


def library_points(engine: Engine, name: str) -> LibraryPoints:
    """Every stored point of library ``name``, whatever its status."""
    with Session(engine) as s, s.begin():
        lib = s.scalars(select(Library).where(Library.name == name)).one_or_none()
        if lib is None:
            known = s.scalars(select(Library.name).order_by(Library.name)).all()
            raise NotFound(f"library: unknown library {name!r}; known: {', '.join(known) or '(none)'}")
        rows = s.execute(
            select(
                Trajectory.id,
                Trajectory.x0,
                Trajectory.x0_shape,
                Trajectory.status,
                Trajectory.cost,
                Trajectory.worst_case_cost,
                Trajectory.gap,
                Trajectory.message,
            )
            .where(Trajectory.library_id == lib.id)
            .order_by(Trajectory.id)
        ).all()
        nx = len(lib.state_names)
        x0 = [decode(r.x0, r.x0_shape, f"trajectory {r.id}.x0") for r in rows]
        return LibraryPoints(
            name=lib.name,
            state_names=tuple(lib.state_names),
            domain_low=np.asarray(lib.domain_low, dtype=float),
            domain_high=np.asarray(lib.domain_high, dtype=float),
            ids=np.array([r.id for r in rows], dtype=np.int64),
            x0=np.stack(x0) if x0 else np.zeros((0, nx)),
            status=tuple(r.status for r in rows),
            cost=np.array([none_to_nan(r.cost) for r in rows], dtype=float),
            worst_case_cost=np.array([none_to_nan(r.worst_case_cost) for r in rows], dtype=float),
            gap=np.array([none_to_nan(r.gap) for r in rows], dtype=float),
            message=tuple(r.message or "" for r in rows),
        )


__all__ = ["LibraryOverview", "LibraryPoints", "library_overviews", "library_overview", "library_points"]
