"""Write side of the library database: libraries pinned to a config, trajectory rows.

Used by the precompute coordinator (the only writer) and by tests that need a small
library without running a solver. Nothing here imports CasADi: a solution enters as
plain arrays (:func:`trajectory_row`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import numpy as np
from sqlalchemy import Engine, select, update
from sqlalchemy.orm import Session

from library_db.codec import encode, encode_many, float_or_none
from library_db.engine import writer_session
from library_db.identity import canonical_json, config_hash
from library_db.scale import state_scale as resolve_state_scale
from library_db.models import TRAJECTORY_STATUSES, Library, Trajectory, utcnow


class ConfigMismatch(ValueError):
    """An existing library name was asked to take points from a different config."""


def _flatten(obj, prefix: str = "") -> dict[str, object]:
    if isinstance(obj, dict):
        out: dict[str, object] = {}
        for k in obj:
            out.update(_flatten(obj[k], f"{prefix}.{k}" if prefix else str(k)))
        if not obj and prefix:
            out[prefix] = {}
        return out
    return {prefix: obj}


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def config_diff(old: dict, new: dict) -> list[tuple[str, object, object]]:
    """``[(dotted.field, stored, requested), ...]`` for every leaf that differs."""
    fo, fn = _flatten(old), _flatten(new)
    missing = object()
    out = []
    for key in sorted(set(fo) | set(fn)):
        a, b = fo.get(key, missing), fn.get(key, missing)
        if a is missing or b is missing or not _same(a, b):
            out.append((key, "(absent)" if a is missing else a, "(absent)" if b is missing else b))
    return out


def ensure_library(
    session: Session,
    name: str,
    *,
    system: str,
    solver: str,
    config: dict,
    horizon: float,
    state_names: Sequence[str],
    control_names: Sequence[str],
    domain_low,
    domain_high,
    variant: str = "single",
    n_models: int = 1,
    disturbance_names: Sequence[str] = (),
    theta_names: Sequence[str] = (),
    grid_spec: str | None = None,
    code_version: str = "",
    nodes: int | None = None,
    intervals: int | None = None,
    u_lb: Sequence[float] | None = None,
    u_ub: Sequence[float] | None = None,
    state_scale: Sequence[float] | None = None,
) -> tuple[Library, bool]:
    """Get library ``name`` or create it; returns ``(library, created)``.

    An existing library must have the same config hash; otherwise :class:`ConfigMismatch`
    lists every differing field with the stored and the requested value.

    ``nodes`` (LGL nodes per interval), ``intervals`` and the control bounds
    ``u_lb``/``u_ub`` become typed columns of a new library. Left out, they are read
    from the ``problem`` part of a config laid out by
    :func:`library_db.identity.library_config` (``intervals`` 1, ``nodes`` and the
    bounds unknown when it has none).
    """
    if not name or not name.strip():
        raise ValueError("name: a library needs a non-empty name")
    digest = config_hash(config)
    lib = session.scalars(select(Library).where(Library.name == name)).one_or_none()
    if lib is not None:
        if lib.config_hash != digest:
            diff = config_diff(json.loads(lib.config_json), config)
            lines = "\n".join(f"  {k}: stored {a!r}, requested {b!r}" for k, a, b in diff)
            raise ConfigMismatch(
                f"name: library {name!r} exists with a different config (hash {lib.config_hash[:12]} vs "
                f"{digest[:12]}); differing fields:\n{lines}\nUse another --name or the stored config."
            )
        if grid_spec and grid_spec not in (lib.grid_spec or "").split(" + "):
            lib.grid_spec = grid_spec if not lib.grid_spec else f"{lib.grid_spec} + {grid_spec}"
        return lib, False
    lo, hi = np.asarray(domain_low, dtype=float).ravel(), np.asarray(domain_high, dtype=float).ravel()
    if lo.shape != (len(state_names),) or hi.shape != lo.shape:
        raise ValueError(f"domain_low/domain_high: expected {len(state_names)} values each, got {lo.size} and {hi.size}")
    nodes, intervals, ulb, uub = _mesh(config, nodes, intervals, u_lb, u_ub, len(control_names))
    scale = resolve_state_scale(lo, hi, state_scale)
    lib = Library(
        name=name,
        system=system,
        variant=variant,
        solver=solver,
        config_json=canonical_json(config),
        config_hash=digest,
        horizon=float(horizon),
        nodes=nodes,
        intervals=intervals,
        u_lb=ulb,
        u_ub=uub,
        n_models=int(n_models),
        state_names=list(state_names),
        control_names=list(control_names),
        disturbance_names=list(disturbance_names),
        theta_names=list(theta_names),
        domain_low=lo.tolist(),
        domain_high=hi.tolist(),
        grid_spec=grid_spec,
        state_scale=scale.tolist(),
        code_version=code_version,
        revision=0,
    )
    session.add(lib)
    session.flush()
    return lib, True


def _count(value, field: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{field}: must be an integer ≥ {minimum}, got {value!r}")
    return int(value)


def _mesh(config: dict, nodes, intervals, u_lb, u_ub, m: int) -> tuple[int | None, int, list[float], list[float]]:
    """The typed mesh and bound columns of a new library, given or from ``config["problem"]``."""
    problem = config.get("problem") if isinstance(config, dict) else None
    problem = problem if isinstance(problem, dict) else {}
    if intervals is None:
        intervals = problem.get("intervals", 1)
    if nodes is None:
        nodes = problem.get("nodes")
    intervals = _count(intervals, "intervals", 1)
    nodes = None if nodes is None else _count(nodes, "nodes", 2)
    if u_lb is None and u_ub is None:
        lb, ub = problem.get("u_lb"), problem.get("u_ub")
        ok = isinstance(lb, list) and isinstance(ub, list) and len(lb) == len(ub) == m
        u_lb, u_ub = (lb, ub) if ok else ([], [])  # a config without usable bounds: unknown
    lb = np.asarray([] if u_lb is None else u_lb, dtype=float).ravel()
    ub = np.asarray([] if u_ub is None else u_ub, dtype=float).ravel()
    if lb.size or ub.size:
        if lb.shape != (m,) or ub.shape != (m,):
            raise ValueError(f"u_lb/u_ub: expected {m} values each (one per control), got {lb.size} and {ub.size}")
        if np.isnan(lb).any() or np.isnan(ub).any() or (lb > ub).any():
            raise ValueError(f"u_lb/u_ub: bounds must be ordered numbers (±inf allowed), got {lb.tolist()} and {ub.tolist()}")
    return nodes, intervals, lb.tolist(), ub.tolist()


def trajectory_row(
    library_id: int,
    grid_index: int,
    x0,
    *,
    status: str,
    t=None,
    x: Sequence | None = None,
    u=None,
    w=None,
    theta=None,
    sensitivity=None,
    cost: float | None = None,
    worst_case_cost: float | None = None,
    gap: float | None = None,
    defect: float | None = None,
    solve_time_s: float = 0.0,
    iterations: int = 0,
    attempts: int = 1,
    message: str = "",
) -> Trajectory:
    """Build (not add) a :class:`Trajectory` row from plain arrays (``x``: list per model)."""
    if status not in TRAJECTORY_STATUSES:
        raise ValueError(f"status: {status!r} is not one of {', '.join(TRAJECTORY_STATUSES)}")
    row = Trajectory(
        library_id=library_id,
        grid_index=int(grid_index),
        status=status,
        cost=float_or_none(cost),
        worst_case_cost=float_or_none(worst_case_cost),
        gap=float_or_none(gap),
        defect=float_or_none(defect),
        solve_time_s=float(solve_time_s),
        iterations=int(iterations),
        attempts=int(attempts),
        message=message or "",
        n_models=len(x) if x is not None else 0,
    )
    row.x0, row.x0_shape = encode(np.ravel(x0), "x0")
    for fld, arr in (("t", t), ("u", u), ("w", w), ("theta", theta), ("sensitivity", sensitivity)):
        if arr is not None:
            data, shape = encode(arr, fld)
            setattr(row, fld, data)
            setattr(row, f"{fld}_shape", shape)
    if x is not None:
        row.x, row.x_shapes = encode_many(list(x), "x")
    return row


def bump_revision(session: Session, library_id: int) -> None:
    """Mark a committed change for pollers (call inside the writing transaction)."""
    session.execute(
        update(Library).where(Library.id == library_id).values(revision=Library.revision + 1, updated_at=utcnow())
    )


def add_trajectories(engine: Engine, library_name: str, rows: Sequence[dict]) -> list[int]:
    """Insert trajectories (``trajectory_row`` keyword dicts incl. ``grid_index``, ``x0``) in one batch.

    Convenience for tests and tools; returns the new ids. The unique (library,
    grid_index) constraint raises ``sqlalchemy.exc.IntegrityError`` on a duplicate.
    """
    with writer_session(engine) as s, s.begin():
        lib = s.scalars(select(Library).where(Library.name == library_name)).one()
        objs = [trajectory_row(lib.id, **r) for r in rows]
        s.add_all(objs)
        s.flush()
        bump_revision(s, lib.id)
        return [o.id for o in objs]


__all__ = [
    "ConfigMismatch",
    "config_diff",
    "ensure_library",
    "trajectory_row",
    "bump_revision",
    "add_trajectories",
]
