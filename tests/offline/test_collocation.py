"""LGL collocation: exactness of quadrature, differentiation and interpolation."""

import numpy as np
import pytest
from numpy.polynomial import legendre as L
from numpy.polynomial import polynomial as P

from library_db.trajectory import interpolate, interpolation_matrix, lgl_nodes, mesh_intervals
from offline.collocation import LGL, differentiation_matrix, lgl_weights


@pytest.mark.parametrize("n", [3, 5, 10, 30, 50])
def test_quadrature_exact_to_degree_2n_minus_3(n):
    x, w = lgl_nodes(n), lgl_weights(lgl_nodes(n))
    for deg in range(2 * n - 2):
        exact = (1 - (-1) ** (deg + 1)) / (deg + 1)
        assert abs(w @ x**deg - exact) < 1e-12, deg
    # Degree 2n−2 is not exact: LGL gives 2/(n−1) for ∫P²_{n−1} = 2/(2n−1).
    pn = L.legval(x, np.eye(n)[n - 1])
    assert abs(w @ pn**2 - 2 / (n - 1)) < 1e-11
    assert abs(w @ pn**2 - 2 / (2 * n - 1)) > 1e-3


@pytest.mark.parametrize("n", [3, 8, 20, 40])
def test_differentiation_exact_to_degree_n_minus_1(n):
    x = lgl_nodes(n)
    d = differentiation_matrix(x)
    rng = np.random.default_rng(n)
    c = rng.normal(size=n)  # Legendre series of degree n−1
    p, dp = L.legval(x, c), L.legval(x, L.legder(c))
    assert np.max(np.abs(d @ p - dp)) < 1e-10 * n**2 * max(1, np.max(np.abs(dp)))
    c2 = np.eye(n + 1)[n]  # P_n: degree n, not exact
    assert np.max(np.abs(d @ L.legval(x, c2) - L.legval(x, L.legder(c2)))) > 1e-3


def test_interpolation_reproduces_polynomials_and_hits_nodes():
    x = lgl_nodes(12)
    c = np.random.default_rng(1).normal(size=12)
    pts = np.linspace(-1, 1, 77)
    mat = interpolation_matrix(x, pts)
    assert np.allclose(mat @ P.polyval(x, c), P.polyval(pts, c), atol=1e-11)
    assert np.allclose(interpolation_matrix(x, x), np.eye(12))


def test_mesh_intervals_times_quadrature_derivative():
    lgl = LGL(nodes=6, intervals=3)
    t = lgl.times(3.0)
    assert len(t) == lgl.n_points == 16 and t[0] == 0 and t[-1] == 3.0
    assert np.all(np.diff(t) > 0)
    q = lgl.quadrature(3.0)
    assert abs(q @ t**3 - 3.0**4 / 4) < 1e-12  # piecewise degree 3 < 2·6−3
    d = lgl.derivative(3.0)
    assert d.shape == (18, 16)
    f = np.sin(t)
    # A smooth function: spectral accuracy on each interval.
    assert np.max(np.abs(d @ f - np.cos(t[lgl.collocation_rows()]))) < 1e-3
    tt = np.linspace(0, 3, 101)
    assert np.max(np.abs(lgl.interpolation(3.0, tt) @ f - np.sin(tt))) < 1e-4


def test_interpolate_clips_and_matches_nodes():
    lgl = LGL(nodes=10)
    t = lgl.times(2.0)
    v = np.stack([t**2, -t], axis=1)
    out = interpolate(t, v, [-1.0, 0.5, 5.0])
    assert np.allclose(out[1], [0.25, -0.5]) and np.allclose(out[0], v[0]) and np.allclose(out[2], v[-1])


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="nodes"):
        LGL(nodes=2)
    with pytest.raises(ValueError, match="intervals"):
        LGL(nodes=5, intervals=0)


@pytest.mark.parametrize("nodes,intervals", [(5, 1), (11, 3), (7, 5), (30, 1)])
def test_interpolate_reads_the_mesh_layout_off_the_times(nodes, intervals):
    t = LGL(nodes=nodes, intervals=intervals).times(2.0) + 0.5
    assert mesh_intervals(t) == intervals
    v = np.column_stack([np.sin(3 * t), t**2])
    tt = np.linspace(0.5, 2.5, 41)
    exact = interpolate(t, v, tt, intervals=intervals)
    np.testing.assert_array_equal(interpolate(t, v, tt), exact)
    if intervals > 1:  # the one-interval reading of a mesh is far off
        assert np.abs(interpolate(t, v, tt, intervals=1) - exact).max() > 1e-2


def test_interpolate_non_lgl_times_is_piecewise_linear():
    t = np.array([0.0, 0.1, 0.5, 0.6, 2.0])
    assert mesh_intervals(t) is None
    np.testing.assert_allclose(interpolate(t, 2 * t + 1, [0.3, 1.3, 5.0]), [1.6, 3.6, 5.0])


def test_multi_interval_solution_resimulates_with_small_defect():
    from offline.solvers import make_solver
    from offline.systems import get_system

    pr = get_system("toy2d").problem(nodes=8, intervals=3)
    sol = make_solver("nominal", certify=False).build(pr).solve(np.array([1.0, 1.0]))
    assert sol.success
    assert sol.defect < 1e-3, sol.defect
