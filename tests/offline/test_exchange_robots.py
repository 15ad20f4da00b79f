"""A real biped3 exchange solve (N = 15, θ on 5 pieces): it certifies, its worst
case beats the nominal control's worst case from the same state, and bounds hold."""

import os

import numpy as np
import pytest

from offline.problem import SpecError
from offline.solvers import make_solver
from offline.systems import biped3

X0 = np.array([0.05, -0.05, 0.05, 0.3, -0.3, 0.2])
# The torso mass changes at most every 0.1 s (theta_pieces = 5); on the fine grid (θ free on
# all 150 pieces) the same solve stopped at its round cap. Scenarios on the fine grid too.
OPTS = dict(nodes=15, gap_tol=1e-2, jit=False, max_rounds=8)


# Measured (2026-12-16, load ~2): 8 rounds, certified at gap 3.6e-4 in 119 s — still twice
# what a suite test may take, so it runs only when asked for.
needs_opt_in = pytest.mark.skipif(os.environ.get("RTLIB_ROBOT_EXCHANGE") != "1",
                                  reason="biped3 exchange solve too slow for the suite; set RTLIB_ROBOT_EXCHANGE=1")


@pytest.fixture(scope="module")
def solved():
    opts = dict(OPTS)
    pr = biped3.SYSTEM.problem("single", nodes=opts.pop("nodes"), theta_pieces=5)
    solver = make_solver("exchange", **opts).build(pr)
    ex = solver.solve(X0)
    nom = make_solver("nominal", certify=False).build(pr).solve(X0)
    # The nominal control's worst case on the same fine grid, by the same multi-start.
    nom_worst = solver.br.solve(X0, nom.t, nom.u, full=True).cost
    return pr, solver, ex, nom, nom_worst


@needs_opt_in
def test_biped3_exchange_certifies_and_beats_nominal(solved):
    pr, solver, ex, nom, nom_worst = solved
    assert ex.status == "certified", ex.message
    assert abs(ex.gap) <= 1e-2
    assert nom.status == "optimal"
    # The nominal control is far from robust; exchange's certified worst case is well below it.
    assert ex.worst_case_cost < 0.8 * nom_worst, (ex.worst_case_cost, nom_worst)
    assert ex.defect < 1e-4


@needs_opt_in
def test_biped3_exchange_bounds_hold(solved):
    pr, solver, ex, _, _ = solved
    u_lo, u_hi = pr.bounds("u")
    w_lo, w_hi = pr.bounds("w")
    th_lo, th_hi = pr.bounds("theta")
    assert np.all(ex.u >= u_lo - 1e-6) and np.all(ex.u <= u_hi + 1e-6)
    # The polynomial is also bounded at every fine-grid stage time, not only at the nodes.
    raw = solver.L_fine @ ex.u
    assert np.all(raw >= u_lo - 1e-3) and np.all(raw <= u_hi + 1e-3)
    assert np.all(ex.w >= w_lo - 1e-9) and np.all(ex.w <= w_hi + 1e-9)
    assert np.all(ex.theta >= th_lo - 1e-9) and np.all(ex.theta <= th_hi + 1e-9)
    # The adversary really pushes: the torso mass sits on a bound (γ = 5 keeps w below 1 N·m).
    assert np.max(np.abs(ex.theta)) == pytest.approx(10.0)


def test_scenario_grid_must_divide_the_fine_grid():
    with pytest.raises(SpecError, match="scenario_intervals"):
        make_solver("exchange", scenario_intervals=40)
