"""HJI value-function approximation (thesis Ch. 3) on toy2d: exact recovery, basis sizes,
residual ordering, feedback laws against the analytic u* = −2x₂, w* = x₂², closed loop."""

from __future__ import annotations

import json

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from offline.problem import SpecError
from offline.value_function import (
    ControlAffineGame,
    FourierBasis,
    GalerkinProblem,
    GalerkinSettings,
    PolynomialBasis,
    ValueFunctionController,
    make_quadrature,
    simulate,
    smolyak_gauss_legendre,
    tensor_gauss_legendre,
    toy2d_game,
    toy2d_plant,
    toy2d_value_function,
)
from offline.value_function.galerkin import ResidualStats, ValueFunction

EXACT_360 = np.array([0.0, 0.0, 0.0, 0.0, 0.5, 0.5])  # w0..w5 of eq. 3.60 for V = ½(x1² + x2²)


@pytest.fixture(autouse=True)
def _one_blas_thread():
    # The machine is shared; oversubscribed BLAS threads make the 256-function solve 10x slower.
    with threadpool_limits(1):
        yield


@pytest.fixture(scope="module")
def uncoupled():
    with threadpool_limits(1):
        return toy2d_value_function("uncoupled", order=15, max_iterations=50)


def _exact_vf(control_weight="example") -> ValueFunction:
    game = toy2d_game(control_weight)
    stats = ResidualStats(0.0, 0.0, 0.0, 0.0, 0.0)
    return ValueFunction(game, PolynomialBasis.thesis_3_60(), EXACT_360, stats, "converged", "", 0, 0, 0.0, "none", 0)


# ------------------------------------------------------------------ basis sizes (eq. 3.44, Table 3.1)
@pytest.mark.parametrize("order,coupled,uncoupled", [(1, 4, 3), (2, 9, 5), (3, 16, 7), (15, 256, 31)])
def test_fourier_basis_sizes_2d(order, coupled, uncoupled):
    assert FourierBasis.coupled(order, [0, 0], [1, 1]).size == coupled
    assert FourierBasis.uncoupled(order, [0, 0], [1, 1]).size == uncoupled


def test_basis_size_formulas_and_table_3_1_labels():
    # 1 + n·k unique uncoupled functions; the thesis's n(k+1) counts the constant n times.
    assert FourierBasis.uncoupled(35, [0] * 6, [1] * 6).size == 1 + 6 * 35 == 211
    assert FourierBasis.coupled(2, [0] * 3, [1] * 3).size == 3**3
    assert FourierBasis.uncoupled(1, [0, 0], [1, 1]).labels() == ["1", "cos(1*pi*x1)", "cos(1*pi*x2)"]
    assert "cos(1*pi*x1 + 1*pi*x2)" in FourierBasis.coupled(1, [0, 0], [1, 1]).labels()
    assert PolynomialBasis.thesis_3_60().labels() == ["1", "x1", "x2", "x1^2*x2^2", "x1^2", "x2^2"]
    assert PolynomialBasis.total_degree(2, 2).size == 6


def test_basis_gradients_match_finite_differences():
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.8, 0.8, size=(5, 2))
    for basis in (PolynomialBasis.total_degree(2, 4), FourierBasis.coupled(3, [-1, 0], [1, 2])):
        G = basis.gradients(x)
        for j in range(2):
            e = np.zeros(2)
            e[j] = 1e-6
            fd = (basis.values(x + e) - basis.values(x - e)) / 2e-6
            np.testing.assert_allclose(G[:, :, j], fd, atol=1e-7)


