"""atlas15 push recovery in the harness: the compliant-ground plant, the push, the balance controllers."""

import numpy as np
import pytest
import scipy.linalg as sla

pytest.importorskip("pinocchio")

from clients.sim import atlas_plant as pl  # noqa: E402
from clients.sim import atlas_push as ap  # noqa: E402
from clients.sim.catalog import get_scenario  # noqa: E402
from clients.sim.context import Context  # noqa: E402
from clients.sim.runner import run  # noqa: E402
from offline.systems import atlas15  # noqa: E402


@pytest.fixture(scope="module")
def plant():
    return pl.plant()


def test_the_stand_load_puts_the_stance_centre_of_pressure_inside_and_the_wrench_matches_the_solvers(plant):
    x = pl.settled_stand(plant)
    u = atlas15.stand_torques(x[: plant.n])
    pos, vel = plant.corners(x[: plant.n], x[plant.n:])
    assert np.allclose(plant.ground_forces(pos, vel)[:, 2], atlas15.stand_load(), rtol=1e-3)
    assert plant.stance_margin(x, u) > 20.0
    # the stance wrench against the contact model's CasADi ground wrench (the solver's rows)
    n, c = plant.n, plant.contact
    a = plant.f(x, u, np.zeros(2), (0.0,), 0.0)[n:]
    lam = (plant.ground_forces(pos, vel)[:, [2, 0, 1]] / c.force_scale).ravel()
    W = np.asarray(c.ground_wrench(x[:n], x[n:], a, lam, [0.0])).ravel()
    assert np.allclose(plant.stance_wrench(x, u), W, rtol=1e-9, atol=1e-6)


def test_the_semi_implicit_step_converges_to_rk4_on_a_stiff_contact_transient(plant):
    """From the unsettled stand (sole on the surface, unloaded) the sole sinks onto its springs
    for 10 ms: first-order convergence to fine-step RK4 of the same right-hand side."""
    from offline.simulate import rk4_numeric

    x0 = plant.x_stand.copy()
    n = plant.n
    u = atlas15.stand_torques(x0[:n])
    x_rk = rk4_numeric(lambda s, y: plant.f(y, u, np.zeros(2), (0.0,), s), 0.0, x0, 1e-5, 1000)
    d = np.abs(x_rk - x0)
    errors = []
    for h in (1e-4, 5e-5):
        x = x0.copy()
        for i in range(int(round(0.01 / h))):
            x = plant.advance(x, u, np.zeros(2), (0.0,), i * h, h)
        errors.append((np.abs(x - x_rk)[:n].max() / d[:n].max(), np.abs(x - x_rk)[n:].max() / d[n:].max()))
    assert errors[0][0] < 0.01 and errors[0][1] < 0.1  # the scenario's 0.1 ms step
    assert 0.4 < errors[1][0] / errors[0][0] < 0.6 and 0.4 < errors[1][1] / errors[0][1] < 0.6


def test_a_standing_robot_under_pd_stays_put_for_two_seconds():
    sc = get_scenario("atlas15-push").with_(pushes=[], duration=2.0)
    rec = run(sc, "atlas-pd", Context())
    m = rec.metrics
    assert m["success"], m["reason"]
    assert m["com_drop_m"] < 1e-3 and m["com_shift_m"] < 1e-3 and m["foot_slide_m"] < 1e-3
    assert np.max(np.abs(rec.x[-1, 15:])) < 1e-2  # at rest at the end
    assert m["stance_margin_min_n"] > 20.0


def test_the_push_jump_is_impulse_states_and_moves_the_com_by_the_impulse_over_the_mass(plant):
    from clients.sim.atlas_strategies import impulse_state

    P = 30.0
    x = plant.impulse(plant.x_stand, (0.0,), "torso", np.array([P, 0.0, 0.0]))
    assert np.allclose(x, impulse_state(P), atol=1e-9)
    _, vel = plant.corners(x[: plant.n], x[plant.n:])
    assert np.max(np.abs(vel)) < 1e-9  # the sole is held by the ground's impulse
    dv = plant.com(x)[1] - plant.com(plant.x_stand)[1]
    assert abs(plant.total_mass * dv[0] - P) < 0.05 * P  # the feet take little horizontal impulse
    # constraint impulses do no work: kinetic energy = ½ Pᵀ v_push⁺ (Kelvin)
    M = atlas15.mass_matrix(plant.x_stand[: plant.n])
    ke = 0.5 * x[plant.n:] @ M @ x[plant.n:]
    assert ke == pytest.approx(0.5 * P * (plant.push_jacobian(x[: plant.n]) @ x[plant.n:])[0], rel=1e-9)
    with pytest.raises(ValueError, match="pushes.link: atlas15 is pushed at its torso"):
        plant.impulse(plant.x_stand, (0.0,), "pelvis", np.zeros(3))


