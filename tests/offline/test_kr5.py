"""kr5: URDF facts, forward kinematics against Pinocchio, reference, and a small tracking solve."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from offline.problem import SpecError
from offline.simulate import resimulate_pin
from offline.solvers import make_solver
from offline.systems import kr5


def test_urdf_mass_limits_and_reach():
    model = kr5.dynamics().model
    assert abs(sum(Y.mass for Y in model.inertias) - 127.0) < 1e-9  # thesis §6.3: 127 kg
    np.testing.assert_allclose(model.lowerPositionLimit, kr5.Q_LOW, atol=1e-5)  # Table 6.3
    np.testing.assert_allclose(model.upperPositionLimit, kr5.Q_HIGH, atol=1e-5)
    np.testing.assert_allclose(model.velocityLimit, kr5.V_MAX, atol=1e-5)
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.zeros(6))
    wrist = data.oMi[model.getJointId("a5")].translation
    assert abs(np.hypot(wrist[0], wrist[1]) - 0.64) < 1e-9  # stretched horizontal reach ≈ 0.65 m
    m = kr5.nominal_model()
    np.testing.assert_allclose(m.x_lb[:12], np.concatenate([kr5.Q_LOW, -kr5.V_MAX]))
    np.testing.assert_allclose(m.x_ub[:12], np.concatenate([kr5.Q_HIGH, kr5.V_MAX]))


def test_end_effector_kinematics_equal_pinocchio_frames():
    ee = kr5.ee_functions()
    model = kr5.dynamics().model
    data = model.createData()
    fid = model.getFrameId(kr5.EE_FRAME)
    rng = np.random.default_rng(0)
    for _ in range(25):
        q = rng.uniform(kr5.Q_LOW, kr5.Q_HIGH)
        dq = rng.normal(size=6)
        p, v, J = (np.asarray(a) for a in ee(q, dq))
        pin.forwardKinematics(model, data, q, dq)
        pin.updateFramePlacements(model, data)
        np.testing.assert_allclose(p.ravel(), data.oMf[fid].translation, rtol=0, atol=1e-12)
        Jp = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        np.testing.assert_allclose(J, Jp, atol=1e-12)
        vp = pin.getFrameVelocity(model, data, fid, pin.LOCAL_WORLD_ALIGNED).linear
        np.testing.assert_allclose(v.ravel(), vp, atol=1e-12)


def test_reference_is_reachable_and_h_vanishes_on_it():
    m = kr5.nominal_model()
    for tau in np.linspace(0, 2 * np.pi, 7):
        x = kr5.reference_state(tau)
        assert abs(x[12] - tau) < 1e-15
        assert np.abs(np.asarray(m.h(x)).ravel()).max() < 1e-6
        # the clock advances at unit rate
        assert float(m.f(x, np.zeros(6), np.zeros(6), 0.0, 0)[12]) == 1.0
    a = kr5.nominal_model(attractor=True)
    x = kr5.reference_state(1.0)
    assert np.abs(np.asarray(a.h(x)).ravel()).max() < 1e-6  # J⁺ṗ_ref makes ė = 0 as well
    with pytest.raises(ValueError, match="options: the reference point"):
        kr5.reference_state(0.0, {"ref_cx": 1.5})


def test_variants_and_uncertainty():
    sys_ = kr5.SYSTEM
    assert [m.nx for m in sys_.problem("mm_filter").models] == [13, 25]
    g = sys_.problem("gravity").nominal
    x = kr5.reference_state(0.0)
    acc0 = np.asarray(g.f(x, np.zeros(6), np.zeros(6), 0.0, 0)).ravel()
    acc1 = np.asarray(g.f(x, np.zeros(6), np.zeros(6), 1.0, 0)).ravel()
    np.testing.assert_allclose(g.numeric(x, np.zeros(6), np.zeros(6), [1.0]), acc1, rtol=1e-9, atol=1e-9)
    # unactuated, so q̈ = −M⁻¹(C q̇ + G); doubling g changes it
    assert np.abs(acc1[6:12] - acc0[6:12]).max() > 1.0
    mm = sys_.problem("single").nominal
    u = np.array([10.0, 200.0, 80.0, 1.0, 2.0, 0.1])
    np.testing.assert_allclose(mm.numeric(x, u, np.zeros(6), [0.2]), np.asarray(mm.f(x, u, np.zeros(6), 0.2, 0)).ravel(),
                               rtol=1e-9, atol=1e-9)


def test_gravity_scale_gives_the_model_that_many_g_against_pinocchio():
    x = kr5.reference_state(0.3)
    x[6:12] = [0.2, -0.1, 0.3, 0.0, 0.1, -0.2]
    u = np.array([5.0, 150.0, 60.0, 1.0, 2.0, 0.1])
    for g in (1.0, 2.0, 3.0):
        m = kr5.SYSTEM.problem("single", options={"gravity_scale": g}).nominal
        model = pin.Model(kr5.dynamics().model)
        model.gravity = pin.Motion(np.concatenate([g * model.gravity.linear, np.zeros(3)]))
        ddq = pin.aba(model, model.createData(), x[:6], x[6:12], u)
        for th in (0.0, 0.2):  # θ stays the mass-matrix scale, M → (1 + θ)M
            f = np.asarray(m.f(x, u, np.zeros(6), th, 0)).ravel()
            if th == 0.0:
                np.testing.assert_allclose(f[6:12], ddq, rtol=1e-8, atol=1e-8)
            else:
                M = pin.crba(model, model.createData(), x[:6])
                M = np.triu(M) + np.triu(M, 1).T
                nle = pin.rnea(model, model.createData(), x[:6], x[6:12], np.zeros(6))
                np.testing.assert_allclose(f[6:12], np.linalg.solve((1 + th) * M, u - nle), rtol=1e-8, atol=1e-8)
    with pytest.raises(SpecError, match="options.gravity_scale: must be a number > 0"):
        kr5.SYSTEM.problem("single", options={"gravity_scale": 0.0})
    with pytest.raises(SpecError, match="options.gravity_scale: variant 'gravity'"):
        kr5.SYSTEM.problem("gravity", options={"gravity_scale": 2.0})


def test_small_tracking_solve_tracks_and_resimulates():
    pr = kr5.SYSTEM.problem("single", nodes=16, horizon=0.5)
    x0 = pr.extras["x_ref0"]
    sol = make_solver("nominal", certify=False, max_iter=300).build(pr).solve(x0)
    assert sol.status == "optimal", sol.message
    err = np.array([np.linalg.norm(np.asarray(pr.nominal.h(x)).ravel()) for x in sol.x[0]])
    assert err.max() < 0.01  # within 1 cm of the circle at every node
    lo, hi = pr.nominal.x_lb, pr.nominal.x_ub
    assert np.all(sol.x[0] >= lo - 1e-6) and np.all(sol.x[0] <= hi + 1e-6)
    # Re-simulated with pin.aba: measured at N = 16 — joints ≤ 9e-5 rad, end effector ≤ 2e-5 m,
    # joint velocities ≤ 1.3e-2 rad/s (A5; collocation error, it shrinks with N).
    _, xs, _ = resimulate_pin(pr, sol)
    assert np.abs(xs[:, :6] - sol.x[0][:, :6]).max() < 5e-4
    ee = pr.extras["ee"]
    drift = max(np.linalg.norm(np.asarray(ee(a[:6], a[6:12])[0] - ee(b[:6], b[6:12])[0]).ravel())
                for a, b in zip(xs, sol.x[0]))
    assert drift < 1e-4
    assert np.abs(xs[:, 6:12] - sol.x[0][:, 6:12]).max() < 5e-2


#: the kr5 scenarios' R since their v2 (clients/sim/scenarios/kr5-*.json): wrist torques weigh 1e-2
WRIST_R = [1e-5] * 3 + [1e-2] * 3


def test_mcp_refuses_the_default_gamma_which_is_below_the_gain():
    """kr5's γ = 0.05 is far below its open-loop gain (≈ 3–6 on a 0.5 s horizon, 33 on 1 s):
    there MCP's first-order conditions had claimed −0.6 after 300 iterations (below the calm
    adversary's cost); now it stops before IPOPT and says why."""
    pr = kr5.SYSTEM.problem("single", nodes=5, horizon=0.5, R=WRIST_R)
    sol = make_solver("mcp", certify=False).build(pr).solve(pr.extras["x_ref0"])
    assert sol.status == "failed" and sol.iterations == 0
    assert sol.message.startswith("gamma: 0.05 is not above") and "exchange" in sol.message
    assert sol.extras["open_loop_gain"] > 1.0


