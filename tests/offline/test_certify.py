"""The best response's start selection and warm starts (toy2d), and the guard: an
independent check (every cold start, more random ones, a finer integration) may not
exceed the worst case a faster setting reports by more than 1 %."""

import numpy as np
import pytest

from offline.certify import BestResponse, Scenario, certify
from offline.solvers import make_solver
from offline.systems import get_system

X0S = [np.array([1.0, 1.0]), np.array([-0.8, 0.6]), np.array([0.4, -1.2]), np.array([1.5, -0.3])]


@pytest.fixture(scope="module")
def toy():
    return get_system("toy2d").problem(nodes=20)


@pytest.fixture(scope="module")
def nominals(toy):
    solver = make_solver("nominal", certify=False).build(toy)
    sols = [solver.solve(x0) for x0 in X0S]
    assert all(s.status != "failed" for s in sols)
    return sols


def test_cold_starts_names_the_allowed_values(toy):
    with pytest.raises(ValueError, match="cold_starts: 'all' or a comma-separated subset of nominal, theta_ub"):
        BestResponse(toy, cold_starts="bounds")


def test_all_is_the_full_multi_start(toy, nominals):
    """'all' runs the same starts as naming every kind, in the same order, to the same values;
    toy2d's θ_lb is its nominal value, so that start is not repeated."""
    sol = nominals[0]
    full = BestResponse(toy, random_starts=2).solve(sol.x0, sol.t, sol.u)
    named = BestResponse(toy, random_starts=2, cold_starts="random,theta_lb,theta_ub,nominal").solve(sol.x0, sol.t, sol.u)
    assert full.start_kinds == ["nominal", "theta_ub", "random", "random"]
    assert named.start_kinds == full.start_kinds
    assert named.per_start == full.per_start
    assert full.cost == max(full.per_start)


def test_a_subset_runs_only_the_named_starts(toy, nominals):
    sol = nominals[0]
    res = BestResponse(toy, cold_starts="theta_ub").solve(sol.x0, sol.t, sol.u)
    assert res.start_kinds == ["theta_ub"]
    assert res.starts == 1 and len(res.per_start_iterations) == 1


def test_warm_start_from_the_worst_case_converges_at_once(toy, nominals):
    """Started at its own worst case, the best response stays there in fewer iterations
    than any cold start needs."""
    sol = nominals[1]
    br = BestResponse(toy)
    cold = br.solve(sol.x0, sol.t, sol.u)
    warm = BestResponse(toy, cold_starts="nominal").solve(sol.x0, sol.t, sol.u, warm=cold.scenario)
    assert warm.start_kinds == ["warm", "nominal"]
    assert warm.per_start[0] >= cold.cost - 1e-9 * abs(cold.cost)
    assert warm.per_start_iterations[0] < min(cold.per_start_iterations)


def test_warm_start_shape_is_checked(toy, nominals):
    sol = nominals[0]
    br = BestResponse(toy)
    with pytest.raises(ValueError, match=r"warm: needs w of shape \(150, 1\)"):
        br.solve(sol.x0, sol.t, sol.u, warm=Scenario(np.zeros((30, 1)), np.zeros((30, 1))))


def test_reuse_last_starts_from_the_previous_worst_case(toy, nominals):
    br = BestResponse(toy, cold_starts="nominal", reuse_last=True)
    first = br.solve(nominals[0].x0, nominals[0].t, nominals[0].u)
    assert first.start_kinds == ["nominal"]
    second = br.solve(nominals[1].x0, nominals[1].t, nominals[1].u)
    assert second.start_kinds == ["warm", "nominal"]
    assert np.array_equal(br.last.w, second.scenario.w)


def test_certify_passes_the_warm_start(toy, nominals):
    sol = nominals[2]
    ref = BestResponse(toy).solve(sol.x0, sol.t, sol.u)
    worst, _ = certify(toy, sol, warm=ref.scenario, cold_starts="nominal")
    assert worst >= ref.cost - 1e-9 * abs(ref.cost)


def test_guard_independent_check_within_one_percent(toy, nominals):
    """The fast setting (one cold start plus the previous point's worst case) against the
    independent check on every point: the check may not find more than 1 % above it."""
    fast = BestResponse(toy, cold_starts="nominal", reuse_last=True)
    check = BestResponse(toy, random_starts=3, substeps=4, seed=7)
    for sol in nominals:
        got = fast.solve(sol.x0, sol.t, sol.u).cost
        ref = check.solve(sol.x0, sol.t, sol.u).cost
        assert ref <= got + 0.01 * abs(got), (sol.x0, got, ref)