def test_a_short_force_pulse_gives_the_impulse_jump(plant):
    """The same impulse as a 2 ms force w on the compliant plant (no projection involved)."""
    P, tau = 20.0, 2e-3
    x = pl.settled_stand(plant)
    u = atlas15.stand_torques(x[: plant.n])
    v0 = plant.com(x)[1]
    h = 2.5e-5
    for i in range(int(round(tau / h))):
        x = plant.advance(x, u, np.array([P / tau, 0.0]), (0.0,), i * h, h)
    jump = plant.impulse(pl.settled_stand(plant), (0.0,), "torso", np.array([P, 0.0, 0.0]))
    dv_pulse, dv_jump = plant.com(x)[1] - v0, plant.com(jump)[1] - v0
    assert dv_pulse[0] == pytest.approx(dv_jump[0], rel=0.05)


def test_the_double_support_lqr_stabilises_the_linearisation_continuous_and_sampled(plant):
    K, A, B, N, u0 = ap.lqr_design()
    assert np.max(np.linalg.eigvals(A).real) > 5.0  # the stance leg buckles open loop
    assert np.max(np.linalg.eigvals(A - B @ K).real) < -0.5
    # sampled every control period (zero-order hold) on the same linearisation
    cp = get_scenario("atlas15-push").control_period
    E = sla.expm(np.block([[A, B], [np.zeros((B.shape[1], A.shape[0] + B.shape[1]))]]) * cp)
    Phi, Gam = E[: A.shape[0], : A.shape[0]], E[: A.shape[0], A.shape[0]:]
    assert np.max(np.abs(np.linalg.eigvals(Phi - Gam @ K))) < 1.0


def test_the_pd_and_the_lqr_hold_a_small_push():
    sc = get_scenario("atlas15-push").with_(pushes=[{"t": 0.05, "impulse": [5.0, 0.0, 0.0], "link": "torso"}],
                                            duration=0.8)
    for name in ("atlas-pd", "atlas-lqr"):
        m = run(sc, name, Context()).metrics
        assert m["success"], (name, m["reason"])
        assert m["com_velocity_change_mps"][0] == pytest.approx(5.0 / 172.5, rel=0.05)
        assert m["torso_pitch_excursion_rad"] < 0.05 and m["final_com_speed_mps"] < 0.05


def test_simulate_takes_the_push_as_p_at_t(tmp_path):
    import json

    import typer
    from typer.testing import CliRunner

    from clients.cli.sim import simulate

    app = typer.Typer()
    app.command("simulate")(simulate)
    app.command("other")(lambda: None)  # two commands: typer keeps the subcommand name
    args = ["simulate", "--scenario", "atlas15-push", "--controller", "atlas-lqr", "--duration", "0.1", "--out",
            str(tmp_path), "--no-plots"]
    r = CliRunner().invoke(app, args + ["--push", "5@0.02"])
    assert r.exit_code == 0, r.output
    rec = json.loads((tmp_path / "atlas15-push" / "atlas-lqr.json").read_text())
    assert rec["scenario"]["pushes"] == [{"t": 0.02, "impulse": [5.0, 0.0, 0.0], "link": "torso"}]
    assert rec["metrics"]["com_velocity_change_mps"][0] == pytest.approx(5.0 / 172.5, rel=0.05)
    r = CliRunner().invoke(app, args + ["--push", "5"])
    assert r.exit_code == 2 and "push: expected P@t" in r.output


def test_the_sole_projection_is_the_closest_supportable_torque(plant):
    """Just after a 20 N·s push, the LQR's torque less 300 N·m on the stance ankle's pitch
    asks the stance foot for a wrench it cannot transmit; the projection meets every support
    row with its margin and is the QP's minimiser (against SLSQP on the same QP, the
    wrench evaluated afresh at every trial torque)."""
    from scipy.optimize import minimize

    x = plant.impulse(pl.settled_stand(plant), (0.0,), "torso", np.array([20.0, 0.0, 0.0]))
    u = ap.BalanceLQR().control(0.0, x) - 300.0 * np.eye(plant.n)[atlas15.JOINTS.index("r_leg_aky")]
    assert plant.stance_margin(x, u) < -10.0
    margin = 20.0
    up = ap.sole_projection(plant, x, u, margin)
    assert plant.stance_margin(x, up) >= margin - 1e-6  # the wrench is affine in u: exact
    n = plant.n
    m, d = plant.model_for((0.0,))
    M = plant.pin.crba(m, d, x[:n])
    M = np.triu(M) + np.triu(M, 1).T
    H = np.linalg.inv(M)
    res = minimize(lambda du: 0.5 * du @ H @ du, np.zeros(n), jac=lambda du: H @ du, method="SLSQP",
                   constraints=[{"type": "ineq", "fun": lambda du: plant.stance_rows(plant.stance_wrench(x, u + du)) - margin}],
                   options={"ftol": 1e-12, "maxiter": 500})
    assert res.success
    cost = lambda du: 0.5 * du @ H @ du  # noqa: E731
    assert cost(up - u) == pytest.approx(cost(res.x), rel=1e-4)
    assert np.allclose(up, u + res.x, atol=1e-3 * np.abs(up - u).max())
    # a torque that already meets the rows is left alone
    u_ok = atlas15.stand_torques(x[:n])
    if plant.stance_margin(x, u_ok) >= margin:
        assert np.array_equal(ap.sole_projection(plant, x, u_ok, margin), u_ok)


