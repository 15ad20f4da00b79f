"""Precompute into PostgreSQL, and concurrent writers and readers on PostgreSQL and SQLite.

Real solves (toy2d, nominal, few LGL nodes) and real coordinator processes: a run with two
workers, a ``kill -9`` and its resume, and two coordinators filling two libraries of one
database while a hot-reloading server reads it.
"""

from __future__ import annotations

import os
import subprocess
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from library_db import load_library, make_engine
from library_db.migrate import current_revision
from library_db.models import Job, Library, Trajectory
from offline.precompute import run_precompute
from server.app import create_app
from server.settings import Settings
from test_precompute import ARGS, REPO, _cli, _reap, assert_each_point_once, job_states, kill_after_done, nominal, settings, spec

GRID_3 = 9


def _each_point_once(db: str, name: str, n: int) -> None:
    """Library ``name`` holds grid indices 0..n-1 exactly once, and every job is done."""
    eng = make_engine(db)
    with Session(eng) as s:
        lib_id = s.scalars(select(Library.id).where(Library.name == name)).one()
        idx = s.scalars(select(Trajectory.grid_index).where(Trajectory.library_id == lib_id)).all()
        states = s.scalars(select(Job.state).where(Job.library_id == lib_id)).all()
    eng.dispose()
    assert sorted(idx) == list(range(n)), (name, sorted(idx))
    assert len(states) == n and set(states) == {"done"}, (name, states)


def _spawn(args: list[str], log_path) -> subprocess.Popen:
    log = open(log_path, "w")
    env = dict(os.environ, PYTHONPATH=REPO)
    return subprocess.Popen(_cli(args), stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env, start_new_session=True)


def test_two_workers_fill_a_postgresql_library(tmp_path, pg_url):
    st = settings(tmp_path, db=pg_url)
    report = run_precompute(spec(), nominal(), st, progress=False)
    assert (report.done, report.failed, report.new_points) == (GRID_3, 0, GRID_3)
    lib = assert_each_point_once(pg_url, "tensor:3")
    assert set(lib.status) == {"optimal"} and np.all(np.isfinite(lib.gap))
    again = run_precompute(spec(), nominal(), st, progress=False)
    assert (again.done, again.already_done) == (0, GRID_3)


@pytest.mark.slow
def test_kill_9_then_resume_on_postgresql(tmp_path, pg_url):
    args = [*ARGS, "--grid", "tensor:4", "--db", pg_url, "--name", "lib"]
    kill_after_done(_spawn(args, tmp_path / "precompute.log"), pg_url, 3, tmp_path / "precompute.log")
    states = job_states(pg_url)
    assert 3 <= states.get("done", 0) < 16 and sum(states.values()) == 16, states
    rerun = subprocess.run(_cli(args), cwd=REPO, env=dict(os.environ, PYTHONPATH=REPO), capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{states['done']} were already done" in rerun.stdout
    assert_each_point_once(pg_url, "tensor:4")


def _served(client) -> dict[str, int]:
    return {lib["name"]: lib["n_trajectories"] for lib in client.get("/libraries").json()}


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_two_coordinators_and_a_hot_reloading_server_share_one_database(tmp_path, request, backend):
    """Two libraries written at once while the server polls: no lock error, no lost or doubled row."""
    db = str(tmp_path / "shared.sqlite") if backend == "sqlite" else request.getfixturevalue("pg_url")
    base = [*ARGS, "--workers", "1", "--grid", "tensor:3", "--db", db]
    procs = {name: _spawn([*base, "--name", name], tmp_path / f"{name}.log") for name in ("a", "b")}
    reader = make_engine(db, busy_timeout_ms=1)  # a SQLite reader that would fail fast on a lock
    seen: list[dict[str, int]] = []
    try:
        deadline = time.monotonic() + 300
        while current_revision(reader) is None:  # the coordinators create the schema
            assert time.monotonic() < deadline and all(p.poll() is None for p in procs.values())
            time.sleep(0.1)
        with TestClient(create_app(Settings(db=db, reload_interval_s=0.1), engine=reader)) as client:
            while any(p.poll() is None for p in procs.values()):
                assert time.monotonic() < deadline, "coordinators did not finish in time"
                seen.append(_served(client))
                time.sleep(0.1)
            for name, proc in procs.items():
                assert proc.returncode == 0, (tmp_path / f"{name}.log").read_text()
            while _served(client) != {"a": GRID_3, "b": GRID_3}:  # the next poll picks the last rows up
                assert time.monotonic() < deadline, _served(client)
                time.sleep(0.1)
            seen.append(_served(client))
            for name in ("a", "b"):
                stored = load_library(reader, name)
                for tid, x0 in zip(stored.ids, stored.x0):
                    near = client.post(f"/libraries/{name}/query", json={"state": x0.tolist(), "method": "nearest"}).json()
                    assert near["neighbors"][0]["id"] == tid and near["neighbors"][0]["distance"] == 0.0
            metrics = client.get("/metrics").text
    finally:
        for proc in procs.values():
            _reap(proc)
        reader.dispose()
    assert "rtlib_index_reload_errors_total 0.0" in metrics
    for name in ("a", "b"):
        _each_point_once(db, name, GRID_3)
        counts = [s.get(name, 0) for s in seen]
        assert counts == sorted(counts), counts  # rows only ever appear
        assert len(set(counts)) >= 3, counts  # the server saw the library mid-run
        assert "locked" not in (tmp_path / f"{name}.log").read_text()