def test_mcp_solves_kr5_with_gamma_above_the_gain():
    """γ = 5 on the 0.5 s horizon (gain ≈ 3.0 along the nominal plan): a saddle point with
    θ at its vertices, each no cheaper than the calm adversary, tracking the circle."""
    pr = kr5.SYSTEM.problem("single", nodes=8, horizon=0.5, R=WRIST_R, gamma=5.0)
    x0 = pr.extras["x_ref0"]
    # 3 control modes: with the default 5 the plan re-simulated 0.13 off (nominal: 0.007);
    # meshes of 6 × 2, 5 × 3 and 5 × 2 nodes failed the saddle check
    sol = make_solver("mcp", certify=False, max_iter=300, control_modes=3).build(pr).solve(x0)
    assert sol.status == "optimal", sol.message
    chk = sol.extras["saddle_check"]
    assert chk["ok"], chk["reasons"]
    costs = sol.extras["scenario_costs"]
    assert len(costs) == 3  # θ nominal and the two vertices ±0.2 of the mass-matrix scale
    assert min(costs.values()) >= chk["calm_cost"] - 1e-9
    assert sol.cost == pytest.approx(max(costs.values()), rel=1e-6)
    err = np.array([np.linalg.norm(np.asarray(pr.nominal.h(x)).ravel()) for x in sol.x[0]])
    assert err.max() < 0.01
    assert sol.defect < 0.05, sol.defect  # measured 0.030


