"""Ground contacts (offline.models.contact) on atlas15's swing foot: kinematics against Pinocchio,
the contact dynamics Jᵀλ, and a small nominal solve whose contact conditions are checked."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from offline.models.contact import ContactPoint, contact_model, resimulate, root_wrench
from offline.problem import SpecError
from offline.solvers import make_solver
from offline.systems import atlas15


def _frames_model(points):
    model = pin.Model(atlas15.dynamics().model)
    ids = []
    for p in points:
        jid = model.getJointId("l_leg_akx")
        ids.append(model.addFrame(pin.Frame(p.name, jid, pin.SE3(np.eye(3), np.array(p.point)), pin.FrameType.OP_FRAME)))
    return model, model.createData(), ids


def test_contact_points_and_jacobians_match_pinocchio_frames():
    contact = atlas15.swing_contact()
    model, data, ids = _frames_model(contact.points)
    rng = np.random.default_rng(3)
    lo, hi = atlas15.limits()
    for _ in range(4):
        q, v = rng.uniform(lo, hi), rng.normal(size=15)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        phi = np.asarray(contact.phi(q)).ravel()
        J = np.asarray(contact.numeric.jac(q))
        slip = np.asarray(contact.slip(q, v)).ravel()
        for i, fid in enumerate(ids):
            Jp = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
            assert abs(phi[i] - data.oMf[fid].translation[2]) < 1e-12
            assert np.max(np.abs(J[3 * i:3 * i + 3] - Jp)) < 1e-12
            assert np.allclose([slip[i], slip[4 + i]], (Jp @ v)[:2], atol=1e-12)


def test_contact_forces_enter_as_jacobian_transpose():
    """f(x, u, w, θ, t, λ) = (q̇, pin.aba(q, q̇, u + J_pushᵀw + Σ J_iᵀ F_i)) with Pinocchio's own Jacobians."""
    contact = atlas15.swing_contact()
    model, data, ids = _frames_model(contact.points)
    rng = np.random.default_rng(5)
    lo, hi = atlas15.limits()
    twin = atlas15.PinAtlas()
    for _ in range(3):
        q, v, u = rng.uniform(lo, hi), rng.normal(size=15), rng.normal(size=15) * 50
        w, lam = rng.normal(size=2) * 50, rng.uniform(0.0, 0.3, contact.nlam)
        F = contact.world_forces(lam)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        tau = u + twin.push_jacobian(q).T @ np.array([w[0], w[1], 0.0])
        for i, fid in enumerate(ids):
            tau = tau + pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3].T @ F[i]
        want = pin.aba(model, data, q, v, tau)
        got = np.asarray(contact.f(np.concatenate([q, v]), u, w, 0.0, 0.0, lam)).ravel()[15:]
        assert np.max(np.abs(got - want)) <= 1e-9 * max(1.0, np.max(np.abs(want)))


def test_contact_model_rejects_bad_settings():
    dyn = atlas15.dynamics()
    pts = (ContactPoint("p", "l_foot", (0.0, 0.0, 0.0)),)
    with pytest.raises(SpecError, match="mu"):
        contact_model("x", dyn, pts, atlas15.rhs, atlas15.PinAtlas(), (15, 2, 1), mu=0.0, relax=1e-4, force_scale=1.0)
    with pytest.raises(SpecError, match="points"):
        contact_model("x", dyn, (), atlas15.rhs, atlas15.PinAtlas(), (15, 2, 1), mu=0.5, relax=1e-4, force_scale=1.0)


def _consistent_start(contact) -> np.ndarray:
    """The stand pose with a forward stance-ankle velocity projected so the swing foot stays put."""
    x0 = atlas15.stand_state()
    x0[15 + atlas15.JOINTS.index("r_leg_aky")] = 0.2
    J = np.asarray(contact.numeric.jac(x0[:15]))
    x0[15:] -= np.linalg.pinv(J) @ (J @ x0[15:])
    return x0


@pytest.fixture(scope="module")
def solved():
    # two short intervals: the open-loop plant has a 40/s unstable mode (docs/atlas.md), so only
    # a short, accurately meshed horizon re-simulates open loop
    pr = atlas15.SYSTEM.problem("contact", nodes=4, intervals=2, horizon=0.05)
    built = make_solver("nominal", certify=False, max_iter=300).build(pr)
    contact = pr.extras["contact"]
    return pr, built.solve(_consistent_start(contact))


