"""What runs in a worker process: build the solver once, then solve grid points.

:func:`solve_task` is the task function of every backend. A worker builds the CasADi
problem and solver on its first task of a library and keeps it for the following ones
(description apart from workspace: one build, many solves); a task carries the initial
state and, for a warm start, the solution of a solved neighbour.
"""

from __future__ import annotations

import os
import time
import traceback
from dataclasses import dataclass

import numpy as np

from offline.problem import ProblemSpec
from offline.solution import Solution

#: Environment a solver process starts with unless the user set the variable. IPOPT's
#: MUMPS calls the OpenBLAS bundled with CasADi, which starts one thread per core when
#: the IPOPT plugin first loads; a precompute's parallelism is one solve per process,
#: so further BLAS threads only compete with the other workers.
SOLVER_ENV = {"OPENBLAS_NUM_THREADS": "1"}


def limit_blas_threads() -> None:
    """Set :data:`SOLVER_ENV` in this process where the user has not set a value.

    Effective when called before the first solver is built in the process (that is
    when CasADi loads IPOPT and its BLAS reads the variable); later it changes nothing.
    """
    for key, value in SOLVER_ENV.items():
        os.environ.setdefault(key, value)


def start_pool_worker(coordinator: int) -> None:
    """Initializer of a local pool worker: :func:`limit_blas_threads`, and end this process
    as soon as the ``coordinator`` process is gone. A forkserver's worker is not the
    coordinator's child and would otherwise finish its solve for nobody (the coordinator
    stores results; a rerun solves the point again)."""
    import threading

    limit_blas_threads()
    threading.Thread(target=_exit_when_gone, args=(coordinator,), name="coordinator-watch", daemon=True).start()


def _exit_when_gone(pid: int) -> None:
    import select

    try:
        fd = os.pidfd_open(pid)  # readable once the process has ended (Linux ≥ 5.3)
    except (AttributeError, OSError):
        fd = None
    if fd is not None:
        select.select([fd], [], [])
    else:  # pragma: no cover - no pidfd: poll
        while True:
            time.sleep(1.0)
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            except PermissionError:
                pass
    os._exit(1)


@dataclass(frozen=True)
class WorkerConfig:
    """What a worker needs to build its solver: JSON texts, cheap to ship to any host."""

    key: str  # the library's config hash
    problem_json: str
    solver: dict
    sensitivity: bool = False


@dataclass
class Task:
    """One solve of one grid point."""

    grid_index: int
    x0: np.ndarray
    attempt: int
    warm: Solution | None
    guess: str  # "neighbour", "cold" or "decay" (for the report and the stored message)
    cpu_budget_s: float | None = None  # CPU seconds this attempt may use (None: no limit)


@dataclass
class TaskResult:
    """A task's outcome: a solution, or the text of the exception the worker raised."""

    grid_index: int
    attempt: int
    guess: str
    solution: Solution | None
    error: str | None
    pid: int
    build_time_s: float
    cpu_time_s: float = 0.0  # worker CPU time of this task …
    wall_time_s: float = 0.0  # … and its wall time: wall ≫ CPU means the cores are shared
    solve_cpu_s: float = 0.0  # CPU time of the solve alone (what the budget counts)
    budget_spent: bool = False  # the solve was stopped by its CPU budget


_BUILT: dict[str, object] = {}


def built_solver(cfg: WorkerConfig):
    """The built solver of ``cfg``, built on first use and kept for this process's next tasks."""
    if cfg.key not in _BUILT:
        from offline.solvers import solver_from_dict
        from offline.systems import build_problem

        problem = build_problem(ProblemSpec.from_json(cfg.problem_json))
        _BUILT.clear()  # one library per worker process at a time
        _BUILT[cfg.key] = solver_from_dict(cfg.solver).build(problem)
    return _BUILT[cfg.key]


def lost_worker_result(task: Task, exc: BaseException) -> TaskResult:
    """The result of ``task`` when its worker process died under it (killed, out of memory,
    a crash inside the solver): no solution, the attempt it was, and what the pool said."""
    reason = f"{type(exc).__name__}: {exc}".strip()
    return TaskResult(task.grid_index, task.attempt, task.guess, None,
                      f"worker lost (the worker process died: killed, out of memory or crashed): {reason}", -1, 0.0)


def solve_task(cfg: WorkerConfig, task: Task) -> TaskResult:
    """Solve one grid point; an exception becomes a result carrying its text, never a lost point.

    With ``task.cpu_budget_s`` the solve (not the solver's build) gets that much CPU time
    (:func:`offline.precompute.budget.cpu_budget`); a solve stopped by it returns no
    solution, ``budget_spent`` set, and this process builds its solver afresh for the next
    task (the stopped one may hold half-updated state).
    """
    from offline.precompute.budget import BudgetSpent, cpu_budget

    limit_blas_threads()  # a Dask worker gets no pool initializer: set it before the first build
    t0, c0 = time.perf_counter(), time.process_time()
    fresh = cfg.key not in _BUILT

    def result(sol, error, build=0.0, c1=c0, spent=False):
        c = time.process_time()
        return TaskResult(task.grid_index, task.attempt, task.guess, sol, error, os.getpid(), build, c - c0,
                          time.perf_counter() - t0, c - c1, spent)

    try:
        built = built_solver(cfg)
    except Exception as exc:  # stored as a failed point with this text
        return result(None, traceback.format_exception_only(type(exc), exc)[-1].strip())
    build = time.perf_counter() - t0 if fresh else 0.0
    c1 = time.process_time()
    budget = None
    try:
        with cpu_budget(task.cpu_budget_s) as budget:
            sol = built.solve(task.x0, warm_start=task.warm, sensitivity=cfg.sensitivity)
    except BudgetSpent:
        pass
    except Exception as exc:  # stored as a failed point with this text
        if budget is None or not budget.spent:
            return result(None, traceback.format_exception_only(type(exc), exc)[-1].strip(), build, c1)
    if budget is not None and budget.spent:
        _BUILT.pop(cfg.key, None)
        return result(None, f"CPU budget of {task.cpu_budget_s:g} s spent before the solve finished", build, c1, True)
    return result(sol, None, build, c1)


__all__ = ["SOLVER_ENV", "limit_blas_threads", "start_pool_worker", "WorkerConfig", "Task", "TaskResult", "built_solver", "lost_worker_result", "solve_task"]
