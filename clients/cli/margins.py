"""``rtlib margins``: biped3 robustness margins per controller (typer function; heavy imports inside)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer


def _levels(specs: list[str]) -> dict[str, list[float]]:
    """``axis=v1,v2,…`` options into a dict (the axis names are checked by the sweep)."""
    out: dict[str, list[float]] = {}
    for spec in specs:
        axis, sep, values = spec.partition("=")
        if not sep or not values:
            raise ValueError(f"levels: expected axis=v1,v2,..., got {spec!r}")
        try:
            out[axis.strip()] = [float(v) for v in values.split(",")]
        except ValueError:
            raise ValueError(f"levels: {axis}: expected comma-separated numbers, got {values!r}") from None
    return out


def margins(
    controller: Annotated[list[str], typer.Option(help="Controller (repeatable): lqr, value-function, nominal-rhc, "
                                                       "robust-rhc, mm-filter-rhc, library-rhc (with --server/--library), …")]
    = ["lqr", "value-function", "nominal-rhc"],  # noqa: B006 - typer needs a list default
    axis: Annotated[Optional[list[str]], typer.Option(help="Axis (repeatable): disturbance, push, mass_amplitude, "
                                                            "mass_rate, cutoff, delay; default all.")] = None,
    levels: Annotated[Optional[list[str]], typer.Option(help="Levels of one axis, mildest first (repeatable), e.g. "
                                                              "--levels push=20,60,100.")] = None,
    max_levels: Annotated[Optional[int], typer.Option("--max-levels", help="Run only the first N (mildest) levels of each axis.")] = None,
    runs: Annotated[int, typer.Option(help="Randomised runs per level and controller.")] = 20,
    seed: Annotated[int, typer.Option(help="Seed of the runs' draws (offsets, phases, push times).")] = 0,
    workers: Annotated[int, typer.Option(help="Worker processes (each single-threaded BLAS).")] = 2,
    out: Annotated[Path, typer.Option(help="Results file (JSON lines, resumable: done runs are skipped).")]
    = Path("margins-out/margins.jsonl"),
    plot: Annotated[Optional[Path], typer.Option(help="PNG of survival against level (default: next to --out).")] = None,
    budget: Annotated[Optional[float], typer.Option(help="Wall-clock seconds per run; a capped run is 'unfinished'.")] = None,
    rate_amplitude: Annotated[float, typer.Option(help="Torso-mass amplitude [kg] on the mass_rate axis.")] = 30.0,
    table_level: Annotated[Optional[list[str]], typer.Option(help="Level of an axis in the Table 6.2 comparison "
                                                                   "(repeatable), e.g. --table-level cutoff=4.")] = None,
    keep_running: Annotated[bool, typer.Option("--keep-running/--stop-when-fallen",
                                               help="Run a controller's severer levels after it survived no run.")] = False,
    server: Annotated[Optional[str], typer.Option(help="Library server URL (library-rhc).")] = None,
    library: Annotated[Optional[str], typer.Option(help="Library name on the server (library-rhc).")] = None,
    worst_case_dir: Annotated[Path, typer.Option(help="Stored open-loop worst cases of S3/S4 (read, or written once).")]
    = Path("docs/results/worst_case"),
    report_only: Annotated[bool, typer.Option("--report-only", help="Print the tables of --out without running.")] = False,
) -> None:
    """Sweep biped3's perturbations until every controller falls; survival per level, margins, Table 6.2."""
    from clients.sim import margin_report as report
    from clients.sim import margins as mg

    try:
        if (server is None) != (library is None):
            raise ValueError("server/library: give both --server and --library, or neither")
        if workers < 1:
            raise ValueError(f"workers: must be >= 1, got {workers}")
        if max_levels is not None and max_levels < 1:
            raise ValueError(f"max-levels: must be >= 1, got {max_levels}")
        axes = list(axis) if axis else list(mg.AXES)
        lv = _levels(levels or [])
        for a in lv:
            mg.check_axis(a)
        if max_levels is not None:
            lv = {a: (lv.get(a) or list(mg.AXES[a].levels))[:max_levels] for a in axes}
        chosen = {a: v[0] for a, v in _levels(table_level or []).items()}
        settings = mg.MarginSettings(runs=runs, seed=seed, wall_budget_s=budget, rate_amplitude=rate_amplitude)
        plan = mg.SweepPlan(axes=axes, controllers=list(controller), settings=settings, levels=lv,
                            stop_when_fallen=not keep_running)
        if report_only:
            rows = mg.load_results(out)
        else:
            rows = mg.sweep(plan, out, workers=workers, server=server, library=library,
                            worst_case_dir=worst_case_dir, echo=typer.echo)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from None
    rows = [r for r in rows if r["seed"] == seed]
    if not rows:
        typer.echo(f"no results for seed {seed} in {out}")
        return
    typer.echo("\nSurvival fraction (survived/finished runs) per controller and level:\n")
    typer.echo(report.format_survival_table(rows))
    typer.echo(f"Margins (most severe level with ≥ {settings.survive_fraction:.0%} survival at it and every milder level):\n")
    typer.echo(report.format_margins(rows, settings.survive_fraction))
    typer.echo("\nTable 6.2 side by side:\n")
    typer.echo(report.format_table_6_2(rows, chosen, settings.survive_fraction))
    path = report.plot_survival(rows, plot or out.with_suffix(".png"), settings.survive_fraction)
    typer.echo(f"\nplot: {path}")
