"""Feedback min–max transformation (offline.models.feedback) on toy2d."""

from __future__ import annotations

import hashlib
import json

import casadi as ca
import numpy as np
import pytest
from dataclasses import replace

from scipy.integrate import solve_ivp

from offline.buildcache import problem_fingerprint
from offline.models.feedback import FeedbackProblem, lqr_gain, with_feedback
from offline.problem import SpecError
from offline.simulate import simulate
from offline.solvers import make_solver
from offline.systems import get_system

X0 = np.array([0.8, -0.6])


@pytest.fixture(scope="module")
def toy():
    return get_system("toy2d").problem("single", nodes=20)


def test_lqr_gain_stabilises_the_linearisation(toy):
    from offline.models.feedback import linearise

    A, B, _ = linearise(toy)
    K = lqr_gain(toy)
    assert K.shape == (1, 2)
    assert np.all(np.linalg.eigvals(A + B @ K).real < 0)
    # a dearer control gives a softer gain
    assert np.linalg.norm(lqr_gain(toy, r_scale=100.0)) < np.linalg.norm(K)


@pytest.mark.parametrize("gain", ["zero", "lqr"])
def test_nominal_solution_equals_the_original(toy, gain):
    """With w = 0 and θ nominal x = x̄, so u = v whatever K is."""
    K = np.zeros((1, 2)) if gain == "zero" else lqr_gain(toy)
    fb = with_feedback(toy, K)
    solver = make_solver("nominal", certify=False)
    ref = solver.build(toy).solve(X0)
    sol = solver.build(fb).solve(fb.lift_state(X0))
    assert ref.success and sol.success
    np.testing.assert_allclose(sol.cost, ref.cost, rtol=1e-6)
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-5)
    np.testing.assert_allclose(sol.x[0][:, :2], ref.x[0], atol=1e-6)
    np.testing.assert_allclose(fb.nominal_states(sol.x[0]), ref.x[0], atol=1e-6)


def test_augmented_dynamics_match_a_direct_closed_loop_simulation(toy):
    K = lqr_gain(toy)
    fb = with_feedback(toy, K)
    f = toy.nominal.f
    th = np.array([0.4])

    def v(t):
        return np.array([0.5 * np.sin(3.0 * t) - 0.2])

    def w(t):
        return np.array([0.3 * np.cos(2.0 * t)])

    def rhs(t, y):  # the plant under u = v + K(x − x̄), x̄ the nominal model under v alone
        x, xb = y[:2], y[2:]
        u = v(t) + K @ (x - xb)
        return np.concatenate([np.asarray(f(x, u, w(t), th, t)).ravel(),
                               np.asarray(f(xb, v(t), 0.0, toy.theta_nominal, t)).ravel()])

    times = np.linspace(0.0, 2.0, 21)
    ref = solve_ivp(rhs, (0, 2.0), np.r_[X0, X0], t_eval=times, rtol=1e-10, atol=1e-12).y.T

    def vec(fn):
        return lambda tt: np.stack([fn(s) for s in np.atleast_1d(tt)])

    got = simulate(fb.nominal, fb.lift_state(X0), 2.0, vec(v), vec(w), lambda tt: np.tile(th, (len(tt), 1)), times,
                   steps=4000)
    np.testing.assert_allclose(got, ref, atol=1e-7)
    assert np.max(np.abs(got[:, :2] - got[:, 2:])) > 1e-2  # the disturbance did separate x from x̄


def test_stage_cost_is_the_original_cost_of_the_played_control(toy):
    K = lqr_gain(toy)
    fb = with_feedback(toy, K)
    z = np.array([0.3, -0.2, 0.1, 0.05])
    v, w = np.array([0.7]), np.array([0.2])
    u = v + K @ (z[:2] - z[2:])
    got = float(fb.stage_cost(fb.nominal, z, v, w))
    want = float(toy.stage_cost(toy.nominal, z[:2], u, w))
    assert got == pytest.approx(want, rel=1e-12)
    np.testing.assert_allclose(fb.played(z, v), u)
    assert not np.isclose(want, float(toy.stage_cost(toy.nominal, z[:2], v, w)))


