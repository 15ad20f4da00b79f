"""The atlas15 robust push-bound sweep without a solve: its problem (the bound, γ below the
push gain, the stand's LQR under the feedforward), the worst-push figures and the command on
a solution already on disk (the command then runs no exchange)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clients.sim import atlas_robust_sweep as RS
from offline.systems import atlas15
from tests.clients.test_atlas_strategies import _dq, _motion


@pytest.fixture(scope="module")
def problem():
    return RS.robust_problem(RS.RobustSweepSettings(), 80.0)


def test_the_default_gamma_lies_below_the_push_gain_under_the_sweeps_lqr(problem):
    """Above the gain the worst push stays inside any bound and the sweep would return one plan."""
    s = RS.RobustSweepSettings()
    Q, R = np.asarray(problem.spec.Q), np.asarray(problem.spec.R)
    assert problem.gamma == s.gamma
    assert s.gamma < atlas15.push_gain(s.horizon, Q, R, r_scale=s.r_scale)
    lo, hi = problem.bounds("w")
    np.testing.assert_allclose(lo, [0.0, -20.0])
    np.testing.assert_allclose(hi, [80.0, 20.0])
    np.testing.assert_allclose(problem.K, atlas15.stand_gain(Q, s.r_scale * R))
    np.testing.assert_allclose(problem.x_op, atlas15.stand_state())


def test_grids_follow_the_horizon():
    """10 ms scenario pieces, eight fine pieces each (at least the exchange's 150), each
    fine piece 20 RK4 steps: 62.5 µs on 0.5 s."""
    assert RS.grids(RS.RobustSweepSettings()) == (50, 400)
    assert RS.grids(RS.RobustSweepSettings(horizon=1.0)) == (100, 800)
    assert RS.grids(RS.RobustSweepSettings(horizon=0.05)) == (5, 150)
    assert RS.grids(RS.RobustSweepSettings(scenario_intervals=25, fine=300)) == (25, 300)


def test_worst_push_reads_the_share_at_the_bound_and_the_impulse(problem):
    sol = _motion(_dq(back_bky=0.1), n=5, T=0.5)
    sol.w[:, 0] = [80.0, 80.0, 80.0, 40.0, 0.0]
    sol.theta[:] = 10.0
    p = RS.worst_push(problem, sol)
    assert p["share_at_bound"] == pytest.approx(0.6)
    assert p["impulse_x_Ns"] == pytest.approx(np.trapezoid(sol.w[:, 0], sol.t))
    assert p["mean_push_x_N"] == pytest.approx(56.0) and p["theta_kg"] == 10.0


def test_the_command_writes_pictures_and_the_table_for_a_solved_bound(tmp_path):
    from typer.testing import CliRunner

    from clients.cli.app import app
    from clients.sim.atlas_strategies import _save

    out = tmp_path / "robust"
    (out / "solutions").mkdir(parents=True)
    short = 0.05
    sol = _motion(_dq(back_bky=0.3), n=5, T=short)
    sol.w[:, 0] = 50.0
    _save(out / "solutions" / "W50.npz", sol)
    (out / "summary.json").write_text(json.dumps({"rows": [{"w_bound_N": 50.0, "status": "not_certified",
                                                             "rounds": 2, "cpu_s": 10.0}]}))
    res = CliRunner().invoke(app, ["atlas-strategies", "--out", str(out), "--robust-bounds", "50", "--horizon",
                                   str(short), "--nodes", "4", "--intervals", "2"])
    assert res.exit_code == 0, res.output
    for name in ("W50_hip.png", "W50_hip.gif", "com_and_torso.png", "table.md", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    row = json.loads((out / "summary.json").read_text())["rows"][0]
    assert row["resumed"] and row["metrics"]["strategy"] == "hip" and row["push"]["share_at_bound"] == 1.0
    line = [r for r in (out / "table.md").read_text().splitlines() if r.startswith("| 50 |")]
    assert len(line) == 1 and "| hip |" in line[0] and "50 (100%)" in line[0] and "0.08 / 0.4" in line[0]


@pytest.mark.parametrize("bounds", ["0,50", "50,x"])
def test_the_command_names_a_bad_bound_list(bounds):
    from typer.testing import CliRunner

    from clients.cli.app import app

    res = CliRunner().invoke(app, ["atlas-strategies", "--out", "unused", "--robust-bounds", bounds])
    assert res.exit_code == 2 and "--robust-bounds" in res.output
