"""The ``rtlib`` console script: every command, a quick ``--help``, import failures not hidden."""

import subprocess
import sys
import tomllib
from pathlib import Path

import typer

from clients.cli.app import app

ROOT = Path(__file__).resolve().parents[2]
COMMANDS = ["solve", "precompute", "grow", "inspect", "export", "serve", "simulate", "demo", "atlas-strategies", "margins",
            "cache"]


def test_the_console_script_is_the_app_with_every_command():
    script = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]["rtlib"]
    module, _, attr = script.partition(":")
    assert getattr(__import__(module, fromlist=[attr]), attr) is app
    assert list(typer.main.get_command(app).commands) == COMMANDS


def test_help_imports_no_solver_database_server_or_plotting_code():
    code = ("import sys\nfrom clients.cli.app import app\ntry:\n    app(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = ('casadi', 'pinocchio', 'sqlalchemy', 'fastapi', 'matplotlib', 'offline', 'library_db', 'server')\n"
            "print('loaded:', *sorted(m for m in heavy if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60, check=True)
    assert "simulate" in out.stdout
    assert out.stdout.strip().splitlines()[-1] == "loaded:"


def test_a_command_module_that_fails_to_import_stops_the_app():
    code = "import sys\nsys.modules['clients.cli.serve'] = None\nimport clients.cli.app"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "import of clients.cli.serve halted" in out.stderr


def test_simulate_help_names_every_controller():
    import re

    from clients.cli.sim import CONTROLLER_HELP
    from clients.sim.scenario import CONTROLLERS

    named = set(re.findall(r"[a-z][a-z0-9-]*[a-z0-9]", CONTROLLER_HELP.partition(":")[2]))
    assert named - {"toy2d", "biped3", "kr5", "atlas15"} == set(CONTROLLERS)
