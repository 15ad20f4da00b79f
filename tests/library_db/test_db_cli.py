"""``rtlib inspect`` and ``rtlib export`` on a real SQLite and PostgreSQL library (no solver needed)."""

import csv
import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from clients.cli.inspect import export, inspect
from library_db.summary import coverage
from library_db.write import add_trajectories

from libdb_helpers import fake_rows, make_library

app = typer.Typer()
app.command("inspect")(inspect)
app.command("export")(export)
runner = CliRunner()


@pytest.fixture
def db(engine, tmp_path):
    make_library(engine)
    rows = fake_rows(5)
    rows[2] = dict(grid_index=2, x0=[0.0, 0.0], status="failed", message="Restoration_Failed (guess: cold)")
    add_trajectories(engine, "lib", rows)
    return str(engine.url.database) if engine.url.get_backend_name() == "sqlite" else engine.url.render_as_string(hide_password=False)


def test_inspect_text_and_json(db):
    res = runner.invoke(app, ["inspect", db])
    assert res.exit_code == 0, res.output
    assert "lib  system=toy2d/single  solver=nominal" in res.output
    assert "trajectories: certified 4, failed 1" in res.output
    assert "failed ×1: Restoration_Failed" in res.output
    assert "gap:" in res.output and "coverage: 4 points" in res.output
    res = runner.invoke(app, ["inspect", db, "--json"])
    (info,) = json.loads(res.output)
    assert info["trajectories"] == {"certified": 4, "failed": 1}
    assert info["cost"]["n"] == 4 and info["domain"]["low"] == [-1.5, -1.5]


def test_inspect_errors(db, tmp_path):
    res = runner.invoke(app, ["inspect", str(tmp_path / "missing.sqlite")])
    assert res.exit_code == 2 and "no such file" in res.output
    res = runner.invoke(app, ["inspect", db, "--name", "nope"])
    assert res.exit_code == 2 and "unknown library 'nope'" in res.output


def test_export_npz_json_csv(db, tmp_path, engine):
    from library_db import load_library

    data = load_library(engine, "lib")
    res = runner.invoke(app, ["export", db, "--name", "lib", "--out", str(tmp_path / "l.npz")])
    assert res.exit_code == 0, res.output
    z = np.load(tmp_path / "l.npz")
    np.testing.assert_array_equal(z["u"], data.u)
    np.testing.assert_array_equal(z["sensitivity"], data.sensitivity)
    assert json.loads(str(z["metadata"]))["state_names"] == ["x1", "x2"]

    res = runner.invoke(app, ["export", db, "--name", "lib", "--out", str(tmp_path / "l.json"), "--include-failed"])
    assert res.exit_code == 0 and "wrote 5 trajectories" in res.output
    doc = json.loads((tmp_path / "l.json").read_text())  # strict JSON: no NaN/Infinity tokens
    assert len(doc["trajectories"]) == 5 and doc["trajectories"][2]["u"] is None
    np.testing.assert_array_equal(np.array(doc["trajectories"][0]["u"]), data.u[0])

    res = runner.invoke(app, ["export", db, "--name", "lib", "--out", str(tmp_path / "l.csv")])
    rows = list(csv.DictReader((tmp_path / "l.csv").open()))
    assert len(rows) == 4 and float(rows[0]["x1"]) == data.x0[0, 0]

    res = runner.invoke(app, ["export", db, "--name", "lib", "--out", str(tmp_path / "l.xlsx")])
    assert res.exit_code == 2 and "not one of npz, json, csv" in res.output


def test_coverage_numbers():
    g = np.stack(np.meshgrid(np.linspace(-1, 1, 5), np.linspace(-1, 1, 5), indexing="ij"), -1).reshape(-1, 2)
    c = coverage(g, [-1, -1], [1, 1])
    assert c["cells_per_axis"] == 5 and c["filled_cells"] == 1.0
    assert 0.3 < c["covering_radius"] <= np.sqrt(2) * 0.25 + 1e-9  # half the diagonal of a 0.5 cell
    corner = coverage(np.full((25, 2), -1.0), [-1, -1], [1, 1])
    assert corner["filled_cells"] == 1 / 25 and corner["covering_radius"] > 2.5
