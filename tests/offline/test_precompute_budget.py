"""The per-point CPU budget of precompute: real IPOPT solves stopped by the profiling timer."""

from __future__ import annotations

import signal
import time

import casadi as ca
import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from library_db import make_engine
from library_db.models import Job, Trajectory
from offline.precompute import PrecomputeSettings, run_precompute
from offline.precompute.budget import BudgetSpent, cpu_budget
from offline.precompute.worker import Task, WorkerConfig, solve_task
from offline.problem import SpecError
from offline.solvers import make_solver
from offline.systems import get_system


def endless_nlp():
    """Rosenbrock in 300 variables, L-BFGS, tolerances IPOPT never reaches: runs for minutes."""
    x = ca.SX.sym("x", 300)
    f = ca.sum1(100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_iter": 10**7,
            "ipopt.tol": 1e-30, "ipopt.acceptable_iter": 0, "ipopt.hessian_approximation": "limited-memory"}
    return ca.nlpsol("endless", "ipopt", {"x": x, "f": f}, opts)


def test_budget_stops_a_running_ipopt_solve_and_then_disarms():
    solver = endless_nlp()
    c0 = time.process_time()
    with pytest.raises(BudgetSpent):
        with cpu_budget(0.3) as budget:
            solver(x0=-1.2)
            while True:  # IPOPT returned, stopped; the repeated signal stops the Python that follows
                pass
    used = time.process_time() - c0
    assert budget.spent and 0.3 <= used < 0.3 + 2.0
    assert signal.getitimer(signal.ITIMER_PROF) == (0.0, 0.0)
    assert signal.getsignal(signal.SIGPROF) in (signal.SIG_DFL, None)
    with cpu_budget(30.0) as roomy:  # a budget not reached changes nothing
        assert float(np.sum(np.arange(10))) == 45.0
    assert not roomy.spent


def test_budget_must_be_positive():
    with pytest.raises(ValueError, match="seconds: must be > 0"):
        with cpu_budget(0.0):
            pass


def _toy(tmp_path=None):
    spec = get_system("toy2d").spec("single", nodes=10)
    solver = make_solver("nominal", max_iter=60, certify_starts=0)
    return spec, solver


def test_worker_reports_a_spent_budget_and_solves_the_next_task_afresh():
    spec, solver = _toy()
    cfg = WorkerConfig(key="budget-test", problem_json=spec.canonical_json(), solver=solver.canonical())
    x0 = np.array([0.5, 0.5])
    stopped = solve_task(cfg, Task(0, x0, 1, None, "cold", cpu_budget_s=1e-3))
    assert stopped.budget_spent and stopped.solution is None and "CPU budget of 0.001 s spent" in stopped.error
    fine = solve_task(cfg, Task(0, x0, 1, None, "cold", cpu_budget_s=60.0))
    assert not fine.budget_spent and fine.solution is not None and fine.solution.success, fine.error
    assert 0 < fine.solve_cpu_s <= fine.cpu_time_s


def test_points_out_of_budget_are_stored_failed_without_retry_and_a_rerun_resumes(tmp_path):
    spec, solver = _toy()
    st = PrecomputeSettings(name="lib", db=str(tmp_path / "lib.sqlite"), grid="tensor:2", workers=1,
                            point_cpu_budget_s=1e-3)
    report = run_precompute(spec, solver, st, progress=False)
    assert (report.done, report.failed, report.retried, report.budget_spent) == (0, 4, 0, 4)
    assert "4 out of CPU budget" in report.summary()
    eng = make_engine(st.db)
    with Session(eng) as s:
        rows = s.scalars(select(Trajectory)).all()
        jobs = s.scalars(select(Job)).all()
        assert len(rows) == 4 and all(r.status == "failed" and r.attempts == 1 and "CPU budget" in r.message for r in rows)
        assert all(j.state == "failed" for j in jobs)
    # a plain re-run leaves the failed points alone; --retry-failed with room solves them
    assert run_precompute(spec, solver, st, progress=False).done == 0
    again = run_precompute(spec, solver, st.model_copy(update={"retry_failed": True, "point_cpu_budget_s": 60.0}),
                           progress=False)
    assert (again.done, again.failed, again.budget_spent) == (4, 0, 0)
    eng.dispose()


def test_budget_is_refused_with_dask(tmp_path):
    spec, solver = _toy()
    st = PrecomputeSettings(name="lib", db=str(tmp_path / "lib.sqlite"), grid="tensor:2", backend="dask",
                            point_cpu_budget_s=10.0)
    with pytest.raises(SpecError, match="point_cpu_budget_s: only with backend 'local'"):
        run_precompute(spec, solver, st, progress=False)
