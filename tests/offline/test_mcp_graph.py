"""MCP's ``graph="mx"`` NLP (per-node SX pieces in an MX graph, IPOPT's derivatives
assembled from the pieces') against the expanded SX NLP."""

import casadi as ca
import numpy as np
import pytest

from offline.solvers import make_solver
from offline.solvers.mcp.solver import MCPSolver
from offline.solvers.mcp.transcription import auto_graph
from offline.systems import get_system


@pytest.fixture(scope="module")
def toy():
    pr = get_system("toy2d").problem(nodes=10)
    spec = make_solver("mcp", certify=False)
    return pr, {g: MCPSolver(spec, pr, graph=g) for g in ("sx", "mx")}


def test_mx_pieces_give_the_expanded_solution(toy):
    pr, built = toy
    sols = {g: s.solve([1.0, 1.0]) for g, s in built.items()}
    assert built["mx"].graph == "mx" and built["sx"].graph == "sx"
    assert all(s.status == "optimal" for s in sols.values()), [s.message for s in sols.values()]
    assert abs(sols["mx"].cost - sols["sx"].cost) <= 1e-8 * max(1.0, abs(sols["sx"].cost))
    np.testing.assert_allclose(sols["mx"].u, sols["sx"].u, atol=1e-6)
    assert sols["mx"].extras["saddle_check"]["ok"]


def test_mx_constraints_jacobian_and_hessian_match_casadi_ad(toy):
    """The assembled ∂g/∂x and triu(∇²ℒ) at a random point equal CasADi's AD of the same MX NLP."""
    pr, built = toy
    s = built["mx"]
    opts = s._ipopt_extra()
    rng = np.random.default_rng(1)
    x = rng.normal(size=s.x.size)
    p = np.array([1.0, -0.5])
    lam_f, lam_g = 0.7, rng.normal(size=s.lbg.size)
    nlp = s.nlp
    g_ad = ca.Function("g", [nlp["x"], nlp["p"]], [nlp["g"], ca.jacobian(nlp["g"], nlp["x"])])
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", s.lbg.size)
    hess_ad = ca.Function("h", [nlp["x"], nlp["p"], lf, lg],
                          [ca.hessian(lf * nlp["f"] + ca.dot(lg, nlp["g"]), nlp["x"])[0]])
    g0, J0 = g_ad(x, p)
    g1, J1 = opts["jac_g"](x, p)
    np.testing.assert_allclose(np.asarray(ca.DM(g1)), np.asarray(ca.DM(g0)), atol=1e-10)
    np.testing.assert_allclose(np.asarray(ca.densify(J1)), np.asarray(ca.densify(J0)), atol=1e-9)
    H0 = np.triu(np.asarray(ca.densify(hess_ad(x, p, lam_f, lam_g))))
    H1 = np.asarray(ca.densify(opts["hess_lag"](x, p, lam_f, lam_g)))
    np.testing.assert_allclose(H1, H0, atol=1e-9 * max(1.0, np.abs(H0).max()))


def test_mx_signal_scenario_matches_expanded():
    """A θ(t) signal scenario (Θ fixed through its bounds) gives the same game in both graphs."""
    pr = get_system("toy2d").problem(nodes=10, theta_pieces=1)
    spec = make_solver("mcp", certify=False)
    solvers = {g: MCPSolver(spec, pr, signals=1, graph=g) for g in ("sx", "mx")}
    assert solvers["mx"].siblings.get(2).graph == "mx"  # the rounds' siblings keep the graph
    sig = [np.full((pr.ntheta, solvers["sx"].col.n - 1), pr.bounds("theta")[1][0])]
    sols = {g: s.solve_once([1.0, 1.0], signals=sig) for g, s in solvers.items()}
    assert all(s.success for s in sols.values())
    assert abs(sols["mx"].cost - sols["sx"].cost) <= 1e-8 * max(1.0, abs(sols["sx"].cost))


