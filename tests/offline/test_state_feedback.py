"""offline.models.state_feedback: the feedforward under u = v + K(x − x_op), on toy2d and
on the pushed box with its ground contact."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from offline.models.feedback import lqr_gain
from offline.models.state_feedback import StateFeedbackProblem, with_state_feedback
from offline.problem import SpecError
from offline.solvers import make_solver
from offline.systems import get_system

X0 = np.array([0.8, -0.6])


@pytest.fixture(scope="module")
def toy():
    return get_system("toy2d").problem("single", nodes=20)


def test_the_model_and_the_cost_play_v_plus_K_of_x_minus_x_op(toy):
    K, x_op = lqr_gain(toy), np.array([0.3, -0.1])
    sf = with_state_feedback(toy, K, x_op)
    assert isinstance(sf, StateFeedbackProblem) and sf.nu == toy.nu and sf.nominal.nx == 2
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, v, w, th = rng.normal(size=2), rng.normal(size=1), rng.normal(size=1), rng.normal(size=1) * 0.1
        u = v + K @ (x - x_op)
        np.testing.assert_allclose(np.asarray(sf.nominal.f(x, v, w, th, 0.0)).ravel(),
                                   np.asarray(toy.nominal.f(x, u, w, th, 0.0)).ravel(), rtol=1e-12, atol=1e-12)
        assert float(sf.stage_cost(sf.nominal, x, v, w)) == pytest.approx(float(toy.stage_cost(toy.nominal, x, u, w)),
                                                                          rel=1e-12)
    np.testing.assert_allclose(sf.feedforward(np.tile(x_op, (3, 1)) + 1.0, np.ones((3, 1))),
                               np.ones((3, 1)) - K.sum(axis=1), rtol=1e-12)


def test_nominal_solution_is_the_original_reparametrised(toy):
    """On the collocation nodes u = v + K(x − x_op) is a change of variables, so the nominal
    optimum is the original's and its played control the original's u."""
    K = lqr_gain(toy)
    sf = with_state_feedback(toy, K, np.zeros(2))
    solver = make_solver("nominal", certify=False)
    ref = solver.build(toy).solve(X0)
    sol = solver.build(sf).solve(X0)
    assert ref.success and sol.success
    assert sol.cost == pytest.approx(ref.cost, rel=1e-6)
    np.testing.assert_allclose(sol.x[0], ref.x[0], atol=1e-5)
    np.testing.assert_allclose(sf.played(sol.x[0], sol.u), ref.u, atol=1e-4)
    np.testing.assert_allclose(sf.feedforward(ref.x[0], ref.u), sol.u, atol=1e-4)


def test_best_response_equals_a_closed_loop_simulation(toy):
    """The certificate's best response on the transformed problem is the worst case of the
    feedforward under the gain: its cost equals a solve_ivp run of u = v + K(x − x_op) under
    the worst (w, θ) it found."""
    from offline.certify import BestResponse
    from library_db.trajectory import interpolate

    K = lqr_gain(toy)
    sf = with_state_feedback(toy, K, np.zeros(2))
    sol = make_solver("nominal", certify=False).build(sf).solve(X0)
    br = BestResponse(sf, intervals=150, substeps=2, method="single-shooting", cold_starts="nominal,theta_ub")
    worst = br.solve(X0, sol.t, sol.u)
    f, dt = toy.nominal.f, toy.horizon / br.grid.intervals

    def rhs(t, s):
        k = min(int(t / dt), br.grid.intervals - 1)
        w, th, x = worst.scenario.w[k], worst.scenario.theta[k], s[:2]
        u = np.asarray(interpolate(sol.t, sol.u, t)).ravel() + K @ x
        return np.concatenate([np.asarray(f(x, u, w, th, t)).ravel(), [float(toy.stage_cost(toy.nominal, x, u, w))]])

    out = solve_ivp(rhs, (0.0, toy.horizon), np.concatenate([X0, [0.0]]), rtol=1e-10, atol=1e-12, max_step=dt / 4)
    direct = out.y[2, -1] + float(toy.terminal_cost(toy.nominal, out.y[:2, -1]))
    assert worst.cost == pytest.approx(direct, rel=1e-5)


def test_contact_right_hand_side_plays_the_law_and_the_exchange_runs_on_it():
    """The box's contact model gets the law in f and in its numeric twin; the exchange solve
    of the transformed problem converges and its plan meets the contact conditions."""
    from tests.offline.test_exchange_contact import box_problem

    pr = box_problem()
    K = np.zeros((3, 6))
    K[0, 0], K[0, 3] = -4.0, -2.0  # a spring-damper along the push
    x_op = np.zeros(6)
    sf = with_state_feedback(pr, K, x_op)
    c0, c1 = pr.extras["contact"], sf.extras["contact"]
    x, v, w, th, lam = (np.array([0.02, 0, 0, 0.1, 0, 0]), np.array([0.1, 0, 0.5]), np.array([0.3]),
                        np.array([0.05]), np.array([0.9, 0.1, 0.0]))
    u = v + K @ (x - x_op)
    ref = np.asarray(c0.f(x, u, w, th, 0.0, lam)).ravel()
    np.testing.assert_allclose(np.asarray(c1.f(x, v, w, th, 0.0, lam)).ravel(), ref, rtol=1e-12)
    np.testing.assert_allclose(c1.numeric(x, v, w, th, 0.0, lam), ref, rtol=1e-12)
    built = make_solver("exchange", max_rounds=4, gap_tol=1e-2, scenario_intervals=10, certify_starts=0,
                        certify_cold_starts="nominal,theta_ub", certify_extra_starts=0).build(sf)
    sol = built.solve(np.zeros(6))
    assert sol.status == "not_certified", sol.message
    assert sol.message.startswith("contact: the compliant-ground best response is within")
    worst = sol.extras["contact"]["conditions"]
    assert min(c["min_gap"] for c in worst) > -1e-6


def test_refuses_what_it_cannot_transform(toy):
    K = lqr_gain(toy)
    with pytest.raises(SpecError, match="K: expected shape"):
        with_state_feedback(toy, np.zeros((2, 2)), np.zeros(2))
    with pytest.raises(SpecError, match="x_op: expected 2 states"):
        with_state_feedback(toy, K, np.zeros(3))
    with pytest.raises(SpecError, match="finite"):
        with_state_feedback(toy, K, np.array([np.nan, 0.0]))
    with pytest.raises(SpecError, match="already a state-feedback"):
        with_state_feedback(with_state_feedback(toy, K, np.zeros(2)), K, np.zeros(2))
    mm = get_system("toy2d").problem("mm_theta")
    with pytest.raises(SpecError, match="single-model"):
        with_state_feedback(mm, K, np.zeros(2))