# ------------------------------------------------------------------ HJI residual and the constant in u*
def test_galerkin_system_reproduces_thesis_eq_3_67_with_constant_2_not_2_25():
    """Eq. 3.67 is the Galerkin system of eq. 3.53 (constant 2), not of eq. 3.21 as printed (2.25)."""

    def printed(w1, w3, w4, w5):
        return np.array([
            -34 * w3**2 / 315 - 34 * w3 * w5 / 105 - 5 * w3 / 42 - 34 * w5**2 / 105 - 53 * w5 / 105 + w1 / 4 + w4 / 3 + 1 / 6,
            -92 * w3**2 / 2205 - 184 * w3 * w5 / 1575 - 16 * w3 / 315 - 92 * w5**2 / 945 - 317 * w5 / 1512 + w1 / 12 + w4 / 8 + 1 / 15,
            -68 * w3**2 / 735 - 136 * w3 * w5 / 525 - 463 * w3 / 4200 - 68 * w5**2 / 315 - 51 * w5 / 140 + w1 / 6 + w4 / 4 + 1 / 9,
            -92 * w3**2 / 1575 - 184 * w3 * w5 / 945 - 65 * w3 / 1512 - 92 * w5**2 / 315 - 127 * w5 / 252 + w1 / 4 + w4 / 4 + 1 / 5,
        ])

    q = tensor_gauss_legendre([0, 0], [1, 1], 12)
    basis = PolynomialBasis.thesis_3_60()
    tests = basis.values(q.nodes)[:, [1, 3, 4, 5]]  # x1, x1²x2², x1², x2² (eq. 3.66)
    problems = {cw: GalerkinProblem(toy2d_game(cw), basis, q) for cw in ("example", "printed")}
    rng = np.random.default_rng(0)
    for _ in range(5):
        w1, w3, w4, w5 = rng.normal(size=4)
        c = np.array([0.0, w1, 0.0, w3, w4, w5])
        ours = {cw: tests.T @ (q.weights * p.residual_at(q.nodes, c)) for cw, p in problems.items()}
        np.testing.assert_allclose(ours["example"], printed(w1, w3, w4, w5), atol=1e-12)
        assert np.max(np.abs(ours["printed"] - printed(w1, w3, w4, w5))) > 1e-5  # 1e7 x the tolerance above


def test_exact_value_function_and_analytic_feedback():
    """V = ½|x|² solves the HJI exactly only with S = 2I; then u* = −2x₂ (eq. 3.58), w* = x₂²."""
    x = np.random.default_rng(1).uniform(-1.5, 1.5, size=(50, 2))
    vf = _exact_vf("example")
    np.testing.assert_allclose(vf.residual(x), 0.0, atol=1e-12)
    u, w = vf.feedback(x)
    np.testing.assert_allclose(u[:, 0], -2 * x[:, 1], atol=1e-14)
    np.testing.assert_allclose(w[:, 0], x[:, 1] ** 2, atol=1e-14)
    # eq. 3.19/3.21 as printed: S = 2 + ¼β²E₂ᵀE₂ = 2.25 → u* = −2.25 x₂, residual −x₂²/8 (≤ 0, not = 0)
    vf = _exact_vf("printed")
    np.testing.assert_allclose(vf.residual(x), -x[:, 1] ** 2 / 8, atol=1e-12)
    np.testing.assert_allclose(vf.u(x)[:, 0], -2.25 * x[:, 1], atol=1e-14)


def test_toy2d_plant_matches_casadi_model_and_documented_uncertainty_mismatch():
    from offline.systems.toy2d import nominal_model

    f = nominal_model().f
    game = toy2d_game()
    rng = np.random.default_rng(2)
    for _ in range(10):
        x, (u, w, th) = rng.uniform(-1.5, 1.5, 2), rng.uniform(-1, 1, 3)
        ref = np.array(f(x, u, w, th, 0.0)).ravel()
        np.testing.assert_allclose(toy2d_plant(x, u, w, th), ref, atol=1e-12)
        # eq. 4.45's H₂ F E₁ = −θx₂³, the dynamics have −θx₂⁵: they agree only at θ = 0
        np.testing.assert_allclose(game.xdot(x, [u], [w], 0.0)[0], np.array(f(x, u, w, 0.0, 0.0)).ravel(), atol=1e-12)
        diff = game.xdot(x, [u], [w], th)[0] - ref
        np.testing.assert_allclose(diff, [0.0, th * (x[1] ** 5 - x[1] ** 3)], atol=1e-12)


