"""biped3: coordinate map, COM helper, equilibrium, and solves re-simulated with pin.aba."""

from __future__ import annotations

import os

import numpy as np
import pinocchio as pin
import pytest

from offline.certify import certify
from offline.simulate import relative_pin_defect, resimulate_pin
from offline.solvers import make_solver
from offline.solvers.base import legendre_high_modes
from offline.systems import biped3, get_system

X0S = [
    np.array([0.05, -0.05, 0.05, 0.3, -0.3, 0.2]),
    np.array([-0.1, 0.1, 0.0, 0.5, 0.5, -0.5]),
    np.array([0.0, 0.0, 0.0, -0.5, 0.4, 0.3]),
]


def _pitch(R):
    """Rotation angle about +y of a rotation about y."""
    return float(np.arctan2(R[0, 2], R[2, 2]))


def test_thesis_coordinates_map_to_urdf_joints():
    dyn = biped3.dynamics()
    model = dyn.model
    data = model.createData()
    coords, emap = biped3.joint_maps()
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(-0.7, 0.7, 3)
        pin.forwardKinematics(model, data, coords @ q)
        stance = _pitch(data.oMi[model.getJointId("ankle")].rotation)
        torso = _pitch(data.oMi[model.getJointId("hip_torso")].rotation)
        swing = _pitch(data.oMi[model.getJointId("hip_swing")].rotation)
        assert abs(stance - q[0]) < 1e-12  # q1: stance ankle angle
        assert abs(torso - q[1]) < 1e-12  # q2: torso from the vertical
        assert abs((swing - stance) - q[2]) < 1e-12  # q3: swing leg relative to stance leg
    # Controls (ankle, hip_torso, hip_swing) reach the joints of those names.
    for k, name in enumerate(biped3.JOINTS):
        assert emap[model.getJointId(name) - 1, k] == 1.0 and emap[:, k].sum() == 1.0


def test_com_helper_matches_pinocchio():
    com = biped3.com_function()
    model = biped3.dynamics().model
    coords, _ = biped3.joint_maps()
    rng = np.random.default_rng(1)
    for _ in range(10):
        x = np.concatenate([rng.uniform(-0.5, 0.5, 3), rng.normal(size=3)])
        th = rng.uniform(-10, 10)
        mod = pin.Model(model)
        jid = mod.getJointId("hip_torso")
        Y = mod.inertias[jid]
        mod.inertias[jid] = pin.Inertia(biped3.TORSO_MASS + th, Y.lever, Y.inertia)
        d = mod.createData()
        pin.centerOfMass(mod, d, coords @ x[:3], coords @ x[3:])
        cx, vx = (float(v) for v in com(x, th))
        assert abs(cx - d.com[0][0]) < 1e-12 and abs(vx - d.vcom[0][0]) < 1e-12


def test_upright_is_an_unstable_equilibrium_and_theta_is_torso_mass():
    m = biped3.nominal_model()
    assert np.allclose(np.asarray(m.f(np.zeros(6), np.zeros(3), np.zeros(3), 5.0, 0)).ravel(), 0, atol=1e-12)
    x = np.array([0.05, 0, 0, 0, 0, 0])
    a0 = np.asarray(m.f(x, np.zeros(3), np.zeros(3), 0.0, 0)).ravel()
    a1 = np.asarray(m.f(x, np.zeros(3), np.zeros(3), 10.0, 0)).ravel()
    assert a0[3] > 0  # leaning forward accelerates forward
    assert not np.allclose(a0, a1)
    np.testing.assert_allclose(m.numeric(x, np.zeros(3), np.zeros(3), [10.0]), a1, rtol=1e-10, atol=1e-12)


def test_spec_defaults_and_errors():
    sys_ = biped3.SYSTEM
    pr = sys_.problem("mm_filter")
    # Thesis §6.2: 18 states = 6 nominal + 6 for the filtered copy + 2 per filter.
    assert [m.nx for m in pr.models] == [6, 12]
    lo, hi = pr.bounds("u")
    assert np.all(hi == 500) and np.all(lo == -500)
    assert sys_.spec("single").theta_ub == [10.0]
    with pytest.raises(ValueError, match="Q: biped3 has 6 outputs"):
        sys_.problem("single", Q=[1.0])


