"""A library's identity: the canonical config with its schema version, and its hash."""

import json
import math

import pytest

from library_db import CONFIG_SCHEMA, canonical_json, config_hash, library_config

PROBLEM = {"system": "toy2d", "horizon": 3.0, "nodes": 8, "w_lb": [-math.inf], "w_ub": [math.inf], "theta_pieces": 0}
SOLVER = {"kind": "nominal", "tol": 1e-8}


def test_config_carries_the_schema_and_every_field_given():
    config = library_config(PROBLEM, SOLVER)
    assert set(config) == {"schema", "problem", "solver"} and config["schema"] == CONFIG_SCHEMA == 1
    assert config["problem"] == PROBLEM and config["solver"] == SOLVER  # theta_pieces at 0 stays
    assert config["problem"] is not PROBLEM  # a copy: later edits of the input do not move the hash


def test_hash_depends_on_content_not_key_order():
    a = library_config(PROBLEM, SOLVER)
    b = library_config(dict(reversed(list(PROBLEM.items()))), dict(reversed(list(SOLVER.items()))))
    assert canonical_json(a) == canonical_json(b) and config_hash(a) == config_hash(b)
    assert config_hash(library_config({**PROBLEM, "theta_pieces": 5}, SOLVER)) != config_hash(a)
    assert config_hash({**a, "schema": CONFIG_SCHEMA + 1}) != config_hash(a)
    assert len(config_hash(a)) == 64 and int(config_hash(a), 16) >= 0


def test_canonical_text_keeps_infinite_bounds():
    text = canonical_json(library_config(PROBLEM, SOLVER))
    assert '"w_lb":[-Infinity]' in text and " " not in text
    assert json.loads(text)["problem"]["w_ub"] == [math.inf]


@pytest.mark.parametrize("field", ["problem", "solver"])
def test_non_dict_parts_are_refused_by_name(field):
    parts = {"problem": PROBLEM, "solver": SOLVER, field: "nominal"}
    with pytest.raises(TypeError, match=f"^{field}: expected a dict, got str"):
        library_config(parts["problem"], parts["solver"])
