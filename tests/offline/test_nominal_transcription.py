"""Nominal solver transcriptions ("full" / "square"), the control-mode limit, and the biped3
two-model (18-state) problem that needs them."""

from __future__ import annotations

import numpy as np
import pytest

from offline.collocation import LGL
from offline.problem import SpecError
from offline.solvers import make_solver
from offline.solvers.base import legendre_high_modes, node0_extrapolation, square_rows
from offline.systems import get_system


def _piecewise_poly_values(lgl: LGL, degree: int, rng) -> np.ndarray:
    """Node values (n_points,) of a continuous piecewise polynomial of ``degree`` per interval."""
    tau = np.asarray(lgl.tau, float)
    out = np.zeros(lgl.n_points)
    start = rng.normal()
    for k in range(lgl.intervals):
        c = rng.normal(size=degree + 1)
        vals = np.polynomial.legendre.legval(tau, c)
        vals += start - vals[0]  # continuous at the shared node
        out[k * (lgl.nodes - 1):k * (lgl.nodes - 1) + lgl.nodes] = vals
        start = vals[-1]
    return out


@pytest.mark.parametrize("nodes,intervals", [(6, 1), (9, 3), (15, 2)])
def test_legendre_high_modes_vanish_exactly_below_the_kept_degree(nodes, intervals):
    lgl = LGL(nodes=nodes, intervals=intervals)
    rng = np.random.default_rng(1)
    for keep in range(2, nodes):
        P = legendre_high_modes(lgl, keep)
        assert P.shape == (intervals * (nodes - keep), lgl.n_points)
        low = _piecewise_poly_values(lgl, keep - 1, rng)
        assert np.abs(P @ low).max() < 1e-10
        high = _piecewise_poly_values(lgl, keep, rng)
        assert np.abs(P @ high).max() > 1e-3
    assert legendre_high_modes(lgl, nodes).shape == (0, lgl.n_points)


def test_top_mode_row_is_the_node0_extrapolation():
    lgl = LGL(nodes=8)
    e = node0_extrapolation(lgl)
    rng = np.random.default_rng(2)
    v = rng.normal(size=8)
    v[0] = e @ v[1:]
    assert abs(legendre_high_modes(lgl, 7) @ v).max() < 1e-10
    v[0] += 1.0
    assert abs(legendre_high_modes(lgl, 7) @ v).max() > 1e-3


@pytest.mark.parametrize("nodes,intervals", [(5, 1), (6, 5), (15, 2)])
def test_square_rows_collocate_every_node_but_the_first_once(nodes, intervals):
    lgl = LGL(nodes=nodes, intervals=intervals)
    keep = square_rows(lgl)
    assert len(keep) == lgl.n_points - 1
    np.testing.assert_array_equal(lgl.collocation_rows()[keep], np.arange(1, lgl.n_points))


def _equalities_and_variables(solver) -> tuple[int, int]:
    return int(np.sum(solver.lbg == solver.ubg)), solver.x.size


def test_square_transcription_is_not_overconstrained_on_a_mesh():
    """biped3 two-model problem on 6 × 5 nodes: the full transcription has more equality
    constraints than variables (IPOPT gives up at once); the square one does not."""
    pr = get_system("biped3").problem("mm_filter", nodes=6, intervals=5)
    full = make_solver("nominal", certify=False).build(pr)
    square = make_solver("nominal", certify=False, transcription="square").build(pr)
    n_eq, n_var = _equalities_and_variables(full)
    assert n_eq > n_var
    n_eq, n_var = _equalities_and_variables(square)
    assert n_eq < n_var
    # per model: one defect row fewer per state and interval; plus the control-mode rows
    nx = sum(m.nx for m in pr.models)
    modes = square.control_modes()
    assert modes == 6 // 2 + 1
    assert len(full.lbg) - len(square.lbg) == nx * 5 - pr.nu * 5 * (6 - modes)


