"""The atlas15 strategy sweep without a solve: the push impulse's initial state, the strategy
labels, the stick-figure kinematics, the metrics of known motions and the command on a
solution already on disk (the command then builds no NLP)."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from clients.sim import atlas_strategies as A
from offline.systems import atlas15


def test_impulse_keeps_the_swing_foot_still_and_moves_the_com_forward():
    contact = atlas15.swing_contact({"stance_support": 0.0})
    x10, x20 = A.impulse_state(10.0), A.impulse_state(20.0)
    n = atlas15.N
    assert np.allclose(x10[:n], atlas15.stand_state()[:n])
    J = np.asarray(contact.numeric.jac(x10[:n]))
    assert np.max(np.abs(J @ x10[n:])) < 1e-9  # the ground's impulse holds the corners
    v10 = np.asarray(atlas15.com_function()(x10, 0.0)[1]).ravel()
    v20 = np.asarray(atlas15.com_function()(x20, 0.0)[1]).ravel()
    assert v10[0] > 0 and np.allclose(v20, 2 * v10, rtol=1e-9)  # linear in the impulse
    # the held foot takes part of the impulse: the CoM gains less than P / (moving mass)
    model = atlas15.dynamics().model
    mass = sum(model.inertias[i].mass for i in range(1, model.njoints))
    assert v10[0] < 10.0 / mass * 1.5


def test_labels_follow_the_thresholds():
    base = {"step_length_m": 0.0, "foot_lift_m": 0.0, "torso_pitch_rad": 0.0}
    assert A.label(base) == "ankle"
    assert A.label({**base, "torso_pitch_rad": -0.3}) == "hip"
    assert A.label({**base, "torso_pitch_rad": 0.3, "step_length_m": 0.1, "foot_lift_m": 0.02}) == "step"
    # a foot that travels without leaving the ground (slides or tilts on a corner) is no step
    assert A.label({**base, "torso_pitch_rad": 0.3, "step_length_m": -0.1, "foot_lift_m": 0.005}) == "hip"
    # a push not absorbed within the horizon: the CoM still moves forward as fast as it started
    moving = {**base, "torso_pitch_rad": 0.3, "com_velocity_start_mps": 0.3, "com_velocity_end_mps": 0.4}
    assert A.label(moving) == "falling"
    assert A.label({**moving, "com_velocity_end_mps": 0.05}) == "hip"


def test_kinematics_of_the_stand_pose():
    kin = A.Kinematics()
    f = kin.frame(atlas15.stand_state()[: atlas15.N])
    assert f["pitch"] == pytest.approx(0.0, abs=1e-12)  # upright torso
    assert np.allclose(f["l_sole"][2], 0.0, atol=1e-12)  # the swing sole on the ground
    m, d = atlas15.dynamics().model, atlas15.dynamics().model.createData()
    assert np.allclose(f["com"], pin.centerOfMass(m, d, atlas15.stand_state()[: atlas15.N]))


# ------------------------------------------------------------ metrics on known motions
T = 0.2


def _motion(dq: np.ndarray, smooth: bool = True, n: int = 9, T: float = T):
    """A Solution moving q from the stand by dq: s(t) = (1 − cos πt/T)/2 (at rest at both
    ends) or t/T (constant velocity)."""
    from offline.solution import Solution

    t = np.linspace(0.0, T, n)
    s, ds = ((1 - np.cos(np.pi * t / T)) / 2, np.pi / (2 * T) * np.sin(np.pi * t / T)) if smooth else (t / T, 0 * t + 1 / T)
    q0 = atlas15.stand_state()[: atlas15.N]
    X = np.hstack([q0 + s[:, None] * dq, ds[:, None] * dq])
    k = len(t)
    return Solution(solver="nominal", x0=X[0], t=t, x=[X], u=np.zeros((k, atlas15.N)), w=np.zeros((k, 2)),
                    theta=np.zeros((k, 1)), cost=0.0, extras={"raw": {"LAM": np.ones((12, k)), "GAP": np.zeros((4, k))}})


def _dq(**angles) -> np.ndarray:
    d = np.zeros(atlas15.N)
    for j, a in angles.items():
        d[atlas15.JOINTS.index(j)] = a
    return d


def _pin_points(q: np.ndarray):
    """CoM and the left sole corners from Pinocchio (independent of Kinematics)."""
    m = atlas15.dynamics().model
    d = m.createData()
    com = pin.centerOfMass(m, d, q)
    ankle = d.oMi[m.getJointId("l_leg_akx")]
    corners = np.array([ankle.act(np.array(p.point)) for p in atlas15.sole_points("l")])  # (4, 3)
    return com, corners


@pytest.fixture(scope="module")
def kin():
    return A.Kinematics()


def test_a_torso_lean_is_a_hip_strategy_without_foot_travel(kin):
    dq = _dq(back_bky=0.3)
    m = A.metrics(_motion(dq), kin)
    q0 = atlas15.stand_state()[: atlas15.N]
    c0, _ = _pin_points(q0)
    c1, _ = _pin_points(q0 + dq)
    assert m["torso_pitch_rad"] == pytest.approx(0.3, abs=2e-3)  # forward lean is positive
    assert m["com_shift_m"] == pytest.approx(c1[0] - c0[0], abs=1e-3) and m["com_shift_m"] > 0.03
    assert abs(m["step_length_m"]) < 1e-9 and abs(m["foot_lift_m"]) < 1e-9
    assert abs(m["com_velocity_start_mps"]) < 1e-9 and abs(m["com_velocity_end_mps"]) < 1e-9
    assert m["strategy"] == "hip"


def test_a_swing_leg_swing_is_a_step(kin):
    dq = _dq(l_leg_hpy=-0.3, l_leg_kny=0.3)
    m = A.metrics(_motion(dq), kin)
    q0 = atlas15.stand_state()[: atlas15.N]
    _, p0 = _pin_points(q0)
    _, p1 = _pin_points(q0 + dq)
    assert m["step_length_m"] == pytest.approx((p1[:, 0] - p0[:, 0]).mean(), abs=1e-3)
    assert m["step_length_m"] > A.LABEL_THRESHOLDS["step"]
    lift = max(_pin_points(q0 + s * dq)[1][:, 2].min() for s in np.linspace(0, 1, 101))
    assert m["foot_lift_m"] == pytest.approx(lift, abs=1e-3) and lift > 0.01
    assert abs(m["torso_pitch_rad"]) < 0.05
    assert m["strategy"] == "step"


def test_a_lean_that_does_not_stop_is_falling(kin):
    dq = _dq(back_bky=0.3)
    m = A.metrics(_motion(dq, smooth=False), kin)
    model = atlas15.dynamics().model
    q0 = atlas15.stand_state()[: atlas15.N]
    d = model.createData()
    v = pin.jacobianCenterOfMass(model, d, q0) @ (dq / T)
    assert m["com_velocity_start_mps"] == pytest.approx(v[0], rel=1e-6) and v[0] > 0.05
    assert m["com_velocity_end_mps"] > A.LABEL_THRESHOLDS["falling"] * v[0]
    assert m["strategy"] == "falling"  # before hip, though the torso pitch passes its threshold


# ------------------------------------------------------------ the command on a solved push
def test_the_command_writes_pictures_and_the_table_for_a_solved_push(tmp_path):
    from typer.testing import CliRunner

    from clients.cli.app import app

    out = tmp_path / "run"
    (out / "solutions").mkdir(parents=True)
    short = 0.05  # a GIF of few frames
    A._save(out / "solutions" / "P0.npz", _motion(_dq(back_bky=0.3), n=5, T=short))  # resumed: no NLP is built
    res = CliRunner().invoke(app, ["atlas-strategies", "--out", str(out), "--impulses", "0", "--horizon", str(short),
                                   "--nodes", "4", "--intervals", "2"])
    assert res.exit_code == 0, res.output
    for name in ("P0_hip.png", "P0_hip.gif", "com_and_torso.png", "table.md", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    row = json.loads((out / "summary.json").read_text())["rows"][0]
    assert row["resumed"] and row["metrics"]["strategy"] == "hip"
    line = [r for r in (out / "table.md").read_text().splitlines() if r.startswith("| 0 |")]
    assert len(line) == 1 and "| hip |" in line[0] and "0.08 / 0.4" in line[0]  # beside the thesis's figures


def test_the_command_names_a_bad_impulse_list():
    from typer.testing import CliRunner

    from clients.cli.app import app

    res = CliRunner().invoke(app, ["atlas-strategies", "--out", "unused", "--impulses", "10,x"])
    assert res.exit_code == 2 and "--impulses" in res.output


def test_a_lean_at_the_stance_ankle_is_no_hip_bend(kin):
    m = A.metrics(_motion(_dq(r_leg_aky=0.2)), kin)  # the whole body turns about the stance ankle
    assert abs(m["torso_pitch_rad"]) > 0.15  # the torso pitches with it …
    assert abs(m["hip_bend_rad"]) < 1e-9  # … but does not bend relative to the stance leg
    assert m["strategy"] == "ankle"
    # a bend at both hips (the pelvis turns with the torso, the swing leg stays put)
    bend = A.metrics(_motion(_dq(r_leg_hpy=-0.3, l_leg_hpy=-0.3)), kin)
    assert bend["hip_bend_rad"] == pytest.approx(0.3, abs=1e-6) and abs(bend["step_length_m"]) < 1e-9
    assert bend["strategy"] == "hip"


def test_joint_weights_replace_single_entries_of_q_and_unknown_joints_are_named():
    from offline.problem import SpecError

    over = A.problem_overrides(A.SweepSettings(torque_weight=1e-6, joint_weights=(("back_bky", 1.0),)))
    Q0 = atlas15.default_spec("contact").Q
    k = atlas15.JOINTS.index("back_bky")
    assert over["R"] == [1e-6] * atlas15.N and over["Q"][k] == 1.0
    assert [q for i, q in enumerate(over["Q"]) if i != k] == [q for i, q in enumerate(Q0) if i != k]
    with pytest.raises(SpecError, match="back_bkq"):
        A.problem_overrides(A.SweepSettings(joint_weights=(("back_bkq", 1.0),)))


def test_the_command_names_an_unknown_joint_weight():
    from typer.testing import CliRunner

    from clients.cli.app import app

    res = CliRunner().invoke(app, ["atlas-strategies", "--out", "unused", "--joint-weights", "hip=1"])
    assert res.exit_code == 2 and "--joint-weights" in res.output and "back_bky" in res.output


# ------------------------------------------------------------ the stepping guess
def test_the_stepping_guess_lifts_the_flat_swing_foot_and_places_it_ahead(kin):
    from clients.sim.atlas_step_guess import StepShape, step_guess

    pr = atlas15.SYSTEM.problem("contact", horizon=0.5, nodes=6, intervals=5)
    shape = StepShape(length=0.2, height=0.05, t_lift=0.05, t_land=0.35)
    g = step_guess(pr, shape)
    t = pr.transcription.times(0.5)
    assert np.array_equal(g.t, t) and g.x[0].shape == (len(t), 2 * atlas15.N)
    q0 = atlas15.stand_state()[: atlas15.N]
    _, c0 = _pin_points(q0)
    others = [i for i, j in enumerate(atlas15.JOINTS) if not j.startswith("l_leg")]
    for tk, xk, gap in zip(t, g.x[0], g.extras["raw"]["GAP"].T):
        _, c = _pin_points(xk[: atlas15.N])
        assert np.allclose(c - c0, shape.offset(tk), atol=1e-7)  # every corner: the foot stays flat
        assert np.allclose(gap, c[:, 2], atol=1e-7)  # the gap slacks are the corner heights
        assert np.allclose(xk[others], q0[others])  # only the swing leg moves
    assert np.all(g.extras["raw"]["LAM"] == 0.0)
    m = A.metrics(g, kin)
    assert m["step_length_m"] == pytest.approx(0.2, abs=1e-6) and m["foot_lift_m"] == pytest.approx(0.05, abs=1e-4)
    # the torques are the inverse dynamics of the motion with the foot in the air
    k = len(t) // 2
    acc = atlas15.PinAtlas()(g.x[0][k], g.u[k], np.zeros(2), np.zeros(1))[atlas15.N:]
    fd = np.gradient(g.x[0][:, atlas15.N:], t, axis=0)[k]
    assert np.allclose(acc, fd, rtol=0.05, atol=0.5)


def test_a_step_that_lands_after_the_horizon_is_refused():
    from clients.sim.atlas_step_guess import StepShape, step_guess
    from offline.problem import SpecError

    pr = atlas15.SYSTEM.problem("contact", horizon=0.3, nodes=4, intervals=2)
    with pytest.raises(SpecError, match="t_land"):
        step_guess(pr, StepShape(t_land=0.35))


def test_swing_bounds_hold_the_forces_at_zero_inside_the_window_only():
    from clients.sim.atlas_step_guess import StepShape

    pr = atlas15.SYSTEM.problem("contact", horizon=0.5, nodes=6, intervals=5)
    shape = StepShape(t_lift=0.05, t_land=0.35)
    lo, hi = A.swing_bounds(pr, shape)["LAM"]
    t = pr.transcription.times(0.5)
    air = (t > 0.05) & (t < 0.35)
    assert lo.shape == hi.shape == (12, len(t)) and 0 < air.sum() < len(t)
    assert np.all(lo[:, air] == 0.0) and np.all(hi[:, air] == 0.0)
    assert np.all(lo[0::3, ~air] == 0.0) and np.all(np.isinf(hi[:, ~air]))  # λn ≥ 0 on the ground
    assert np.all(np.isneginf(lo[1::3, ~air])) and np.all(np.isneginf(lo[2::3, ~air]))  # friction free


def test_holding_the_swing_needs_a_stepping_guess(tmp_path):
    from offline.problem import SpecError

    with pytest.raises(SpecError, match="hold_swing"):
        A.sweep(tmp_path, A.SweepSettings(impulses=(1.0,), hold_swing=True))


class _FakeBuilt:
    """Stands in for the built nominal solver: records each solve's warm start and bounds and
    answers with scripted motions (no NLP is built)."""

    def __init__(self, answers):
        self.answers, self.calls = list(answers), []

    def solve(self, x0, warm_start=None, bounds=None):
        self.calls.append({"x0": x0, "warm_start": warm_start, "bounds": bounds})
        return self.answers.pop(0)(warm_start)


@pytest.mark.parametrize("hold", [False, True])
def test_the_sweep_starts_from_the_stepping_guess_unless_the_previous_push_stepped(tmp_path, monkeypatch, hold):
    import dataclasses

    import offline.solvers
    from clients.sim.atlas_step_guess import StepShape, step_guess

    horizon, nodes, intervals = 0.4, 4, 2
    pr = atlas15.SYSTEM.problem("contact", horizon=horizon, nodes=nodes, intervals=intervals)
    still = _motion(_dq(), n=len(pr.transcription.times(horizon)), T=horizon)  # no step: ankle
    built = _FakeBuilt([dataclasses.replace, lambda g: still, lambda g: still])  # 1st push: steps as guessed

    class Spec:
        def build(self, problem):
            return built

    monkeypatch.setattr(offline.solvers, "make_solver", lambda name, **kw: Spec())
    monkeypatch.setattr(A, "animation_gif", lambda *a, **k: None)
    settings = A.SweepSettings(impulses=(30.0, 10.0, 20.0), horizon=horizon, nodes=nodes, intervals=intervals,
                               step_guess=0.2, hold_swing=hold)
    rows = A.sweep(tmp_path, settings)
    guess = step_guess(pr, StepShape(length=0.2))
    first, second, third = built.calls
    assert np.allclose(first["warm_start"].x[0], guess.x[0])  # the smallest push: from the stepping guess
    assert rows[0]["metrics"]["strategy"] == "step"
    # the second push starts from the first's (stepping) solution, the third (after a push
    # that did not step) from the stepping guess again
    assert second["warm_start"] is not first["warm_start"] and np.allclose(second["warm_start"].x[0], guess.x[0])
    assert third["warm_start"] is first["warm_start"]
    assert [r["warm_start"] for r in rows] == ["stepping guess", "neighbouring push", "stepping guess"]
    assert np.allclose(first["x0"], A.impulse_state(10.0))
    for call in built.calls:
        if not hold:
            assert call["bounds"] is None
        else:
            lo, hi = call["bounds"]["LAM"]
            ref_lo, ref_hi = A.swing_bounds(pr, StepShape(length=0.2))["LAM"]
            assert np.array_equal(lo, ref_lo) and np.array_equal(hi, ref_hi) and np.any(hi == 0.0)
