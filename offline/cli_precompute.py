"""``rtlib precompute``: build or resume a trajectory library from a TOML file and/or flags.

A run file (every key optional; flags win over the file)::

    name = "toy2d-demo"
    db = "lib.sqlite"
    grid = "tensor:11"
    workers = 2
    backend = "local"          # or "dask" (+ scheduler = "tcp://host:8786")
    # low = [-1.5, -1.5]       # domain override
    # high = [1.5, 1.5]

    [problem]                  # system + variant + any ProblemSpec field override
    system = "toy2d"
    variant = "single"
    nodes = 20

    [solver]                   # name + any option of that solver
    name = "exchange"
    max_iter = 200

Heavy imports (CasADi, dask) happen inside the command so ``rtlib --help`` stays quick.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

_RUN_KEYS = {
    "name", "db", "grid", "low", "high", "seed", "workers", "backend", "scheduler", "warm_start", "sensitivity",
    "retry_failed", "batch_size", "commit_interval_s", "in_flight_per_worker", "limit",
}


def _floats(text: str | None, field: str) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise typer.BadParameter(f"{field}: expected comma-separated numbers, got {text!r}") from None


def load_run_file(path: Path) -> dict:
    """Read a run TOML; unknown top-level keys are refused by name."""
    import tomllib

    from offline.problem import SpecError

    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SpecError(f"config: file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"config: {path}: {exc}") from None
    unknown = set(data) - _RUN_KEYS - {"problem", "solver"}
    if unknown:
        raise SpecError(f"config: unknown key {sorted(unknown)[0]!r} in {path}; allowed: problem, solver, {', '.join(sorted(_RUN_KEYS))}")
    return data


def resolve(run: dict, flags: dict, problem_flags: dict, solver_flag: str | None, resume: bool):
    """Merge file and flags into (ProblemSpec, solver spec, PrecomputeSettings)."""
    from library_db.engine import make_engine
    from library_db.migrate import init_db
    from library_db.read import NotFound, load_library
    from offline.precompute import PrecomputeSettings
    from offline.problem import ProblemSpec, SpecError
    from offline.solvers import make_solver, solver_from_dict
    from offline.systems import get_system

    settings = {k: v for k, v in run.items() if k in _RUN_KEYS}
    settings.update({k: v for k, v in flags.items() if v is not None})
    problem = dict(run.get("problem", {}))
    problem.update({k: v for k, v in problem_flags.items() if v is not None})
    solver = dict(run.get("solver", {}))
    if solver_flag:
        if solver.get("name", solver_flag) != solver_flag:
            solver = {}  # options of another solver do not carry over
        solver["name"] = solver_flag
    for need in ("name", "db"):
        if not settings.get(need):
            raise SpecError(f"{need}: missing; give --{need} or put {need} = … in the run file")

    stored = None
    if resume or "system" not in problem or "name" not in solver:
        engine = init_db(make_engine(settings["db"]))
        try:
            stored = load_library(engine, settings["name"])
        except NotFound:
            if resume:
                raise SpecError(f"name: --resume given but library {settings['name']!r} is not in {settings['db']}") from None
        finally:
            engine.dispose()
    if stored is not None and "system" not in problem and "name" not in solver:
        spec = ProblemSpec.model_validate(stored.config["problem"])
        solver_spec = solver_from_dict(stored.config["solver"])
        settings.setdefault("low", stored.domain_low.tolist())
        settings.setdefault("high", stored.domain_high.tolist())
    else:
        if "system" not in problem:
            raise SpecError("system: missing; give --system or [problem] system = … in the run file")
        if "name" not in solver:
            raise SpecError("solver: missing; give --solver (nominal, mcp, exchange) or [solver] name = …")
        system = get_system(problem.pop("system"))
        variant = problem.pop("variant", "single")
        spec = system.spec(variant, **problem)
        solver_spec = make_solver(solver.pop("name"), **solver)
    if not settings.get("grid"):
        if stored is None:
            raise SpecError("grid: missing; give --grid (e.g. tensor:11, sobol:256, points:x0.csv)")
        settings["grid"] = None
    try:
        return spec, solver_spec, PrecomputeSettings(**settings)
    except Exception as exc:  # pydantic ValidationError → SpecError naming the field
        from pydantic import ValidationError

        if isinstance(exc, ValidationError):
            err = exc.errors()[0]
            raise SpecError(f"{'.'.join(map(str, err['loc']))}: {err['msg']}") from None
        raise


def precompute(
    system: Annotated[Optional[str], typer.Option(help="Registered system, e.g. toy2d.")] = None,
    variant: Annotated[Optional[str], typer.Option(help="System variant (single, mm_theta, …).")] = None,
    solver: Annotated[Optional[str], typer.Option(help="nominal, mcp or exchange.")] = None,
    grid: Annotated[Optional[str], typer.Option(help="tensor:11, tensor:11x7, sobol:256, halton:256, points:FILE.csv|.npy")] = None,
    db: Annotated[Optional[str], typer.Option(help="SQLite file or SQLAlchemy URL.")] = None,
    name: Annotated[Optional[str], typer.Option(help="Library name.")] = None,
    workers: Annotated[Optional[int], typer.Option(help="Worker processes.")] = None,
    backend: Annotated[Optional[str], typer.Option(help="local (process pool) or dask.")] = None,
    scheduler: Annotated[Optional[str], typer.Option(help="Dask scheduler address, tcp://host:port.")] = None,
    config: Annotated[Optional[Path], typer.Option(help="Run file (TOML): problem, solver, grid, …")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue an existing library (its stored config if none given).")] = False,
    nodes: Annotated[Optional[int], typer.Option(help="LGL nodes (problem override).")] = None,
    horizon: Annotated[Optional[float], typer.Option(help="Horizon in seconds (problem override).")] = None,
    low: Annotated[Optional[str], typer.Option(help="Domain lower corner, comma separated (use --low=-1,-1).")] = None,
    high: Annotated[Optional[str], typer.Option(help="Domain upper corner, comma separated.")] = None,
    warm_start: Annotated[Optional[bool], typer.Option("--warm-start/--no-warm-start", help="Warm start from the nearest solved point.")] = None,
    sensitivity: Annotated[Optional[bool], typer.Option("--sensitivity/--no-sensitivity", help="Store ∂u/∂x₀.")] = None,
    retry_failed: Annotated[Optional[bool], typer.Option("--retry-failed", help="Queue failed points again.")] = None,
    batch_size: Annotated[Optional[int], typer.Option(help="Points per database commit.")] = None,
    limit: Annotated[Optional[int], typer.Option(help="Stop after this many points.")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show the progress bar.")] = True,
) -> None:
    """Solve a grid of initial states in parallel and store the trajectories (resumable)."""
    from library_db.write import ConfigMismatch
    from offline.precompute import run_precompute
    from offline.problem import SpecError

    try:
        run = load_run_file(config) if config else {}
        flags = dict(
            name=name, db=db, grid=grid, workers=workers, backend=backend, scheduler=scheduler, low=_floats(low, "low"),
            high=_floats(high, "high"), warm_start=warm_start, sensitivity=sensitivity, retry_failed=retry_failed,
            batch_size=batch_size, limit=limit,
        )
        spec, solver_spec, settings = resolve(run, flags, {"system": system, "variant": variant, "nodes": nodes, "horizon": horizon}, solver, resume)
        report = run_precompute(spec, solver_spec, settings, progress=progress)
    except (SpecError, ConfigMismatch) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from None
    typer.echo(report.summary())
    sys.stdout.flush()
