"""Upgrading a database made by the schema-0001 code, and serving it unchanged.

``tests/data/library_v0001.sqlite`` was written by ``rtlib precompute`` before the
typed mesh columns existed (toy2d: a nominal library on 2 LGL intervals with
sensitivities, an exchange library on 1); ``library_v0001_answers.json`` holds the
server's answers on it at that time (``tests/data/library_v0001_record.py``).
"""

import json
import math
import shutil
import sqlite3
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from library_db import init_db, load_library, make_engine
from library_db.migrate import current_revision, downgrade, head_revision

DATA = Path(__file__).parents[1] / "data"
FIXTURE = DATA / "library_v0001.sqlite"


@pytest.fixture
def old_db(tmp_path):
    path = tmp_path / "old.sqlite"
    shutil.copy(FIXTURE, path)
    return path


def _libraries(path) -> dict:
    con = sqlite3.connect(path)
    con.row_factory = sqlite3.Row
    rows = {r["name"]: dict(r) for r in con.execute("SELECT * FROM libraries")}
    con.close()
    return rows


def test_upgrade_fills_the_mesh_columns_and_keeps_the_stored_identity(old_db):
    before = _libraries(old_db)
    eng = make_engine(old_db)
    assert current_revision(eng) == "0001"
    init_db(eng)
    assert current_revision(eng) == head_revision() == "0003"
    after = _libraries(old_db)
    for name in before:  # every old column unchanged, the hash and config text included
        assert {k: after[name][k] for k in before[name]} == before[name]
    nominal, exchange = load_library(eng, "toy2d-nominal"), load_library(eng, "toy2d-exchange")
    assert (nominal.nodes, nominal.intervals, nominal.t.size) == (8, 2, 15)
    assert (exchange.nodes, exchange.intervals, exchange.t.size) == (10, 1, 10)
    for data in (nominal, exchange):
        assert data.u_lb.tolist() == [-0.5] and data.u_ub.tolist() == [0.5]
        assert data.u_lb.tolist() == data.config["problem"]["u_lb"]
        assert "schema" not in data.config  # a config stored before the schema key keeps its text
    eng.dispose()


def test_downgrade_drops_the_columns_and_keeps_the_trajectories(old_db):
    eng = init_db(make_engine(old_db))
    downgrade(eng, "0001")
    eng.dispose()
    con = sqlite3.connect(old_db)
    cols = {r[1] for r in con.execute("PRAGMA table_info(libraries)")}
    n = con.execute("SELECT count(*) FROM trajectories").fetchone()[0]
    con.close()
    assert not cols & {"nodes", "intervals", "u_lb", "u_ub"} and n == 18


def _same(a, b) -> bool:
    """Equal structures whose floats agree to a few units in the last place."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, (int, float)) and isinstance(b, (int, float)) and math.isclose(a, b, rel_tol=1e-14, abs_tol=1e-15)
    return a == b


def test_upgraded_database_answers_as_before(old_db):
    """The server upgrades the old database at start-up, and every recorded request
    (queries by each method, batches, trajectories resampled on the 2-interval mesh,
    library details) gets the recorded answer: the same keys, ids, flags and texts, and
    numbers equal to rounding (inverse-distance weights are computed as distance ratios
    now, which moves their last bits)."""
    from server.app import create_app
    from server.settings import Settings

    cases = json.loads((DATA / "library_v0001_answers.json").read_text())["cases"]
    assert len(cases) > 50
    by_samples: dict = {}
    for case in cases:
        by_samples.setdefault(case["plan_samples"], []).append(case)
    for plan_samples, group in by_samples.items():
        with TestClient(create_app(Settings(db=str(old_db), reload_interval_s=0, plan_samples=plan_samples))) as client:
            for case in group:
                if case["request"] is None:
                    got = client.get(case["route"])
                else:
                    got = client.post(case["route"], json=case["request"])
                assert got.status_code == 200, (case["route"], got.text)
                assert _same(got.json(), case["response"]), (case["route"], case["request"], got.json())
    eng = make_engine(old_db)
    assert current_revision(eng) == "0003"
    eng.dispose()


def test_upgrade_fills_configs_without_a_mesh_from_the_stored_node_times(tmp_path):
    from library_db.migrate import upgrade

    path = tmp_path / "bare.sqlite"
    eng = make_engine(path)
    upgrade(eng, "0001")
    eng.dispose()
    con = sqlite3.connect(path)
    lib_sql = (
        "INSERT INTO libraries (id, name, system, variant, solver, config_json, config_hash, horizon, n_models, state_names, "
        "control_names, disturbance_names, theta_names, domain_low, domain_high, revision, created_at, updated_at, code_version) "
        "VALUES (?, ?, 's', 'single', 'none', ?, 'h', 1.0, 1, '[\"x\"]', '[\"u\"]', '[]', '[]', '[-1]', '[1]', 0, '2026-01-01', '2026-01-01', '')"
    )
    con.execute(lib_sql, (1, "bare", "{}"))
    con.execute(lib_sql, (2, "nulls", '{"problem":{"intervals":2,"nodes":4,"u_lb":[null],"u_ub":[1.0]},"solver":{"intervals":9}}'))
    con.execute(
        "INSERT INTO trajectories (library_id, grid_index, status, solve_time_s, iterations, attempts, message, n_models, x0, x0_shape, "
        "t_shape, created_at) VALUES (1, 0, 'optimal', 0, 0, 1, '', 1, x'', '[0]', '[7]', '2026-01-01')"
    )
    con.commit()
    con.close()
    eng = init_db(make_engine(path))
    eng.dispose()
    got = {r["name"]: (r["nodes"], r["intervals"], json.loads(r["u_lb"]), json.loads(r["u_ub"])) for r in _libraries(path).values()}
    assert got == {"bare": (7, 1, [], []), "nulls": (4, 2, [-float("inf")], [1.0])}
