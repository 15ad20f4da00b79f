"""``rtlib simulate`` and ``rtlib demo`` (typer functions; heavy imports inside the bodies)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

#: every name of clients.sim.scenario.CONTROLLERS (a test checks), without importing it here
CONTROLLER_HELP = (
    "Controller (repeatable): lqr, nominal-rhc, robust-rhc, robust-rhc-cold, mm-theta-rhc, mm-filter-rhc, "
    "mm-filter-nominal-rhc, feedback-rhc, feedback-nominal-rhc, feedback-mm-filter-rhc, library-rhc, library-rhc-step, "
    "library-rhc-lqr, library-rhc-solve, library-rhc-track, warm-rhc, value-function (toy2d, biped3), osc (kr5), atlas-pd, atlas-lqr, "
    "atlas-lqr-sole, atlas-nominal-rhc, atlas-nominal-rhc-sole, atlas-library-rhc, atlas-library-rhc-sole (atlas15)."
)


def simulate(
    scenario: Annotated[str, typer.Option(help="Scenario name or name@vN (e.g. toy2d-sine-w).")],
    controller: Annotated[
        list[str], typer.Option(help=CONTROLLER_HELP)
    ],
    out: Annotated[Path, typer.Option(help="Output directory for JSON records, PNG plots and worst-case solves.")] = Path("sim-out"),
    server: Annotated[Optional[str], typer.Option(help="Library server URL, e.g. http://127.0.0.1:8000.")] = None,
    library: Annotated[Optional[str], typer.Option(help="Library name on the server.")] = None,
    duration: Annotated[Optional[float], typer.Option(help="Override the scenario's simulated time [s].")] = None,
    x0: Annotated[Optional[str], typer.Option(help="Override the initial state, comma separated (use --x0=-1,1).")] = None,
    push: Annotated[Optional[str], typer.Option(help="Replace the scenario's pushes by one forward impulse P N·s at t s "
                                                     "on the pushed link, as P@t (e.g. 40@0.5).")] = None,
    match: Annotated[bool, typer.Option("--match/--no-match", help="Online controllers solve the library's problem.")] = True,
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Write PNG plots.")] = True,
) -> None:
    """Run one scenario in closed loop with one or more controllers."""
    from clients.client import LibraryClient, LibraryClientError
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from clients.sim.experiment import Row, format_table, match_library, run_controllers, save_summary

    try:
        sc = get_scenario(scenario)
        changes = {}
        if duration is not None:
            changes["duration"] = duration
        if x0 is not None:
            try:
                changes["x0"] = [float(v) for v in x0.split(",")]
            except ValueError:
                raise ValueError(f"x0: expected comma-separated numbers, got {x0!r}") from None
        if push is not None:
            try:
                P, t_p = (float(v) for v in push.split("@"))
            except ValueError:
                raise ValueError(f"push: expected P@t (impulse N·s, time s), got {push!r}") from None
            link = sc.pushes[0].link if sc.pushes else "torso"
            changes["pushes"] = [{"t": t_p, "impulse": [P, 0.0, 0.0], "link": link}]
        sc = sc.with_(**changes) if changes else sc
        if (server is None) != (library is None):
            raise ValueError("server/library: give both --server and --library, or neither")
        client = LibraryClient(server) if server else None
        ctx = Context(client=client, library=library, worst_case_dir=out / "worst_case")
        if client is not None and match:
            sc = match_library(sc, client.library(library))
        recs = run_controllers(sc, controller, ctx, out_dir=out, plots=plots, echo=typer.echo)
    except (ValueError, LibraryClientError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from None
    rows = [Row.of(r) for r in recs]
    typer.echo(format_table(rows))
    save_summary(rows, out / f"{sc.name}_summary.json")
    if client is not None:
        client.close()


def demo(
    out: Annotated[Path, typer.Option(help="Directory for the library, records and plots.")] = Path("demo"),
    smoke: Annotated[bool, typer.Option("--smoke", help="Tiny grid and a short simulation (for tests).")] = False,
    duration: Annotated[Optional[float], typer.Option(help="Override the simulated time per run [s].")] = None,
    controller: Annotated[Optional[list[str]], typer.Option(help="Controllers to run (repeatable).")] = None,
    workers: Annotated[Optional[int], typer.Option(help="Precompute worker processes.")] = None,
) -> None:
    """Build a toy2d library, serve it, and compare LQR, online robust RHC and library RHC."""
    from clients.sim.demo import run_demo

    try:
        run_demo(out=out, smoke=smoke, duration=duration, controllers=controller, workers=workers, echo=typer.echo)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from None