# ------------------------------------------------------------------ exact polynomial recovery (eq. 3.60–3.68)
@pytest.fixture(scope="module")
def poly_problem():
    return GalerkinProblem(toy2d_game(), PolynomialBasis.thesis_3_60(), tensor_gauss_legendre([0, 0], [1, 1], 12))


def test_polynomial_basis_recovers_eq_3_68_from_zero_start(poly_problem):
    vf = poly_problem.solve()
    assert vf.status == "converged", vf.message
    np.testing.assert_allclose(vf.coefficients, EXACT_360, atol=1e-6)
    assert vf.stats.rms < 1e-10 and abs(vf.stats.value_at_origin) < 1e-14


def test_polynomial_random_starts_never_silently_wrong(poly_problem):
    """From random N(0, 1) starts (4 starts each, with R(0) = 0 as in the thesis after eq. 3.64):
    every result reported 'converged' is the exact V; the misses are reported 'stationary'."""
    settings = GalerkinSettings(origin_condition=True, starts=4)
    hits = 0
    for seed in range(12):
        start = np.random.default_rng(100 + seed).normal(size=6)
        vf = poly_problem.solve(settings.model_copy(update={"seed": seed}), start)
        if vf.status == "converged":
            np.testing.assert_allclose(vf.coefficients, EXACT_360, atol=1e-6)
            hits += 1
        else:
            assert vf.status == "stationary" and vf.stats.rms > 1e-3
    assert hits >= 10  # measured: all 12 here; 90 of 100 over seeds 0..99


def test_polynomial_galerkin_system_has_a_spurious_root(poly_problem):
    """Single start from all-ones: a genuine root of the Galerkin equations that is not V."""
    vf = poly_problem.solve(GalerkinSettings(method="hybr"), np.ones(6))
    assert vf.status == "converged"
    np.testing.assert_allclose(vf.coefficients[1:], [0.5806, 0.0482, -0.0344, 0.6626, 0.6911], atol=1e-3)
    assert vf.stats.galerkin_norm < 1e-10 and vf.stats.rms > 1e-2  # root of the projection, not of R
    assert vf.stats.origin_residual < -1e-3  # R(0) = −w₂² ≠ 0: the thesis's extra condition rules it out
    assert poly_problem.solve(GalerkinSettings(origin_condition=True), np.ones(6)).stats.rms < 1e-10


# ------------------------------------------------------------------ Fourier bases (§3.4.3, Fig. 3.1)
def test_uncoupled_fourier_order_15(uncoupled):
    assert uncoupled.basis.size == 31
    assert uncoupled.status == "converged", uncoupled.message
    assert uncoupled.stats.rms < 1e-7 and uncoupled.stats.max_abs < 1e-6
    x = np.random.default_rng(4).uniform(0, 1, size=(300, 2))
    np.testing.assert_allclose(uncoupled.value(x), 0.5 * np.sum(x**2, axis=1), atol=1e-6)
    np.testing.assert_allclose(uncoupled.residual(x), 0.0, atol=1e-6)  # off the quadrature nodes too


def test_uncoupled_reaches_lower_residual_than_coupled_at_equal_iterations():
    game, quad = toy2d_game(), tensor_gauss_legendre([0, 0], [1, 1], 24)
    settings = GalerkinSettings(max_iterations=10)
    res = {}
    for kind in ("uncoupled", "coupled"):
        basis = getattr(FourierBasis, kind)(15, [0, 0], [2, 2])
        vf = GalerkinProblem(game, basis, quad).solve(settings)
        assert vf.nfev <= 10
        res[kind] = (basis.size, vf.stats.rms)
    assert res["uncoupled"][0] == 31 and res["coupled"][0] == 256
    assert res["uncoupled"][1] < 1e-2 * res["coupled"][1], res


