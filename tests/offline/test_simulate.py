"""The shared re-simulation pieces: the RK4 step, stage times of signals, the defect."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from offline.problem import Model
from offline.simulate import relative_defect, rk4_numeric, rk4_step, signal_time, simulate


def test_rk4_step_has_the_classical_amplification_factor_in_numpy_and_casadi():
    lam, h = -1.7, 0.3
    z = lam * h
    factor = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    y = rk4_step(lambda x, t, stage: lam * x, np.array([2.0]), 0.0, h)
    np.testing.assert_allclose(y, [2.0 * factor], rtol=1e-15)
    xs = ca.SX.sym("x")
    sym = ca.Function("step", [xs], [rk4_step(lambda x, t, stage: lam * x, xs, 0.0, h)])
    assert float(sym(2.0)) == pytest.approx(2.0 * factor, rel=1e-15)


def test_rk4_step_integrates_a_cubic_running_cost_exactly_and_reads_stages():
    seen = []

    def rhs(x, t, stage):
        seen.append(stage)
        return np.zeros(1), t**3

    _, cost = rk4_step(rhs, np.zeros(1), 0.5, 0.25)
    assert seen == [0, 1, 1, 2]
    assert cost == pytest.approx((0.75**4 - 0.5**4) / 4, rel=1e-14)


def test_rk4_numeric_takes_substeps_of_the_given_size():
    y = rk4_numeric(lambda t, y: np.array([1.0, 4 * t**3]), 1.0, np.zeros(2), 0.1, substeps=5)
    np.testing.assert_allclose(y, [0.5, 1.5**4 - 1.0], rtol=1e-14)


def test_signal_time_stays_inside_the_span():
    t = signal_time(np.array([0.0, 0.5, 1.0]), 0.0, 1.0, 1e-7)
    np.testing.assert_array_equal(t, [1e-7, 0.5, 1.0 - 1e-7])


def test_simulate_reads_a_jumping_signal_on_the_correct_side_of_its_break():
    x, u, w, th, t = (ca.SX.sym(n) for n in ("x", "u", "w", "theta", "t"))
    f = ca.Function("f", [x, u, w, th, t], [w], ["x", "u", "w", "theta", "t"], ["xdot"])
    m = Model(name="w-integrator", f=f, h=ca.Function("h", [x], [x]), state_names=("x",),
              x_lb=np.array([-np.inf]), x_ub=np.array([np.inf]), P=np.eye(1), lift=np.eye(1))
    zero = lambda tt: np.zeros((len(tt), 1))  # noqa: E731
    step = lambda tt: (np.asarray(tt) >= 0.5).astype(float)[:, None]  # noqa: E731
    xs = simulate(m, np.zeros(1), 1.0, zero, step, zero, np.array([0.5, 1.0]), breaks=np.array([0.5]), steps=7)
    np.testing.assert_allclose(xs.ravel(), [0.0, 0.5], atol=1e-12)


def test_relative_defect_scales_each_state_and_fails_on_a_failed_run():
    ref = np.array([[0.0, 0.0], [0.5, 1000.0]])
    x = ref + np.array([[0.0, 0.0], [0.01, 10.0]])
    assert relative_defect(x, ref) == pytest.approx(0.01)
    assert relative_defect(np.full_like(ref, np.nan), ref) == float("inf")
