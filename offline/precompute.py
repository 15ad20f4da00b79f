"""Parallel, resumable precompute of a trajectory library (DESIGN.md, "Precompute").

One coordinator, many workers:

* The **coordinator** (:func:`run_precompute`) owns the database. It registers the grid
  points as ``jobs`` rows, hands points to workers, and commits finished points in
  batches: in one transaction the trajectory row is inserted and its job marked
  ``done``/``failed``. A run killed at any moment (even ``kill -9``) therefore leaves every
  point either committed exactly once or still queued; re-running the same command picks
  up the queue (jobs left ``running`` go back to ``pending``), and the unique
  ``(library_id, grid_index)`` constraint rules out duplicates.
* A **worker** builds the CasADi solver once per process (:func:`solve_task` caches it by
  config hash) and solves many points. The same task function runs under both backends:
  a local process pool and dask.distributed (a ``LocalCluster`` or a real scheduler).

Warm start (thesis §6.5 builds its library by continuation from solved neighbours): a
point is sent with the solution of its nearest already-solved neighbour (distance in
the domain scaled to [-1, 1]), and points are handed out from the domain centre outwards
so neighbours are usually solved first. A failed point is retried once with a different
initial guess (cold if the first try was warm, otherwise the neighbour's or a guess
decaying to the origin); if that fails too it is stored as ``failed`` with the solver's
message and the run goes on.
"""

from __future__ import annotations

import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select

from library_db import jobs
from library_db.codec import decode, decode_many, none_to_nan
from library_db.engine import make_engine, writer_session
from library_db.migrate import init_db
from library_db.models import OK_STATUSES, Trajectory
from library_db.write import ConfigMismatch, config_hash, ensure_library, trajectory_row
from offline.grid import Grid, parse_grid
from offline.problem import ProblemSpec, SpecError
from offline.solution import Solution


