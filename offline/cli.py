"""The ``rtlib`` command line (typer): one entry point, one subcommand per job.

Each package keeps its own commands in a ``cli`` module with light imports; heavy
imports (CasADi, FastAPI) happen inside the command bodies so ``rtlib --help`` is quick.
"""

from __future__ import annotations

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help="rtlib: robust trajectory libraries for receding-horizon control.")


def _register() -> None:
    from offline import cli_solve

    app.command("solve")(cli_solve.solve)
    for module, names in (
        ("offline.cli_precompute", ("precompute",)),
        ("library_db.cli", ("inspect", "export")),
        ("server.cli", ("serve",)),
        ("clients.cli", ("simulate", "demo")),
    ):
        try:
            mod = __import__(module, fromlist=["*"])
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        for name in names:
            fn = getattr(mod, name, None)
            if fn is not None:
                app.command(name)(fn)


_register()

if __name__ == "__main__":
    app()
