"""``rtlib grow``: grow a library from closed-loop rollouts of a scenario family (resumable).

Round 0 seeds the library from rollouts with a cheap controller; later rounds run the
library's own RHC and add the states whose query was out of domain or whose served plan
was poor against a fresh solve (:mod:`clients.grow`). Re-running the same command
resumes: finished rounds are read back, a killed round re-solves only its unfinished points.
"""

from __future__ import annotations

import json
from typing import Annotated, Optional

import typer

from clients.cli.precompute import parse_floats


def _object(text: str, field: str) -> dict:
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise typer.BadParameter(f"{field}: expected a JSON object, got {text!r} ({exc})") from None
    if not isinstance(value, dict):
        raise typer.BadParameter(f"{field}: expected a JSON object, got {text!r}")
    return value


def library_solver(family, solver: str | None, options: dict):
    """The library's solver spec: ``solver`` with ``options``; without ``solver``, nominal, or
    with ``family.robust`` the first scenario's online robust solver and options
    (``controllers.solver_options`` then ``robust_options``) with ``options`` on top."""
    from clients.sim.catalog import get_scenario
    from offline.solvers import make_solver

    if solver is None and family.robust:
        cs = get_scenario(family.scenario_names()[0]).controllers
        return make_solver(cs.robust_solver, **{**cs.solver_options, **cs.robust_options, **options})
    return make_solver(solver or "nominal", **options)


def grow(
    scenario: Annotated[str, typer.Option(help="Base scenario(s) of the family, comma separated, e.g. toy2d-nodist "
                                               "or biped3-s1,biped3-s2.")],
    db: Annotated[str, typer.Option(help="SQLite file or SQLAlchemy URL.")],
    name: Annotated[str, typer.Option(help="Library name.")],
    solver: Annotated[Optional[str], typer.Option(help="Library solver: nominal, mcp or exchange (default: nominal; "
                                                       "with --robust the scenario's online robust solver).")] = None,
    solver_options: Annotated[str, typer.Option("--solver-options", help='Solver options as JSON, e.g. \'{"certify": true}\'.')] = "{}",
    problem: Annotated[str, typer.Option(help="ProblemSpec overrides on top of the scenario's controller problem (JSON).")] = "{}",
    rounds: Annotated[int, typer.Option(help="Round budget.")] = 4,
    rollouts: Annotated[int, typer.Option(help="Rollouts per round.")] = 8,
    duration: Annotated[Optional[float], typer.Option(help="Seconds per rollout (default: the scenario's).")] = None,
    x0_spread: Annotated[float, typer.Option(help="Initial states in centre ± spread·half-width of the domain.")] = 1.0,
    push: Annotated[float, typer.Option(help="Push size of round 1 (0: none).")] = 0.0,
    push_growth: Annotated[float, typer.Option(help="Push size factor per round.")] = 1.5,
    sine_amplitude: Annotated[float, typer.Option(help="Largest sinusoidal disturbance amplitude (0: none).")] = 0.0,
    mass_offset: Annotated[float, typer.Option(help="True θ offset range ± (0: nominal).")] = 0.0,
    seed_controller: Annotated[str, typer.Option(help="Round-0 controller: lqr or nominal-rhc.")] = "lqr",
    method: Annotated[Optional[str], typer.Option(help="Library RHC blend: nearest, idw or tangent.")] = None,
    robust: Annotated[bool, typer.Option("--robust/--no-robust", help="Solve the scenario's online robust RHC "
                                         "problem (and, without --solver, its robust solver and options).")] = False,
    around_scenario: Annotated[bool, typer.Option("--around-scenario/--no-around-scenario", help="Perturb the "
                                                  "scenarios (their own w, θ and x0 stay; the first rollout of each "
                                                  "is the scenario itself) instead of replacing their signals.")] = False,
    pick: Annotated[str, typer.Option(help="Which candidates a round keeps under --max-points: first or farthest.")] = "first",
    worst_case_dir: Annotated[Optional[str], typer.Option(help="Stored worst-case signals of the scenarios "
                                                          "(e.g. docs/results/worst_case); default: solved in memory.")] = None,
    min_distance: Annotated[float, typer.Option(help="Smallest scaled distance of a new point to a stored one.")] = 0.25,
    max_points: Annotated[int, typer.Option(help="New points per round at most.")] = 64,
    quality_sample: Annotated[int, typer.Option(help="Served plans checked per round against a fresh solve.")] = 4,
    quality_ratio: Annotated[float, typer.Option(help="Worst-case ratio above which a served plan is poor.")] = 1.05,
    low: Annotated[Optional[str], typer.Option(help="Domain lower corner, comma separated (use --low=-1,-1).")] = None,
    high: Annotated[Optional[str], typer.Option(help="Domain upper corner, comma separated.")] = None,
    state_scale: Annotated[Optional[str], typer.Option(help="Distance scale per state, comma separated (default: domain half-widths).")] = None,
    workers: Annotated[int, typer.Option(help="Worker processes.")] = 1,
    seed: Annotated[int, typer.Option(help="Seed of the scenario family.")] = 0,
    directory: Annotated[Optional[str], typer.Option(help="Where rounds are kept (default: next to the SQLite file).")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show progress bars.")] = True,
    sensitivity: Annotated[bool, typer.Option("--sensitivity/--no-sensitivity", help="Store the points' KKT "
                                              "sensitivities (needed by tangent; without: idw and nearest).")] = True,
) -> None:
    """Grow a library where closed-loop rollouts go: seed, then rounds of library RHC (resumable)."""
    from pydantic import ValidationError

    from clients.grow import FamilySettings, grow as run_grow
    from library_db.write import ConfigMismatch
    from offline.precompute.grow import GrowSettings
    from offline.problem import SpecError

    try:
        family = FamilySettings(scenario=scenario, rollouts=rollouts, duration=duration, x0_spread=x0_spread, push=push,
                                push_growth=push_growth, sine_amplitude=sine_amplitude, mass_offset=mass_offset,
                                seed_controller=seed_controller, method=method, robust=robust,
                                around_scenario=around_scenario)
        settings = GrowSettings(name=name, db=db, directory=directory, rounds=rounds, low=parse_floats(low, "low"),
                                high=parse_floats(high, "high"), state_scale=parse_floats(state_scale, "state_scale"),
                                min_distance=min_distance, max_points=max_points, quality_sample=quality_sample,
                                quality_ratio=quality_ratio, workers=workers, seed=seed, pick=pick,
                                sensitivity=sensitivity)
        spec = library_solver(family, solver, _object(solver_options, "solver_options"))
        run_grow(family, settings, _object(problem, "problem"), spec, progress=progress, echo=typer.echo,
                 worst_case_dir=worst_case_dir)
    except (SpecError, ConfigMismatch, KeyError, ValueError, ValidationError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from None
