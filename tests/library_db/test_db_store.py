"""Library database against real SQLite files and PostgreSQL: round trips, constraints, migrations, polling."""

import sqlite3

import numpy as np
import pytest
from sqlalchemy import inspect, text
from sqlalchemy.exc import IntegrityError

from library_db import (
    NotFound,
    change_token,
    get_trajectory,
    init_db,
    library_revision,
    list_libraries,
    load_library,
    make_engine,
    max_trajectory_id,
)
from library_db.codec import CodecError
from library_db.engine import to_url, writer_session
from library_db.migrate import current_revision, downgrade, head_revision
from library_db.models import Base, Trajectory
from library_db.identity import config_hash
from library_db.write import ConfigMismatch, add_trajectories, config_diff, ensure_library

from libdb_helpers import CONFIG, fake_rows, make_library


def test_every_array_field_round_trips(engine):
    make_library(engine, n_models=3)
    rows = fake_rows(4, N=6, models=(2, 4, 6))
    ids = add_trajectories(engine, "lib", rows)
    for i, row in zip(ids, rows):
        rec = get_trajectory(engine, "lib", i)
        for fld in ("x0", "t", "u", "w", "theta", "sensitivity"):
            np.testing.assert_array_equal(getattr(rec, fld), row[fld], err_msg=fld)
        assert len(rec.x) == 3 and rec.n_models == 3
        for a, b in zip(rec.x, row["x"]):
            np.testing.assert_array_equal(a, b)
        for fld in ("cost", "worst_case_cost", "gap", "defect", "solve_time_s"):
            assert getattr(rec, fld) == row[fld], fld
        assert (rec.status, rec.iterations, rec.message, rec.grid_index) == ("certified", 17, "Solve_Succeeded", row["grid_index"])

    data = load_library(engine, "lib")
    assert data.n_trajectories == 4 and data.state_names == ("x1", "x2") and data.n_models == 3
    np.testing.assert_array_equal(data.ids, ids)
    np.testing.assert_array_equal(data.x0, np.stack([r["x0"] for r in rows]))
    np.testing.assert_array_equal(data.u, np.stack([r["u"] for r in rows]))
    np.testing.assert_array_equal(data.x, np.stack([r["x"][0] for r in rows]))  # nominal model only
    np.testing.assert_array_equal(data.sensitivity, np.stack([r["sensitivity"] for r in rows]))
    np.testing.assert_array_equal(data.t, rows[0]["t"])
    assert data.u.shape == (4, 6, 1) and data.sensitivity.shape == (4, 6, 1, 2)
    assert data.config == CONFIG and data.config_hash == config_hash(CONFIG)
    np.testing.assert_array_equal(data.domain_low, [-1.5, -1.5])


def test_nan_scalars_and_missing_sensitivity(engine):
    make_library(engine)
    rows = fake_rows(2, sensitivity=False)
    rows[0].update(worst_case_cost=float("nan"), gap=float("nan"), defect=float("nan"))
    add_trajectories(engine, "lib", rows)
    data = load_library(engine, "lib")
    assert data.sensitivity is None
    assert np.isnan(data.gap[0]) and np.isnan(data.worst_case_cost[0]) and data.gap[1] == rows[1]["gap"]


def test_failed_trajectories_are_kept_but_not_loaded(engine):
    make_library(engine)
    rows = fake_rows(3)
    rows[1] = dict(grid_index=1, x0=[0.1, 0.2], status="failed", message="Maximum_Iterations_Exceeded", iterations=50)
    ids = add_trajectories(engine, "lib", rows)
    data = load_library(engine, "lib")
    assert data.n_trajectories == 2 and data.status_counts == {"certified": 2, "failed": 1}
    rec = get_trajectory(engine, "lib", ids[1])
    assert rec.status == "failed" and not rec.success and rec.u is None and rec.message == "Maximum_Iterations_Exceeded"
    (summary,) = list_libraries(engine)
    assert (summary.n_trajectories, summary.n_failed, summary.state_dim, summary.control_dim) == (2, 1, 2, 1)


def test_unique_grid_point_per_library(engine):
    make_library(engine)
    add_trajectories(engine, "lib", fake_rows(2))
    with pytest.raises(IntegrityError, match="UNIQUE|unique constraint"):
        add_trajectories(engine, "lib", fake_rows(1, seed=5))  # grid_index 0 again
    assert load_library(engine, "lib").n_trajectories == 2  # the failed batch left nothing
    # the same grid index in another library is fine
    make_library(engine, name="other")
    add_trajectories(engine, "other", fake_rows(1))


def test_foreign_keys_are_enforced(engine):
    from library_db.write import trajectory_row

    with writer_session(engine) as s:
        with pytest.raises(IntegrityError, match="FOREIGN KEY|foreign key constraint"):
            with s.begin():
                s.add(trajectory_row(999, 0, [0.0, 0.0], status="failed"))


