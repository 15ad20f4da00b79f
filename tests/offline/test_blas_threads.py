"""The ``rtlib`` entry point asks CasADi's OpenBLAS for one thread unless the user chose a
number (clients/threads.py); importing the packages sets nothing."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# One nominal toy2d solve through the rtlib app, then the variable and the thread count.
CHILD = """
import json, os, sys
from clients.cli.app import app
try:
    app(["solve", "--system", "toy2d", "--solver", "nominal", "--nodes", "8", "--x0", "0.3,-0.2", "--out", sys.argv[1]])
except SystemExit as exc:
    assert exc.code in (0, None), exc.code
status = json.loads(open(sys.argv[1]).read())["status"]
print(status, os.environ.get("OPENBLAS_NUM_THREADS", "unset"), len(os.listdir("/proc/self/task")))
"""


def _env(value: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    if value is not None:
        env["OPENBLAS_NUM_THREADS"] = value
    return env


def _run(env_value: str | None, out: Path) -> list[str]:
    proc = subprocess.run([sys.executable, "-c", CHILD, str(out)], cwd=ROOT, env=_env(env_value),
                          capture_output=True, text=True, timeout=120, check=True)
    return proc.stdout.split()[-3:]


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads through /proc")
def test_one_blas_thread_by_default_and_the_users_choice_kept(tmp_path):
    status, value, threads = _run(None, tmp_path / "a.json")
    assert (status, value, int(threads)) == ("optimal", "1", 1)
    if (os.cpu_count() or 1) < 2:
        return  # OpenBLAS caps its threads at the cores it sees
    status, value, threads = _run("2", tmp_path / "b.json")
    assert (status, value) == ("optimal", "2") and int(threads) > 1


def test_importing_the_packages_sets_no_thread_count():
    code = ("import os, offline, offline.solvers, library_db, server, clients.cli.app, clients.sim.runner\n"
            "print(os.environ.get('OPENBLAS_NUM_THREADS', 'unset'))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=_env(None), capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.split()[-1] == "unset"