def test_feedback_matches_analytic_laws_on_a_set_of_states(uncoupled):
    """u*(x) ≈ −2x₂ and w*(x) ≈ x₂² (eq. 3.58) on states in [−0.95, 0.95]² (cosines are even)."""
    g = np.linspace(-0.95, 0.95, 9)
    x = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    u, w = uncoupled.feedback(x)
    np.testing.assert_allclose(u[:, 0], -2 * x[:, 1], atol=1e-5)
    np.testing.assert_allclose(w[:, 0], x[:, 1] ** 2, atol=1e-5)
    ctrl = ValueFunctionController(uncoupled)
    assert ctrl(x[3]).shape == (1,) and ctrl(x).shape == (len(x), 1)
    np.testing.assert_allclose(ctrl(x[3]), -2 * x[3, 1], atol=1e-5)
    np.testing.assert_allclose(ctrl.control(0.0, x[3]), ctrl(x[3]))  # harness-style call
    clipped = ValueFunctionController(uncoupled, u_lb=-0.5, u_ub=0.5)
    assert clipped(np.array([0.0, 0.9]))[0] == -0.5


@pytest.mark.parametrize("disturbance", ["optimal", "sinusoidal"])
def test_closed_loop_stabilises_toy2d_from_1_1(uncoupled, disturbance):
    """Fig. 3.3: θ(t) = 0.01 sin t, w = w*(x) (eq. 3.19) or w = sin t; 10 s, RK4."""
    ctrl = ValueFunctionController(uncoupled)
    dist = (lambda t, x: ctrl.disturbance(x)) if disturbance == "optimal" else (lambda t, x: np.sin(t))
    theta = lambda t: 0.01 * np.sin(t)  # noqa: E731
    closed = simulate(toy2d_plant, ctrl, dist, [1.0, 1.0], duration=10.0, dt=0.02, theta=theta)
    assert np.all(np.isfinite(closed.x))
    assert np.linalg.norm(closed.x[-1]) < 5e-3
    assert np.max(np.abs(closed.x[:, 1])) <= 1.0 + 1e-9  # u depends on V_x2 only: stays in the fitted range
    opened = simulate(toy2d_plant, lambda x: 0.0, dist, [1.0, 1.0], duration=10.0, dt=0.02, theta=theta)
    assert np.min(np.linalg.norm(opened.x[-100:], axis=1)) > 0.2  # Fig. 3.2(a): no convergence without u


def test_to_dict_is_json(uncoupled):
    d = json.loads(json.dumps(uncoupled.to_dict()))
    assert d["basis_size"] == 31 and d["control_weight"] == "example" and d["status"] == "converged"


# ------------------------------------------------------------------ quadrature
def test_tensor_and_smolyak_quadrature_exactness():
    q = tensor_gauss_legendre([0, -1], [2, 1], 5)
    assert q.rule == "tensor" and np.isclose(q.weights.sum(), 4.0)
    np.testing.assert_allclose(np.sum(q.weights * q.nodes[:, 0] ** 9 * q.nodes[:, 1] ** 8), 2**10 / 10 * 2 / 9)
    level = 3
    s = smolyak_gauss_legendre([0] * 4, [1] * 4, level)
    assert s.rule == "smolyak" and np.isclose(s.weights.sum(), 1.0)
    assert len(s.weights) < 4**4  # sparser than the 4-point tensor rule with the same 1-D resolution
    rng = np.random.default_rng(5)
    for _ in range(20):  # random monomials of total degree ≤ 2·level + 1 on [0, 1]⁴
        e = rng.multinomial(2 * level + 1, np.ones(5) / 5)[:4]
        exact = np.prod(1.0 / (e + 1))
        np.testing.assert_allclose(np.sum(s.weights * np.prod(s.nodes**e, axis=1)), exact, rtol=1e-10)
    assert make_quadrature([0] * 4, [1] * 4).rule == "smolyak"
    assert make_quadrature([0] * 3, [1] * 3, points=4).rule == "tensor"


