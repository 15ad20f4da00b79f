"""A real dask.distributed cluster: ``dask scheduler`` and two ``dask worker`` processes on
127.0.0.1, ``rtlib precompute --backend dask --scheduler ...`` against it, and one worker
killed with SIGKILL in the middle of the run. The scheduler hands the lost worker's tasks
to the survivor; every grid point must still be stored exactly once.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from test_precompute import ARGS, REPO, _cli, _reap, assert_each_point_once, job_states

GRID, N_POINTS = "tensor:6", 36
DASK = os.path.join(os.path.dirname(sys.executable), "dask")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _start(cmd: list[str], log_path, cwd) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=REPO)
    return subprocess.Popen(cmd, stdout=open(log_path, "w"), stderr=subprocess.STDOUT, env=env, cwd=str(cwd), start_new_session=True)


def _wait(cond, timeout: float, what: str, log) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}:\n{log.read_text()[-3000:]}"
        time.sleep(0.2)


@pytest.mark.slow
def test_precompute_survives_a_killed_worker_of_a_real_cluster(tmp_path):
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    loopback = ["--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0"]
    sched_log = tmp_path / "scheduler.log"
    procs = {"scheduler": _start([DASK, "scheduler", "--port", str(port), *loopback], sched_log, tmp_path)}
    try:
        for name in ("w1", "w2"):
            worker = [DASK, "worker", addr, "--name", name, "--nthreads", "1", "--local-directory", str(tmp_path / name), *loopback]
            procs[name] = _start(worker, tmp_path / f"{name}.log", tmp_path)
        _wait(lambda: sched_log.read_text().count("Register worker") >= 2, 120, "two workers", sched_log)

        db = str(tmp_path / "cluster.sqlite")
        run_log = tmp_path / "precompute.log"
        args = [*ARGS, "--backend", "dask", "--scheduler", addr, "--grid", GRID, "--db", db, "--name", "lib"]
        procs["precompute"] = run = _start(_cli(args), run_log, REPO)

        def some_done() -> bool:
            assert run.poll() is None, run_log.read_text()
            try:
                return job_states(db).get("done", 0) >= 4
            except Exception:  # the schema is not there yet
                return False

        _wait(some_done, 180, "the first points", run_log)
        os.killpg(procs["w1"].pid, signal.SIGKILL)  # the worker and its nanny, as a lost machine
        procs["w1"].wait(timeout=30)
        done_at_kill = job_states(db).get("done", 0)
        assert done_at_kill < N_POINTS
        assert run.wait(timeout=300) == 0, run_log.read_text()
    finally:
        for proc in procs.values():
            _reap(proc)
    out = run_log.read_text()
    assert f"{N_POINTS} done, 0 failed" in out, out
    removed = [line for line in sched_log.read_text().splitlines() if "Remove worker" in line]
    assert any("name: w1 " in line for line in removed) and not any("name: w2 " in line for line in removed), removed
    assert_each_point_once(db, GRID)
