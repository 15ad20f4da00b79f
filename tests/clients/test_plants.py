"""The harness's true plant: numpy dynamics vs the CasADi model, RK4 vs tight scipy."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from clients.sim.plants import Actuator, Toy2dPlant, TrueSystem, lowpass_matrices
from clients.sim.signals import RandomSignal, SinusoidSignal, StateFeedbackSignal
from offline.systems import get_system


def test_toy2d_numpy_matches_casadi_model():
    model = get_system("toy2d").problem("single").nominal
    plant = Toy2dPlant()
    rng = np.random.default_rng(1)
    for _ in range(50):
        x, u, w, th, t = rng.normal(size=2), rng.normal(size=1), rng.normal(size=1), rng.uniform(0, 0.5, 1), rng.uniform()
        ref = np.asarray(model.f(x, u, w, th, t)).ravel()
        np.testing.assert_allclose(plant.f(x, u, w, th, t), ref, rtol=1e-13, atol=1e-13)


def _system(dist, delay=0.0, lowpass=None, max_step=1e-3):
    plant = Toy2dPlant()
    act = Actuator(np.array([-np.inf]), np.array([np.inf]), delay_s=delay, lowpass_hz=lowpass)
    theta = SinusoidSignal(amplitude=[0.2], omega=[1.3]).build(1)
    return TrueSystem(plant, act, dist.build(1), theta, np.eye(1), np.eye(1), max_step=max_step)


def _reference(system, x0, commands, dt):
    """solve_ivp (DOP853, rtol = atol = 1e-12) of the same system, segment by segment."""
    y = np.concatenate([system.reset(x0), np.zeros(3)])
    history = []
    for k, u in enumerate(commands):
        t = k * dt
        history.append((t, np.asarray(u, float)))
        system._history = list(history)
        cuts = sorted({t, t + dt, *[tk + system.actuator.delay_s for tk, _ in history
                                     if t < tk + system.actuator.delay_s < t + dt],
                       *system.disturbance.breakpoints(t, t + dt)})
        for a, b in zip(cuts[:-1], cuts[1:]):
            mid = 0.5 * (a + b)
            u_in = system._delayed(mid)
            r = solve_ivp(lambda s, yy: system._rhs(s, yy, u_in, np.asarray(u, float), (a, b)), (a, b), y,
                          method="DOP853", rtol=1e-12, atol=1e-12)
            assert r.success
            y = r.y[:, -1]
    return y


@pytest.mark.parametrize(
    "dist, delay, lowpass",
    [
        (SinusoidSignal(amplitude=[0.8], omega=[2.0]), 0.0, None),
        (StateFeedbackSignal(index=1, power=2.0), 0.0, None),
        (RandomSignal(bound=[0.5], hold_s=0.037, seed=3), 0.013, None),
        (SinusoidSignal(amplitude=[0.5]), 0.0, 10.0),
    ],
    ids=["sine", "optimal-w", "random+delay", "lowpass"],
)
def test_rk4_matches_scipy(dist, delay, lowpass):
    dt = 0.01
    rng = np.random.default_rng(0)
    commands = [rng.uniform(-0.5, 0.5, 1) for _ in range(150)]
    x0 = np.array([0.9, -0.6])
    sysA = _system(dist, delay, lowpass)
    x = sysA.reset(x0)
    integrals = np.zeros(3)
    for k, u in enumerate(commands):
        x, inc = sysA.step(k * dt, x, u, dt)
        integrals += [inc.z_cost, inc.u_cost, inc.w_energy]
    ref = _reference(_system(dist, delay, lowpass), x0, commands, dt)
    n = x.size
    np.testing.assert_allclose(x[:2], ref[:2], atol=1e-9, rtol=0)
    # The 10 Hz filter's fast mode (|λ| = 63 rad/s) is resolved to ~1e-6 relative at 1 ms steps.
    np.testing.assert_allclose(x[2:], ref[2:n], atol=1e-6 * max(1.0, np.max(np.abs(ref[2:n]), initial=0)), rtol=0)
    np.testing.assert_allclose(integrals, ref[n:], atol=1e-9, rtol=0)


def test_rk4_error_shrinks_with_step():
    """A coarse step must be visibly worse than a fine one (the check above can fail)."""
    dist = SinusoidSignal(amplitude=[0.8], omega=[2.0])
    commands = [np.array([0.3])] * 100
    ref = _reference(_system(dist), np.array([1.0, 1.0]), commands, 0.01)
    errs = []
    for h in (0.01, 0.005):
        s = _system(dist, max_step=h)
        x = s.reset(np.array([1.0, 1.0]))
        for k, u in enumerate(commands):
            x, _ = s.step(k * 0.01, x, u, 0.01)
        errs.append(np.max(np.abs(x - ref[:2])))
    assert errs[0] > 1e-9
    assert 10 < errs[0] / errs[1] < 25  # 4th order: halving the step divides the error by ~16


def test_delay_shifts_the_input():
    """With a 50 ms delay the plant still sees u = 0 for the first 50 ms."""
    s = _system(SinusoidSignal(amplitude=[0.0]), delay=0.05)
    x = s.reset(np.zeros(2))
    for k in range(5):
        x, _ = s.step(k * 0.01, x, np.array([0.5]), 0.01)
    np.testing.assert_allclose(x, 0.0, atol=1e-15)
    x, _ = s.step(0.05, x, np.array([0.5]), 0.01)
    assert x[1] > 1e-3


def test_lowpass_has_unit_dc_gain_and_lags():
    a, b, c = lowpass_matrices(10.0, 1.0)
    assert c @ np.linalg.solve(-a, b) == pytest.approx(1.0)
    s = _system(SinusoidSignal(amplitude=[0.0]), lowpass=10.0)
    x = s.reset(np.zeros(2))
    x, _ = s.step(0.0, x, np.array([1.0]), 0.01)
    filtered = x[2]  # filter output y after 10 ms, well below the step
    assert 0.0 < filtered < 0.3


def test_bad_inputs_name_the_field():
    with pytest.raises(ValueError, match="delay_s"):
        Actuator(np.zeros(1), np.zeros(1), delay_s=-1.0)
    s = _system(SinusoidSignal(amplitude=[0.1]))
    with pytest.raises(ValueError, match="x0"):
        s.reset([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="amplitude"):
        SinusoidSignal(amplitude=[1.0, 2.0, 3.0]).build(2)
