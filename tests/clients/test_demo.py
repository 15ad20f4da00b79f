"""`rtlib demo --smoke` end to end: real precompute, real server subprocess, closed loop, table, plots."""

from __future__ import annotations

import json

import typer
from typer.testing import CliRunner

from clients.cli.sim import demo, simulate


def _app():
    app = typer.Typer()
    app.command("demo")(demo)
    app.command("simulate")(simulate)
    return app


def test_demo_smoke_end_to_end_and_reuse(tmp_path):
    out = tmp_path / "demo"
    runner = CliRunner()
    res = runner.invoke(_app(), ["demo", "--smoke", "--out", str(out)])
    assert res.exit_code == 0, res.output + repr(res.exception)
    assert (out / "library.db").exists()
    for ctrl in ("lqr", "robust-rhc", "library-rhc"):
        assert ctrl in res.output
        rec = json.loads((out / "toy2d-sine-w" / f"{ctrl}.json").read_text())
        assert rec["metrics"]["steps"] == 30  # 0.3 s at 10 ms
    assert (out / "toy2d-sine-w_states.png").read_bytes()[:4] == b"\x89PNG"
    rows = json.loads((out / "summary.json").read_text())
    assert {r["controller"] for r in rows} == {"lqr", "robust-rhc", "library-rhc"}
    lib = [r for r in rows if r["controller"] == "library-rhc"]
    online = [r for r in rows if r["controller"] == "robust-rhc"]
    assert all(r["replans"] == 3 for r in lib + online)
    # Re-running reuses the library: nothing new is solved.
    res2 = runner.invoke(_app(), ["demo", "--smoke", "--out", str(out), "--controller", "lqr"])
    assert res2.exit_code == 0, res2.output
    assert "0 done, 0 failed" in res2.output and "9 were already done" in res2.output


def test_simulate_command_writes_a_record(tmp_path):
    res = CliRunner().invoke(_app(), ["simulate", "--scenario", "toy2d-nodist", "--controller", "lqr",
                                      "--duration", "0.5", "--out", str(tmp_path), "--no-plots"])
    assert res.exit_code == 0, res.output
    rec = json.loads((tmp_path / "toy2d-nodist" / "lqr.json").read_text())
    assert rec["controller"] == "lqr" and rec["metrics"]["steps"] == 50


def test_simulate_errors_name_the_field(tmp_path):
    r = CliRunner().invoke(_app(), ["simulate", "--scenario", "nope", "--controller", "lqr", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "scenario" in r.output
    r = CliRunner().invoke(_app(), ["simulate", "--scenario", "toy2d-nodist", "--controller", "library-rhc",
                                    "--out", str(tmp_path)])
    assert r.exit_code == 2 and "library server" in r.output
    r = CliRunner().invoke(_app(), ["simulate", "--scenario", "toy2d-nodist", "--controller", "lqr",
                                    "--x0", "a,b", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "x0" in r.output
