"""The exchange solver on a contact problem: a unit point mass resting on the ground, pushed
sideways by the adversary and held by friction (offline.models.contact's shooting rows and
compliant ground)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from offline.models.contact import (RK4_REAL_LIMIT, ContactModel, ContactPoint, compliant_lambda, compliant_problem,
                                    compliant_run, shooting_conditions)
from offline.problem import Model, ProblemSpec, RobustProblem
from offline.solution import relative_gap
from offline.solvers import make_solver

G = 9.81


def box_problem(horizon: float = 0.3, push: float = 2.0, stiffness: float = 2e4) -> RobustProblem:
    """q = (x, y, z) of a 1 kg (+θ) mass, u = force (bounded: |u_z| ≤ 5 N cannot lift it),
    w = a push along x; one contact point at the mass. The cost's target lies 0.1 m along x,
    out of reach (a loaded contact may not slide), so the costs are O(10⁻²) and the small
    settling of the compliant ground is a small part of them."""
    x, u, w, th, t = ca.SX.sym("x", 6), ca.SX.sym("u", 3), ca.SX.sym("w", 1), ca.SX.sym("th", 1), ca.SX.sym("t")
    lam = ca.SX.sym("lam", 3)
    scale = 10.0
    mass = 1.0 + th[0]
    force = u + ca.vertcat(w[0], 0, 0) + scale * ca.vertcat(lam[1], lam[2], lam[0]) - ca.vertcat(0, 0, G * mass)
    xdot_c = ca.vertcat(x[3:], force / mass)
    fc = ca.Function("f_contact", [x, u, w, th, t, lam], [xdot_c], ["x", "u", "w", "theta", "t", "lam"], ["xdot"])
    f = ca.Function("f", [x, u, w, th, t], [fc(x, u, w, th, t, ca.DM.zeros(3))], ["x", "u", "w", "theta", "t"],
                    ["xdot"])
    q, dq = ca.SX.sym("q", 3), ca.SX.sym("dq", 3)
    phi = ca.Function("phi", [q], [q[2]])
    slip = ca.Function("slip", [q, dq], [dq[:2]])
    contact = ContactModel(name="box", points=(ContactPoint("c", "box", (0.0, 0.0, 0.0)),), mu=0.7, relax=1e-4,
                           force_scale=scale, nq=3, f=fc, phi=phi, slip=slip,
                           numeric=lambda *a: np.asarray(fc(*a)).ravel(),
                           ground_stiffness=stiffness, ground_damping=200.0, slip_velocity=0.01)
    xh = ca.SX.sym("x", 6)
    target = ca.DM([0.1, 0, 0, 0, 0, 0])
    model = Model(name="box", f=f, h=ca.Function("h", [xh], [xh - target]), state_names=("x", "y", "z", "vx", "vy", "vz"),
                  x_lb=np.full(6, -10.0), x_ub=np.full(6, 10.0), P=np.zeros((6, 6)), lift=np.eye(6))
    spec = ProblemSpec(system="box_contact", horizon=horizon, nodes=5, gamma=2.0, Q=[10.0, 10, 10, 1, 1, 1],
                       R=[0.1] * 3, u_lb=[-1.0, -1.0, -5.0], u_ub=[1.0, 1.0, 5.0], w_lb=[-push], w_ub=[push],
                       theta_lb=[-0.2], theta_ub=[0.2], theta_nominal=[0.0])
    return RobustProblem(spec=spec, models=(model,), control_names=("ux", "uy", "uz"), disturbance_names=("push",),
                         theta_names=("dm",), domain_low=np.full(6, -1.0), domain_high=np.full(6, 1.0),
                         extras={"contact": contact})


def test_compliant_ground_carries_the_weight_and_resists_sliding():
    pr = box_problem()
    lam = compliant_lambda(pr.extras["contact"])
    k = pr.extras["contact"].ground_stiffness
    rest = np.array([0, 0, -G / k, 0, 0, 0.0])  # the static penetration of the spring
    ln = np.asarray(lam(rest)).ravel() * 10.0
    assert ln[0] == pytest.approx(G, rel=1e-3) and abs(ln[1]) < 1e-12
    sliding = rest + np.array([0, 0, 0, 0.5, 0, 0])
    f = np.asarray(lam(sliding)).ravel() * 10.0
    assert f[1] < 0 and abs(f[1]) <= 0.7 * f[0] * (1 + 1e-9)  # opposes the motion, inside the cone
    assert np.asarray(lam(np.array([0, 0, 0.01, 0, 0, 0]))).ravel()[0] < 1e-9  # no force off the ground
    cp = compliant_problem(pr)
    assert "contact" not in cp.extras and cp.models[0].name == "box:compliant"


@pytest.fixture(scope="module")
def solved():
    pr = box_problem()
    built = make_solver("exchange", max_rounds=4, gap_tol=1e-2, scenario_intervals=10, certify_starts=0,
                        certify_cold_starts="nominal,theta_ub", certify_extra_starts=0).build(pr)
    return pr, built.solve(np.zeros(6))


@pytest.mark.slow
def test_exchange_solves_a_contact_problem_and_does_not_call_it_certified(solved):
    pr, sol = solved
    assert sol.status == "not_certified", sol.message
    assert sol.message.startswith("contact: the compliant-ground best response is within")  # converged
    assert "not a certificate" in sol.message  # and says why it is no certificate
    rep = sol.extras["contact"]
    assert rep["best_response_plant"] == "box:compliant"
    eps = pr.extras["contact"].relax
    for c in rep["conditions"]:  # every scenario's own forces meet the contact conditions
        assert c["min_gap"] >= -1e-7
        assert c["min_normal"] >= 0.0
        assert c["max_gap_force"] <= eps * (1 + 1e-3)
        assert c["max_friction_excess"] <= 1e-8
        assert c["max_slip_force"] <= eps * (1 + 1e-3)
    # the ground carries the weight in every scenario (mean normal force ≈ m g within θ's range)
    for lam in rep["forces"]:
        mean_n = 10.0 * lam[:, 0].mean()
        assert 0.8 * (G - 5.0) <= mean_n <= 1.2 * (G + 5.0)
    # the adversary's pushes are answered by friction: the mass barely moves
    assert np.max(np.abs(sol.x[0][:, 0])) < 0.01
    # the worst case on the compliant plant is close to the rigid bound
    assert sol.gap <= 1e-2
    # the re-simulation (compliant plant, independent RK4) agrees with the best response's states
    assert sol.defect < 1e-4


@pytest.mark.slow
def test_rounds_record_each_scenario_on_the_epigraph_and_on_the_plant(solved):
    pr, sol = solved
    rounds = sol.extras["timing"]["rounds"]
    assert len(rounds) == sol.extras["rounds"]
    for k, r in enumerate(rounds):
        assert len(r["epigraph_costs"]) == len(r["plant_costs"]) == k + 1  # one scenario added per round
        assert max(r["epigraph_costs"]) == pytest.approx(r["tau"], rel=1e-6)  # τ is held by its worst scenario
        assert all(c <= r["tau"] * (1 + 1e-6) for c in r["epigraph_costs"])
    last = rounds[-1]
    assert last["tau"] == pytest.approx(sol.cost) and last["best_response"] == pytest.approx(sol.worst_case_cost)
    # every plant cost is a concrete admissible adversary's: none exceeds the best response found
    assert max(last["plant_costs"]) <= last["best_response"] * (1 + 1e-6)
    # the first scenario is the nominal one (w = 0, θ nominal): its plant cost is that adversary's on the fine grid
    solver = make_solver("exchange", max_rounds=4, gap_tol=1e-2, scenario_intervals=10, certify_starts=0,
                         certify_cold_starts="nominal,theta_ub", certify_extra_starts=0).build(pr)
    br = solver.br
    ustage = br.controls(sol.t, sol.u)
    nominal = solver._refine(solver._nominal_scenario())
    assert last["plant_costs"][0] == pytest.approx(br.evaluate(np.zeros(6), ustage, nominal)[0], rel=1e-9)


@pytest.mark.slow
def test_the_plant_gap_stops_where_the_bound_gap_has_a_floor():
    # The same scenario costs more on the compliant ground than in its rigid copy, so the gap
    # to τ stays above a tight tolerance however many scenarios are added.
    pr = box_problem()
    kw = dict(gap_tol=1e-3, scenario_intervals=10, certify_starts=0, certify_cold_starts="nominal,theta_ub",
              certify_extra_starts=0)
    bound = make_solver("exchange", max_rounds=3, contact_gap="bound", **kw).build(pr).solve(np.zeros(6))
    assert bound.message.startswith("round cap 3 reached")
    rounds = bound.extras["timing"]["rounds"]
    for r in rounds:
        assert relative_gap(r["best_response"], r["tau"]) > 1e-3  # the floor
        for epi, plant in zip(r["epigraph_costs"], r["plant_costs"]):
            assert plant > epi  # each scenario costs more on the compliant plant
    # the set already holds an adversary as bad as the best response, on the plant
    assert relative_gap(rounds[-1]["best_response"], max(rounds[-1]["plant_costs"])) <= 1e-3
    plant = make_solver("exchange", max_rounds=3, **kw).build(pr).solve(np.zeros(6))  # contact_gap="plant"
    assert plant.status == "not_certified" and plant.extras["rounds"] < 3, plant.message
    assert 0 <= plant.extras["contact"]["plant_gap"] <= 1e-3
    assert plant.gap > 1e-3  # still reported against τ
    assert "not a certificate" in plant.message


@pytest.mark.slow
def test_the_full_best_response_adds_only_the_starts_the_screen_did_not_run(solved):
    pr, sol = solved
    calls = sol.extras["timing"]["best_responses"]
    screen, full = calls[-2], calls[-1]
    assert not screen["full"] and full["full"]
    assert "nominal" in screen["start_kinds"] and "nominal" not in full["start_kinds"]
    # together they find what one full multi-start against the same control finds
    built = make_solver("exchange", max_rounds=4, gap_tol=1e-2, scenario_intervals=10, certify_starts=0,
                        certify_cold_starts="nominal,theta_ub", certify_extra_starts=0).build(pr)
    alone = built.br.solve(np.zeros(6), sol.t, sol.u, full=True)
    assert alone.start_kinds == ["nominal", "theta_ub"]
    assert sol.worst_case_cost == pytest.approx(alone.cost, rel=1e-9)


def test_a_later_epigraph_extends_the_earlier_one():
    # the warm start hands the previous round's multipliers on as a prefix: it needs the
    # variables, parameters and rows of k scenarios to be the first ones of k + 1 scenarios'
    built = make_solver("exchange", scenario_intervals=10, certify_starts=0).build(box_problem())
    one, two = built._outer_nlp(1), built._outer_nlp(2, warm=True)
    for layout in ("X", "P"):
        assert all(two[layout].blocks[name] == where for name, where in one[layout].blocks.items())
    n = one["lbg"].size
    assert np.array_equal(two["lbg"][:n], one["lbg"]) and np.array_equal(two["ubg"][:n], one["ubg"])
    rng = np.random.default_rng(3)
    x2, p2 = rng.normal(size=two["X"].size) * 0.1, rng.normal(size=two["P"].size) * 0.1
    g1 = ca.Function("g1", [one["nlp"]["x"], one["nlp"]["p"]], [one["nlp"]["g"]])
    g2 = ca.Function("g2", [two["nlp"]["x"], two["nlp"]["p"]], [two["nlp"]["g"]])
    a = np.asarray(g1(x2[: one["X"].size], p2[: one["P"].size])).ravel()
    b = np.asarray(g2(x2, p2)).ravel()[:n]
    assert np.abs(a).max() > 1e-3 and np.allclose(a, b, rtol=1e-12, atol=1e-12)
    assert built._outer_nlp(2) is not two  # the cold IPOPT set-up of the same NLP is its own


@pytest.mark.slow
def test_a_warm_started_epigraph_reaches_the_same_rounds():
    pr = box_problem()
    kw = dict(max_rounds=2, gap_tol=1e-3, contact_gap="bound", scenario_intervals=10, certify_starts=0,
              certify_cold_starts="nominal,theta_ub", certify_extra_starts=0)
    cold = make_solver("exchange", **kw).build(pr).solve(np.zeros(6))
    warm = make_solver("exchange", epigraph_warm_start=True, **kw).build(pr).solve(np.zeros(6))
    for c, w in zip(cold.extras["timing"]["rounds"], warm.extras["timing"]["rounds"], strict=True):
        assert w["tau"] == pytest.approx(c["tau"], rel=1e-5)
        assert w["best_response"] == pytest.approx(c["best_response"], rel=1e-5)
    assert [e["status"] for e in warm.extras["timing"]["epigraphs"]] == ["Solve_Succeeded"] * 2


def test_a_nominal_cold_start_is_the_solve_warm_started_from_the_nominal_plan():
    pr = box_problem()
    kw = dict(max_rounds=1, gap_tol=1e-2, scenario_intervals=10, certify_starts=0,
              certify_cold_starts="nominal,theta_ub", certify_extra_starts=0)
    nominal = make_solver("nominal", certify=False, max_iter=500).build(pr).solve(np.zeros(6))
    assert nominal.status == "optimal"
    given = make_solver("exchange", **kw).build(pr).solve(np.zeros(6), warm_start=nominal)
    own = make_solver("exchange", cold_start="nominal", **kw).build(pr).solve(np.zeros(6))
    assert own.extras["timing"]["nominal_start_s"] > 0 and "nominal_start_s" not in given.extras["timing"]
    assert own.cost == pytest.approx(given.cost, rel=1e-9)
    np.testing.assert_allclose(own.u, given.u, rtol=1e-9, atol=1e-9)
    assert own.extras["timing"]["epigraphs"][0]["iterations"] == given.extras["timing"]["epigraphs"][0]["iterations"]


def test_shooting_conditions_check_both_ends_of_a_piece():
    pr = box_problem()
    c = pr.extras["contact"]
    xs = np.zeros((3, 6))
    xs[2, 2] = 0.01  # lifts off at the end of the second piece
    lam = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    got = shooting_conditions(c, xs, lam)
    assert got["max_gap_force"] == pytest.approx(0.01)  # the loaded second piece ends off the ground


def test_contact_piece_function_is_the_fine_grid_piece_plus_the_forces():
    """With λ = 0 the contact piece is the fine grid's RK4 piece of the free model; with λ
    it is the piece of the model with that constant force added."""
    from offline.finegrid import FineGrid, interval_function
    from offline.models.contact import piece_function

    pr = box_problem()
    grid = FineGrid(pr.horizon, 150, 2)
    c = pr.extras["contact"]
    phi_c = piece_function(pr, c, grid)
    phi = interval_function(pr, pr.models[0], grid)
    rng = np.random.default_rng(1)
    x, us = rng.normal(size=6), rng.normal(size=3 * grid.n_stage)
    got = [np.asarray(v).ravel() for v in phi_c(x, us, 0.5, 0.1, 0.0, np.zeros(3))]
    want = [np.asarray(v).ravel() for v in phi(x, us, 0.5, 0.1, 0.0)]
    assert np.allclose(got[0], want[0], atol=1e-14) and np.allclose(got[1], want[1], atol=1e-14)
    # a constant λ is a constant world force scale·(λtx, λty, λn): the same as adding it to u
    lam = np.array([2.0, 0.3, -0.1])
    moved = phi_c(x, us, 0.5, 0.1, 0.0, lam)[0]
    shift = np.tile(10.0 * np.array([0.3, -0.1, 2.0]), grid.n_stage)
    ref = phi(x, us + shift, 0.5, 0.1, 0.0)[0]
    assert np.allclose(np.asarray(moved).ravel(), np.asarray(ref).ravel(), atol=1e-12)


def test_compliant_run_integrates_a_ground_too_stiff_for_the_scenario_grids_rk4():
    """On a stiff ground (ω = 1000 1/s for the unit mass) the scenario grid's RK4 step
    (15 ms) throws the mass off the ground, while the implicit run settles on the spring's static penetration
    with the ground carrying the weight, and reports the stiffness that sinks RK4."""
    from offline.finegrid import FineGrid, fine_models

    pr = box_problem(stiffness=1e6)
    c = pr.extras["contact"]
    cp = compliant_problem(pr)
    grid = FineGrid(pr.horizon, 10, 2)
    zero = np.zeros((grid.intervals, 1))
    fm = fine_models(cp, grid)[0]
    with np.errstate(all="ignore"):
        xs_rk4 = fm.accum(np.zeros(6), np.zeros((3 * grid.n_stage, grid.intervals)), zero.T, zero.T,
                          grid.starts[None, :])[0].full()
    assert not np.all(np.isfinite(xs_rk4)) or np.abs(xs_rk4[2]).max() > 1e-2  # RK4 at 15 ms bounces it off
    run = compliant_run(c, cp.models[0], np.zeros(6), lambda t: np.zeros(3), zero, zero,
                        np.append(grid.starts, pr.horizon))
    assert np.all(np.isfinite(run.states))
    assert -2 * G / 1e6 < run.states[-1, 2] < 0.0  # at rest on the (smoothed) spring, m g / k deep
    assert np.max(np.abs(run.states[-1, 3:])) < 1e-4
    assert 10.0 * run.lam[-1, 0] == pytest.approx(G, rel=1e-2)  # the ground carries m g
    assert grid.dt / grid.substeps > run.rk4_step_limit()  # which is why the RK4 above diverged
    assert run.rk4_step_limit() == pytest.approx(RK4_REAL_LIMIT / run.stiffness)


def test_exchange_starts_from_a_finite_guess_on_a_stiff_ground():
    """The scenario grid's RK4 step is beyond the stiff ground's stability limit, the fine
    grid's (1 ms) is within it. The epigraph's first guess must come from an integration
    that is stable on that ground (an RK4 run on the scenario grid throws the mass off the
    ground, and the first epigraph NLP from it is infeasible; on atlas15 the same run
    overflowed)."""
    pr = box_problem(stiffness=1e6)
    built = make_solver("exchange", max_rounds=1, gap_tol=1e-2, scenario_intervals=10, certify_starts=0,
                        certify_cold_starts="nominal", certify_extra_starts=0).build(pr)
    sol = built.solve(np.zeros(6))
    assert sol.status != "failed", sol.message
    for lam in sol.extras["contact"]["forces"]:  # the epigraph's forces carry the weight
        assert 0.8 * (G - 5.0) <= 10.0 * lam[:, 0].mean() <= 1.2 * (G + 5.0)


def test_exchange_refuses_a_fine_grid_too_coarse_for_the_ground():
    """Ground stiffness 10⁸ N/m on 1 kg (ω = 10⁴ 1/s) against the fine grid's 1 ms RK4
    step: the best response would integrate an unstable recursion, so the solve fails
    at once and names the substeps it needs."""
    pr = box_problem(stiffness=1e8)
    built = make_solver("exchange", max_rounds=1, scenario_intervals=10, certify_starts=0,
                        certify_cold_starts="nominal", certify_extra_starts=0).build(pr)
    sol = built.solve(np.zeros(6))
    assert sol.status == "failed"
    assert "substeps must be ≥" in sol.message and "stability limit" in sol.message
    need = int(sol.message.split("substeps must be ≥ ")[1].split()[0])
    assert (pr.horizon / 150 / need) * 1e4 <= RK4_REAL_LIMIT  # that many steps per 2 ms piece are stable for ω = 10⁴


def test_a_nominal_contact_plan_seeds_the_epigraph_once_with_its_own_states_and_forces():
    """A nominal solve plays the nominal scenario, so as a warm start it adds no second
    copy of it (repeated rows), and the contact copy starts from the plan's own states and
    collocated forces rather than from a compliant-ground run."""
    from library_db.trajectory import interpolate

    pr = box_problem()
    x0 = np.zeros(6)
    nom = make_solver("nominal", certify=False).build(pr).solve(x0)
    assert nom.success, nom.message
    built = make_solver("exchange", max_rounds=2, gap_tol=1e-2, scenario_intervals=10, certify_starts=0,
                        certify_cold_starts="nominal,theta_ub", certify_extra_starts=0).build(pr)
    scenarios, found = built._initial_scenarios(nom)
    assert len(scenarios) == 1 and len(found) == 1
    sc, xs, lam = built._warm_contact(nom, x0)
    g_ = built.sgrid
    assert np.array_equal(sc.w, scenarios[0].w)
    assert np.allclose(xs[1:], interpolate(nom.t, nom.x[0], np.append(g_.starts, pr.horizon))[1:])
    assert np.allclose(lam.T, interpolate(nom.t, nom.extras["raw"]["LAM"].T, g_.starts + g_.dt / 2))
    assert 10.0 * lam[0].mean() == pytest.approx(G, rel=0.05)  # the plan's ground carries the weight
    sol = built.solve(x0, warm_start=nom)
    assert sol.status == "not_certified", sol.message
    assert sol.message.startswith("contact: the compliant-ground best response is within"), sol.message


def test_single_shooting_best_response_ends_the_exchange_alike(solved):
    """best_response='single-shooting' in the same contact exchange: the same rounds, status
    and τ as with the multiple-shooting best response, and a worst case that agrees with its
    well within what the exchange decides on (a tenth of gap_tol): the two are local searches
    of the box's θ, which can settle a little apart."""
    pr, ref = solved
    built = make_solver("exchange", max_rounds=4, gap_tol=1e-2, scenario_intervals=10, certify_starts=0,
                        certify_cold_starts="nominal,theta_ub", certify_extra_starts=0,
                        best_response="single-shooting").build(pr)
    assert built.br.method == "single-shooting"
    sol = built.solve(np.zeros(6))
    assert sol.status == ref.status == "not_certified", sol.message
    assert sol.extras["rounds"] == ref.extras["rounds"]
    assert sol.cost == pytest.approx(ref.cost, rel=1e-6)
    assert sol.worst_case_cost == pytest.approx(ref.worst_case_cost, rel=0.1 * 1e-2)
    assert sol.gap == pytest.approx(ref.gap, abs=0.1 * 1e-2)


