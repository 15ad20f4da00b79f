"""atlas15: the generated URDF, the reversed stance leg, and the symbolic dynamics against Pinocchio."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from offline.problem import SpecError
from offline.systems import atlas15, atlas15_source as src, get_system

RNG_SEED = 4


def _random_states(k: int, seed: int = RNG_SEED):
    rng = np.random.default_rng(seed)
    lo, hi = atlas15.limits()
    for _ in range(k):
        yield rng.uniform(lo, hi), rng.normal(size=15) * 2.0, rng.normal(size=15) * 100.0


def test_urdf_is_the_generated_one_and_the_mass_is_atlas_like():
    assert atlas15.URDF.read_text() == src.urdf_text()  # rerun python -m offline.systems.atlas15_source
    total = src.total_mass()
    assert 150.0 <= total <= 180.0
    model = atlas15.dynamics().model
    moving = sum(model.inertias[i].mass for i in range(1, model.njoints))
    # everything but the welded stance foot moves; nothing is lost in the lumping
    assert moving + src.LINKS["foot"][0] == pytest.approx(total, abs=1e-9)


def test_joint_limits_are_table_6_5():
    lo, hi = atlas15.limits()
    deg = np.degrees
    table = {"back_bkx": (-30, 30), "back_bky": (-12.6, 30.9), "back_bkz": (-38, 38), "hpx": (-30, 30),
             "hpy": (-92.4, 37.7), "kny": (0, 135), "akx": (-25, 25), "aky": (-52, 28)}
    for k, name in enumerate(atlas15.JOINTS):
        short = name.split("_")[-1] if name.startswith(("r_", "l_")) else name
        want = table.get(short) or table.get(name)
        if short == "hpz":
            want = (-45, 10) if name.startswith("r_") else (-10, 45)  # left mirrored
        assert (deg(lo[k]), deg(hi[k])) == pytest.approx(want, abs=1e-6), name


def _source_right_leg():
    """The source's pelvis-rooted right leg (joint origins and axes as in the source URDF)."""
    m = pin.Model()
    parent = 0
    for (name, xyz, axis), link in zip(src.RIGHT_LEG, src.LEG_LINKS):
        jid = m.addJoint(parent, pin.JointModelRevoluteUnaligned(np.array(axis, float)),
                         pin.SE3(np.eye(3), np.array(xyz, float)), name)
        mass, c, I = src.LINKS[link]
        m.appendBodyToJoint(jid, pin.Inertia(mass, np.array(c), np.diag([I[0], I[3], I[5]])), pin.SE3.Identity())
        parent = jid
    return m


def test_reversed_stance_leg_has_the_source_kinematics():
    """Pelvis pose and the leg bodies' COMs relative to the stance foot agree with the source chain."""
    src_m = _source_right_leg()
    src_d = src_m.createData()
    model = atlas15.dynamics().model
    data = model.createData()
    names = ["hpz", "hpx", "hpy", "kny", "aky", "akx"]
    idx = [atlas15.JOINTS.index(f"r_leg_{n}") for n in names]
    foot_in_world = pin.SE3(np.eye(3), np.array([0, 0, -src.SOLE_Z]))
    for q, _, _ in _random_states(10):
        qs = q[idx]
        pin.forwardKinematics(src_m, src_d, qs)
        foot_src = src_d.oMi[6]  # foot frame in the source pelvis frame
        pin.forwardKinematics(model, data, q)
        pelvis = data.oMi[model.getJointId("r_leg_hpz")]  # pelvis frame sits at the right hip
        pelvis_origin = pelvis * pin.SE3(np.eye(3), -np.array(src.RIGHT_LEG[0][1]))
        rel = foot_in_world.inverse() * pelvis_origin
        want = foot_src.inverse()
        assert np.allclose(rel.rotation, want.rotation, atol=1e-12)
        assert np.allclose(rel.translation, want.translation, atol=1e-12)
        # COM of the source bodies uglut..talus relative to the foot, both ways
        for k, link in enumerate(src.LEG_LINKS[:-1]):
            c_src = foot_src.inverse().act(src_d.oMi[k + 1].act(np.array(src.LINKS[link][1])))
            jid = model.getJointId(f"r_leg_{names[k + 1]}")  # reversed: link k follows joint k + 1
            c_new = foot_in_world.inverse().act(data.oMi[jid].act(model.inertias[jid].lever))
            assert np.allclose(c_src, c_new, atol=1e-12), link


def test_stand_pose_has_both_feet_flat_and_the_com_between_them():
    contact = atlas15.swing_contact()
    xs = atlas15.stand_state()
    assert np.allclose(np.asarray(contact.phi(xs[:15])).ravel(), 0.0, atol=1e-12)
    model = atlas15.dynamics().model
    data = model.createData()
    pin.forwardKinematics(model, data, xs[:15])
    R = data.oMi[model.getJointId("l_leg_akx")].rotation
    assert np.allclose(R, np.eye(3), atol=1e-12)  # left foot parallel to the ground
    c = np.asarray(atlas15.com_function()(xs, 0.0)[0]).ravel()
    pin.centerOfMass(model, data, xs[:15])
    assert np.allclose(c, data.com[0], atol=1e-12)
    assert src.SOLE_X[1] < c[0] < src.SOLE_X[0] and 0.0 < c[1] < 0.178  # over the double-support polygon


