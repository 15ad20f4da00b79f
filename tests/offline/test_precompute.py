"""Precompute against real solves and real SQLite files (small N, few points).

The fast tests use the nominal solver with certification on (so every trajectory has a
fine-grid worst case and gap); the exchange test checks certified status on the 3×3 grid.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from sqlalchemy import func, select
from sqlalchemy.exc import DatabaseError, OperationalError
from sqlalchemy.orm import Session

from library_db import change_token, init_db, list_libraries, load_library, make_engine
from library_db.models import Job, Trajectory
from library_db.write import ConfigMismatch
from offline.grid import parse_grid
from library_db.jobs import register_points
from offline.precompute import PrecomputeSettings, run_precompute
from offline.precompute.neighbours import Neighbours
from offline.solvers import make_solver
from offline.systems import get_system

NODES = 10
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def spec(**kw):
    return get_system("toy2d").spec("single", nodes=NODES, **kw)


def nominal(**kw):
    return make_solver("nominal", max_iter=60, certify_starts=0, **kw)


def settings(tmp_path, **kw):
    base = dict(name="lib", db=str(tmp_path / "lib.sqlite"), grid="tensor:3", workers=2, batch_size=4)
    base.update(kw)
    return PrecomputeSettings(**base)


def job_states(db, name="lib"):
    eng = make_engine(db)
    with Session(eng) as s:
        rows = s.execute(select(Job.state, func.count()).group_by(Job.state)).all()
    eng.dispose()
    return dict(rows)


def assert_each_point_once(db, grid_spec, name="lib", n_expected=None):
    """Every grid point has exactly one trajectory and one done job; nothing extra."""
    eng = make_engine(db)
    lib = load_library(eng, name, statuses=("optimal", "certified", "not_certified", "failed"))
    with Session(eng) as s:
        rows = s.execute(select(Trajectory.grid_index, Trajectory.x0)).all()
        jobs = s.execute(select(Job.grid_index, Job.state)).all()
    eng.dispose()
    grid = parse_grid(grid_spec, [-1.5, -1.5], [1.5, 1.5]).points
    n = n_expected or len(grid)
    idx = [r[0] for r in rows]
    assert len(idx) == len(set(idx)) == n
    assert sorted(idx) == list(range(n))
    assert {tuple(np.round(p, 12)) for p in lib.x0} == {tuple(np.round(p, 12)) for p in grid}
    assert len(jobs) == n and all(state == "done" for _, state in jobs)
    return lib


def test_local_pool_fills_the_grid_with_certified_gaps(tmp_path):
    st = settings(tmp_path)
    report = run_precompute(spec(), nominal(), st, progress=False)
    assert (report.done, report.failed, report.new_points) == (9, 0, 9)
    lib = assert_each_point_once(st.db, "tensor:3")
    assert lib.n_trajectories == 9 and set(lib.status) == {"optimal"}
    # certification ran on every point: a finite worst case at or above the claimed cost
    assert np.all(np.isfinite(lib.gap)) and np.all(np.isfinite(lib.worst_case_cost))
    assert np.all(lib.worst_case_cost >= lib.cost - 1e-6)
    assert np.all(np.isfinite(lib.defect)) and np.all(lib.defect < 0.1)  # N = 10 nodes: coarse but re-simulates
    assert lib.config["problem"]["nodes"] == NODES and lib.config["solver"]["kind"] == "nominal"
    assert lib.u.shape == (9, NODES, 1) and lib.x.shape == (9, NODES, 2)
    # the origin is an equilibrium: zero control, zero cost
    origin = int(np.argmin(np.linalg.norm(lib.x0, axis=1)))
    assert abs(lib.cost[origin]) < 1e-8 and np.max(np.abs(lib.u[origin])) < 1e-6
    assert report.warm_started >= 5  # all but the first few points had a solved neighbour

    # re-running the same command solves nothing again
    again = run_precompute(spec(), nominal(), st, progress=False)
    assert (again.done, again.failed, again.already_done, again.new_points) == (0, 0, 9, 0)
    assert_each_point_once(st.db, "tensor:3")


def test_run_file_records_a_distance_scale(tmp_path):
    from offline.precompute.runfile import load_run_file, resolve

    run = tmp_path / "run.toml"
    run.write_text('name = "scaled"\ndb = "x.sqlite"\ngrid = "tensor:3"\nstate_scale = [0.5, 0.25]\n'
                   '[problem]\nsystem = "toy2d"\n[solver]\nname = "nominal"\n')
    _, _, st = resolve(load_run_file(run), {}, {}, None, False)
    assert st.state_scale == [0.5, 0.25]


@pytest.mark.slow
def test_dask_local_cluster_backend(tmp_path):
    st = settings(tmp_path, backend="dask")
    report = run_precompute(spec(), nominal(), st, progress=False)
    assert (report.done, report.failed) == (9, 0)
    lib = assert_each_point_once(st.db, "tensor:3")
    assert np.all(np.isfinite(lib.gap))


@pytest.mark.slow
def test_exchange_library_is_certified(tmp_path):
    solver = make_solver("exchange", max_iter=200, certify_starts=0)
    st = settings(tmp_path, batch_size=9)
    report = run_precompute(spec(), solver, st, progress=False)
    assert report.failed == 0
    lib = assert_each_point_once(st.db, "tensor:3")
    assert set(lib.status) == {"certified"}
    assert np.all(lib.gap <= solver.gap_tol + 1e-12)


def test_failed_point_is_stored_with_its_message_and_the_run_goes_on(tmp_path):
    pts = tmp_path / "pts.csv"
    pts.write_text("0.5,0.5\n50,50\n-0.5,0.25\n")  # x2⁵ at 50 is far beyond 30 IPOPT iterations
    st = settings(tmp_path, grid=f"points:{pts}", low=[-60, -60], high=[60, 60], workers=1)
    solver = make_solver("nominal", max_iter=30, certify_starts=0)
    report = run_precompute(spec(), solver, st, progress=False)
    assert (report.done, report.failed, report.retried) == (2, 1, 1)
    eng = make_engine(st.db)
    with Session(eng) as s:
        bad = s.scalars(select(Trajectory).where(Trajectory.grid_index == 1)).one()
        job = s.scalars(select(Job).where(Job.grid_index == 1)).one()
    assert bad.status == "failed" and "Maximum_Iterations_Exceeded" in bad.message and bad.attempts == 2
    assert job.state == "failed" and job.attempts == 2 and "Maximum_Iterations_Exceeded" in job.last_error
    assert load_library(eng, "lib").n_trajectories == 2
    # a plain re-run leaves it alone; --retry-failed tries again and still keeps one row
    assert run_precompute(spec(), solver, st, progress=False).done == 0
    again = run_precompute(spec(), solver, st.model_copy(update={"retry_failed": True}), progress=False)
    assert again.failed == 1
    with Session(eng) as s:
        assert s.scalar(select(func.count()).select_from(Trajectory).where(Trajectory.grid_index == 1)) == 1
        assert s.scalars(select(Job.attempts).where(Job.grid_index == 1)).one() == 4
    eng.dispose()


def test_mismatched_config_is_refused_with_the_differing_fields(tmp_path):
    st = settings(tmp_path, limit=0)  # create the library, solve nothing
    run_precompute(spec(), nominal(), st, progress=False)
    with pytest.raises(ConfigMismatch) as info:
        run_precompute(spec(horizon=2.0), nominal(), st, progress=False)
    assert "problem.horizon: stored 3.0, requested 2.0" in str(info.value)
    with pytest.raises(ConfigMismatch, match=r"solver.max_iter: stored 60, requested 61"):
        run_precompute(spec(), make_solver("nominal", max_iter=61, certify_starts=0), st, progress=False)
    with pytest.raises(ConfigMismatch, match=r"solver.kind: stored 'nominal', requested 'mcp'"):
        run_precompute(spec(), make_solver("mcp"), st, progress=False)
    with pytest.raises(ConfigMismatch, match="domain.low"):
        run_precompute(spec(), nominal(), st.model_copy(update={"low": [-1, -1], "high": [1, 1]}), progress=False)
    # another name in the same file is fine
    run_precompute(spec(horizon=2.0), nominal(), st.model_copy(update={"name": "short"}), progress=False)
    assert [lib.name for lib in list_libraries(make_engine(st.db))] == ["lib", "short"]


def test_a_second_grid_extends_the_library(tmp_path):
    st = settings(tmp_path, grid="tensor:2", workers=1)
    run_precompute(spec(), nominal(), st, progress=False)
    r = run_precompute(spec(), nominal(), st.model_copy(update={"grid": "tensor:3"}), progress=False)
    assert r.new_points == 5 and r.done == 5  # the 4 corners were already there
    eng = make_engine(st.db)
    lib = load_library(eng, "lib")
    assert lib.n_trajectories == 9 and sorted(lib.grid_index.tolist()) == list(range(9))
    eng.dispose()


def test_register_points_is_idempotent(tmp_path):
    from library_db.engine import writer_session
    from library_db.write import ensure_library

    eng = init_db(make_engine(tmp_path / "r.sqlite"))
    pts = parse_grid("tensor:3", [-1, -1], [1, 1]).points
    with writer_session(eng) as s, s.begin():
        lib, _ = ensure_library(s, "r", system="toy2d", solver="nominal", config={}, horizon=1.0, state_names=["a", "b"],
                                control_names=["u"], domain_low=[-1, -1], domain_high=[1, 1])
        idx, new = register_points(s, lib.id, pts)
        idx2, new2 = register_points(s, lib.id, pts[::-1])
    assert new == 9 and new2 == 0
    np.testing.assert_array_equal(idx, np.arange(9))
    np.testing.assert_array_equal(idx2, np.arange(9)[::-1])


def test_neighbours_match_brute_force():
    rng = np.random.default_rng(3)
    from offline.solution import Solution

    low, high = np.array([-1.0, -10.0]), np.array([1.0, 10.0])
    nb = Neighbours(low, high)
    assert nb.nearest([0, 0]) is None
    pts = rng.uniform(low, high, (40, 2))
    for p in pts:
        nb.add(Solution("s", p, np.zeros(1), [np.zeros((1, 2))], np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), 0.0))
    for q in rng.uniform(low, high, (20, 2)):
        z = (pts - (low + high) / 2) / ((high - low) / 2)
        zq = (q - (low + high) / 2) / ((high - low) / 2)
        best = pts[np.argmin(np.sum((z - zq) ** 2, axis=1))]
        np.testing.assert_array_equal(nb.nearest(q).x0, best)


# --------------------------------------------------------------------------- subprocess tests
POOL_ENV = """
import os
import numpy as np
from offline.precompute.backends import LocalBackend
from offline.precompute.worker import Task, WorkerConfig, solve_task
from offline.solvers import make_solver
from offline.systems import get_system
os.environ.pop("OPENBLAS_NUM_THREADS", None)
if os.environ.get("USER_VALUE"):
    os.environ["OPENBLAS_NUM_THREADS"] = os.environ["USER_VALUE"]