@pytest.fixture(scope="module")
def single():
    pr = biped3.SYSTEM.problem("single")
    return pr, make_solver("nominal", certify=False).build(pr)


@pytest.mark.parametrize("k", range(3))
def test_nominal_solves_resimulate_with_pinocchio(single, k):
    pr, solver = single
    sol = solver.solve(X0S[k])
    assert sol.status == "optimal", sol.message
    _, _, defect = resimulate_pin(pr, sol)
    assert defect < 1e-5, defect
    assert np.abs(sol.u).max() <= 500 + 1e-6
    # It balances: the final state is much closer to upright than the start.
    assert np.abs(sol.x[0][-1][:3]).max() < 0.5 * max(np.abs(X0S[k][:3]).max(), 0.05)


def test_torque_bound_is_active_and_respected():
    pr = biped3.SYSTEM.problem("single", u_lb=[-150.0] * 3, u_ub=[150.0] * 3)
    # Bounded between nodes too, so the saturated control re-simulates onto the plan.
    sol = make_solver("nominal", certify=False, bound_checks=7).build(pr).solve(X0S[1])
    assert sol.status == "optimal", sol.message
    assert np.abs(sol.u).max() <= 150 + 1e-6
    assert np.abs(sol.u).max() >= 150 - 1e-3  # the bound binds, so the check means something
    assert resimulate_pin(pr, sol)[2] < 1e-4


def test_two_model_filter_design_solves_and_both_models_resimulate():
    pr = biped3.SYSTEM.problem("mm_filter", nodes=10)  # converges in ~40 iterations; N = 20 creeps (report)
    sol = make_solver("nominal", certify=False).build(pr).solve(X0S[0])
    assert sol.status == "optimal", sol.message
    assert sol.x[1].shape[1] == 12
    for a in (0, 1):  # measured 1.1e-3 / 5.4e-4 at N = 10: discretisation, not dynamics, error
        assert resimulate_pin(pr, sol, a)[2] < 5e-3


@pytest.fixture(scope="module")
def two_model_mesh():
    return biped3.SYSTEM.problem("mm_filter", nodes=7, intervals=10, theta_pieces=5)


def test_two_model_design_on_a_mesh_needs_the_square_transcription(two_model_mesh):
    pr = two_model_mesh
    full = make_solver("nominal", certify=False, max_iter=150).build(pr).solve(X0S[0])
    # creeps: the shared control absorbs 18 conditions per interval
    # (docs/findings/two-model-full-transcription-creeps.md)
    assert full.status == "failed"
    sol = make_solver("nominal", certify=False, transcription="square").build(pr).solve(X0S[0])
    assert sol.status == "optimal" and sol.iterations < 30, sol.message
    # measured 1e-4 on the joints, 0.25 % of the filter's torque rates (which reach 2500 N·m/s)
    for a in (0, 1):
        assert relative_pin_defect(pr, sol, a) < 1e-2


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("RTLIB_ROBOT_KNIFE_EDGE") != "1",
                    reason="documents a non-convergence (150 iterations of a biped3 two-model MCP, about 1.5 "
                           "minutes); test_mcp_control_modes_limit_a_two_model_control runs the same code path; "
                           "set RTLIB_ROBOT_KNIFE_EDGE=1")
@pytest.mark.xfail(strict=True, reason="knife-edge from a cold start: with 2 OpenBLAS threads it converged (61 "
                   "iterations, acceptable level), with rtlib's 1 thread it had not converged after 500 "
                   "(docs/findings/two-model-mcp-knife-edge.md)")
def test_robust_two_model_mcp_converges_with_three_control_modes(two_model_mesh):
    pr = two_model_mesh
    # converged in 61 iterations with 2 threads; the cap keeps the expected failure short
    sol = make_solver("mcp", certify=False, control_modes=3, max_iter=150).build(pr).solve(X0S[0])
    assert sol.status == "optimal", sol.message
    assert sol.extras["saddle_check"]["ok"], sol.extras["saddle_check"]
    nominal = make_solver("nominal", certify=False, transcription="square").build(pr).solve(X0S[0])
    assert sol.cost > nominal.cost  # the claim is against the worst w and θ, above the calm cost
    for a in (0, 1):
        assert relative_pin_defect(pr, sol, a) < 2e-2