def test_symbolic_dynamics_match_pinocchio():
    dyn = atlas15.dynamics()
    model = dyn.model
    data = model.createData()
    q, v, a = ca.SX.sym("q", 15), ca.SX.sym("v", 15), ca.SX.sym("a", 15)
    rnea = ca.Function("rnea", [q, v, a], [dyn.rnea(q, v, a)])
    aba = ca.Function("aba", [q, v, a], [dyn.aba(q, v, a)])
    M = ca.Function("M", [q], [dyn.mass_matrix(q)])
    for qq, vv, tau in _random_states(4):
        acc = np.asarray(aba(qq, vv, tau)).ravel()
        want = pin.aba(model, data, qq, vv, tau)
        assert np.max(np.abs(acc - want)) <= 1e-9 * max(1.0, np.max(np.abs(want)))
        tq = np.asarray(rnea(qq, vv, want)).ravel()
        assert np.max(np.abs(tq - pin.rnea(model, data, qq, vv, want))) <= 1e-9 * max(1.0, np.max(np.abs(tau)))
        Mq = np.asarray(M(qq))
        Mp = pin.crba(model, data, qq)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        assert np.max(np.abs(Mq - Mp)) <= 1e-9 * np.max(np.abs(Mp))


def test_model_push_and_torso_mass_match_the_pinocchio_twin():
    m = atlas15.nominal_model()
    rng = np.random.default_rng(7)
    for qq, vv, u in _random_states(3, seed=11):
        x = np.concatenate([qq, vv])
        w, th = rng.normal(size=2) * 100.0, rng.uniform(-10, 10)
        got = np.asarray(m.f(x, u, w, th, 0.0)).ravel()
        want = m.numeric(x, u, w, [th])
        assert np.max(np.abs(got - want)) <= 1e-9 * max(1.0, np.max(np.abs(want)))
    # a forward push accelerates the standing torso forward; a heavier torso needs more hip torque
    xs = atlas15.stand_state()
    g0 = np.asarray(m.f(xs, np.zeros(15), [0, 0], 0.0, 0)).ravel()
    g1 = np.asarray(m.f(xs, np.zeros(15), [100.0, 0], 0.0, 0)).ravel()
    dyn = atlas15.dynamics()
    qsym = ca.SX.sym("q", 15)
    Jc = ca.Function("Jc", [qsym], [ca.jacobian(dyn.center_of_mass(qsym), qsym)])
    com_acc = np.asarray(Jc(xs[:15])) @ (g1 - g0)[15:]  # from rest: the push's share of the COM acceleration
    assert com_acc[0] > 0  # along the push
    G = dyn.generalized_gravity
    qs = ca.DM(xs[:15])
    bky = atlas15.JOINTS.index("back_bky")
    light = float(G(qs, {"mass:utorso": atlas15.torso_mass() - 10})[bky])
    heavy = float(G(qs, {"mass:utorso": atlas15.torso_mass() + 10})[bky])
    assert abs(heavy) > abs(light)


def test_registry_spec_and_errors():
    sys_ = get_system("atlas15")
    pr = sys_.problem()
    assert pr.nominal.nx == 30 and pr.nu == 15 and pr.nw == 2 and pr.ntheta == 1
    assert "contact" not in pr.extras
    assert "contact" in sys_.problem("contact").extras
    lo, hi = pr.bounds("u")
    assert np.all(hi > 0) and np.allclose(lo, -hi)
    with pytest.raises(SpecError, match="Q: atlas15 has 30 outputs"):
        sys_.problem(Q=[1.0] * 6)
    with pytest.raises(SpecError, match="options.bogus"):
        sys_.problem("contact", options={"bogus": 1.0})


def test_the_stand_torques_and_load_hold_the_stand_in_the_symbolic_dynamics():
    """u_eq and the swing-sole load make x_stand a rest point of the CasADi model (contact
    forces through J_cᵀ), and with ``stand_torque`` the stage cost is zero there."""
    xs = atlas15.stand_state()
    q = xs[: atlas15.N]
    F = np.zeros((4, 3))
    F[:, 2] = atlas15.stand_load()
    tau_c = atlas15.corner_jacobian(q).T @ F.ravel()
    u = atlas15.stand_torques(q)
    x, uu, tc = ca.SX.sym("x", 2 * atlas15.N), ca.SX.sym("u", atlas15.N), ca.SX.sym("tc", atlas15.N)
    f = ca.Function("f", [x, uu, tc], [atlas15.rhs(x, uu, ca.DM.zeros(2), ca.DM([0.0]), 0.0, tc)])
    acc = np.asarray(f(xs, u, tau_c)).ravel()
    assert np.abs(acc).max() < 1e-8
    assert (F[:, 2] > 0).all()  # the ground pushes at every corner, it never pulls
    tau0 = atlas15.stand_torques(q, np.zeros(4))
    assert np.abs(np.asarray(f(xs, tau0, np.zeros(atlas15.N))).ravel()).max() < 1e-8  # gravity alone, no load
    pr = atlas15.SYSTEM.problem("contact", horizon=0.05, nodes=4, intervals=2, options={"stand_torque": 1.0})
    plain = atlas15.SYSTEM.problem("contact", horizon=0.05, nodes=4, intervals=2)
    assert float(pr.stage_cost(pr.nominal, xs, u, np.zeros(2))) == pytest.approx(0.0, abs=1e-12)
    assert float(plain.stage_cost(plain.nominal, xs, u, np.zeros(2))) == pytest.approx(
        0.5 * float(u @ np.diag(plain.spec.R) @ u), rel=1e-12)
    with pytest.raises(SpecError, match="options.stand_torque"):
        atlas15.SYSTEM.problem("single", options={"stand_torque": 1.0})