def test_the_certificate_reads_the_feedback_game(toy):
    """MCP and its certificate run on the transformed problem as on any other."""
    fb = with_feedback(toy)
    assert isinstance(fb, FeedbackProblem) and fb.nominal.nx == 4
    sol = make_solver("mcp", certify=True).build(fb).solve(fb.lift_state(X0))
    assert sol.success, sol.message
    assert np.isfinite(sol.worst_case_cost) and sol.gap < 0.05


def test_refuses_what_it_cannot_transform(toy):
    bad = replace(toy.nominal, name="scaled", lift=2.0 * np.eye(2))
    with pytest.raises(SpecError, match="lift of 'scaled' must select"):
        with_feedback(replace(toy, models=(toy.nominal, bad)))
    with pytest.raises(SpecError, match="K: expected shape"):
        with_feedback(toy, np.zeros((2, 2)))
    with pytest.raises(SpecError, match="already"):
        with_feedback(with_feedback(toy))
    with pytest.raises(SpecError, match="plant states"):
        with_feedback(toy).lift_state([1.0, 2.0, 3.0])


#: problem_fingerprint of with_feedback(toy2d single, nodes=20) as built by main before
#: multi-model feedback (9bd6bce), CasADi 3.8.2: the single-model path must not move
SINGLE_FINGERPRINT = {"3.8.2": "504e25e1e8a43d4d4344cf0c8b9c1ffa3ce922562aa458f359e9b869840cffd8"}


def test_single_model_problem_is_unchanged(toy):
    fb = with_feedback(toy)
    assert fb.spec.config_hash() == toy.spec.config_hash()
    if ca.__version__ not in SINGLE_FINGERPRINT:
        pytest.skip(f"fingerprint recorded for CasADi {', '.join(SINGLE_FINGERPRINT)}, not {ca.__version__}")
    got = hashlib.sha256(json.dumps(problem_fingerprint(fb), sort_keys=True).encode()).hexdigest()
    assert got == SINGLE_FINGERPRINT[ca.__version__]


@pytest.fixture(scope="module")
def twin(toy):
    """toy2d with an identical second model (costs summed)."""
    copy = replace(toy.nominal, name="copy")
    return replace(toy, models=(toy.nominal, copy), spec=toy.spec.model_copy(update={"aggregate": "sum"}), extras={})


def test_identical_models_reduce_to_the_nominal_prediction(toy, twin):
    """w = 0, θ nominal: every model's x equals x̄ and plays v, so the plan is the single model's."""
    fb = with_feedback(twin, lqr_gain(toy))
    assert [m.nx for m in fb.models] == [4, 4]
    solver = make_solver("nominal", certify=False)
    ref = solver.build(toy).solve(X0)
    sol = solver.build(fb).solve(fb.lift_state(X0))
    assert ref.success and sol.success
    np.testing.assert_allclose(sol.cost, 2 * ref.cost, rtol=1e-6)
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-5)
    for k, m in enumerate(fb.models):
        np.testing.assert_allclose(sol.x[k][:, :2], ref.x[0], atol=1e-6)
        np.testing.assert_allclose(fb.nominal_states(sol.x[k], m), ref.x[0], atol=1e-6)


@pytest.fixture(scope="module")
def filtered():
    return get_system("toy2d").problem("mm_filter", nodes=10)


def test_each_model_plays_v_plus_K_of_its_own_plant_states(filtered):
    K = lqr_gain(filtered)
    fb = with_feedback(filtered, K)
    nom, filt = filtered.models
    fnom, ffilt = fb.models
    assert (ffilt.nx, ffilt.lift.shape) == (6, (6, 4))  # (x₁, y, ẏ per input, x̄)
    np.testing.assert_array_equal(ffilt.lift @ fb.lift_state(X0), np.r_[X0, 0.0, 0.0, X0])
    rng = np.random.default_rng(3)
    z0, z1 = rng.normal(size=4), rng.normal(size=6)
    v, w, th = np.array([0.7]), np.array([0.2]), np.array([0.4])
    u0 = v + K @ (z0[:2] - z0[2:])
    u1 = v + K @ (z1[:2] - z1[4:])  # the filter states z1[2:4] do not enter the feedback
    np.testing.assert_allclose(fb.played(z0, v, fnom), u0)
    np.testing.assert_allclose(fb.played(z1, v, ffilt), u1)
    np.testing.assert_allclose(np.asarray(ca.evalf(fb.played(ca.DM(z1), ca.DM(v), ffilt))).ravel(), u1)
    np.testing.assert_allclose(fb.nominal_states(z1, ffilt), z1[4:])
    want = np.r_[np.asarray(filt.f(z1[:4], u1, w, th, 0.3)).ravel(),
                 np.asarray(nom.f(z1[4:], v, 0.0, filtered.theta_nominal, 0.3)).ravel()]
    np.testing.assert_allclose(np.asarray(ffilt.f(z1, v, w, th, 0.3)).ravel(), want, rtol=1e-12)
    got = float(fb.stage_cost(ffilt, z1, v, w))
    assert got == pytest.approx(float(filtered.stage_cost(filt, z1[:4], u1, w)), rel=1e-12)
    assert float(fb.terminal_cost(ffilt, z1)) == pytest.approx(float(filtered.terminal_cost(filt, z1[:4])), rel=1e-12)
    with pytest.raises(SpecError, match="not a model of this feedback problem"):
        fb.played(z1, v, filt)


