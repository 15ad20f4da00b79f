"""rtlib library database: the store and the stored-trajectory format.

* :mod:`library_db.trajectory` — LGL meshes; evaluate a stored plan at any time (numpy only);
* :mod:`library_db.identity` — a library's canonical config and its hash;
* :mod:`library_db.engine`, :mod:`library_db.migrate` — engines and the Alembic schema;
* :mod:`library_db.read`, :mod:`library_db.write`, :mod:`library_db.jobs` — the read API
  (the server's), the write API and the precompute queue (the coordinator's);
* :mod:`library_db.models`, :mod:`library_db.codec` — the tables and the array codec,
  private to this package.

The names below load on first use, so importing the format or the identity does not
import SQLAlchemy. Typical use::

    from library_db import make_engine, init_db, load_library
    engine = init_db(make_engine("library.sqlite"))
    lib = load_library(engine, "toy2d-demo")
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "make_engine": "library_db.engine",
    "writer_session": "library_db.engine",
    "init_db": "library_db.migrate",
    "CONFIG_SCHEMA": "library_db.identity",
    "canonical_json": "library_db.identity",
    "config_hash": "library_db.identity",
    "library_config": "library_db.identity",
    "interpolate": "library_db.trajectory",
    "interpolation_matrix_mesh": "library_db.trajectory",
    "mesh_times": "library_db.trajectory",
    "OK_STATUSES": "library_db.models",
    "SERVED_STATUSES": "library_db.models",
    "LibraryData": "library_db.read",
    "LibrarySummary": "library_db.read",
    "NotFound": "library_db.read",
    "TrajectoryRecord": "library_db.read",
    "change_token": "library_db.read",
    "failure_messages": "library_db.read",
    "get_trajectory": "library_db.read",
    "job_counts": "library_db.read",
    "library_revision": "library_db.read",
    "list_libraries": "library_db.read",
    "load_library": "library_db.read",
    "max_trajectory_id": "library_db.read",
    "solved_trajectories": "library_db.read",
    "trajectory_ids": "library_db.read",
    "ConfigMismatch": "library_db.write",
    "add_trajectories": "library_db.write",
    "ensure_library": "library_db.write",
    "trajectory_row": "library_db.write",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'library_db' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