def test_mismatched_config_is_refused_with_the_differing_fields(engine):
    make_library(engine)
    other = {"problem": {**CONFIG["problem"], "horizon": 2.0, "nodes": 7}, "solver": {"name": "nominal", "tol": 1e-8, "extra": 1}}
    with pytest.raises(ConfigMismatch) as info:
        make_library(engine, config=other)
    msg = str(info.value)
    assert "problem.horizon: stored 3.0, requested 2.0" in msg
    assert "problem.nodes: stored 5, requested 7" in msg
    assert "solver.extra: stored '(absent)', requested 1" in msg
    assert "problem.Q" not in msg and "problem.system" not in msg
    # the same config (key order does not matter) is accepted
    reordered = {"solver": {"tol": 1e-8, "name": "nominal"}, "problem": dict(reversed(list(CONFIG["problem"].items())))}
    assert make_library(engine, config=reordered) == make_library(engine)


def test_config_diff_lists():
    assert config_diff({"a": [1, 2]}, {"a": [1, 3]}) == [("a", [1, 2], [1, 3])]
    assert config_diff({"a": {"b": float("nan")}}, {"a": {"b": float("nan")}}) == []


def test_unknown_names_raise_not_found(engine):
    make_library(engine)
    with pytest.raises(NotFound, match="unknown library 'nope'; known: lib"):
        load_library(engine, "nope")
    with pytest.raises(NotFound, match="no trajectory 42"):
        get_trajectory(engine, "lib", 42)
    with pytest.raises(NotFound):
        max_trajectory_id(engine, "nope")


def test_change_counters_move_with_writes(engine):
    assert change_token(engine) == ()
    make_library(engine)
    t0 = change_token(engine)
    assert t0 == (("lib", 0, 0),) and max_trajectory_id(engine, "lib") == 0
    ids = add_trajectories(engine, "lib", fake_rows(2))
    assert max_trajectory_id(engine, "lib") == max(ids)
    assert library_revision(engine, "lib") == 1
    t1 = change_token(engine)
    assert t1 != t0 and t1 == (("lib", 1, max(ids)),)


def test_corrupt_blob_is_detected_on_read(engine, tmp_path):
    make_library(engine)
    (i,) = add_trajectories(engine, "lib", fake_rows(1))
    with engine.begin() as conn:
        conn.execute(text("UPDATE trajectories SET u = substr(u, 1, 16) WHERE id = :i"), {"i": i})
    with pytest.raises(CodecError, match=f"trajectory {i}.u: stored 16 bytes"):
        load_library(engine, "lib")


def test_inconsistent_dimensions_are_detected(engine):
    make_library(engine)
    rows = fake_rows(2)
    rows[1]["u"] = np.zeros((5, 2))  # the library has one control
    add_trajectories(engine, "lib", rows)
    with pytest.raises(CodecError, match=r"\.u: shape \(5, 2\) does not match"):
        load_library(engine, "lib")


def test_sqlite_pragmas(tmp_path):
    engine = make_engine(tmp_path / "p.sqlite")
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000
    engine.dispose()
    assert to_url("a/b.sqlite").startswith("sqlite:////") and to_url("sqlite:///x.db") == "sqlite:///x.db"
    with pytest.raises(ValueError, match="db"):
        to_url("")


def test_writer_takes_the_lock_at_begin(tmp_path):
    """BEGIN IMMEDIATE: a second writer waits (busy_timeout) instead of failing."""
    eng = init_db(make_engine(tmp_path / "w.sqlite", busy_timeout_ms=200))
    make_library(eng)
    with writer_session(eng) as s, s.begin():
        s.execute(text("SELECT 1"))
        # another connection cannot start a write transaction while we hold it
        other = sqlite3.connect(tmp_path / "w.sqlite", timeout=0.1)
        with pytest.raises(sqlite3.OperationalError, match="locked"):
            other.execute("BEGIN IMMEDIATE")
        other.close()
    eng.dispose()


def test_alembic_head_matches_the_orm(tmp_path):
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    eng = make_engine(tmp_path / "m.sqlite")
    assert current_revision(eng) is None
    init_db(eng)
    assert current_revision(eng) == head_revision() == "0003"
    init_db(eng)  # idempotent
    with eng.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata)
    assert diff == []
    assert set(inspect(eng).get_table_names()) >= {"libraries", "trajectories", "jobs", "alembic_version"}
    uniques = {tuple(u["column_names"]) for u in inspect(eng).get_unique_constraints("trajectories")}
    assert ("library_id", "grid_index") in uniques
    downgrade(eng, "base")
    assert "trajectories" not in inspect(eng).get_table_names()
    eng.dispose()
