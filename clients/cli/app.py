"""The ``rtlib`` command line: one typer app, one subcommand per job.

clients is the top layer, so this is where the commands of every package meet: solve
(:mod:`clients.cli.solve`), precompute (:mod:`clients.cli.precompute`), grow (:mod:`clients.cli.grow`), inspect and
export (:mod:`clients.cli.inspect`), serve (:mod:`clients.cli.serve`), simulate and demo
(:mod:`clients.cli.sim`), and the build cache (:mod:`clients.cli.cache`). The command modules import only typer at the top; CasADi,
SQLAlchemy, FastAPI and matplotlib are imported inside the command bodies, so
``rtlib --help`` stays quick.
"""

from __future__ import annotations

import typer

from clients.cli import atlas, cache, grow, inspect, margins, precompute, serve, sim, solve
from clients.threads import default_blas_threads

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="rtlib: robust trajectory libraries for receding-horizon control.")


@app.callback()
def _before_any_command() -> None:
    # runs before every subcommand, so before any solver is imported
    default_blas_threads()


app.command("solve")(solve.solve)
app.command("precompute")(precompute.precompute)
app.command("grow")(grow.grow)
app.command("inspect")(inspect.inspect)
app.command("export")(inspect.export)
app.command("serve")(serve.serve)
app.command("simulate")(sim.simulate)
app.command("demo")(sim.demo)
app.command("atlas-strategies")(atlas.atlas_strategies)
app.command("margins")(margins.margins)
app.add_typer(cache.app, name="cache")

if __name__ == "__main__":
    app()
