"""The identity of a library: its canonical config and the hash that names it.

A library is pinned to the problem it solves and the solver that solved it::

    {"schema": CONFIG_SCHEMA, "problem": {...}, "solver": {...}}

``problem`` is the full JSON dump of the problem spec (every field, defaults included)
and ``solver`` the solver spec's canonical dict, both taken as given. ``schema``
numbers the layout of this dict; it changes when the meaning of a stored config does,
instead of fields being left out at their defaults to keep old hashes. The hash is the
SHA-256 of :func:`canonical_json` (sorted keys, compact separators), so equal configs
give equal text and equal hashes.

A library written before ``schema`` existed keeps the config and hash it was stored
with; readers use what is stored and never recompute it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping

#: Layout version of :func:`library_config`'s dict (configs without the key predate it).
CONFIG_SCHEMA = 1


def canonical_json(obj) -> str:
    """Sorted keys, compact separators, ±inf/NaN as JavaScript literals: one text per value."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def config_hash(config) -> str:
    """SHA-256 (hex) of :func:`canonical_json` of ``config``."""
    return hashlib.sha256(canonical_json(config).encode()).hexdigest()


def library_config(problem: Mapping, solver: Mapping) -> dict:
    """The canonical config of a library: ``{"schema": CONFIG_SCHEMA, "problem": …, "solver": …}``.

    Parameters
    ----------
    problem:
        The problem spec as a JSON dict (pydantic ``model_dump(mode="json")``).
    solver:
        The solver spec's canonical dict.

    Both are copied through JSON, so the result holds only JSON types and compares
    equal to the config read back from the database.
    """
    for field, value in (("problem", problem), ("solver", solver)):
        if not isinstance(value, Mapping):
            raise TypeError(f"{field}: expected a dict, got {type(value).__name__}")
    return {
        "schema": CONFIG_SCHEMA,
        "problem": json.loads(canonical_json(dict(problem))),
        "solver": json.loads(canonical_json(dict(solver))),
    }


__all__ = ["CONFIG_SCHEMA", "canonical_json", "config_hash", "library_config"]