def test_a_solver_spec_chooses_its_certificates_starts(toy):
    """certify_cold_starts reaches the certificate of a solve, and is part of the spec's config."""
    from offline.certify import best_response_for
    from offline.problem import SpecError

    spec = make_solver("nominal", certify_cold_starts="theta_ub")
    sol = spec.build(toy).solve(X0S[0])
    assert spec.canonical()["certify_cold_starts"] == "theta_ub" and make_solver("nominal").canonical()["certify_cold_starts"] == "all"
    br = best_response_for(toy, **spec.certificate())
    assert br.cold_starts == ("theta_ub",)
    assert sol.worst_case_cost == pytest.approx(br.solve(sol.x0, sol.t, sol.u).cost, rel=1e-12)
    with pytest.raises(SpecError, match="certify_cold_starts: 'all' or a comma-separated subset of nominal"):
        make_solver("nominal", certify_cold_starts="bounds")


def _forward_cost(problem, br, x0, t_nodes, u_nodes, scenario) -> float:
    """The cost of (w, θ) under the saturated control by a plain numpy RK4 on the best
    response's grid (no CasADi map, no piece function): an independent forward simulation."""
    import casadi as ca

    from library_db.trajectory import interpolate
    from offline.simulate import rk4_step

    g, lo, hi = br.grid, *problem.bounds("u")
    total = 0.0
    for model in problem.models:
        xs, us, ws = ca.SX.sym("x", model.nx), ca.SX.sym("u", problem.nu), ca.SX.sym("w", problem.nw)
        ths, ts = ca.SX.sym("th", problem.ntheta), ca.SX.sym("t")
        rhs = ca.Function("rhs", [xs, us, ws, ths, ts], [model.f(xs, us, ws, ths, ts), problem.stage_cost(model, xs, us, ws)])
        term = ca.Function("term", [xs], [problem.terminal_cost(model, xs)])
        x, h, cost = model.lift @ np.asarray(x0, float), g.dt / g.substeps, 0.0
        for k in range(g.intervals):
            w, th = scenario.w[k], scenario.theta[k]
            for j in range(g.substeps):
                def f(xx, tt, _stage):
                    u = np.clip(interpolate(t_nodes, u_nodes, np.array([tt])), lo, hi).ravel()
                    dx, ell = rhs(xx, u, w, th, tt)
                    return np.asarray(dx).ravel(), float(ell)
                x, dc = rk4_step(f, x, g.starts[k] + j * h, h)
                cost += dc
        total = max(total, cost + float(term(x))) if problem.spec.aggregate == "max" else total + cost + float(term(x))
    return total


def test_single_shooting_reaches_the_multiple_shooting_worst_case(toy, nominals):
    """The same starts, the other maximiser: the same worst case (two local searches of one
    cost, to 10⁻⁵), and its reported cost is that of an independent forward simulation of
    its scenario."""
    ms = BestResponse(toy, cold_starts="nominal,theta_ub")
    ss = BestResponse(toy, cold_starts="nominal,theta_ub", method="single-shooting")
    for sol in nominals[:2]:
        a = ms.solve(sol.x0, sol.t, sol.u)
        b = ss.solve(sol.x0, sol.t, sol.u)
        assert b.start_kinds == a.start_kinds
        assert b.cost == pytest.approx(a.cost, rel=1e-5)
        assert b.cost == pytest.approx(_forward_cost(toy, ss, sol.x0, sol.t, sol.u, b.scenario), rel=1e-10)
        assert np.all(b.scenario.theta >= toy.bounds("theta")[0]) and np.all(b.scenario.theta <= toy.bounds("theta")[1])


def test_single_shooting_on_a_compliant_contact_plant():
    """The pushed box on its compliant ground (the plant of a contact exchange's best
    response), 4 N of lift so that the push acts against less friction: both maximisers find
    the same worst case against a fixed control, and the single-shooting cost is an
    independent forward simulation's."""
    from offline.models.contact import compliant_problem
    from tests.offline.test_exchange_contact import box_problem

    pr = compliant_problem(box_problem(push=5.0))
    t = pr.transcription.times(pr.horizon)
    u = np.tile([-1.0, 0.0, 4.0], (len(t), 1))
    x0 = np.array([0.0, 0.0, -9.81 / 2e4, 0.0, 0.0, 0.0])
    kw = dict(random_starts=0, cold_starts="nominal,theta_ub")
    a = BestResponse(pr, **kw).solve(x0, t, u)
    ss = BestResponse(pr, method="single-shooting", **kw)
    b = ss.solve(x0, t, u)
    assert b.cost == pytest.approx(a.cost, rel=1e-5)
    assert b.cost == pytest.approx(_forward_cost(pr, ss, x0, t, u, b.scenario), rel=1e-10)


def test_single_shooting_refuses_a_rate_bounded_theta_class(toy):
    from offline.models.uncertainty import ThetaClass

    with pytest.raises(ValueError, match="single-shooting"):
        BestResponse(toy, method="single-shooting", theta_class=ThetaClass(kind="rate", pieces=5, rate=[1.0]))
    with pytest.raises(ValueError, match="method: allowed values"):
        BestResponse(toy, method="collocation")
