"""KKTSensitivity on small NLPs whose solutions and sensitivities are known in closed form."""

import casadi as ca
import numpy as np
import pytest

from offline.solvers.base import KKTSensitivity


def _solve(nlp, p, lbg, ubg, lbx=-np.inf, ubx=np.inf):
    s = ca.nlpsol("s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12})
    r = s(x0=np.zeros(nlp["x"].size1()), p=p, lbg=lbg, ubg=ubg, lbx=lbx, ubx=ubx)
    return {k: np.asarray(v).ravel() for k, v in r.items()}


def test_a_regular_kkt_system():
    # min (x0 − p)² + (x1 − 2p)² + x0·x1/10  s.t. x0 + x1 = 3p: against central differences
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    nlp = {"x": x, "p": p, "f": (x[0] - p) ** 2 + (x[1] - 2 * p) ** 2 + x[0] * x[1] * 0.1, "g": x[0] + x[1] - 3 * p}
    r = _solve(nlp, 1.0, 0.0, 0.0)
    sens = KKTSensitivity(nlp)(r["x"], [1.0], r["lam_g"], r["lam_x"], [0.0], [0.0])
    h = 1e-5
    fd = (_solve(nlp, 1.0 + h, 0.0, 0.0)["x"] - _solve(nlp, 1.0 - h, 0.0, 0.0)["x"]) / (2 * h)
    assert np.allclose(sens[:, 0], fd, atol=1e-6)


def test_redundant_active_constraints_make_a_singular_kkt_system_solved_sparse(monkeypatch):
    # x0 = p twice (two copies of one equality): the KKT matrix is singular; dx/dp = (1, 1/2)
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    g = ca.vertcat(x[0] - p, 2 * x[0] - 2 * p)
    nlp = {"x": x, "p": p, "f": (x[1] - x[0] / 2) ** 2, "g": g}
    r = _solve(nlp, 1.0, np.zeros(2), np.zeros(2))

    def no_dense(*a, **k):
        raise AssertionError("the dense least-squares fallback was used")

    monkeypatch.setattr(np.linalg, "lstsq", no_dense)
    sens = KKTSensitivity(nlp)(r["x"], [1.0], r["lam_g"], r["lam_x"], np.zeros(2), np.zeros(2))
    assert np.allclose(sens[:, 0], [1.0, 0.5], atol=1e-8)


def test_a_variable_on_its_bound_is_held_fixed():
    # min (x0 − p)² + (x1 − p)²  with x1 ≤ 0 active at p = 1: dx/dp = (1, 0)
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    nlp = {"x": x, "p": p, "f": (x[0] - p) ** 2 + (x[1] - p) ** 2, "g": ca.SX(0, 1)}
    r = _solve(nlp, 1.0, np.zeros(0), np.zeros(0), lbx=[-10, -10], ubx=[10, 0])
    sens = KKTSensitivity(nlp)(r["x"], [1.0], r["lam_g"], r["lam_x"], np.zeros(0), np.zeros(0))
    assert np.allclose(sens[:, 0], [1.0, 0.0], atol=1e-8)


def test_an_inequality_off_its_bound_is_not_held_active_for_its_barrier_multiplier():
    # min (w − p)² with multipliers m ≥ 0 of w ≥ −1 and w ≤ 1 and the relaxed
    # complementarity m_L·(w + 1) ≤ ε, m_U·(1 − w) ≤ ε (ε = 1e-6), at an interior point's
    # answer for p = 0.3: m ≈ 1e-9 on its bound (λ_x ≫ 0) and both products ≈ 1e-9, far
    # below ε, yet with barrier multipliers μ/(ε − g) ≈ 1e-5 > active_tol. Held active,
    # those rows (entries ±m on the column of w) would pin w: dw/dp = 0 instead of 1.
    w, mL, mU, p = ca.SX.sym("w"), ca.SX.sym("mL"), ca.SX.sym("mU"), ca.SX.sym("p")
    nlp = {"x": ca.vertcat(w, mL, mU), "p": p, "f": (w - p) ** 2, "g": ca.vertcat(mL * (w + 1), mU * (1 - w))}
    x = np.array([0.3, 1e-9, 1e-9])
    lam_g, lam_x = np.full(2, 1.3e-5), np.array([0.0, -6.6e-4, -6.6e-4])
    eps = np.full(2, 1e-6)
    sens = KKTSensitivity(nlp)
    dx = sens(x, [0.3], lam_g, lam_x, np.full(2, -np.inf), eps)
    assert np.allclose(dx[:, 0], [1.0, 0.0, 0.0], atol=1e-8)
    assert sens.last_path == "lu"
    # the lower product on its bound (g = ε) is held active and pins w
    x_on = np.array([0.3, 1e-6 / 1.3, 1e-9])
    assert sens(x_on, [0.3], lam_g, lam_x, np.full(2, -np.inf), eps)[0, 0] == pytest.approx(0.0, abs=1e-8)


def test_a_variable_with_equal_bounds_is_fixed_whatever_its_multiplier():
    # min (x0 − p)² + (x1 − p)² with lbx = ubx = 0 on x1, and λ_x = 0 (weakly active): dx/dp = (1, 0)
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    nlp = {"x": x, "p": p, "f": (x[0] - p) ** 2 + (x[1] - p) ** 2, "g": ca.SX(0, 1)}
    sens = KKTSensitivity(nlp)
    none = np.zeros(0)
    assert np.allclose(sens([1.0, 0.0], [1.0], none, [0.0, 0.0], none, none, [-10, 0], [10, 0])[:, 0], [1.0, 0.0])
    # off its bound, a multiplier above active_tol does not fix a variable
    assert np.allclose(sens([1.0, 0.5], [1.0], none, [0.0, 1e-3], none, none, [-10, -10], [10, 10])[:, 0], [1.0, 1.0])


def test_dependent_active_rows_are_solved_by_the_refined_shifted_lu(monkeypatch):
    # x0 = p twice (rows c·(x0 − p), 2c·(x0 − p)) with a stiff objective 10⁴(x0 − 3p)²: the
    # −δI-shifted LU alone misses the unshifted system by ~δ·|dλ|; refined, it solves it.
    import scipy.sparse as sp

    from offline.solvers.base import solve_kkt

    w, c = 1e4, 0.1
    H = sp.csc_matrix(np.array([[2 * w + 0.5, -1.0], [-1.0, 2.0]]))
    A = sp.csc_matrix(np.array([[c, 0.0], [2 * c, 0.0]]))
    Bp, Gp = sp.csc_matrix(np.array([[-6 * w], [0.0]])), sp.csc_matrix(np.array([[-c], [-2 * c]]))

    def no_dense(*a, **k):
        raise AssertionError("the dense least-squares fallback was used")

    monkeypatch.setattr(np.linalg, "lstsq", no_dense)
    sol, path = solve_kkt(H, A, Bp, Gp)
    assert path == "lu-shifted"
    assert np.allclose(sol[:2, 0], [1.0, 0.5], atol=1e-7)
    with pytest.raises(AssertionError, match="dense"):
        solve_kkt(H, A, Bp, Gp, refine=0)


def test_a_row_with_a_large_multiplier_is_active_a_little_off_its_bound():
    # min (x − p)² s.t. x − 2 ≥ 0 at p = 1: x = 2, λ = −2, dx/dp = 0; an interior point stops
    # at x − 2 ≈ μ/|λ|, here 3e-7 > bound_tol, but ≪ |λ|: still held active
    x, p = ca.SX.sym("x"), ca.SX.sym("p")
    nlp = {"x": x, "p": p, "f": (x - p) ** 2, "g": x - 2}
    dx = KKTSensitivity(nlp)([2 + 3e-7], [1.0], [-2.0], [0.0], [0.0], [np.inf])
    assert dx[0, 0] == pytest.approx(0.0, abs=1e-8)
