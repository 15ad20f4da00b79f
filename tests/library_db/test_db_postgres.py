"""What only PostgreSQL checks: its JSON holds no ±Infinity, so unbounded controls go in as null."""

import math

from sqlalchemy import text

from library_db import init_db, load_library, make_engine
from library_db.migrate import upgrade

from libdb_helpers import make_library

LIB_SQL = (
    "INSERT INTO libraries (id, name, system, variant, solver, config_json, config_hash, horizon, n_models, state_names, "
    "control_names, disturbance_names, theta_names, domain_low, domain_high, revision, created_at, updated_at, code_version) "
    "VALUES (:id, :name, 's', 'single', 'none', :config, 'h', 1.0, 1, '[\"x\"]', '[\"u\", \"v\"]', '[]', '[]', '[-1]', '[1]', 0, "
    "'2026-01-01', '2026-01-01', '')"
)


def test_unbounded_controls_round_trip_as_null(pg_url):
    eng = init_db(make_engine(pg_url))
    make_library(eng, name="lower", config={"problem": {"u_lb": [-math.inf], "u_ub": [0.5]}, "solver": {}})
    make_library(eng, name="upper", config={"problem": {"u_lb": [-0.5], "u_ub": [math.inf]}, "solver": {}})
    with eng.connect() as conn:
        raw = dict(conn.execute(text("SELECT name, u_lb::text || ' ' || u_ub::text FROM libraries")).all())
    assert raw == {"lower": "[null] [0.5]", "upper": "[-0.5] [null]"}
    lower, upper = load_library(eng, "lower"), load_library(eng, "upper")
    assert (lower.u_lb.tolist(), lower.u_ub.tolist(), upper.u_lb.tolist(), upper.u_ub.tolist()) == ([-math.inf], [0.5], [-0.5], [math.inf])
    eng.dispose()


def test_migration_fills_infinite_bounds_on_postgresql(pg_url):
    eng = make_engine(pg_url)
    upgrade(eng, "0001")
    with eng.begin() as conn:  # configs as the 0001 code wrote them: Python's JSON, -Infinity tokens included
        conn.execute(text(LIB_SQL), {"id": 1, "name": "inf", "config": '{"problem": {"u_lb": [-Infinity, -1.0], "u_ub": [2.0, Infinity]}}'})
        conn.execute(text(LIB_SQL), {"id": 2, "name": "nulls", "config": '{"problem": {"u_lb": [null, 0.0], "u_ub": [1.0, null]}}'})
    init_db(eng)
    with eng.connect() as conn:
        raw = dict(conn.execute(text("SELECT name, u_lb::text || ' ' || u_ub::text FROM libraries")).all())
    for name in ("inf", "nulls"):
        data = load_library(eng, name)
        assert data.u_lb[0] == -math.inf and data.u_ub[1] == math.inf
    assert (load_library(eng, "inf").u_lb[1], load_library(eng, "nulls").u_ub[0]) == (-1.0, 1.0)
    assert raw == {"inf": "[null, -1.0] [2.0, null]", "nulls": "[null, 0.0] [1.0, null]"}
    eng.dispose()