def test_joint_speed_output_appends_the_joint_speeds():
    pr = kr5.SYSTEM.problem("single", nodes=5, Q=[1e4] * 3 + [0.1] * 6, options={"joint_speed_output": 1.0})
    x = np.asarray(pr.extras["x_ref0"], float).copy()
    x[6:12] = np.arange(1, 7) * 0.1
    z = np.asarray(pr.nominal.h(x)).ravel()
    assert z.size == 9
    np.testing.assert_allclose(z[3:], x[6:12])
    plain = kr5.SYSTEM.problem("single", nodes=5)
    np.testing.assert_allclose(z[:3], np.asarray(plain.nominal.h(x)).ravel(), atol=1e-12)
    with pytest.raises(SpecError, match="Q: kr5 variant 'single' has 9 outputs"):
        kr5.SYSTEM.problem("single", nodes=5, options={"joint_speed_output": 1.0})
    with pytest.raises(SpecError, match="options.joint_speed_output: must be 0 or 1"):
        kr5.SYSTEM.problem("single", nodes=5, Q=[1e4] * 3 + [0.1] * 6, options={"joint_speed_output": 2.0})


def test_posture_output_appends_the_posture_error_to_the_circles_joint_path():
    """h gains q − q_ref(τ) (after the speeds); q_ref(τ) is the circle's inverse kinematics, so the
    flange of q_ref(τ) is on the circle at phases between the fitted samples, and the cost of a
    known posture error is ½ Q_p ‖δ‖² on top of the flange and speed terms."""
    Q = [1e4] * 3 + [0.1] * 6 + [10.0] * 6
    pr = kr5.SYSTEM.problem("single", nodes=5, Q=Q, options={"joint_speed_output": 1.0, "posture_output": 1.0})
    assert pr.nominal.nh == 15
    ee = kr5.ee_functions()
    for tau in (0.0, 0.37, 2.0, 4.5):  # 0.37 and 4.5 lie between the fitted phases
        q_ref = kr5.posture_reference(tau)
        np.testing.assert_allclose(q_ref, kr5.reference_state(tau)[:6], atol=1e-4)
        p = np.asarray(ee(q_ref, np.zeros(6))[0]).ravel()
        assert np.linalg.norm(p - kr5.reference(tau)[0]) < 1e-5
    tau = 2.0
    delta = np.array([0.0, 0.0, 0.0, 0.1, -0.2, 0.3])  # wrist only: the flange moves a little
    x = np.concatenate([kr5.posture_reference(tau) + delta, np.zeros(6), [tau]])
    z = np.asarray(pr.nominal.h(x)).ravel()
    np.testing.assert_allclose(z[9:], delta, atol=1e-12)
    np.testing.assert_allclose(z[3:9], 0.0)
    plain = kr5.SYSTEM.problem("single", nodes=5)
    np.testing.assert_allclose(z[:3], np.asarray(plain.nominal.h(x)).ravel(), atol=1e-12)
    cost = float(pr.stage_cost(pr.nominal, x, np.zeros(6), np.zeros(6)))
    flange = 0.5 * 1e4 * float(np.sum(z[:3] ** 2))
    np.testing.assert_allclose(cost - flange, 0.5 * 10.0 * float(delta @ delta), rtol=1e-9)
    with pytest.raises(SpecError, match="Q: kr5 variant 'single' has 15 outputs"):
        kr5.SYSTEM.problem("single", nodes=5, Q=[1e4] * 3 + [0.1] * 6,
                           options={"joint_speed_output": 1.0, "posture_output": 1.0})
    with pytest.raises(SpecError, match="options.posture_output: must be 0 or 1"):
        kr5.SYSTEM.problem("single", nodes=5, Q=Q, options={"joint_speed_output": 1.0, "posture_output": 0.5})
