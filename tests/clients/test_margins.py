"""biped3 robustness margins: pushes on the true plant, the resumable sweep, the summaries."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clients.sim import margin_report as report
from clients.sim import margins as mg


@pytest.fixture(scope="module")
def plant():
    from clients.sim.robots import Biped3Plant

    return Biped3Plant()


def _pin_reference(x, theta_kg, p):
    """Δq̇ = M⁻¹ Jᵀ p from Pinocchio's own frame Jacobian and inverse mass matrix (a path
    independent of the plant's joint Jacobian and CRBA)."""
    import pinocchio as pin

    from offline.systems.biped3 import URDF, joint_maps

    model = pin.buildModelFromUrdf(str(URDF))
    jid = model.getJointId("hip_torso")  # the torso's joint
    Y = model.inertias[jid]
    model.inertias[jid] = pin.Inertia(Y.mass + theta_kg, Y.lever, Y.inertia)
    fid = model.addFrame(pin.Frame("torso_com", jid, 0, pin.SE3(np.eye(3), Y.lever), pin.FrameType.OP_FRAME))
    data = model.createData()
    T, _ = joint_maps()
    q = T @ x[:3]
    J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
    Minv = pin.computeMinverse(model, data, q)
    Minv = np.triu(Minv) + np.triu(Minv, 1).T
    return np.linalg.solve(T, Minv @ J.T @ p)


def test_push_jumps_velocity_by_minv_jt_p(plant):
    x = np.array([0.1, -0.2, 0.3, 0.5, -1.0, 0.2])
    p = np.array([40.0, 0.0, -15.0])
    x2 = plant.impulse(x, np.array([7.0]), "torso", p)
    assert np.array_equal(x2[:3], x[:3])
    np.testing.assert_allclose(x2[3:] - x[3:], _pin_reference(x, 7.0, p), rtol=1e-9, atol=1e-12)
    # a heavier torso moves less under the same push
    x3 = plant.impulse(x, np.array([-7.0]), "torso", p)
    assert not np.allclose(x3, x2)
    with pytest.raises(ValueError, match="pushes.link"):
        plant.impulse(x, np.zeros(1), "head", p)


def test_true_system_applies_a_push_once_inside_its_step():
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from clients.sim.runner import build_true_system

    ctx = Context()
    sc = get_scenario("biped3-s2").with_(disturbance={"kind": "none"})
    p = np.array([60.0, 0.0, 0.0])
    pushed = build_true_system(sc.with_(pushes=[{"t": 0.003, "impulse": p.tolist()}]), ctx)
    plain = build_true_system(sc, ctx)
    x0, u = np.zeros(6), np.array([5.0, -3.0, 1.0])
    y = pushed.reset(x0)
    y1, _ = pushed.step(0.0, y, u, 0.01)
    y2, _ = pushed.step(0.01, y1, u, 0.01)  # the push is not applied again
    # the same by hand: integrate to the push, jump, integrate on
    z = plain.reset(x0)
    za, _ = plain.step(0.0, z, u, 0.003)
    zb = plain.plant.impulse(za, np.zeros(1), "torso", p)
    zc, _ = plain.step(0.003, zb, u, 0.007)
    zd, _ = plain.step(0.01, zc, u, 0.01)
    np.testing.assert_allclose(y1, zc, rtol=0, atol=1e-12)
    np.testing.assert_allclose(y2, zd, rtol=0, atol=1e-12)
    assert np.linalg.norm(y1[3:] - plain.step(0.0, plain.reset(x0), u, 0.01)[0][3:]) > 0.1


def test_scenario_without_pushes_serialises_as_before():
    from clients.sim.catalog import get_scenario

    sc = get_scenario("biped3-s2")
    assert "pushes" not in sc.model_dump()
    pushed = sc.with_(pushes=[{"t": 1.0, "impulse": [1.0, 0.0, 0.0]}])
    assert type(pushed).from_json(pushed.to_json()) == pushed
    with pytest.raises(ValueError, match="impulse"):
        sc.with_(pushes=[{"t": 1.0, "impulse": [1.0, 0.0]}])


def test_runs_are_reproducible_and_differ_by_run():
    s = mg.MarginSettings(runs=2, seed=3)
    a, b = mg.run_scenario("push", 50.0, 0, s), mg.run_scenario("push", 50.0, 0, s)
    assert a == b
    c = mg.run_scenario("push", 50.0, 1, s)
    assert c.x0 != a.x0 and c.pushes[0].t != a.pushes[0].t
    # every level sees the same draws
    assert mg.run_scenario("push", 90.0, 0, s).pushes[0].t == a.pushes[0].t
    assert mg.run_scenario("cutoff", 4.0, 0, s).actuator.lowpass_hz == 4.0
    with pytest.raises(ValueError, match="axis"):
        mg.run_scenario("wind", 1.0, 0, s)
    with pytest.raises(ValueError, match="levels"):
        mg.run_scenario("mass_amplitude", 70.0, 0, s)