class PrecomputeSettings(BaseModel):
    """How to run one precompute (the problem and solver are passed separately)."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, description="Library name; re-using a name resumes/extends that library.")
    db: str = Field(min_length=1, description="SQLAlchemy URL or SQLite file path.")
    grid: str | None = Field(description="Grid spelling, e.g. 'tensor:11', 'sobol:256', 'points:x0.csv'; None resumes the queued points only.")
    low: list[float] | None = Field(None, description="Domain lower corner (default: the system's).")
    high: list[float] | None = Field(None, description="Domain upper corner (default: the system's).")
    seed: int = Field(0, description="Scrambling seed of Sobol/Halton grids.")
    workers: int = Field(1, ge=1, le=1024, description="Worker processes.")
    backend: Literal["local", "dask"] = Field("local", description="Process pool or dask.distributed.")
    scheduler: str | None = Field(None, description="Dask scheduler address (tcp://host:port); None starts a LocalCluster.")
    warm_start: bool = Field(True, description="Warm start each point from its nearest solved neighbour.")
    sensitivity: bool = Field(False, description="Also store ∂u/∂x₀ at the nodes.")
    retry_failed: bool = Field(False, description="On resume, queue points stored as failed again.")
    batch_size: int = Field(16, ge=1, description="Commit after this many finished points …")
    commit_interval_s: float = Field(2.0, gt=0, description="… or after this many seconds, whichever first.")
    in_flight_per_worker: int = Field(2, ge=1, le=64, description="Points queued per worker (more hides latency, fewer keeps warm starts fresh).")
    limit: int | None = Field(None, ge=0, description="Stop after this many points (testing, chunked runs).")


@dataclass
class PrecomputeReport:
    """What a run did; ``iterations`` holds the IPOPT iterations of every finished first attempt."""

    library: str
    grid_points: int
    new_points: int
    already_done: int
    done: int = 0
    failed: int = 0
    retried: int = 0
    warm_started: int = 0
    wall_time_s: float = 0.0
    iterations_warm: list[int] = field(default_factory=list)
    iterations_cold: list[int] = field(default_factory=list)
    solve_time_s: float = 0.0
    worker_cpu_s: float = 0.0
    worker_wall_s: float = 0.0

    @property
    def rate(self) -> float:
        return (self.done + self.failed) / self.wall_time_s if self.wall_time_s > 0 else float("nan")

    def summary(self) -> str:
        it = self.iterations_warm + self.iterations_cold
        mean = f"{np.mean(it):.1f}" if it else "n/a"
        return (
            f"library {self.library!r}: {self.done} done, {self.failed} failed ({self.retried} retried) in "
            f"{self.wall_time_s:.1f} s ({self.rate:.2f} points/s); {self.already_done} were already done; "
            f"{self.warm_started} warm started; mean IPOPT iterations {mean}"
        )


def library_config(problem: ProblemSpec, solver_spec) -> dict:
    """The config a library is pinned to: ``{"problem": …, "solver": …}`` (canonical dumps)."""
    return {"problem": problem.model_dump(mode="json"), "solver": solver_spec.canonical()}


# --------------------------------------------------------------------------- worker side
@dataclass(frozen=True)
class WorkerConfig:
    """What a worker needs to build its solver: JSON texts, cheap to ship to any host."""

    key: str
    problem_json: str
    solver: dict
    sensitivity: bool = False


@dataclass
class Task:
    grid_index: int
    x0: np.ndarray
    attempt: int
    warm: Solution | None
    guess: str  # "neighbour", "cold" or "decay" (for the report and the stored message)


@dataclass
class TaskResult:
    grid_index: int
    attempt: int
    guess: str
    solution: Solution | None
    error: str | None
    pid: int
    build_time_s: float
    cpu_time_s: float = 0.0  # worker CPU time of this task …
    wall_time_s: float = 0.0  # … and its wall time: wall ≫ CPU means the cores are shared


_BUILT: dict[str, object] = {}


def _built_solver(cfg: WorkerConfig):
    """Build the problem and solver once per process and config (house style 4)."""
    if cfg.key not in _BUILT:
        from offline.solvers import solver_from_dict
        from offline.systems import build_problem

        problem = build_problem(ProblemSpec.from_json(cfg.problem_json))
        _BUILT.clear()  # one library per worker process at a time
        _BUILT[cfg.key] = solver_from_dict(cfg.solver).build(problem)
    return _BUILT[cfg.key]


def solve_task(cfg: WorkerConfig, task: Task) -> TaskResult:
    """Solve one grid point (the task function of both backends)."""
    t0, c0 = time.perf_counter(), time.process_time()
    fresh = cfg.key not in _BUILT
    try:
        built = _built_solver(cfg)
        build = time.perf_counter() - t0 if fresh else 0.0
        sol = built.solve(task.x0, warm_start=task.warm, sensitivity=cfg.sensitivity)
        return TaskResult(task.grid_index, task.attempt, task.guess, sol, None, os.getpid(), build, time.process_time() - c0, time.perf_counter() - t0)
    except Exception as exc:  # stored as a failed point with this text, never dropped
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return TaskResult(task.grid_index, task.attempt, task.guess, None, tb, os.getpid(), 0.0, time.process_time() - c0, time.perf_counter() - t0)


# --------------------------------------------------------------------------- backends
class LocalBackend:
    """``concurrent.futures.ProcessPoolExecutor`` (forkserver on Linux: clean, fast workers)."""

    def __init__(self, workers: int) -> None:
        import multiprocessing as mp

        self.slots = workers
        from concurrent.futures import ProcessPoolExecutor

        if sys.platform.startswith("linux"):
            ctx = mp.get_context("forkserver")
            ctx.set_forkserver_preload(["offline.precompute", "offline.solvers", "offline.systems"])
        else:  # pragma: no cover
            ctx = mp.get_context("spawn")
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)

    def submit(self, fn, *args):
        return self.pool.submit(fn, *args)

    def wait(self, futures, timeout: float):
        from concurrent.futures import FIRST_COMPLETED, wait

        return wait(futures, timeout=timeout, return_when=FIRST_COMPLETED).done

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class DaskBackend:
    """dask.distributed: a ``LocalCluster`` of single-threaded worker processes, or ``scheduler``."""

    def __init__(self, workers: int, scheduler: str | None) -> None:
        from dask.distributed import Client, LocalCluster

        self.cluster = None
        self.slots = workers
        if scheduler:
            self.client = Client(scheduler)
            # keep every thread of a real cluster busy, whatever --workers says
            self.slots = max(workers, sum(self.client.nthreads().values()))
        else:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
            self.client = Client(self.cluster)

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    def wait(self, futures, timeout: float):
        from dask.distributed import wait

        try:
            return wait(list(futures), timeout=timeout, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            return set()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_backend(settings: PrecomputeSettings):
    if settings.backend == "dask":
        return DaskBackend(settings.workers, settings.scheduler)
    if settings.scheduler:
        raise SpecError("scheduler: only used with --backend dask")
    return LocalBackend(settings.workers)


# --------------------------------------------------------------------------- the queue
def solution_from_record(row: Trajectory, solver: str) -> Solution:
    """A :class:`Solution` rebuilt from a stored row (for warm starts after a resume)."""
    return Solution(
        solver=solver,
        x0=decode(row.x0, row.x0_shape),
        t=decode(row.t, row.t_shape),
        x=decode_many(row.x, row.x_shapes),
        u=decode(row.u, row.u_shape),
        w=decode(row.w, row.w_shape),
        theta=decode(row.theta, row.theta_shape),
        cost=none_to_nan(row.cost),
        worst_case_cost=none_to_nan(row.worst_case_cost),
        gap=none_to_nan(row.gap),
        status=row.status,
        iterations=row.iterations,
        solve_time_s=row.solve_time_s,
        message=row.message,
    )


class Neighbours:
    """Solved points for warm starts: brute-force nearest in the box scaled to [-1, 1]."""

    def __init__(self, low: np.ndarray, high: np.ndarray) -> None:
        self.centre = (low + high) / 2
        self.scale = np.where(high > low, (high - low) / 2, 1.0)
        self.keys: list[np.ndarray] = []
        self.solutions: list[Solution] = []

    def z(self, x0) -> np.ndarray:
        return (np.asarray(x0, float) - self.centre) / self.scale

    def add(self, sol: Solution) -> None:
        self.keys.append(self.z(sol.x0))
        self.solutions.append(sol)

    def nearest(self, x0) -> Solution | None:
        if not self.keys:
            return None
        d = np.linalg.norm(np.asarray(self.keys) - self.z(x0), axis=1)
        return self.solutions[int(np.argmin(d))]


def decay_guess(x0: np.ndarray, t: np.ndarray, problem) -> Solution:
    """A guess that is neither cold nor a neighbour: states decaying linearly to the origin."""
    fade = (1.0 - t / t[-1])[:, None]
    n = len(t)
    return Solution(
        solver="guess",
        x0=x0,
        t=t,
        x=[(m.lift @ x0)[None, :] * fade for m in problem.models],
        u=np.zeros((n, problem.nu)),
        w=np.zeros((n, problem.nw)),
        theta=np.tile(problem.theta_nominal, (n, 1)),
        cost=float("nan"),
    )


# --------------------------------------------------------------------------- coordinator
def _progress_bar(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, unit="pt", dynamic_ncols=True, file=sys.stderr, smoothing=0.1)


def _code_version() -> str:
    try:
        from importlib.metadata import version

        return f"rtlib {version('rtlib')}"
    except Exception:  # pragma: no cover - running from a source tree without metadata
        return "rtlib (source)"


def _finite_or_none(a):
    return a if a is not None and np.all(np.isfinite(a)) else None


def _row_for(library_id: int, grid_index: int, x0, res: TaskResult, attempts: int, sensitivity: bool) -> Trajectory:
    sol = res.solution
    if sol is None:  # the worker raised: keep the point with the error text
        return trajectory_row(library_id, grid_index, x0, status="failed", attempts=attempts, message=res.error or "unknown error")
    ok = sol.success
    arrays = {}
    if ok or all(np.all(np.isfinite(a)) for a in (sol.u, sol.w, sol.theta, *sol.x)):
        arrays = dict(t=sol.t, x=sol.x, u=sol.u, w=sol.w, theta=sol.theta)
        if sensitivity and sol.sensitivity is not None:
            arrays["sensitivity"] = _finite_or_none(sol.sensitivity)
    msg = sol.message if res.guess == "neighbour" or not sol.message else f"{sol.message} (guess: {res.guess})"
    return trajectory_row(
        library_id, grid_index, x0, status=sol.status, cost=sol.cost, worst_case_cost=sol.worst_case_cost, gap=sol.gap,
        defect=sol.defect, solve_time_s=sol.solve_time_s, iterations=sol.iterations, attempts=attempts, message=msg, **arrays,
    )


class _Writer:
    """The coordinator's only path to the database: batched, one transaction per batch."""

    def __init__(self, engine, library_id: int, settings: PrecomputeSettings) -> None:
        self.engine, self.library_id, self.settings = engine, library_id, settings
        self.running: list[int] = []
        self.finished: list[tuple[int, np.ndarray, TaskResult, int]] = []
        self.last = time.monotonic()

    def started(self, grid_index: int) -> None:
        self.running.append(grid_index)

    def finish(self, grid_index: int, x0, res: TaskResult, attempts: int) -> None:
        self.finished.append((grid_index, x0, res, attempts))

    def maybe_flush(self) -> None:
        due = len(self.finished) >= self.settings.batch_size or time.monotonic() - self.last >= self.settings.commit_interval_s
        if due and (self.finished or self.running):
            self.flush()

    def flush(self) -> None:
        rows = [(_row_for(self.library_id, gi, x0, res, att, self.settings.sensitivity), att) for gi, x0, res, att in self.finished]
        with writer_session(self.engine) as s, s.begin():
            jobs.commit_batch(s, self.library_id, self.running, rows)
        self.running.clear()
        self.finished.clear()
        self.last = time.monotonic()