spec = get_system("toy2d").spec("single", nodes=8)
cfg = WorkerConfig("k", spec.canonical_json(), make_solver("nominal", certify_starts=0).canonical())
pool = LocalBackend(1)
seen = pool.submit(os.getenv, "OPENBLAS_NUM_THREADS").result()
res = pool.submit(solve_task, cfg, Task(0, np.array([0.3, -0.2]), 1, None, "cold")).result()
native = len(pool.submit(os.listdir, "/proc/self/task").result())  # the same worker, after IPOPT loaded its BLAS
import threading
threads = native - (pool.submit(threading.active_count).result() - 1)  # less Python's own threads besides the main one
pool.close()
print(res.solution.status, seen, threads, os.environ.get("OPENBLAS_NUM_THREADS", "unset"))
"""


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads through /proc")
@pytest.mark.parametrize("user_value, worker_sees", [("", "1"), ("3", "3")])
def test_local_pool_workers_start_with_one_blas_thread_unless_the_user_chose(user_value, worker_sees):
    """A fresh process (its own forkserver) whose environment lacks the variable when the pool starts."""
    env = dict(os.environ, PYTHONPATH=REPO, USER_VALUE=user_value)
    out = subprocess.run([sys.executable, "-c", POOL_ENV], cwd=REPO, env=env, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    status, seen, threads, parent = out.stdout.split()[-4:]
    assert (status, seen) == ("optimal", worker_sees)
    if not user_value:
        assert int(threads) == 1  # set before CasADi's OpenBLAS started its threads
    elif (os.cpu_count() or 1) >= 2:
        assert int(threads) > 1  # OpenBLAS caps its threads at the cores it sees
    assert parent == (user_value or "unset")  # the coordinator's own environment is left as it was


BUSY_POOL = """
import os, sys, time
from offline.precompute.backends import LocalBackend
backend = LocalBackend(1)
future = backend.submit(time.sleep, 120.0)  # a worker busy with a long solve
import psutil
while True:
    workers = [w for c in psutil.Process().children() for w in c.children()]
    if workers:
        break
    time.sleep(0.05)