def test_the_rhc_terminal_cost_is_the_lqr_value_of_the_plans_own_cost():
    from offline.buildcache import problem_fingerprint
    from offline.problem import SpecError

    pr = atlas15.SYSTEM.problem("contact", horizon=0.1, nodes=6, intervals=1, R=[1e-6] * atlas15.N)
    term = atlas15.SYSTEM.problem("contact", horizon=0.1, nodes=6, intervals=1, R=[1e-6] * atlas15.N,
                                  options={"terminal": 1.0})
    A, B, N, _ = atlas15.double_support_linearisation()
    n, r = atlas15.N, N.shape[1]
    Q = np.asarray(pr.spec.Q)
    Qz = sla.block_diag(N.T @ np.diag(Q[:n]) @ N, N.T @ np.diag(Q[n:]) @ N)
    R = np.diag(pr.spec.R)
    rng = np.random.default_rng(1)
    xs = pr.extras["x_stand"]
    m = term.nominal
    assert float(term.terminal_cost(m, xs)) == pytest.approx(0.0, abs=1e-12)
    # on a tangent displacement (q = q_stand + N a, q̇ = N b) it is ½ zᵀ S z with z = (a, b), S the
    # value of the LQR problem: ż = A z + B v, cost ½∫ zᵀ Qz z + vᵀ R v
    a, b = rng.normal(size=r) * 1e-2, rng.normal(size=r) * 1e-2
    z = np.concatenate([a, b])
    x = xs + np.concatenate([N @ a, N @ b])
    V = float(term.terminal_cost(m, x))
    S = sla.solve_continuous_are(A, B, Qz, R)
    assert V == pytest.approx(0.5 * z @ S @ z, rel=1e-6)
    # S is that value: along the optimal closed loop V̇ = −½ (zᵀ Qz z + vᵀ R v)
    K = np.linalg.solve(R, B.T @ S)
    v = -K @ z
    assert z @ S @ ((A - B @ K) @ z) == pytest.approx(-0.5 * (z @ Qz @ z + v @ R @ v), rel=1e-6)
    assert problem_fingerprint(term) != problem_fingerprint(pr)  # another build than the plain problem's
    assert float(pr.terminal_cost(pr.nominal, x)) == 0.0
    with pytest.raises(SpecError, match="options.terminal"):
        atlas15.SYSTEM.problem("single", options={"terminal": 1.0})


def test_the_projected_rhc_keeps_the_stance_foot_supported_right_after_a_push(plant):
    from clients.sim.atlas_rhc import AtlasNominalRHC, AtlasNominalRHCSole

    x = plant.impulse(plant.x_stand, (0.0,), "torso", np.array([20.0, 0.0, 0.0]))
    ctrl = AtlasNominalRHCSole()
    ctrl.reset(0.0, x)
    u = ctrl.control(0.0, x)  # plans from the pushed state
    plain = AtlasNominalRHC.control(ctrl, 0.0, x)  # the same plan, not projected
    assert plant.stance_margin(x, plain) < 0  # what the plain RHC asks of the foot cannot be held
    assert plant.stance_margin(x, u) >= 0
    assert np.allclose(u, np.clip(ap.sole_projection(plant, x, plain, ap.BalanceLQRSole.margin), ctrl.lqr.u_lo,
                                  ctrl.lqr.u_hi))


def test_rigid_state_removes_the_soles_motion_by_a_plastic_impact(plant):
    from clients.sim.atlas_rhc import rigid_state

    p = plant
    n = p.n
    x = p.impulse(p.x_stand, (0.0,), "torso", np.array([20.0, 0.0, 0.0]))
    np.testing.assert_allclose(rigid_state(x), x, atol=1e-9)  # consistent already: left alone
    Jc = p.contact_jacobian(x[:n], loaded_only=False)
    rng = np.random.default_rng(2)
    y = x.copy()
    y[n:] += np.linalg.pinv(Jc) @ rng.normal(0, 0.05, Jc.shape[0])  # the sole rocking on its springs
    r = rigid_state(y)
    assert np.abs(Jc @ r[n:]).max() < 1e-9
    m, d = p.model_for((0.0,))
    M = p.pin.crba(m, d, y[:n])
    M = np.triu(M) + np.triu(M, 1).T
    # the least kinetic-energy change among the velocities that keep the sole still, e.g. less
    # than the least-norm change in q̇
    least_norm = y[n:] - np.linalg.pinv(Jc) @ (Jc @ y[n:])
    dist = lambda v: (v - y[n:]) @ M @ (v - y[n:])  # noqa: E731
    assert dist(r[n:]) < dist(least_norm)
    for _ in range(5):
        other = r[n:] + (np.eye(n) - np.linalg.pinv(Jc) @ Jc) @ rng.normal(0, 1e-3, n)
        assert dist(r[n:]) <= dist(other)