def _open_library(engine, settings: PrecomputeSettings, problem, solver_spec, grid: Grid) -> tuple[int, int, int]:
    config = library_config(problem.spec, solver_spec)
    with writer_session(engine) as s, s.begin():
        lib, created = ensure_library(
            s, settings.name, system=problem.spec.system, variant=problem.spec.variant, solver=solver_spec.kind, config=config,
            horizon=problem.horizon, n_models=len(problem.models), state_names=problem.nominal.state_names,
            control_names=problem.control_names, disturbance_names=problem.disturbance_names, theta_names=problem.theta_names,
            domain_low=grid.low, domain_high=grid.high, grid_spec=grid.spec, code_version=_code_version(),
        )
        if not created and (not np.allclose(lib.domain_low, grid.low) or not np.allclose(lib.domain_high, grid.high)):
            raise ConfigMismatch(
                f"name: library {settings.name!r} exists with a different domain; differing fields:\n"
                f"  domain.low: stored {lib.domain_low}, requested {grid.low.tolist()}\n"
                f"  domain.high: stored {lib.domain_high}, requested {grid.high.tolist()}"
            )
        _index, new = jobs.register_points(s, lib.id, grid.points)
        jobs.requeue(s, lib.id, failed=settings.retry_failed)  # a killed run leaves 'running' jobs
        return lib.id, new, jobs.counts(s, lib.id).get("done", 0)