def test_control_modes_limit_the_solved_control():
    pr = get_system("toy2d").problem("single", nodes=12, intervals=2)
    sol = make_solver("nominal", certify=False, transcription="square", control_modes=4).build(pr).solve([1.0, 1.0])
    assert sol.status == "optimal", sol.message
    P = legendre_high_modes(pr.transcription, 4)
    assert np.abs(P @ sol.u).max() < 1e-8 * max(1.0, np.abs(sol.u).max())
    # full transcription with all modes: no such rows, a genuinely higher-degree control
    full = make_solver("nominal", certify=False).build(pr).solve([1.0, 1.0])
    assert np.abs(P @ full.u).max() > 1e-6


def test_square_and_full_transcriptions_agree_on_a_smooth_problem():
    pr = get_system("toy2d").problem("single", nodes=20)
    full = make_solver("nominal", certify=False).build(pr).solve([1.0, 1.0])
    square = make_solver("nominal", certify=False, transcription="square").build(pr).solve([1.0, 1.0])
    assert full.status == square.status == "optimal"
    assert abs(square.cost - full.cost) < 1e-3 * abs(full.cost)
    assert square.defect < 1e-4


def test_the_config_names_the_transcription_at_its_default():
    spec = make_solver("nominal")
    base = spec.canonical()
    assert base == spec.model_dump(mode="json") and set(base) == set(type(spec).model_fields)
    assert (base["kind"], base["transcription"], base["control_modes"], base["max_iter"]) == ("nominal", "full", 0, 500)
    d = make_solver("nominal", transcription="square").canonical()
    assert d["transcription"] == "square" and d["control_modes"] == 0
    with pytest.raises(SpecError, match="transcription"):
        make_solver("nominal", transcription="sparse")


# -- biped3's two-model problem with the settings of mm-filter-nominal-rhc in the v3 scenarios -------
#: S1's x0 (upright, 1.8 rad/s on every joint), S3/S4's x0, and a state of a v2 S3 run where the
#: full transcription (one interval of 15 nodes) hit the 300-iteration cap
BIPED_STATES = [
    [0.0, 0.0, 0.0, 1.8, 1.8, 1.8],
    [0.05, 0.0, 0.0, 0.3, 0.0, 0.0],
    [0.043, 0.029, 0.003, -0.11, 0.024, 0.017],
]


@pytest.fixture(scope="module")
def biped_mm():
    pr = get_system("biped3").problem("mm_filter", nodes=15, intervals=2)
    assert sum(m.nx for m in pr.models) == 18
    return pr, make_solver("nominal", certify=False, max_iter=300, transcription="square", control_modes=5).build(pr)


def _model_defects(pr, sol) -> list[np.ndarray]:
    """Per model, per state: max over the nodes of |collocated − re-simulated| (RK4)."""
    from library_db.trajectory import interpolate
    from offline.simulate import simulate

    lo, hi = pr.bounds("u")
    out = []
    for a, m in enumerate(pr.models):
        xs = simulate(m, m.lift @ sol.x0, pr.horizon, lambda t: np.clip(interpolate(sol.t, sol.u, t), lo, hi),
                      lambda t: interpolate(sol.t, sol.w, t), lambda t: interpolate(sol.t, sol.theta, t), sol.t)
        out.append(np.abs(xs - sol.x[a]).max(axis=0))
    return out


@pytest.mark.parametrize("x0", BIPED_STATES)
def test_biped3_mm_filter_solve_converges_and_resimulates(biped_mm, x0):
    """The 18-state solve converges in few iterations, and both models' plans re-simulate
    close to the collocated states: the robot's angles and rates (the nominal model also
    through pin.aba), and the filtered torques."""
    from offline.simulate import resimulate_pin

    pr, solver = biped_mm
    sol = solver.solve(np.asarray(x0, float))
    assert sol.status == "optimal", sol.message
    assert sol.iterations < 100
    _, _, d_pin = resimulate_pin(pr, sol, model_index=0)
    assert d_pin < 1e-3, d_pin
    nominal, filtered = _model_defects(pr, sol)
    assert nominal.max() < 1e-3, nominal
    assert filtered[:6].max() < 1e-3, filtered[:6]  # q (rad), q̇ (rad/s) of the filtered robot
    assert filtered[6::2].max() < 1.0, filtered[6::2]  # filter outputs (N·m; |u| ≤ 500)
