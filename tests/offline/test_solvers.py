"""Real IPOPT solves on toy2d (small N): nominal, MCP and certified exchange."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize

from offline.certify import Scenario, best_response_for
from library_db.trajectory import interpolate
from offline.problem import SpecError
from offline.solvers import BuiltSolver, make_solver
from offline.systems import get_system

X0 = np.array([1.0, 1.0])


@pytest.fixture(scope="module")
def toy():
    return get_system("toy2d").problem(nodes=20)


@pytest.fixture(scope="module")
def solved(toy):
    out = {}
    for name in ("nominal", "mcp", "exchange"):
        out[name] = make_solver(name).build(toy).solve(X0)
    return out


def _toy_rhs(x, u, w=0.0, th=0.0):
    return np.array([x[1], -(0.5 + th) * x[1] ** 5 - 0.5 * x[1] ** 3 - x[0] + x[1] * w + (1 + th) * u])


def _shooting_cost(knots, T=3.0, sub=20):
    """Piecewise-linear u through ``knots``, numpy RK4 — independent of offline/."""
    n = len(knots) - 1
    h = T / n / sub
    x, J = X0.copy(), 0.0
    tk = np.linspace(0, T, n + 1)

    def u_at(t):
        return np.interp(t, tk, knots)

    def f(t, z):
        u = u_at(t)
        dx = _toy_rhs(z[:2], u)
        return np.array([dx[0], dx[1], 0.5 * (z[1] ** 2 + u**2)])

    z, t = np.array([*x, 0.0]), 0.0
    for _ in range(n * sub):
        k1 = f(t, z); k2 = f(t + h / 2, z + h / 2 * k1); k3 = f(t + h / 2, z + h / 2 * k2); k4 = f(t + h, z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
    return z[2] + 0.5 * (z[0] ** 2 + z[1] ** 2)


def test_nominal_agrees_with_independent_shooting(solved):
    sol = solved["nominal"]
    assert sol.status == "optimal" and sol.defect < 1e-5
    knots0 = np.interp(np.linspace(0, 3, 31), sol.t, sol.u[:, 0]) * 0  # cold start for scipy
    res = minimize(_shooting_cost, knots0, method="L-BFGS-B", bounds=[(-0.5, 0.5)] * 31, options={"maxiter": 300})
    assert res.success
    assert abs(res.fun - sol.cost) / res.fun < 2e-3
    u_ref = np.interp(sol.t, np.linspace(0, 3, 31), res.x)
    assert np.max(np.abs(u_ref - sol.u[:, 0])) < 0.03


def test_exchange_is_certified_and_beats_nominal_and_mcp(solved):
    ex, nom, mcp = solved["exchange"], solved["nominal"], solved["mcp"]
    assert ex.status == "certified", ex.message
    assert ex.gap <= 1e-3 and ex.gap > -1e-6
    assert ex.worst_case_cost <= nom.worst_case_cost
    assert ex.worst_case_cost <= mcp.worst_case_cost
    # The nominal control's worst case is far above its claimed (w = 0) cost.
    assert nom.gap > 0.05
    assert ex.defect < 1e-6


def test_mcp_gap_is_computed(solved, toy):
    mcp = solved["mcp"]
    assert mcp.status == "optimal", mcp.message
    assert np.isfinite(mcp.worst_case_cost) and np.isfinite(mcp.gap)
    # No disturbance and θ at its nominal value is an admissible adversary, so the
    # certified worst case of MCP's control is at least what that adversary gets.
    br = best_response_for(toy)
    ust = br.controls(mcp.t, mcp.u)
    M = br.grid.intervals
    calm = Scenario(np.zeros((M, 1)), np.zeros((M, 1)))
    assert mcp.worst_case_cost >= br.evaluate(X0, ust, calm)[0] - 1e-9


def test_control_bounds_respected(solved):
    for sol in solved.values():
        assert np.max(np.abs(sol.u)) <= 0.5 + 1e-7
        # The applied (sampled) control is saturated at the bound ...
        s = sol.samples(3001)
        assert np.max(np.abs(np.asarray(s["u"]))) <= 0.5 + 1e-12, sol.solver
        # ... and for the smooth nominal control and the exchange control (bounded at every
        # fine-grid stage time) the raw polynomial hardly overshoots. MCP's node values
        # can jump from node to node, so its polynomial is only bounded at the nodes.
        if sol.solver != "mcp":
            raw = interpolate(sol.t, sol.u, np.asarray(s["t"]))
            assert np.max(np.abs(raw)) <= 0.5 + 1e-3, sol.solver
    # The bound is active for some solution from a large initial state.
    prob = get_system("toy2d").problem(nodes=15)
    big = make_solver("nominal", certify=False).build(prob).solve([1.5, 1.5])
    dense = big.samples(3001)["u"]
    assert np.max(np.abs(big.u)) <= 0.5 + 1e-7
    assert np.isclose(np.max(np.abs(dense)), 0.5, atol=1e-4)


def test_certified_worst_case_is_the_cost_of_a_concrete_adversary(toy, solved):
    """Re-integrate the best response's (w, θ) against the nominal control with scipy,
    independently of the fine-grid RK4: the cost must be the reported worst case."""
    nom = solved["nominal"]
    br = best_response_for(toy)
    res = br.solve(nom.x0, nom.t, nom.u)
    assert np.isclose(res.cost, nom.worst_case_cost, rtol=1e-4)
    dt = br.grid.dt

    def rhs(t, z):
        k = min(int(t / dt), br.grid.intervals - 1)
        u = float(np.clip(interpolate(nom.t, nom.u, t)[0, 0], -0.5, 0.5))
        w, th = res.scenario.w[k, 0], res.scenario.theta[k, 0]
        dx = _toy_rhs(z[:2], u, w, th)
        return [dx[0], dx[1], 0.5 * (z[1] ** 2 + u**2 - w**2)]

    z = np.array([*X0, 0.0])
    for k in range(br.grid.intervals):  # piece by piece: no step across a jump of (w, θ)
        z = solve_ivp(rhs, (k * dt, (k + 1) * dt), z, rtol=1e-10, atol=1e-12).y[:, -1]
    cost = z[2] + 0.5 * (z[0] ** 2 + z[1] ** 2)
    assert abs(cost - res.cost) < 1e-6 * abs(res.cost)
    # The adversary really acts: its disturbance is not zero.
    assert np.max(np.abs(res.scenario.w)) > 0.1


def test_multi_model_shares_u_and_resimulates():
    prob = get_system("toy2d").problem("mm_theta", nodes=20)
    sol = make_solver("nominal", certify=False).build(prob).solve(X0)
    assert sol.status == "optimal" and len(sol.x) == 3
    for a, model in enumerate(prob.models):
        def rhs(t, x, model=model):
            s = sol.at(t)
            return np.asarray(model.f(x, s["u"][0], s["w"][0], s["theta"][0], t)).ravel()

        r = solve_ivp(rhs, (0, 3), X0, t_eval=sol.t, rtol=1e-10, atol=1e-10)
        assert np.max(np.abs(r.y.T - sol.x[a])) < 1e-3, model.name
    # Different fixed θ signals give different trajectories under the one shared u.
    assert np.max(np.abs(sol.x[1] - sol.x[2])) > 1e-2


def test_sensitivity_matches_finite_differences(toy):
    solver = make_solver("nominal", certify=False).build(toy)
    sol = solver.solve(X0, sensitivity=True)
    eps = 1e-4
    for j in range(2):
        d = np.zeros(2); d[j] = eps
        fd = (solver.solve(X0 + d).u - solver.solve(X0 - d).u) / (2 * eps)
        assert np.max(np.abs(fd)) > 0.1  # u really depends on x0 ...
        assert np.max(np.abs(sol.sensitivity[:, :, j] - fd)) < 1e-3  # ... and the KKT sensitivity says how


def test_warm_start_from_neighbour_saves_work(toy, solved):
    solver = make_solver("exchange").build(toy)
    cold = solver.solve(X0 + [0.1, 0.0])
    warm = solver.solve(X0 + [0.1, 0.0], warm_start=solved["exchange"])
    assert warm.status == cold.status == "certified"
    assert warm.extras["rounds"] < cold.extras["rounds"]
    assert abs(warm.worst_case_cost - cold.worst_case_cost) < 2e-3 * cold.worst_case_cost


@pytest.mark.parametrize(
    ("x0", "field"), [([1.0], "x0"), ([1.0, float("nan")], "x0"), ("1,1", "x0"), ([1.0, float("inf")], "x0")]
)
def test_bad_x0_names_the_field(toy, x0, field):
    solver = make_solver("nominal", certify=False).build(toy)
    with pytest.raises(ValueError, match=field):
        solver.solve(x0)


def test_bad_solver_names_and_options():
    with pytest.raises(SpecError, match="solver.*known: nominal"):
        make_solver("simplex")
    with pytest.raises(SpecError, match="gap_tol"):
        make_solver("exchange", gap_tol=-1.0)
    with pytest.raises(SpecError, match="epsilon.*allowed"):
        make_solver("mcp", epsilon=1e-3)


@pytest.mark.parametrize("options, match", [
    ({"mu_inti": 1e-3}, "No such IPOPT option: mu_inti"),
    ({"mu_strategy": "fast"}, "IPOPT rejected"),
    ({"ipopt.mu_init": 0.1}, "without the 'ipopt.' prefix"),
])
def test_bad_ipopt_options_name_the_field(options, match):
    with pytest.raises(SpecError, match=f"ipopt.*{match}"):
        make_solver("nominal", ipopt=options)


def test_ipopt_options_reach_the_solver_and_the_config(toy):
    assert make_solver("mcp").canonical()["ipopt"] == {}
    capped = make_solver("mcp", certify=False, ipopt={"max_iter": 2}).build(toy).solve(X0)
    assert capped.status == "failed" and capped.iterations == 2  # applied after the spec's max_iter = 500
    assert make_solver("nominal", ipopt={"mu_init": 1e-3}).canonical()["ipopt"] == {"mu_init": 1e-3}


def test_certify_ipopt_options_reach_the_best_response(toy, solved):
    nominal = solved["nominal"]
    capped = make_solver("nominal", certify_ipopt={"max_iter": 1}).build(toy).solve(X0)
    ref = best_response_for(toy, ipopt={"max_iter": 1}).solve(X0, nominal.t, nominal.u)
    assert ref.iterations == ref.starts  # one iteration per start
    assert capped.worst_case_cost == pytest.approx(ref.cost, rel=1e-9)
    assert capped.worst_case_cost < nominal.worst_case_cost * (1 - 1e-3)  # stopped short of the worst case
    assert capped.cost == pytest.approx(nominal.cost, rel=1e-9)  # the solver's own NLP is untouched
    assert make_solver("mcp").canonical()["certify_ipopt"] == {}
    assert make_solver("mcp", certify_ipopt={"mu_strategy": "adaptive"}).canonical()["certify_ipopt"] == {
        "mu_strategy": "adaptive"}
    with pytest.raises(SpecError, match="certify_ipopt.*No such IPOPT option: mu_inti"):
        make_solver("mcp", certify_ipopt={"mu_inti": 1e-3})


def test_certify_substeps_sets_the_certificate_grid(toy, solved):
    one = make_solver("nominal", certify_substeps=1).build(toy).solve(X0)
    two = solved["nominal"]
    ref = best_response_for(toy, substeps=1).solve(X0, two.t, two.u)
    assert one.worst_case_cost == pytest.approx(ref.cost, rel=1e-9)
    assert one.worst_case_cost != two.worst_case_cost  # a different grid, so not the same number
    assert one.worst_case_cost == pytest.approx(two.worst_case_cost, rel=1e-3)  # RK4 with 1 or 2 steps
    assert make_solver("nominal", certify_substeps=1).canonical()["certify_substeps"] == 1
    assert make_solver("nominal").canonical()["certify_substeps"] == 2
    with pytest.raises(SpecError, match="certify_substeps.*set substeps"):
        make_solver("exchange", certify_substeps=1)


def test_exchange_sensitivity_predicts_a_neighbouring_solution():
    prob = get_system("toy2d").problem(nodes=12)
    solver = make_solver("exchange").build(prob)
    base = solver.solve([0.5, 0.5], sensitivity=True)
    d = np.array([0.06, -0.04])
    other = solver.solve(np.array([0.5, 0.5]) + d)
    first_order = base.u + base.sensitivity @ d
    assert base.sensitivity.shape == (len(base.t), 1, 2)
    err_tangent = np.max(np.abs(first_order - other.u))
    err_nearest = np.max(np.abs(base.u - other.u))
    assert err_tangent < 0.5 * err_nearest, (err_tangent, err_nearest)


def test_exchange_graph_kinds_agree():
    prob = get_system("toy2d").problem(nodes=10)
    sx = make_solver("exchange", graph="sx").build(prob)
    # Same scenario grid for both ('mx' alone would pick a coarser one, see Exchange).
    mx = make_solver("exchange", graph="mx", scenario_intervals=150).build(prob)
    assert make_solver("exchange").build(prob).graph == "sx"  # auto: toy2d is small
    a, b = sx.solve(X0), mx.solve(X0)
    assert a.status == b.status == "certified"
    assert abs(a.worst_case_cost - b.worst_case_cost) < 1e-6
    assert np.max(np.abs(a.u - b.u)) < 1e-4


def test_coarse_to_fine_seeds_the_fine_solve():
    # through the registry: the option reaches every solver spec (rtlib solve -o coarse_nodes=8)
    pr = get_system("toy2d").problem("single", nodes=30)
    built = make_solver("nominal", certify=False, coarse_nodes=8).build(pr)
    sol = built.solve([1.0, 1.0])
    direct = make_solver("nominal", certify=False).build(pr).solve([1.0, 1.0])
    assert sol.success and sol.extras["coarse"]["used"] and sol.extras["coarse"]["nodes"] == 8
    assert abs(sol.cost - direct.cost) < 1e-6
    assert sol.iterations <= direct.iterations
    assert built.name == "nominal" and built.spec.coarse_nodes == 8 and isinstance(built, BuiltSolver)
    assert make_solver("nominal", coarse_nodes=8).canonical()["coarse_nodes"] == 8
    assert make_solver("nominal").canonical()["coarse_nodes"] == 0
    with pytest.raises(SpecError, match="coarse_nodes"):
        make_solver("nominal", coarse_nodes=30).build(pr)
    with pytest.raises(SpecError, match="coarse_nodes"):
        make_solver("nominal", coarse_nodes=2)


def test_each_spec_accepts_only_its_own_options():
    # exchange certifies on its own grid: certify_substeps is not one of its options
    with pytest.raises(SpecError) as err:
        make_solver("exchange", certify_substeps=1)
    allowed = str(err.value).split("allowed: ")[1].split(", ")
    assert "certify_substeps" not in allowed and "bound_checks" not in allowed
    assert {"substeps", "certify", "certify_starts", "certify_ipopt", "coarse_nodes"} <= set(allowed)
    with pytest.raises(SpecError, match="theta_rounds: unknown option of solver 'nominal'; allowed: .*certify_substeps"):
        make_solver("nominal", theta_rounds=1)
    assert make_solver("exchange", substeps=1).certificate()["substeps"] == 1
    assert make_solver("mcp", certify_substeps=3).certificate()["substeps"] == 3
    assert make_solver("mcp", theta_rounds=2).without_certificate().theta_rounds == 0


def test_bounds_replace_a_blocks_bounds_for_one_solve(toy, solved):
    built = make_solver("nominal").build(toy)
    n = len(solved["nominal"].t)
    lo, hi = toy.bounds("u")
    ub = np.full((toy.nu, n), hi[0])
    ub[:, : n // 2] = -0.2  # the first half of the control held at or below −0.2
    held = built.solve(X0, bounds={"U": (np.full((toy.nu, n), lo[0]), ub)})
    assert held.status in ("optimal", "certified")
    assert np.all(held.u[: n // 2] <= -0.2 + 1e-8) and held.cost > solved["nominal"].cost
    free = built.solve(X0)  # the next solve has its own bounds again
    assert free.cost == pytest.approx(solved["nominal"].cost, rel=1e-6)
    with pytest.raises(KeyError, match="UU"):
        built.solve(X0, bounds={"UU": (0.0, 0.0)})