def test_filtered_model_matches_a_direct_closed_loop_simulation(filtered):
    """The filtered plant under u = v + K(x − x̄), x̄ the nominal model under v: one ODE by hand."""
    K = lqr_gain(filtered)
    fb = with_feedback(filtered, K)
    nom, filt = filtered.models
    th = np.array([0.4])

    def v(t):
        return np.array([0.5 * np.sin(3.0 * t) - 0.2])

    def w(t):
        return np.array([0.3 * np.cos(2.0 * t)])

    def rhs(t, y):
        x, xb = y[:4], y[4:]
        u = v(t) + K @ (x[:2] - xb)
        return np.concatenate([np.asarray(filt.f(x, u, w(t), th, t)).ravel(),
                               np.asarray(nom.f(xb, v(t), 0.0, filtered.theta_nominal, t)).ravel()])

    times = np.linspace(0.0, 2.0, 21)
    y0 = fb.models[1].lift @ fb.lift_state(X0)
    ref = solve_ivp(rhs, (0, 2.0), y0, t_eval=times, rtol=1e-10, atol=1e-12).y.T

    def vec(fn):
        return lambda tt: np.stack([fn(s) for s in np.atleast_1d(tt)])

    got = simulate(fb.models[1], y0, 2.0, vec(v), vec(w), lambda tt: np.tile(th, (len(tt), 1)), times, steps=4000)
    np.testing.assert_allclose(got, ref, atol=1e-7)
    assert np.max(np.abs(got[:, :2] - got[:, 4:])) > 1e-2


def test_the_certificate_reads_the_two_model_feedback_game(filtered):
    fb = with_feedback(filtered)
    sol = make_solver("mcp", certify=True).build(fb).solve(fb.lift_state(X0))
    assert sol.success, sol.message
    assert len(sol.x) == 2 and np.isfinite(sol.worst_case_cost) and sol.gap < 0.05


def test_robot_twin_of_the_filtered_feedback_model_matches_its_casadi_dynamics():
    pr = get_system("biped3").problem("mm_filter", nodes=7, intervals=2)
    fb = with_feedback(pr)
    m = fb.models[1]
    assert m.nx == 18 and m.numeric is not None
    rng = np.random.default_rng(5)
    z = np.r_[0.05 * rng.normal(size=6), 20.0 * rng.normal(size=6), 0.05 * rng.normal(size=6)]
    v, w, th = 30.0 * rng.normal(size=3), 5.0 * rng.normal(size=3), np.array([4.0])
    np.testing.assert_allclose(m.numeric(z, v, w, th, 0.2), np.asarray(m.f(z, v, w, th, 0.2)).ravel(),
                               rtol=1e-9, atol=1e-9)