@pytest.mark.slow
def test_nominal_solve_meets_the_contact_conditions(solved):
    pr, sol = solved
    contact = pr.extras["contact"]
    assert sol.status == "optimal", sol.message
    lam = sol.extras["raw"]["LAM"].T
    c = contact.conditions(sol.x[0], lam)
    eps = contact.relax
    assert c["min_gap"] >= -1e-7  # φ ≥ 0 (to IPOPT's tolerance)
    assert c["min_normal"] >= 0.0  # λn ≥ 0 (a bound, honoured exactly)
    assert c["max_gap_force"] <= eps * (1 + 1e-3)  # φ·λn ≤ ε
    assert c["max_friction_excess"] <= 1e-8  # inside the pyramid
    assert c["max_slip_force"] <= eps * (1 + 1e-3)  # a loaded foot does not slide
    # double support: the swing foot carries a real share of the weight at every node
    load = contact.force_scale * lam[:, 0::3].sum(axis=1)
    assert np.all(load > 100.0)
    # the stance foot's ground wrench is supportable: F_z ≥ 0, friction, centre of pressure in the sole
    acc = np.array([contact.numeric(xk, uk, wk, tk, t, lk)[15:]
                    for xk, uk, wk, tk, t, lk in zip(sol.x[0], sol.u, sol.w, sol.theta, sol.t, lam)])
    assert contact.stance_conditions(sol.x[0], acc, lam, sol.theta) >= -1e-6


@pytest.mark.slow
def test_nominal_contact_solve_resimulates(solved):
    """pin.aba with the interpolated u and contact forces reproduces the collocated states."""
    pr, sol = solved
    t, x, defect = resimulate(pr, sol)
    assert defect == pytest.approx(sol.defect)
    assert defect < 5e-3


def test_certificate_refuses_contact_problems():
    pr = atlas15.SYSTEM.problem("contact", nodes=4, horizon=0.05)
    with pytest.raises(SpecError, match="certify"):
        make_solver("nominal", certify=True).build(pr)


def test_root_wrench_is_pinocchio_base_force_and_static_support_is_the_weight():
    dyn = atlas15.dynamics()
    model, data = dyn.model, dyn.model.createData()
    q, v, a = ca.SX.sym("q", 15), ca.SX.sym("v", 15), ca.SX.sym("a", 15)
    W = ca.Function("W", [q, v, a], [root_wrench(dyn, q, v, a)])
    rng = np.random.default_rng(9)
    lo, hi = atlas15.limits()
    for _ in range(3):
        qq, vv, aa = rng.uniform(lo, hi), rng.normal(size=15), rng.normal(size=15)
        pin.rnea(model, data, qq, vv, aa)
        f = data.liMi[1].act(data.f[1])  # the root joint: its placement in the world
        want = np.concatenate([f.linear, f.angular])
        got = np.asarray(W(qq, vv, aa)).ravel()
        assert np.max(np.abs(got - want)) <= 1e-9 * np.max(np.abs(want))
    # at rest on the stance foot alone the ground carries the weight under the COM
    contact = atlas15.swing_contact()
    xs = atlas15.stand_state()
    Wg = np.asarray(contact.ground_wrench(xs[:15], np.zeros(15), np.zeros(15), np.zeros(12), 0.0)).ravel()
    total = sum(model.inertias[i].mass for i in range(1, 16)) + contact.stance.foot_mass
    assert Wg[2] == pytest.approx(total * 9.81, rel=1e-9)
    heavier = np.asarray(contact.ground_wrench(xs[:15], np.zeros(15), np.zeros(15), np.zeros(12), 10.0)).ravel()
    assert heavier[2] - Wg[2] == pytest.approx(10.0 * 9.81, rel=1e-9)  # θ: torso mass
    pin.centerOfMass(model, data, xs[:15])
    c_all = (data.com[0] * (total - contact.stance.foot_mass) + contact.stance.foot_mass * np.array(contact.stance.foot_com)) / total
    assert -Wg[4] / Wg[2] == pytest.approx(c_all[0], abs=1e-12) and Wg[3] / Wg[2] == pytest.approx(c_all[1], abs=1e-12)
    # ... which is outside the right sole (COM between the feet): single support is not supportable here
    assert c_all[1] > contact.stance.y_max


@pytest.mark.parametrize("name", ["mcp"])  # exchange models contacts (tests/offline/test_exchange_contact.py)
def test_solvers_without_contacts_refuse_contact_problems(name):
    pr = atlas15.SYSTEM.problem("contact", nodes=4, horizon=0.05)
    with pytest.raises(SpecError, match="does not model contacts"):
        make_solver(name).build(pr)