# ------------------------------------------------------------------ input errors name the field
def test_bad_input_raises_spec_error_naming_the_field():
    with pytest.raises(SpecError, match="control_weight"):
        toy2d_game("nope")
    game = toy2d_game()
    with pytest.raises(SpecError, match="g2"):
        ControlAffineGame.make(**{**game.__dict__, "g2": lambda x: np.ones((len(x), 3, 1))})
    with pytest.raises(SpecError, match="order"):
        FourierBasis.uncoupled(-1, [0, 0], [1, 1])
    with pytest.raises(SpecError, match="low/high"):
        FourierBasis.uncoupled(3, [0, 0], [1, 0])
    with pytest.raises(ValueError, match="method"):
        GalerkinSettings(method="hybr", origin_condition=True)
    with pytest.raises(ValueError, match="max_iterations"):
        GalerkinSettings(max_iterations=0)
    with pytest.raises(ValueError, match="extra"):
        GalerkinSettings(iterations=3)
    q = tensor_gauss_legendre([0, 0], [1, 1], 4)
    problem = GalerkinProblem(game, PolynomialBasis.thesis_3_60(), q)
    with pytest.raises(SpecError, match="initial"):
        problem.solve(initial=np.zeros(3))
    with pytest.raises(SpecError, match="basis"):
        GalerkinProblem(game, PolynomialBasis.total_degree(3, 2), q)
    with pytest.raises(SpecError, match="x"):
        ValueFunctionController(_exact_vf())(np.zeros(3))


# ------------------------------------------------------------------ CasADi model bridge and starting guess
def test_game_from_casadi_toy2d_model_matches_eq_4_45_and_the_true_uncertainty():
    import casadi as ca

    from offline.problem import Model
    from offline.systems.toy2d import nominal_model
    from offline.value_function.from_model import game_from_model

    model = nominal_model()
    game, ref = game_from_model(model, theta_bound=0.5), toy2d_game()
    x = np.random.default_rng(6).uniform(-1.5, 1.5, size=(7, 2))
    for name in ("f", "g1", "g2", "h"):
        np.testing.assert_allclose(getattr(game, name)(x), getattr(ref, name)(x), atol=1e-12)
    # matched factorisation of the model's real Δf = −θ x₂⁵ (not eq. 4.45's −θ x₂³), F = θ/θ_u
    np.testing.assert_allclose(np.einsum("qnm,qm->qn", game.H2(x), game.E1(x)), np.stack([0 * x[:, 1], -0.5 * x[:, 1] ** 5], 1), atol=1e-12)
    np.testing.assert_allclose(game.E2(x)[:, 0, 0], 0.5)
    # a weighted control cost R folds into ũ = √R u; the feedback comes back in physical units
    weighted = game_from_model(model, R=[4.0])
    np.testing.assert_allclose(weighted.g2(x)[:, 1, 0], 0.5)
    assert weighted.control_scale == (0.5,)
    # non-affine models are refused
    xs, u, w, th, t = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("w"), ca.SX.sym("th"), ca.SX.sym("t")
    f = ca.Function("f", [xs, u, w, th, t], [ca.vertcat(xs[1], -xs[0] + u**2 + w)])
    bad = Model(name="sq", f=f, h=model.h, state_names=("a", "b"), x_lb=np.full(2, -np.inf), x_ub=np.full(2, np.inf), P=np.eye(2), lift=np.eye(2))
    with pytest.raises(SpecError, match="control-affine"):
        game_from_model(bad)