def test_a_solve_stopped_at_a_round_resumes_from_its_checkpoint(tmp_path):
    """Two rounds in one solve, and one round then one more from the checkpoint, give the
    same rounds; a checkpoint of another start is ignored."""
    pr = box_problem()
    kw = dict(gap_tol=1e-3, contact_gap="bound", scenario_intervals=10, certify_starts=0,
              certify_cold_starts="nominal,theta_ub", certify_extra_starts=0)
    whole = make_solver("exchange", max_rounds=2, **kw).build(pr).solve(np.zeros(6))
    ck = tmp_path / "box.npz"
    first = make_solver("exchange", max_rounds=1, **kw).build(pr).solve(np.zeros(6), checkpoint=ck)
    assert first.message.startswith("round cap 1 reached") and ck.exists()
    rest = make_solver("exchange", max_rounds=2, **kw).build(pr).solve(np.zeros(6), checkpoint=ck)
    assert rest.extras["rounds"] == 2 and len(rest.extras["timing"]["rounds"]) == 1
    for a, b in zip(whole.extras["timing"]["rounds"][1:], rest.extras["timing"]["rounds"], strict=True):
        assert b["tau"] == pytest.approx(a["tau"], rel=1e-5)
        assert b["best_response"] == pytest.approx(a["best_response"], rel=1e-5)
    other = make_solver("exchange", max_rounds=1, **kw).build(pr).solve(np.array([0.02, 0, 0, 0, 0, 0]),
                                                                       checkpoint=ck)
    assert other.status != "failed", other.message
    assert len(other.extras["timing"]["rounds"]) == 1 and other.extras["rounds"] == 1  # began at round 1
