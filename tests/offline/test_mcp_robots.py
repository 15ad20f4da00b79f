"""MCP (thesis §4.3) must return a saddle point or say that it has not.

Regressions: on toy2d from (−0.8, 0.5) an earlier MCP claimed a negative cost (−0.44)
against a certified worst case of 0.63, because the collocation it used over-determined
the states (the disturbance had to satisfy extra conditions, so
w = 0 was infeasible in the inner problem)."""

import numpy as np
import pytest

from offline.certify import Scenario, best_response_for
from offline.problem import SpecError
from offline.solvers import make_solver
from offline.solvers.mcp.transcription import theta_vertices
from offline.systems import get_system

STATES = [np.array([-0.8, 0.5]), np.array([1.0, 1.0])]


@pytest.fixture(scope="module")
def toy():
    return get_system("toy2d").problem(nodes=20)


@pytest.fixture(scope="module")
def solves(toy):
    mcp = make_solver("mcp").build(toy)
    nom = make_solver("nominal").build(toy)
    return {tuple(x0): (mcp.solve(x0), nom.solve(x0)) for x0 in STATES}


@pytest.mark.parametrize("k", range(len(STATES)))
def test_toy2d_claim_is_a_saddle_point_close_to_its_certificate(toy, solves, k):
    x0 = STATES[k]
    sol, nom = solves[tuple(x0)]
    assert sol.status == "optimal", sol.message
    chk = sol.extras["saddle_check"]
    assert chk["ok"], chk["reasons"]
    assert max(chk["max_curvature"]) < 0  # the inner problem curves downwards in w
    # The calm adversary (w = 0, θ nominal) is admissible: the claim cannot lie below its
    # cost, measured on the certificate's fine grid, independently of the MCP transcription.
    br = best_response_for(toy)
    M = br.grid.intervals
    calm = br.evaluate(x0, br.controls(sol.t, sol.u), Scenario(np.zeros((M, 1)), np.zeros((M, 1))))[0]
    assert sol.cost > 0 and sol.cost >= calm - 1e-3 * calm, (sol.cost, calm)
    # Claimed and certified worst case agree up to the discretisation (the over-determined
    # transcription was far below at (1, 1) and negative at (−0.8, 0.5)).
    assert abs(sol.gap) < 0.02, (sol.cost, sol.worst_case_cost)
    # The robust control is really more robust than the nominal one.
    assert sol.worst_case_cost < nom.worst_case_cost


def test_toy2d_every_theta_vertex_is_an_adversary(solves, toy):
    sol, _ = solves[tuple(STATES[0])]
    costs = sol.extras["scenario_costs"]
    assert len(costs) == len(theta_vertices(toy)) == 2  # θ ∈ {0 (nominal, = lb), 0.5}
    # The claimed cost is the largest scenario's (an epigraph, active at the optimum).
    assert np.isclose(sol.cost, max(costs.values()), rtol=1e-6)


def test_square_transcription_makes_the_calm_adversary_feasible(toy):
    """One collocation row per unknown node: for a given (u, w, θ) the states are determined."""
    solver = make_solver("mcp", certify=False).build(toy)
    n = solver.col.n
    assert len(solver.keep) == n - 1
    assert np.linalg.matrix_rank(solver.col.D[solver.keep][:, 1:]) == n - 1
    # …whereas all N LGL rows have rank N − 1 on N unknowns plus x(0): over-determined.
    assert np.linalg.matrix_rank(solver.col.D) == n - 1


def test_saddle_check_flags_a_claim_below_the_calm_adversary(toy, solves):
    """The check itself can fail: the same point with a claimed cost lowered below the
    calm adversary's is rejected, and a claim at the true value is not."""
    sol, _ = solves[tuple(STATES[0])]
    solver = make_solver("mcp", certify=False).build(toy)
    x, x0 = sol.extras["x_opt"], sol.x0
    calm = sol.extras["saddle_check"]["calm_cost"]
    assert solver.saddle_check(x, x0, sol.cost, sol.u.T)["ok"]
    bad = solver.saddle_check(x, x0, calm - 0.01, sol.u.T)
    assert not bad["ok"] and "calm adversary" in bad["reasons"][0]


def test_gamma_below_the_gain_is_not_reported_as_a_solution():
    """γ = 0.3 on toy2d: the inner maximisation has no maximum; with the gain check off
    (tests/offline/test_gain.py has it on) IPOPT or the saddle check must say so."""
    prob = get_system("toy2d").problem(nodes=12, gamma=0.3)
    sol = make_solver("mcp", certify=False, max_iter=300, gain_check=False).build(prob).solve([1.0, 1.0])
    assert sol.status == "failed", sol.message


def test_theta_mode_errors_name_the_field():
    with pytest.raises(SpecError, match="theta_mode"):
        make_solver("mcp", theta_mode="corners")
    prob = get_system("toy2d").problem(nodes=8, theta_ub=[float("inf")])
    with pytest.raises(SpecError, match="theta_mode: 'vertices' needs finite theta bounds"):
        make_solver("mcp").build(prob)
