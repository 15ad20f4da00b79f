"""The HJI value-function feedback (thesis Ch. 3, Fig. 6.2) as a harness controller."""

import numpy as np
import pytest

from clients.sim.catalog import get_scenario
from clients.sim.context import Context
from clients.sim.controllers import ValueFunctionFeedback
from clients.sim.runner import build_controller, simulate


def test_value_function_controller_steers_toy2d_home_and_beats_doing_nothing():
    sc = get_scenario("toy2d-nodist").model_copy(update={"duration": 6.0})
    ctx = Context()
    ctrl = build_controller("value-function", sc, ctx)
    assert isinstance(ctrl, ValueFunctionFeedback) and ctrl.vf.success
    rec = simulate(sc, ctrl, ctx)
    assert rec.metrics["reason"] in ("ok",) or rec.metrics["reason"].startswith("final error")
    x_end = np.abs(rec.x[-1]).max()
    u = np.asarray(rec.u)
    lo, hi = ctx.problem(sc).bounds("u")
    assert np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12)
    # the same run with zero torque: the feedback must do measurably better
    from clients.sim.controllers import Controller

    class Zero(Controller):
        name = "zero"

        def control(self, t, x):
            return np.zeros(1)

    idle = simulate(sc, Zero(), ctx)
    assert x_end < 0.5 * np.abs(idle.x[-1]).max()
    assert rec.metrics["cost"] < idle.metrics["cost"]
    # built once per problem: a second controller reuses the Galerkin solve
    assert build_controller("value-function", sc, ctx).vf is ctrl.vf


def test_value_function_controller_names_the_systems_it_supports():
    sc = get_scenario("kr5-s1")
    with pytest.raises(ValueError, match="'value-function' supports the systems toy2d, biped3"):
        build_controller("value-function", sc, Context())
