"""rtlib asks CasADi's OpenBLAS for one thread (offline/__init__.py) unless the user chose a number."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CHILD = """
import os
import offline
from offline.solvers import make_solver
from offline.systems import toy2d
pr = toy2d.SYSTEM.problem("single", nodes=8)
sol = make_solver("nominal").build(pr).solve([0.3, -0.2])
print(sol.status, os.environ.get("OPENBLAS_NUM_THREADS", "unset"), len(os.listdir("/proc/self/task")))
"""


def _run(env_value: str | None) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    if env_value is not None:
        env["OPENBLAS_NUM_THREADS"] = env_value
    out = subprocess.run([sys.executable, "-c", CHILD], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120, check=True)
    return out.stdout.split()[-3:]


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads through /proc")
def test_one_blas_thread_by_default_and_the_users_choice_kept():
    status, value, threads = _run(None)
    assert (status, value, int(threads)) == ("optimal", "1", 1)
    if (os.cpu_count() or 1) < 2:
        return  # OpenBLAS caps its threads at the cores it sees
    status, value, threads = _run("2")
    assert (status, value) == ("optimal", "2") and int(threads) > 1