def test_auto_graph_by_size():
    assert auto_graph(get_system("toy2d").problem(nodes=5)) == "sx"
    assert auto_graph(get_system("kr5").problem(nodes=4)) == "mx"
    assert "graph" not in make_solver("mcp").canonical()  # not a setting: the config hash stays


def test_best_response_pieces_match_the_mx_graph():
    """The certificate's 'pieces' NLP (derivatives from the grid piece's own) is the 'mx'
    NLP: the same iterates, so the same worst case and iteration counts from every start."""
    from offline.certify import BestResponse

    pr = get_system("toy2d").problem(nodes=12, theta_pieces=3)
    nom = make_solver("nominal", certify=False).build(pr).solve([1.0, 1.0])
    res = {g: BestResponse(pr, graph=g, random_starts=1).solve(nom.x0, nom.t, nom.u) for g in ("mx", "pieces")}
    np.testing.assert_allclose(res["pieces"].per_start, res["mx"].per_start, rtol=1e-9)
    assert res["pieces"].per_start_iterations == res["mx"].per_start_iterations


def test_best_response_pieces_compiled_match():
    """graph='pieces' with jit compiles the piece's own derivatives: the same iterates."""
    from offline.certify import BestResponse
    from offline.finegrid import jit_available

    if not jit_available():
        pytest.skip("needs a C compiler for jit")
    pr = get_system("toy2d").problem(nodes=12, theta_pieces=3)
    nom = make_solver("nominal", certify=False).build(pr).solve([1.0, 1.0])
    res = {j: BestResponse(pr, graph="pieces", jit=j, random_starts=1).solve(nom.x0, nom.t, nom.u) for j in (False, True)}
    np.testing.assert_allclose(res[True].per_start, res[False].per_start, rtol=1e-9)
    assert res[True].per_start_iterations == res[False].per_start_iterations
    with pytest.raises(ValueError, match="jit: compiled piece functions need graph='mx' or 'pieces'"):
        BestResponse(pr, graph="sx", jit=True)


def test_certificate_graph_by_size_and_jit():
    from offline.certify import certificate_graph
    from offline.finegrid import FineGrid

    def graph(system, jit):
        pr = get_system(system).problem()
        return certificate_graph(pr, FineGrid(pr.horizon, 150, 2), "auto", jit)

    assert (graph("toy2d", False), graph("toy2d", True)) == ("sx", "sx")
    assert (graph("biped3", False), graph("biped3", True)) == ("pieces", "mx")  # compiled mx stays for biped3
    assert (graph("kr5", False), graph("kr5", True)) == ("pieces", "pieces")
    pr = get_system("kr5").problem()
    assert certificate_graph(pr, FineGrid(pr.horizon, 150, 2), "mx", True) == "mx"  # named: kept


def test_node_pieces_of_models_whose_names_end_in_punctuation():
    # toy2d's mm_theta models are named like 'toy2d:theta=0.5sin(t+5)', kr5's filter model
    # 'kr5+lowpass10Hz(gravity held)': the pieces' CasADi names must still be valid
    from offline.solvers.mcp.pieces import NodePieces

    pr = get_system("toy2d").problem("mm_theta", nodes=6)
    assert any(not m.name[-1].isalnum() for m in pr.models)
    names = [NodePieces(pr, m).dyn.jac.name() for m in pr.models]  # CasADi raises on an invalid name
    assert names[1] == "mcp_dyn_toy2d_theta_0_5sin_t_5_jac", names
    # and the certificate's grid pieces of the same models
    from offline.certify import BestResponse

    br = BestResponse(pr, graph="pieces", random_starts=0)
    grid = f"{br.grid.intervals}x{br.grid.substeps}"
    assert [br._pieces(a)[0].jac.name() for a in range(len(pr.models))][1] == f"br_phi_toy2d_theta_0_5sin_t_5_{grid}_jac"


def test_casadi_name():
    from offline.pieces import casadi_name

    assert casadi_name("kr5+lowpass10Hz(gravity held)_150x1") == "kr5_lowpass10Hz_gravity_held_150x1"
    assert casadi_name("phi_toy2d") == "phi_toy2d"