def test_lqr_gain_leaves_a_clock_out_and_is_zero_on_it():
    """kr5's state ends in a clock (τ̇ = 1, read only by h): the Riccati equation of the full
    state has no stabilising solution; the gain is the LQR of the arm's 12 states."""
    from scipy.linalg import solve_continuous_are

    from offline.models.feedback import clock_states, holding_control, linearise
    from offline.systems import get_system
    from offline.systems.kr5 import reference_state

    # the scenarios' robust problem: h = (p_ee − p_ref, q̇, q − q_ref) weighs every joint (the
    # flange position alone leaves a6 undetectable)
    kr5 = get_system("kr5").problem("single", nodes=8, horizon=0.5, Q=[1e4] * 3 + [0.1] * 6 + [10.0] * 6,
                                    options={"joint_speed_output": 1.0, "posture_output": 1.0})
    A, B, C = linearise(kr5)
    assert clock_states(A, B).tolist() == [12]
    with pytest.raises(Exception):
        solve_continuous_are(A, B, C.T @ kr5.Q @ C, kr5.R)
    x = reference_state(0.0)
    x[6:12] = 0.0
    for at in (None, x):
        K = lqr_gain(kr5, r_scale=10.0, x=at)
        assert K.shape == (6, 13) and np.all(np.isfinite(K))
        np.testing.assert_array_equal(K[:, 12], 0.0)
        A, B, _ = linearise(kr5, at, None if at is None else holding_control(kr5, at))
        assert np.all(np.linalg.eigvals(A[:12, :12] + B[:12] @ K[:, :12]).real < 0)
    # at rest under the holding torque the arm's accelerations vanish
    A0 = np.asarray(kr5.nominal.f(x, holding_control(kr5, x), np.zeros(6), kr5.theta_nominal, 0.0), float).ravel()
    np.testing.assert_allclose(A0[6:12], 0.0, atol=1e-8)
    # a system without a clock keeps every state: the toy's gain is unchanged by the reduction
    toy = get_system("toy2d").problem("single", nodes=8)
    assert clock_states(*linearise(toy)[:2]).size == 0


def test_tracking_best_response_is_the_plans_worst_case_under_its_tracking_gain(toy):
    """A plan played as u = sat(v + K(x − x_ref)) about its own states: with K = 0 its best
    response is the held plan's; with the LQR gain it is another one, and its cost on the
    worst (w, θ) equals a direct closed-loop simulation of that controller (solve_ivp)."""
    from offline.certify import BestResponse
    from offline.models.feedback import TrackingProblem, with_tracking
    from library_db.trajectory import interpolate

    sol = make_solver("nominal", certify=False).build(toy).solve(X0)
    assert sol.success
    held = BestResponse(toy, intervals=150, substeps=2, method="single-shooting", cold_starts="nominal,theta_ub")
    ref = held.solve(X0, sol.t, sol.u)
    zero = with_tracking(toy, np.zeros((1, 2)))
    assert isinstance(zero, TrackingProblem) and zero.nu == 3
    br0 = BestResponse(zero, intervals=150, substeps=2, method="single-shooting", cold_starts="nominal,theta_ub")
    got = br0.solve(X0, sol.t, zero.tracking_nodes(sol.u, sol.x[0]))
    assert got.cost == pytest.approx(ref.cost, rel=1e-6)
    K = lqr_gain(toy)
    tr = with_tracking(toy, K)
    br = BestResponse(tr, intervals=150, substeps=2, method="single-shooting", cold_starts="nominal,theta_ub")
    worst = br.solve(X0, sol.t, tr.tracking_nodes(sol.u, sol.x[0]))
    assert worst.cost < 0.99 * ref.cost  # the gain takes some of the worst case away
    lo, hi = toy.bounds("u")
    f, g = toy.nominal.f, br.grid
    dt = toy.horizon / g.intervals

    def rhs(t, s):
        k = min(int(t / dt), g.intervals - 1)
        w, th = worst.scenario.w[k], worst.scenario.theta[k]
        x = s[:2]
        x_ref = np.asarray(interpolate(sol.t, sol.x[0], t)).ravel()
        u = np.clip(np.asarray(interpolate(sol.t, sol.u, t)).ravel() + K @ (x - x_ref), lo, hi)
        xd = np.asarray(f(x, u, w, th, t)).ravel()
        return np.concatenate([xd, [float(toy.stage_cost(toy.nominal, x, u, w))]])

    out = solve_ivp(rhs, (0.0, toy.horizon), np.concatenate([X0, [0.0]]), rtol=1e-10, atol=1e-12, max_step=dt / 4)
    direct = out.y[2, -1] + float(toy.terminal_cost(toy.nominal, out.y[:2, -1]))
    assert worst.cost == pytest.approx(direct, rel=1e-5)
    with pytest.raises(SpecError, match="K: expected shape"):
        with_tracking(toy, np.zeros((2, 2)))
    with pytest.raises(SpecError, match="already a feedback or tracking"):
        with_tracking(tr, K)
