"""``rtlib precompute``: build or resume a trajectory library from a TOML file and/or flags.

The run file (TOML; every key optional, flags win over it) is described, read and merged
with the flags by :mod:`offline.precompute.runfile`. Heavy
imports (CasADi, dask) happen inside the command so ``rtlib --help`` stays quick.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer


def parse_floats(text: str | None, field: str) -> list[float] | None:
    """Comma-separated numbers of a command-line option, or None when it is not given."""
    if text is None:
        return None
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise typer.BadParameter(f"{field}: expected comma-separated numbers, got {text!r}") from None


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
    point_cpu_budget: Annotated[Optional[float], typer.Option(help="CPU seconds per point (its attempts together); "
                                                              "a point still unsolved is stored as failed.")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show the progress bar.")] = True,
) -> None:
    """Solve a grid of initial states in parallel and store the trajectories (resumable)."""
    from library_db.write import ConfigMismatch
    from offline.precompute.runfile import precompute_from_options
    from offline.problem import SpecError

    flags = dict(
        name=name, db=db, grid=grid, workers=workers, backend=backend, scheduler=scheduler, low=parse_floats(low, "low"),
        high=parse_floats(high, "high"), warm_start=warm_start, sensitivity=sensitivity, retry_failed=retry_failed,
        batch_size=batch_size, limit=limit, point_cpu_budget_s=point_cpu_budget,
    )
    problem_flags = {"system": system, "variant": variant, "nodes": nodes, "horizon": horizon}
    try:
        report = precompute_from_options(config, flags, problem_flags, solver, resume=resume, progress=progress)
    except (SpecError, ConfigMismatch) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from None
    typer.echo(report.summary())
    sys.stdout.flush()
