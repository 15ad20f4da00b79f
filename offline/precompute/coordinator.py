"""The precompute run: queue the grid, hand points to workers, retry, commit, report.

The coordinator owns the database. It registers the grid points as jobs, hands points
to workers and commits finished points in batches: in one transaction the trajectory
row is stored and its job marked ``done``/``failed``. A run killed at any moment
therefore leaves every point either committed exactly once or still queued; re-running
the same command picks up the queue (jobs left ``running`` go back to ``pending``).

Points are handed out from the domain centre outwards, so a point's inner neighbours
are usually solved first and its warm start (thesis §6.5) is close. A failed point is
retried once with a different initial guess (cold if the first try was warm, otherwise
the nearest neighbour's or a guess decaying to the origin); if that fails too it is
stored as ``failed`` with the solver's message and the run goes on. With
``point_cpu_budget_s`` a point's attempts together get at most that much worker CPU time:
an attempt stopped by the budget is stored as ``failed`` without a retry, and a retry gets
what the first attempt left. A worker process that dies (killed, out of memory, a crash in
the solver) costs every point it held one attempt; the pool is replaced and the run goes on.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from library_db import config_hash, init_db, library_config, make_engine, solved_trajectories
from library_db.precompute_api import LibraryMeta, open_library
from offline.grid import Grid, parse_grid
from offline.precompute.backends import make_backend
from offline.precompute.neighbours import Neighbours, decay_guess, solution_from_record
from offline.precompute.rows import BatchWriter
from offline.precompute.settings import PrecomputeReport, PrecomputeSettings
from offline.precompute.worker import Task, TaskResult, WorkerConfig, lost_worker_result, solve_task
from offline.problem import ProblemSpec, SpecError


def _config(problem_spec: ProblemSpec, solver_spec) -> dict:
    """The library config of this problem and solver (its hash names the library)."""
    return library_config(problem_spec.model_dump(mode="json"), solver_spec.canonical())


def _progress_bar(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, unit="pt", dynamic_ncols=True, file=sys.stderr, smoothing=0.1)


def _code_version() -> str:
    try:
        from importlib.metadata import version

        return f"rtlib {version('rtlib')}"
    except Exception:  # pragma: no cover - running from a source tree without metadata
        return "rtlib (source)"


def _lift(problem, grid: Grid) -> Grid:
    """A feedback problem's grid: the plant-state points x₀ as lifted states (x₀, x₀), the box doubled."""
    n = problem.n_plant
    return Grid(spec=grid.spec, points=np.hstack([grid.points, grid.points]).reshape(-1, 2 * n),
                low=np.concatenate([grid.low, grid.low]), high=np.concatenate([grid.high, grid.high]))


def _grid(problem, problem_spec: ProblemSpec, settings: PrecomputeSettings) -> Grid:
    """The points to solve. For a feedback problem (:mod:`offline.models.feedback`) the
    grid, domain and distance scale are of the plant state x and are stored lifted."""
    from offline.models.feedback import FeedbackProblem

    plant = problem.plant if isinstance(problem, FeedbackProblem) else problem
    low = plant.domain_low if settings.low is None else np.asarray(settings.low, float)
    high = plant.domain_high if settings.high is None else np.asarray(settings.high, float)
    if settings.grid:
        grid = parse_grid(settings.grid, low, high, seed=settings.seed)
    else:  # resume: no new points, only what is queued
        lo, hi = np.asarray(low, float), np.asarray(high, float)
        grid = Grid(spec="", points=np.zeros((0, lo.size)), low=lo, high=hi)
    if grid.dim != plant.nominal.nx:
        raise SpecError(f"grid: points have {grid.dim} values, {problem_spec.system} has {plant.nominal.nx} states")
    return grid if plant is problem else _lift(problem, grid)


def _meta(problem, solver_spec, grid: Grid, state_scale=None) -> LibraryMeta:
    return LibraryMeta(
        system=problem.spec.system, variant=problem.spec.variant, solver=solver_spec.kind, horizon=problem.horizon,
        n_models=len(problem.models), state_names=problem.nominal.state_names, control_names=problem.control_names,
        disturbance_names=problem.disturbance_names, theta_names=problem.theta_names, domain_low=grid.low,
        domain_high=grid.high, grid_spec=grid.spec, code_version=_code_version(), nodes=problem.spec.nodes,
        intervals=problem.spec.intervals, u_lb=problem.spec.u_lb, u_ub=problem.spec.u_ub, state_scale=state_scale,
    )