def run_precompute(problem_spec: ProblemSpec, solver_spec, settings: PrecomputeSettings, *, progress: bool = True) -> PrecomputeReport:
    """Solve every not-yet-done point of ``settings.grid`` and store it in ``settings.db``.

    Re-running with the same arguments resumes; a different problem or solver under the
    same name raises :class:`library_db.write.ConfigMismatch` listing the differing fields.
    """
    from offline.systems import build_problem

    t_start = time.perf_counter()
    problem = build_problem(problem_spec)
    low = problem.domain_low if settings.low is None else np.asarray(settings.low, float)
    high = problem.domain_high if settings.high is None else np.asarray(settings.high, float)
    if settings.grid:
        grid = parse_grid(settings.grid, low, high, seed=settings.seed)
    else:  # resume: no new points, only what is queued
        lo, hi = np.asarray(low, float), np.asarray(high, float)
        grid = Grid(spec="", points=np.zeros((0, lo.size)), low=lo, high=hi)
    if grid.dim != problem.nominal.nx:
        raise SpecError(f"grid: points have {grid.dim} values, {problem_spec.system} has {problem.nominal.nx} states")
    engine = init_db(make_engine(settings.db))
    try:
        lib_id, new, already = _open_library(engine, settings, problem, solver_spec, grid)
        with writer_session(engine) as s:
            pending = jobs.pending(s, lib_id)
            neighbours = Neighbours(grid.low, grid.high)
            if settings.warm_start:
                solved = s.scalars(
                    select(Trajectory).where(Trajectory.library_id == lib_id, Trajectory.status.in_(OK_STATUSES), Trajectory.u.is_not(None))
                ).all()
                for row in solved:
                    neighbours.add(solution_from_record(row, solver_spec.kind))
        report = PrecomputeReport(settings.name, already + len(pending), new, already)
        # centre outwards, so a point's inner neighbours are usually solved before it
        pending.sort(key=lambda p: (float(np.linalg.norm(neighbours.z(p[1]))), p[0]))
        if settings.limit is not None:
            pending = pending[: settings.limit]
        total_jobs = already + len(pending)
        if pending:
            _drive(engine, lib_id, problem, problem_spec, solver_spec, settings, pending, neighbours, report, progress, already, total_jobs)
        report.wall_time_s = time.perf_counter() - t_start
        return report
    finally:
        engine.dispose()