def test_mcp_control_modes_limit_a_two_model_control():
    """The opt-in test above at toy2d's size: MCP on a two-model mesh problem with
    control_modes = 3 keeps the shared control to 3 Legendre modes per interval (with the
    default 4 it does not) and returns a checked saddle point above the calm cost."""
    pr = get_system("toy2d").problem("mm_filter", nodes=6, intervals=3, theta_pieces=3)
    x0 = np.array([1.0, 1.0])
    P = legendre_high_modes(pr.transcription, 3)
    sol = make_solver("mcp", certify=False, control_modes=3).build(pr).solve(x0)
    assert sol.status == "optimal", sol.message
    assert sol.extras["saddle_check"]["ok"], sol.extras["saddle_check"]
    assert np.abs(P @ sol.u).max() < 1e-6 * max(1.0, np.abs(sol.u).max())
    four = make_solver("mcp", certify=False).build(pr).solve(x0)
    assert four.status == "optimal" and np.abs(P @ four.u).max() > 1e-3
    nominal = make_solver("nominal", certify=False, transcription="square").build(pr).solve(x0)
    assert sol.cost > nominal.cost


def test_coarse_to_fine_warm_start_reduces_iterations():
    coarse = biped3.SYSTEM.problem("single", nodes=8)
    fine = biped3.SYSTEM.problem("single", nodes=30)
    s8 = make_solver("nominal", certify=False).build(coarse).solve(X0S[1])
    solver = make_solver("nominal", certify=False).build(fine)
    cold = solver.solve(X0S[1])
    warm = solver.solve(X0S[1], warm_start=s8)
    assert cold.status == warm.status == "optimal"
    assert warm.iterations < cold.iterations
    assert abs(warm.cost - cold.cost) <= 1e-6 * max(1.0, abs(cold.cost))


@pytest.mark.slow
def test_mcp_thesis_formulation_is_flagged_not_a_saddle_point():
    """θ free at the nodes with first-order conditions only (thesis §4.3 as written): the
    outer minimisation picks a stationary point that is a minimum in θ (a light torso its
    own control balances, claimed ≈ 0.10 at N = 15 against 4.8 for the calm adversary
    with θ nominal). The solve must not report that as a solution."""
    pr = biped3.SYSTEM.problem("single", nodes=15)
    sol = make_solver("mcp", certify=False, theta_mode="nodes").build(pr).solve(X0S[0])
    assert sol.status == "failed", sol.message
    assert "not a saddle point" in sol.message and "calm adversary" in sol.message, sol.message
    chk = sol.extras["saddle_check"]
    assert sol.cost < chk["calm_cost"]


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="MCP without θ(t) rounds returns a checked saddle point of the discrete "
                   "game with θ constant at its vertices, but not a robust control of the robot: at N = 15 the plan "
                   "does not re-simulate (defect 0.14 rad); at N = 30 it does (7e-5) but its certified worst case "
                   "over time-varying θ(t) is 2.17 against the nominal control's 2.03. The robust biped solve that "
                   "works is MCP with theta_rounds on a 10 × 7 mesh (tests/offline/test_theta_rounds.py)")
def test_mcp_robust_solve_succeeds():
    pr = biped3.SYSTEM.problem("single", nodes=15)
    nom = make_solver("nominal", certify=False).build(pr).solve(X0S[0])
    sol = make_solver("mcp", certify=False).build(pr).solve(X0S[0], warm_start=nom)
    assert sol.status == "optimal", sol.message
    # max over (w, θ) of J(u, ·) ≥ J(u, w = 0, θ) ≥ 0: a negative robust cost cannot be a maximum.
    assert sol.cost >= 0.0, sol.cost
    assert resimulate_pin(pr, sol)[2] < 1e-3
    assert np.abs(sol.u).max() <= 500 + 1e-6
    certify(pr, sol)
    certify(pr, nom)
    assert sol.worst_case_cost < nom.worst_case_cost, (sol.worst_case_cost, nom.worst_case_cost)
    assert abs(sol.gap) < 0.05, (sol.cost, sol.worst_case_cost)