def run_precompute(problem_spec: ProblemSpec, solver_spec, settings: PrecomputeSettings, *, progress: bool = True) -> PrecomputeReport:
    """Solve every not-yet-done point of ``settings.grid`` and store it in ``settings.db``.

    Re-running with the same arguments resumes; a different problem, solver or domain
    under the same name raises :class:`library_db.write.ConfigMismatch` listing the
    differing fields.
    """
    from offline.systems import build_problem

    t_start = time.perf_counter()
    problem = build_problem(problem_spec)
    if problem_spec.feedback is not None:
        problem_spec = problem.spec  # with the gain K the build used: the library config records it
    grid = _grid(problem, problem_spec, settings)
    scale = settings.state_scale
    if scale is not None and problem_spec.feedback is not None:  # given for x (n values): the same for x̄
        scale = list(scale) * 2
    if settings.point_cpu_budget_s is not None and settings.backend == "dask":
        raise SpecError("point_cpu_budget_s: only with backend 'local' (the budget's timer signal reaches a "
                        "process's main thread, and Dask runs tasks in worker threads)")
    engine = init_db(make_engine(settings.db))
    try:
        lib = open_library(
            engine, settings.name, _config(problem_spec, solver_spec), _meta(problem, solver_spec, grid, scale), grid.points,
            retry_failed=settings.retry_failed,
        )
        neighbours = Neighbours(grid.low, grid.high)
        if settings.warm_start:
            for rec in solved_trajectories(engine, lib.id):
                neighbours.add(solution_from_record(rec, solver_spec.kind))
        pending = list(lib.pending)
        report = PrecomputeReport(settings.name, lib.already_done + len(pending), lib.new_points, lib.already_done)
        # centre outwards, so a point's inner neighbours are usually solved before it
        pending.sort(key=lambda p: (float(np.linalg.norm(neighbours.z(p[1]))), p[0]))
        if settings.limit is not None:
            pending = pending[: settings.limit]
        if pending:
            _drive(engine, lib.id, problem, problem_spec, solver_spec, settings, pending, neighbours, report, progress)
        report.wall_time_s = time.perf_counter() - t_start
        return report
    finally:
        engine.dispose()


def _record_result(report: PrecomputeReport, res: TaskResult) -> None:
    """Add a result's counters and times to the report."""
    sol = res.solution
    if res.attempt == 1 and sol is not None:
        (report.iterations_warm if res.guess == "neighbour" else report.iterations_cold).append(sol.iterations)
        report.warm_started += res.guess == "neighbour"
    report.worker_cpu_s += res.cpu_time_s
    report.worker_wall_s += res.wall_time_s
    if sol is not None:
        report.solve_time_s += sol.solve_time_s


def _drive(engine, lib_id, problem, problem_spec, solver_spec, settings, pending, neighbours, report, progress):
    """Keep the backend's slots busy until every pending point is stored."""
    cfg = WorkerConfig(
        key=config_hash(_config(problem_spec, solver_spec)),
        problem_json=problem_spec.canonical_json(),
        solver=solver_spec.canonical(),
        sensitivity=settings.sensitivity,
    )
    t_nodes = problem.transcription.times(problem.horizon)
    writer = BatchWriter(engine, lib_id, settings)
    backend = make_backend(settings)
    capacity = backend.slots * settings.in_flight_per_worker
    inflight: dict = {}
    queue = list(pending)
    bar = _progress_bar(report.already_done + len(pending), report.already_done, progress)
    try:
        budget = settings.point_cpu_budget_s

        def submit(gi, x0, attempt, warm, guess, cpu_budget_s=budget):
            task = Task(gi, x0, attempt, warm, guess, cpu_budget_s)
            inflight[backend.submit(solve_task, cfg, task)] = task

        while queue or inflight:
            while queue and len(inflight) < capacity:
                gi, x0 = queue.pop(0)
                warm = neighbours.nearest(x0) if settings.warm_start else None
                submit(gi, x0, 1, warm, "neighbour" if warm is not None else "cold")
                writer.started(gi)
            for fut in backend.wait(list(inflight), timeout=0.25):
                task = inflight.pop(fut)
                gi, x0 = task.grid_index, task.x0
                try:
                    res = fut.result()
                except Exception as exc:  # the worker process itself died (segfault, OOM, killed)
                    res = lost_worker_result(task, exc)
                _record_result(report, res)
                sol = res.solution
                left = None if budget is None else budget - res.solve_cpu_s
                report.budget_spent += res.budget_spent
                if (sol is None or not sol.success) and res.attempt == 1 and not res.budget_spent and (left is None or left > 0):
                    report.retried += 1
                    if res.guess == "neighbour":
                        submit(gi, x0, 2, None, "cold", left)
                    else:
                        alt = neighbours.nearest(x0)
                        guess = alt if alt is not None else decay_guess(x0, t_nodes, problem)
                        submit(gi, x0, 2, guess, "neighbour" if alt is not None else "decay", left)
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


__all__ = ["run_precompute"]