def _drive(engine, lib_id, problem, problem_spec, solver_spec, settings, pending, neighbours, report, progress, already, total_jobs):
    cfg = WorkerConfig(
        key=config_hash(library_config(problem_spec, solver_spec)),
        problem_json=problem_spec.canonical_json(),
        solver=solver_spec.canonical(),
        sensitivity=settings.sensitivity,
    )
    t_nodes = problem.transcription.times(problem.horizon)
    writer = _Writer(engine, lib_id, settings)
    backend = make_backend(settings)
    capacity = backend.slots * settings.in_flight_per_worker
    inflight: dict = {}
    queue = list(pending)
    bar = _progress_bar(total_jobs, already, progress)
    try:
        def submit(gi, x0, attempt, warm, guess):
            inflight[backend.submit(solve_task, cfg, Task(gi, x0, attempt, warm, guess))] = (gi, x0)

        while queue or inflight:
            while queue and len(inflight) < capacity:
                gi, x0 = queue.pop(0)
                warm = neighbours.nearest(x0) if settings.warm_start else None
                submit(gi, x0, 1, warm, "neighbour" if warm is not None else "cold")
                writer.started(gi)
            for fut in backend.wait(list(inflight), timeout=0.25):
                gi, x0 = inflight.pop(fut)
                try:
                    res = fut.result()
                except Exception as exc:  # the worker process itself died (segfault, OOM, killed)
                    res = TaskResult(gi, 1, "cold", None, f"worker lost: {type(exc).__name__}: {exc}", -1, 0.0)
                sol = res.solution
                if res.attempt == 1 and sol is not None:
                    (report.iterations_warm if res.guess == "neighbour" else report.iterations_cold).append(sol.iterations)
                    report.warm_started += res.guess == "neighbour"
                report.worker_cpu_s += res.cpu_time_s
                report.worker_wall_s += res.wall_time_s
                if sol is not None:
                    report.solve_time_s += sol.solve_time_s
                if (sol is None or not sol.success) and res.attempt == 1:
                    report.retried += 1
                    if res.guess == "neighbour":
                        submit(gi, x0, 2, None, "cold")
                    else:
                        alt = neighbours.nearest(x0)
                        submit(gi, x0, 2, alt if alt is not None else decay_guess(x0, t_nodes, problem), "neighbour" if alt is not None else "decay")
                    continue
                if sol is not None and sol.success:
                    report.done += 1
                    neighbours.add(sol)
                else:
                    report.failed += 1
                writer.finish(gi, x0, res, res.attempt)
                bar.update(1)
                bar.set_postfix(done=report.done, failed=report.failed, refresh=False)
            writer.maybe_flush()
        writer.flush()
    except BaseException:
        # Ctrl-C or a broken pool: keep what is finished (what is not stays queued), then re-raise
        if writer.finished:
            writer.flush()
        raise
    finally:
        bar.close()
        backend.close()


__all__ = [
    "PrecomputeSettings",
    "PrecomputeReport",
    "run_precompute",
    "library_config",
    "solve_task",
    "WorkerConfig",
    "Task",
    "TaskResult",
    "solution_from_record",
]
