"""What is in a stored library: counts, cost statistics and domain coverage (read only).

Used by ``rtlib inspect`` and ``rtlib export``; no solver code is needed.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np


def _stats(values: np.ndarray) -> dict:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {"n": 0}
    return {"n": int(v.size), "min": float(v.min()), "median": float(np.median(v)), "mean": float(v.mean()), "max": float(v.max())}


def coverage(x0: np.ndarray, low: np.ndarray, high: np.ndarray, *, cells_per_axis: int | None = None, samples: int = 4096, seed: int = 0) -> dict:
    """How well the stored initial states cover the box domain.

    * ``filled_cells``: fraction of the cells of a uniform partition holding at least one
      state; by default ``cells_per_axis`` = ⌊points^(1/n)⌋, so there are about as many
      cells as states and an evenly spread library fills close to all of them;
    * ``covering_radius``: the largest distance from a random domain point to its nearest
      stored state, in coordinates scaled so the domain is [-1, 1]ⁿ — what the server's
      nearest-neighbour lookup may have to bridge;
    * ``bbox_low``/``bbox_high``: the extent of the stored states.
    """
    from scipy.spatial import cKDTree

    low, high = np.asarray(low, float), np.asarray(high, float)
    n = low.size
    if x0.shape[0] == 0:
        return {"points": 0, "filled_cells": 0.0, "covering_radius": float("inf"), "cells_per_axis": 0}
    half = np.where(high > low, (high - low) / 2, 1.0)
    z = (x0 - (low + high) / 2) / half
    k = cells_per_axis or max(1, int(math.floor(x0.shape[0] ** (1.0 / n) + 1e-9)))
    cell = np.clip(np.floor((z + 1) / 2 * k).astype(int), 0, k - 1)
    filled = len({tuple(c) for c in cell}) / float(k**n)
    probe = np.random.default_rng(seed).uniform(-1, 1, (samples, n))
    radius = float(cKDTree(z).query(probe)[0].max())
    return {
        "points": int(x0.shape[0]),
        "cells_per_axis": k,
        "filled_cells": filled,
        "covering_radius": radius,
        "bbox_low": x0.min(axis=0).tolist(),
        "bbox_high": x0.max(axis=0).tolist(),
    }


def describe(engine, name: str) -> dict:
    """Everything ``inspect`` prints about one library, as a dict."""
    from sqlalchemy import func, select
    from sqlalchemy.orm import Session

    from library_db.models import Job, Library, Trajectory
    from library_db.read import load_library

    data = load_library(engine, name)
    with Session(engine) as s:
        jobs = dict(s.execute(select(Job.state, func.count()).join(Library).where(Library.name == name).group_by(Job.state)).all())
        failures = s.execute(
            select(Trajectory.message).join(Library).where(Library.name == name, Trajectory.status == "failed")
        ).scalars().all()
    return {
        "name": data.name,
        "system": data.system,
        "variant": data.variant,
        "solver": data.solver,
        "config_hash": data.config_hash,
        "created_at": data.created_at.isoformat() if data.created_at else None,
        "code_version": data.code_version,
        "horizon": data.horizon,
        "nodes": int(data.t.size),
        "models": data.n_models,
        "state_names": list(data.state_names),
        "control_names": list(data.control_names),
        "domain": {"low": data.domain_low.tolist(), "high": data.domain_high.tolist()},
        "trajectories": dict(sorted(data.status_counts.items())),
        "jobs": {k: int(v) for k, v in sorted(jobs.items())},
        "cost": _stats(data.cost),
        "worst_case_cost": _stats(data.worst_case_cost),
        "gap": _stats(data.gap),
        "failure_messages": dict(Counter(m.split(" (guess")[0] for m in failures).most_common(5)),
        "coverage": coverage(data.x0, data.domain_low, data.domain_high),
    }


def iter_trajectories(engine, name: str, include_failed: bool):
    """The stored trajectories of library ``name`` in id order (failed ones only when asked)."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from library_db.models import Library, Trajectory
    from library_db.read import get_trajectory

    with Session(engine) as s:
        q = select(Trajectory.id).join(Library).where(Library.name == name).order_by(Trajectory.id)
        if not include_failed:
            q = q.where(Trajectory.status != "failed")
        ids = s.scalars(q).all()
    for i in ids:
        yield get_trajectory(engine, name, i)