def test_tiny_lqr_sweep_survival_falls_with_level_and_resumes(tmp_path, monkeypatch):
    settings = mg.MarginSettings(runs=2, duration=0.8, push_window=(0.05, 0.15))
    plan = mg.SweepPlan(axes=["push"], controllers=["lqr"], settings=settings, levels={"push": [10.0, 400.0, 500.0]})
    out = tmp_path / "m.jsonl"
    rows = mg.sweep(plan, out, workers=1, progress=False)
    surv = report.survival(rows)
    assert surv[("push", "lqr", 10.0)]["fraction"] == 1.0
    assert surv[("push", "lqr", 400.0)]["fraction"] == 0.0
    # LQR fell at 400 N·s in every run, so 500 N·s is not run
    assert ("push", "lqr", 500.0) not in surv
    assert len(out.read_text().splitlines()) == 4
    assert report.margins(rows)[("push", "lqr")] == {"margin": 10.0, "fell": True, "levels_run": 2}

    # a re-run skips every done run; with one line gone, exactly that run is redone
    calls = []
    real = mg.run_one
    monkeypatch.setattr(mg, "run_one", lambda *a, **k: calls.append(a) or real(*a, **k))
    mg.sweep(plan, out, workers=1, progress=False)
    assert calls == []
    lines = out.read_text().splitlines()
    out.write_text("\n".join(lines[:-1]) + "\n")
    rows2 = mg.sweep(plan, out, workers=1, progress=False)
    assert len(calls) == 1
    assert sorted(r["key"] for r in rows2) == sorted(json.loads(line)["key"] for line in lines)


def _rows(axis, controller, fractions):
    rows = []
    for level, (ok, n) in fractions.items():
        rows += [{"axis": axis, "controller": controller, "level": level, "seed": 0, "run": i, "key": f"{level}{i}",
                  "survived": i < ok} for i in range(n)]
    return rows


def test_margin_is_the_last_level_before_survival_drops_below_90_percent():
    rows = (_rows("push", "a", {20.0: (10, 10), 40.0: (9, 10), 60.0: (5, 10), 80.0: (10, 10)})
            + _rows("push", "b", {20.0: (8, 10)})
            + _rows("cutoff", "a", {10.0: (10, 10), 6.0: (10, 10), 2.0: (0, 10)})
            + _rows("cutoff", "b", {10.0: (10, 10), 6.0: (10, 10)}))
    m = report.margins(rows)
    assert m[("push", "a")]["margin"] == 40.0 and m[("push", "a")]["fell"]
    assert m[("push", "b")]["margin"] is None
    assert m[("cutoff", "a")]["margin"] == 6.0  # a lower cutoff is the severer level
    assert m[("cutoff", "b")] == {"margin": 6.0, "fell": False, "levels_run": 2}
    assert "did not fall" in report.format_margins(rows)
    # Table 6.2: the cutoff column is shown where a and b differ (2 Hz: a fails, b not run)
    table = report.format_table_6_2(rows, {"push": 40.0})
    assert "S1 ours: push = 40" in table and "S4 ours: cutoff = 2" in table
    assert "| lqr | FAILS | not run |" in table


def test_plot_gives_a_controller_the_same_colour_in_every_panel(tmp_path, monkeypatch):
    import matplotlib.figure

    figs = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda self, *a, **k: figs.append(self))
    # b is the second controller on push but the first on cutoff, c only on cutoff
    rows = (_rows("push", "a", {20.0: (10, 10)}) + _rows("push", "b", {20.0: (5, 10)})
            + _rows("cutoff", "b", {10.0: (10, 10)}) + _rows("cutoff", "c", {10.0: (0, 10)}))
    report.plot_survival(rows, tmp_path / "m.png")
    colours = {}
    for ax in figs[0].axes:
        for line in ax.get_lines()[:-1]:  # the last line is the 90 % mark
            colours.setdefault(line.get_label(), set()).add(line.get_color())
    assert set(colours) == {"a", "b", "c"}
    assert all(len(v) == 1 for v in colours.values())
    assert len(set.union(*colours.values())) == 3


def test_cli_names_a_bad_axis_or_controller(tmp_path):
    from typer.testing import CliRunner

    from clients.cli.app import app

    out = str(tmp_path / "m.jsonl")
    res = CliRunner().invoke(app, ["margins", "--axis", "wind", "--out", out])
    assert res.exit_code == 2 and "axis: unknown axis 'wind'" in res.output
    res = CliRunner().invoke(app, ["margins", "--controller", "pid", "--axis", "push", "--out", out])
    assert res.exit_code == 2 and "unknown controller 'pid'" in res.output
    res = CliRunner().invoke(app, ["margins", "--controller", "library-rhc", "--axis", "push", "--out", out])
    assert res.exit_code == 2 and "needs a library server" in res.output
    res = CliRunner().invoke(app, ["margins", "--levels", "push=a,b", "--out", out])
    assert res.exit_code == 2 and "levels: push" in res.output
