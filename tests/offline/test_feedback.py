"""Feedback min–max transformation (offline.models.feedback) on toy2d."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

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
    with pytest.raises(SpecError, match="single-model"):
        with_feedback(get_system("toy2d").problem("mm_theta", nodes=10))
    with pytest.raises(SpecError, match="K: expected shape"):
        with_feedback(toy, np.zeros((2, 2)))
    with pytest.raises(SpecError, match="already"):
        with_feedback(with_feedback(toy))
    with pytest.raises(SpecError, match="plant states"):
        with_feedback(toy).lift_state([1.0, 2.0, 3.0])