def test_linearised_game_gives_the_exact_toy2d_quadratic_and_a_start():
    from offline.value_function.guess import linearised_value_matrix, quadratic_guess

    np.testing.assert_allclose(linearised_value_matrix(toy2d_game()), np.eye(2), atol=1e-6)
    q = tensor_gauss_legendre([0, 0], [1, 1], 8)
    c = quadratic_guess(toy2d_game(), PolynomialBasis.thesis_3_60(), q)
    np.testing.assert_allclose(c, EXACT_360, atol=1e-6)
    with pytest.raises(SpecError, match="gamma"):  # γ below the achievable attenuation: no saddle point
        linearised_value_matrix(toy2d_game().__class__.make(**{**toy2d_game().__dict__, "g1": lambda x: np.ones((len(x), 2, 1)), "gamma": 0.1}))


def test_value_function_for_problem_on_toy2d_stabilises():
    from offline.systems import get_system
    from offline.value_function.from_model import value_function_for_problem

    vf = value_function_for_problem(get_system("toy2d").problem("single"), basis="polynomial", order=4)
    assert vf.status == "converged" and vf.basis.size == 15, vf.message
    ctrl = ValueFunctionController(vf)
    # The real Δf = −θx₂⁵ with θ_u = 0.5 is far more uncertainty than eq. 4.45 assumes; the degree-4
    # fit (HJI RMS 0.19 on [−1.5, 1.5]²) settles slower than the exact law: measured ‖x(10)‖ = 0.116.
    theta = lambda t: 0.01 * np.sin(t)  # noqa: E731
    tr = simulate(toy2d_plant, ctrl, lambda t, x: np.sin(t), [1.0, 1.0], duration=10.0, dt=0.05, theta=theta)
    assert np.linalg.norm(tr.x[-1]) < 0.15
    opened = simulate(toy2d_plant, lambda x: 0.0, lambda t, x: np.sin(t), [1.0, 1.0], duration=10.0, dt=0.05, theta=theta)
    assert np.linalg.norm(opened.x[-1]) > 0.3


def test_numerical_failure_is_reported_not_raised(poly_problem):
    vf = poly_problem.solve(initial=np.full(6, np.nan))
    assert vf.status == "failed" and not vf.success and "solver error" in vf.message


def test_biped3_polynomial_value_function_stabilises_standing_under_disturbance():
    """§6.2 baseline (Fig. 6.2): a polynomial value function keeps biped3 standing under a disturbance."""
    from offline.systems import get_system
    from offline.value_function.from_model import value_function_for_problem

    try:
        problem = get_system("biped3").problem("single")
    except SpecError:
        pytest.skip("biped3 is not registered yet")
    vf = value_function_for_problem(problem, basis="polynomial", order=2)
    assert vf.status == "converged" and vf.basis.size == 28 and vf.quadrature_rule == "smolyak", vf.message
    assert vf.stats.rms < 0.05  # measured 0.018 (mean source term l on the domain: 0.63)
    model = problem.models[0]
    plant = lambda x, u, w, th: np.asarray(model.f(x, u, w, th, 0.0)).ravel()  # noqa: E731
    ctrl = ValueFunctionController(vf, u_lb=problem.spec.u_lb, u_ub=problem.spec.u_ub)
    x0 = [0.08, -0.05, 0.06, 0.2, -0.2, 0.1]
    dist = lambda t, x: 20.0 * np.sin(2 * np.pi * t) * np.ones(3)  # noqa: E731  N·m on every joint
    tr = simulate(plant, ctrl, dist, x0, duration=3.0, dt=0.01, theta=lambda t: 10.0 * np.sin(np.pi * t))
    assert np.abs(tr.x[-100:, :3]).max() < 0.03  # measured 0.008 rad over the last second
    fallen = simulate(plant, lambda x: np.zeros(3), lambda t, x: np.zeros(3), x0, duration=3.0, dt=0.01)
    assert np.abs(fallen.x[-1, :3]).max() > 1.0