def _tangent_q(Q, Nb):
    """The 30 diagonal state weights on the 9 + 9 tangent coordinates (q, q̇)."""
    z = np.zeros((9, 9))
    return np.block([[Nb.T @ np.diag(Q[:15]) @ Nb, z], [z, Nb.T @ np.diag(Q[15:]) @ Nb]])


def test_stand_lqr_stabilises_the_stand_and_its_value_is_the_terminal_weight():
    spec = atlas15.default_spec("contact")
    Q, R = np.asarray(spec.Q), np.asarray(spec.R)
    A, B, Nb, _ = atlas15.double_support_linearisation()
    K, S = atlas15.stand_lqr(Q, R)
    assert np.linalg.eigvals(A).real.max() > 0  # the held stand falls without feedback
    assert np.linalg.eigvals(A - B @ K).real.max() < 0
    Qz = _tangent_q(Q, Nb)
    res = A.T @ S + S @ A - S @ B @ np.linalg.solve(np.diag(R), B.T @ S) + Qz  # the Riccati equation
    assert np.abs(res).max() < 1e-6 * np.abs(Qz).max()
    T = np.kron(np.eye(2), atlas15.tangent_projection())
    assert np.allclose(atlas15.terminal_weight(Q, R, 0.1), 0.1 * T.T @ S @ T, rtol=1e-10, atol=1e-12)


def test_stand_gain_is_the_lqr_on_the_full_state():
    """On a perturbation in the swing sole's tangent space, x − x_stand = (N z, N ż), the
    full-state gain plays the tangent LQR's −K_z (z, ż)."""
    spec = atlas15.default_spec("contact")
    Q, R = np.asarray(spec.Q), np.asarray(spec.R)
    _, _, Nb, _ = atlas15.double_support_linearisation()
    Kz = atlas15.stand_lqr(Q, R)[0]
    K = atlas15.stand_gain(Q, R)
    assert K.shape == (15, 30)
    z = np.random.default_rng(1).normal(size=18)
    dx = np.concatenate([Nb @ z[:9], Nb @ z[9:]])
    np.testing.assert_allclose(K @ dx, -Kz @ z, rtol=1e-9, atol=1e-9 * np.abs(Kz @ z).max())


def test_push_gain_bounds_a_simulated_push():
    """push_gain is the largest ratio over pushes: a constant forward push through the same
    linearisation (Radau, with the cost's own output) reaches at most the gain, and under the
    LQR over 0.5 s within 10 % of it; the held stand's gain grows with the horizon and the
    LQR's stays orders below it."""
    from scipy.integrate import solve_ivp

    spec = atlas15.default_spec("contact")
    Q, R = np.asarray(spec.Q), np.asarray(spec.R)
    A, B, Nb, _ = atlas15.double_support_linearisation()
    Bw = B @ atlas15.PinAtlas().push_jacobian(atlas15.stand_state()[:15])[:2].T
    Qz = _tangent_q(Q, Nb)

    def ratio(T, K):
        def f(t, s):
            z, u = s[:18], -K @ s[:18]
            return np.concatenate([(A - B @ K) @ z + Bw @ [1.0, 0.0], [z @ Qz @ z + u @ (R * u)]])
        sol = solve_ivp(f, (0.0, T), np.zeros(19), method="Radau", rtol=1e-10, atol=1e-12)
        return np.sqrt(sol.y[-1, -1] / T)

    held = [atlas15.push_gain(T, Q, R) for T in (0.1, 0.25)]
    assert held[1] > 10 * held[0]
    assert ratio(0.25, np.zeros((15, 18))) <= held[1]
    g = atlas15.push_gain(0.5, Q, R, r_scale=1.0)
    r = ratio(0.5, atlas15.stand_lqr(Q, R)[0])
    assert 0.9 * g <= r <= g
    assert g < 1e-2 * atlas15.push_gain(0.5, Q, R)
    with pytest.raises(SpecError, match="r_scale"):
        atlas15.push_gain(0.5, Q, R, r_scale=0.0)