print(workers[0].pid, flush=True)
time.sleep(300)
"""


def test_a_pool_worker_ends_with_its_coordinator():
    import psutil

    env = dict(os.environ, PYTHONPATH=REPO)
    coord = subprocess.Popen([sys.executable, "-c", BUSY_POOL], cwd=REPO, env=env, stdout=subprocess.PIPE, text=True,
                             start_new_session=True)
    try:
        worker = psutil.Process(int(coord.stdout.readline()))
        assert worker.is_running() and worker.status() != psutil.STATUS_ZOMBIE
        coord.kill()  # SIGKILL: no shutdown of the pool; the worker is the forkserver's child, not the coordinator's
        coord.wait(timeout=30)
        gone, alive = psutil.wait_procs([worker], timeout=20)
        assert not alive, "the pool worker outlived its coordinator"
    finally:
        _reap(coord)


def _cli(args: list[str]) -> list[str]:
    code = "import typer\nfrom clients.cli.precompute import precompute\ntyper.run(precompute)\n"
    return [sys.executable, "-c", code, *args]


def _start(args, tmp_path):
    log = open(tmp_path / "precompute.log", "w")
    env = dict(os.environ, PYTHONPATH=REPO)
    return subprocess.Popen(_cli(args), stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env, start_new_session=True)


def _reap(proc):
    """Kill what is left of the process group we started (its pool workers)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=30)


