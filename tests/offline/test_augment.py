"""Augmentations: low-pass filter, Padé delay, parameter offsets and signals."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp

from offline.models.augment import (
    pade_matrices, with_input_delay, with_parameter_offsets, with_parameter_signal, with_robot_input_filter,
)
from offline.models.robot import ParamOffset
from offline.problem import Model, SpecError
from offline.systems import biped3, toy2d


def _integrator() -> Model:
    """ẋ = u: its input is what the augmentations deliver."""
    x, u, w, th, t = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("w"), ca.SX.sym("theta"), ca.SX.sym("t")
    f = ca.Function("f", [x, u, w, th, t], [u], ["x", "u", "w", "theta", "t"], ["xdot"])
    h = ca.Function("h", [x], [x], ["x"], ["z"])
    return Model(name="int", f=f, h=h, state_names=("x",), x_lb=np.array([-np.inf]), x_ub=np.array([np.inf]),
                 P=np.eye(1), lift=np.eye(1))


def _linearise(model: Model):
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", 1)
    xd = model.f(x, u, 0, 0, 0)
    A, B = (np.asarray(m) for m in ca.Function("ab", [x, u], [ca.jacobian(xd, x), ca.jacobian(xd, u)])(0, 0))
    return A, B


def _step(model: Model, t_end: float, t):
    f = model.f
    r = solve_ivp(lambda tt, xx: np.asarray(f(xx, 1.0, 0.0, 0.0, tt)).ravel(), (0, t_end), np.zeros(model.nx),
                  dense_output=True, rtol=1e-11, atol=1e-12, method="DOP853")
    return r.sol(t)


# --- low-pass filter ---------------------------------------------------------------------------
def test_filter_step_response_is_critically_damped_with_unit_steady_state():
    m = with_robot_input_filter(_integrator(), cutoff_hz=10.0, zeta=1.0)
    om = 2 * math.pi * 10.0
    t = np.linspace(0, 0.5, 201)
    y = _step(m, 0.5, t)[1]  # filtered input = first filter state
    np.testing.assert_allclose(y, 1 - (1 + om * t) * np.exp(-om * t), atol=1e-8)
    assert abs(y[-1] - 1.0) < 1e-9


@pytest.mark.parametrize("zeta", [0.5, 1.0])
def test_filter_gain_at_cutoff(zeta):
    m = with_robot_input_filter(_integrator(), cutoff_hz=10.0, zeta=zeta)
    A, B = _linearise(m)
    A, B = A[1:, 1:], B[1:]  # filter block
    om = 2 * math.pi * 10.0
    G = np.array([1.0, 0.0]) @ np.linalg.solve(1j * om * np.eye(2) - A, B)
    assert abs(abs(G[0]) - 1 / (2 * zeta)) < 1e-12  # |G(jω_c)| = 1/(2ζ); ½ for the thesis's ζ = 1
    G0 = np.array([1.0, 0.0]) @ np.linalg.solve(-A, B)
    assert abs(G0[0] - 1.0) < 1e-12


# --- Padé delay --------------------------------------------------------------------------------
@pytest.mark.parametrize("order", [1, 2, 3, 5, 7])
def test_pade_is_all_pass_with_unit_dc_gain_and_textbook_phase_error(order):
    tau = 0.02
    A, B, C, D = pade_matrices(tau, order)

    def G(om):
        return C @ np.linalg.solve(1j * om * np.eye(order) - A, B) + D

    for om in (0.0, 1.0, 50.0, 1e3, 1e5):
        assert abs(abs(G(om)) - 1.0) < 1e-9
    assert abs(G(0.0) - 1.0) < 1e-12
    # Phase error of the [n/n] approximant: (n!)² / ((2n)! (2n+1)!) · (ωτ)^{2n+1} to leading order.
    x = 0.5
    lead = math.factorial(order) ** 2 / (math.factorial(2 * order) * math.factorial(2 * order + 1)) * x ** (2 * order + 1)
    err = abs(np.angle(G(x / tau)) + x)
    assert 0.5 * lead <= err <= 1.05 * lead or err < 1e-13


def test_delay_augmentation_delays_a_step():
    tau = 0.1
    t = np.linspace(0, 1.0, 20001)
    ise = []
    for order in (1, 2, 3, 5, 7):
        m = with_input_delay(_integrator(), tau, order)
        assert m.nx == 1 + order
        A, B = _linearise(m)
        xs = _step(m, 1.0, t)
        A_, B_, C_, D_ = pade_matrices(tau, order)
        y = C_ @ xs[1:] + D_  # the delayed input the plant receives
        np.testing.assert_allclose(np.gradient(xs[0], t)[100:-100], y[100:-100], atol=1e-3)  # ẋ = delayed u
        ise.append(np.trapezoid((y - (t >= tau)) ** 2, t))
        assert abs(y[t >= 3 * tau] - 1.0).max() < (2e-2 if order == 1 else 2e-3)
        if order >= 3:
            t50 = t[np.argmax((y >= 0.5) & (t > 0.2 * tau))]
            assert abs(t50 - tau) <= 0.1 * tau
    assert all(a > b for a, b in zip(ise, ise[1:])), ise


def test_delay_rejects_bad_settings():
    with pytest.raises(SpecError, match="delay: must be > 0"):
        pade_matrices(0.0, 3)
    with pytest.raises(SpecError, match="order: Padé order"):
        pade_matrices(0.01, 0)


# --- robots: numeric twins and parameter offsets --------------------------------------------------
def _random_states(n, nx, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield rng.uniform(-0.3, 0.3, nx), rng.normal(size=3) * 50, rng.normal(size=3) * 5, rng.uniform(-10, 10, 1)


@pytest.mark.parametrize("augment", ["none", "filter", "delay", "signal"])
def test_pinocchio_twin_equals_casadi_model(augment):
    nom = biped3.nominal_model()
    m = {
        "none": lambda: nom,
        "filter": lambda: with_robot_input_filter(nom, 10.0, 1.0),
        "delay": lambda: with_input_delay(nom, 0.01, 3),
        "signal": lambda: with_parameter_signal(nom, [lambda t: 5 * ca.sin(3 * t)], "sig"),
    }[augment]()
    for x, u, w, th in _random_states(10, m.nx):
        t = 0.37
        np.testing.assert_allclose(m.numeric(x, u, w, th, t), np.asarray(m.f(x, u, w, th, t)).ravel(), rtol=1e-9, atol=1e-9)


def test_gravity_and_mass_matrix_offsets():
    nom = biped3.nominal_model()
    g = with_parameter_offsets(nom, [ParamOffset("gravity", 2, -9.81)])  # θ = 1 → 2 g
    mm = with_parameter_offsets(nom, [ParamOffset("mass_matrix")])
    coords, emap = biped3.joint_maps()
    model = pin.Model(biped3.dynamics().model)
    model.gravity = pin.Motion(np.array([0, 0, -2 * 9.81, 0, 0, 0]))
    data = model.createData()
    for x, u, w, _ in _random_states(5, 6, seed=1):
        a = np.linalg.solve(coords, pin.aba(model, data, coords @ x[:3], coords @ x[3:], emap @ (u + w)))
        np.testing.assert_allclose(np.asarray(g.f(x, u, w, 1.0, 0)).ravel()[3:], a, rtol=1e-9, atol=1e-9)
        base = np.asarray(mm.f(x, u, w, 0.0, 0)).ravel()
        np.testing.assert_allclose(np.asarray(mm.f(x, u, w, 0.25, 0)).ravel()[3:], base[3:] / 1.25, rtol=1e-12)
    with pytest.raises(SpecError, match="body: unknown body 'head'"):
        with_parameter_offsets(nom, [ParamOffset("mass:head")])
    with pytest.raises(SpecError, match=r"theta\[0\].index"):
        with_parameter_offsets(nom, [ParamOffset("gravity", 3)])
    with pytest.raises(SpecError, match="model: with_parameter_offsets needs a robot model"):
        with_parameter_offsets(toy2d.nominal_model(), [ParamOffset("gravity", 2)])


def test_parameter_signal_replaces_theta():
    nom = biped3.nominal_model()
    sig = with_parameter_signal(nom, [lambda t: 5 * ca.sin(t)], "sig")
    assert not sig.uses_theta
    x, u, w, _ = next(_random_states(1, 6, seed=2))
    np.testing.assert_allclose(np.asarray(sig.f(x, u, w, 123.0, 0.7)).ravel(),
                               np.asarray(nom.f(x, u, w, 5 * np.sin(0.7), 0.7)).ravel(), rtol=1e-12)
    with pytest.raises(SpecError, match="signals: expected 1 signals"):
        with_parameter_signal(nom, [lambda t: t, lambda t: t], "two")


def test_gravity_held_filter_starts_holding_and_passes_u_at_steady_state():
    from offline.systems import kr5

    nom = kr5.nominal_model(theta=(ParamOffset("gravity", 2, -9.81),))  # g_z = −9.81(1 + θ)
    m = with_robot_input_filter(nom, 10.0, 1.0, hold_gravity=True)
    plain = with_robot_input_filter(nom, 10.0, 1.0)
    x = np.concatenate([kr5.reference_state(0.5), np.zeros(12)])
    x[6:12] = 0.0
    zero = np.zeros(6)
    # filter at rest (zero state): the held arm does not move, the plain-filter arm falls
    assert np.abs(np.asarray(m.f(x, zero, zero, 0.3, 0)).ravel()[6:12]).max() < 1e-10
    assert np.abs(np.asarray(plain.f(x, zero, zero, 0.3, 0)).ravel()[6:12]).max() > 1.0
    # at the filter's steady state for input u (y = u − G, ẏ = 0) the arm receives u itself
    u = np.array([5.0, 150.0, 60.0, 1.0, 2.0, 0.1])
    g = kr5.dynamics().generalized_gravity(ca.DM(x[:6]), {"gravity": ca.DM([0, 0, -9.81 * 1.3])})
    xs = x.copy()
    xs[13::2] = u - np.asarray(g).ravel()
    held = np.asarray(m.f(xs, u, zero, 0.3, 0)).ravel()
    direct = np.asarray(nom.f(x[:13], u, zero, 0.3, 0)).ravel()
    np.testing.assert_allclose(held[:13], direct, rtol=1e-9, atol=1e-9)
    assert np.abs(held[13:]).max() < 1e-8
    # the Pinocchio twin (re-simulation) agrees with the CasADi expression
    xr = xs.copy()
    xr[14::2] = np.linspace(-3, 3, 6)
    np.testing.assert_allclose(m.numeric(xr, u, np.linspace(-1, 1, 6), [0.3], 0.2),
                               np.asarray(m.f(xr, u, np.linspace(-1, 1, 6), 0.3, 0.2)).ravel(), rtol=1e-9, atol=1e-8)
