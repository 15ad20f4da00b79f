"""FeedbackRHC: the plan's feedforward plus K(x − x̄) between replans."""

import numpy as np
import pytest

from clients.sim.controllers import FeedbackRHC, OnlineRHC, plan_values
from clients.sim.systems import default_registry
from offline.models.feedback import lqr_gain, with_feedback
from offline.solvers import make_solver
from offline.systems import get_system

X0 = np.array([0.8, -0.6])


@pytest.fixture(scope="module")
def problem():
    return get_system("toy2d").problem(nodes=15)


def test_feedback_controller_plays_feedforward_plus_gain_on_the_deviation(problem):
    fb = with_feedback(problem)
    ctrl = FeedbackRHC("fb", fb, make_solver("nominal", certify=False), replan_period=0.1)
    plain = OnlineRHC("plain", problem, make_solver("nominal", certify=False), replan_period=0.1)
    for c in (ctrl, plain):
        c.reset(0.0, X0)
    u0, p0 = ctrl.control(0.0, X0), plain.control(0.0, X0)
    np.testing.assert_allclose(u0, p0, atol=1e-5)  # x = x̄ at the replan: u = v, the nominal plan's control
    sol = ctrl._last
    xbar = fb.nominal_states(plan_values(sol.t, sol.x[0], [0.05])[0])
    v = plan_values(sol.t, sol.u, [0.05])[0]
    on_plan = ctrl.control(0.05, xbar)
    np.testing.assert_allclose(on_plan, plain.control(0.05, xbar), atol=1e-5)
    pushed = xbar + np.array([0.01, -0.02])
    lo, hi = problem.bounds("u")
    np.testing.assert_allclose(ctrl.control(0.05, pushed), np.clip(v + lqr_gain(problem) @ (pushed - xbar), lo, hi),
                               atol=1e-9)
    assert ctrl.stats.replans == 1


def test_feedback_controller_needs_a_feedback_problem(problem):
    with pytest.raises(ValueError, match="FeedbackProblem"):
        FeedbackRHC("fb", problem, make_solver("nominal", certify=False))


def test_feedback_controllers_are_scenario_controllers():
    assert {"feedback-rhc", "feedback-nominal-rhc"} <= set(default_registry().controllers)


def test_two_model_feedback_controller_plays_the_nominal_models_deviation():
    """On a two-model feedback problem the controller feeds back the measured plant state
    against x̄ of the plan's nominal model (the filter states are the model's own)."""
    mm = get_system("toy2d").problem("mm_filter", nodes=10)
    fb = with_feedback(mm)
    ctrl = FeedbackRHC("fb-mm", fb, make_solver("nominal", certify=False), replan_period=0.1)
    ctrl.reset(0.0, X0)
    ctrl.control(0.0, X0)
    sol = ctrl._last
    assert len(sol.x) == 2
    xbar = fb.nominal_states(plan_values(sol.t, sol.x[0], [0.05])[0])
    np.testing.assert_allclose(fb.nominal_states(plan_values(sol.t, sol.x[1], [0.05])[0], fb.models[1]), xbar,
                               atol=1e-6)  # every model's copy of x̄ is one trajectory
    v = plan_values(sol.t, sol.u, [0.05])[0]
    pushed = xbar + np.array([0.01, -0.02])
    lo, hi = mm.bounds("u")
    np.testing.assert_allclose(ctrl.control(0.05, pushed), np.clip(v + lqr_gain(mm) @ (pushed - xbar), lo, hi),
                               atol=1e-9)


def test_two_model_feedback_is_a_scenario_controller():
    from clients.sim.scenario import CONTROLLERS

    assert "feedback-mm-filter-rhc" in default_registry().controllers and "feedback-mm-filter-rhc" in CONTROLLERS