ARGS = ["--system", "toy2d", "--solver", "nominal", "--nodes", str(NODES), "--workers", "2", "--batch-size", "1", "--no-progress"]


def kill_after_done(proc, db: str, done: int, log) -> None:
    """SIGKILL the precompute ``proc`` once ``done`` jobs of ``db`` are done (it must
    still be running then); the process is reaped either way."""
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if ("://" in db or os.path.exists(db)) and job_states(db).get("done", 0) >= done:
                    break
            except DatabaseError:  # no schema yet
                pass
            time.sleep(0.2)
        assert proc.poll() is None, "precompute finished before it could be killed: " + log.read_text()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        _reap(proc)


@pytest.mark.slow
def test_kill_9_mid_run_then_rerun_stores_every_point_exactly_once(tmp_path):
    db = str(tmp_path / "k.sqlite")
    # 36 points: on a loaded machine 16 could all finish between two polls before the kill
    args = [*ARGS, "--grid", "tensor:6", "--db", db, "--name", "lib"]
    kill_after_done(_start(args, tmp_path), db, 3, tmp_path / "precompute.log")
    states = job_states(db)
    assert 3 <= states.get("done", 0) < 36, states
    assert sum(states.values()) == 36  # every point was queued before the kill

    rerun = subprocess.run(_cli(args), cwd=REPO, env=dict(os.environ, PYTHONPATH=REPO), capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{states['done']} were already done" in rerun.stdout
    assert_each_point_once(db, "tensor:6")


def _kill_pool_workers(proc) -> int:
    """SIGKILL the pool's worker processes under ``proc`` (the forkserver's children), not
    the forkserver or ``proc`` itself; returns how many were killed."""
    import psutil

    killed = 0
    for child in psutil.Process(proc.pid).children():
        for worker in child.children():
            worker.kill()
            killed += 1
    return killed


@pytest.mark.slow
def test_a_killed_worker_costs_its_points_an_attempt_and_the_run_goes_on(tmp_path):
    db = str(tmp_path / "w.sqlite")
    # 64 points: a window of several seconds to see the run under way and kill its worker, also
    # when this process gets little of a loaded machine
    args = [*ARGS, "--workers", "1", "--grid", "tensor:8", "--db", db, "--name", "lib"]
    proc = _start(args, tmp_path)
    log = tmp_path / "precompute.log"
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if os.path.exists(db) and job_states(db).get("done", 0) >= 3:
                    break
            except DatabaseError:
                pass
            time.sleep(0.2)
        assert proc.poll() is None, "precompute finished before its worker could be killed: " + log.read_text()
        assert _kill_pool_workers(proc) == 1
        assert proc.wait(timeout=240) == 0, log.read_text()
    finally:
        _reap(proc)
    assert_each_point_once(db, "tensor:8")
    eng = make_engine(db)
    with Session(eng) as s:
        attempts = [a for (a,) in s.execute(select(Trajectory.attempts))]
    eng.dispose()
    assert max(attempts) == 2  # the points the dead worker held were solved again
    assert "64 done, 0 failed" in log.read_text()


@pytest.mark.slow
def test_reading_while_a_precompute_writes_never_hits_a_lock(tmp_path):
    db = str(tmp_path / "wal.sqlite")
    with_bar = [a for a in ARGS if a != "--no-progress"]  # also exercise the progress bar
    proc = _start([*with_bar, "--grid", "tensor:3", "--db", db, "--name", "lib"], tmp_path)
    seen, reads = [], 0
    try:
        eng = make_engine(db, busy_timeout_ms=1)  # a reader that would fail fast on a lock
        while proc.poll() is None:
            try:
                tok = change_token(eng)
            except OperationalError as exc:
                assert "locked" not in str(exc)
                continue  # tables not created yet
            if tok:
                lib = load_library(eng, "lib")
                list_libraries(eng)
                seen.append(lib.n_trajectories)
                reads += 1
            time.sleep(0.05)
        assert proc.returncode == 0, (tmp_path / "precompute.log").read_text()
        seen.append(load_library(eng, "lib").n_trajectories)
        eng.dispose()
    finally:
        _reap(proc)
    assert reads >= 10
    assert seen == sorted(seen) and seen[-1] == 9  # counts only grow, and reach the grid size
    assert len(set(seen)) >= 3  # we really read in the middle of the run
    log = (tmp_path / "precompute.log").read_text()
    assert "9/9" in log and "done=9, failed=0" in log and ("pt/s" in log or "s/pt" in log)  # count, postfix, rate


def test_cli_resume_from_the_stored_config(tmp_path):
    from typer.testing import CliRunner
    import typer

    from clients.cli.precompute import precompute

    app = typer.Typer()
    app.command()(precompute)
    db = str(tmp_path / "c.sqlite")
    runner = CliRunner()
    first = runner.invoke(app, [*ARGS, "--workers", "1", "--grid", "tensor:2", "--db", db, "--name", "lib", "--limit", "2"])
    assert first.exit_code == 0, first.output
    assert "2 done" in first.output
    missing = runner.invoke(app, ["--db", db, "--name", "nope", "--resume"])
    assert missing.exit_code == 2 and "library 'nope' is not in" in missing.output
    res = runner.invoke(app, ["--db", db, "--name", "lib", "--resume", "--no-progress", "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "2 done" in res.output and "2 were already done" in res.output
    bad = runner.invoke(app, ["--db", db, "--name", "lib", "--system", "toy2d", "--solver", "nominal", "--grid", "tensor:2", "--nodes", "9"])
    assert bad.exit_code == 2 and "problem.nodes: stored 10, requested 9" in bad.output
    wrong = runner.invoke(app, ["--db", db, "--name", "x", "--system", "toy2d", "--solver", "nominal", "--grid", "cube:3"])
    assert wrong.exit_code == 2 and "valid spellings" in wrong.output


def test_run_file_with_flag_overrides(tmp_path):
    from offline.precompute.runfile import load_run_file, resolve
    from offline.problem import SpecError

    run = tmp_path / "run.toml"
    run.write_text(textwrap.dedent(f"""
        name = "from-file"
        db = "{tmp_path / 'f.sqlite'}"
        grid = "sobol:8"
        workers = 3
        [problem]
        system = "toy2d"
        nodes = 12
        horizon = 2.5
        [solver]
        name = "nominal"
        max_iter = 77
    """))
    data = load_run_file(run)
    sp, so, st = resolve(data, {"workers": 1, "grid": None}, {"nodes": 14}, None, False)
    assert (sp.nodes, sp.horizon, so.kind, so.max_iter) == (14, 2.5, "nominal", 77)  # the flag wins over the file
    assert (st.name, st.grid, st.workers) == ("from-file", "sobol:8", 1)
    # switching solver by flag drops the file's options for the other solver
    _, so2, _ = resolve(data, {}, {}, "mcp", False)
    assert so2.kind == "mcp" and so2.max_iter == 500
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\ngirdd = "tensor:3"\n')
    with pytest.raises(SpecError, match="unknown key 'girdd'"):
        load_run_file(bad)
    with pytest.raises(SpecError, match="max_iterations: unknown option of solver 'nominal'"):
        resolve({**data, "solver": {"name": "nominal", "max_iterations": 3}}, {}, {}, None, False)
    with pytest.raises(SpecError, match="workers"):
        resolve(data, {"workers": 0}, {}, None, False)


@pytest.mark.slow
def test_dask_with_a_real_scheduler_address(tmp_path):
    """`dask scheduler` + `dask worker` processes, as on a cluster; the coordinator only gets the address."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    env = dict(os.environ, PYTHONPATH=REPO)
    logs = open(tmp_path / "dask.log", "w")
    addr = f"tcp://127.0.0.1:{port}"
    sched = subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                             stdout=logs, stderr=subprocess.STDOUT, env=env, cwd=str(tmp_path), start_new_session=True)
    worker = subprocess.Popen([dask, "worker", addr, "--nworkers", "2", "--nthreads", "1", "--no-dashboard"],
                              stdout=logs, stderr=subprocess.STDOUT, env=env, cwd=str(tmp_path), start_new_session=True)
    try:
        from dask.distributed import Client

        deadline = time.monotonic() + 120
        while True:  # wait for both worker processes to register
            try:
                with Client(addr, timeout=5) as c:
                    if len(c.nthreads()) >= 2:
                        break
            except OSError:
                pass
            assert time.monotonic() < deadline, (tmp_path / "dask.log").read_text()
            time.sleep(1)
        st = settings(tmp_path, backend="dask", scheduler=addr, workers=1)  # slots come from the cluster
        report = run_precompute(spec(), nominal(), st, progress=False)
        assert (report.done, report.failed) == (9, 0)
        assert_each_point_once(st.db, "tensor:3")
    finally:
        for p in (worker, sched):
            _reap(p)
