"""Time-varying θ in the game: ``theta_pieces`` (how fast θ may change) and MCP's θ(t)
rounds (the certificate's worst θ(t) becomes a fixed scenario of the next solve).

On biped3 the vertex-only MCP control was certified against constant θ (0.356 against
a claim of 0.355) but one torso-mass switch after 0.1 s raised its worst case to 1.9,
about the nominal control's 2.03."""

import os

import numpy as np
import pytest

from offline.certify import BestResponse
from offline.problem import SpecError
from offline.simulate import resimulate_pin
from offline.solvers import make_solver
from offline.systems import get_system

X0 = np.array([0.05, -0.05, 0.05, 0.3, -0.3, 0.2])


def test_best_response_theta_is_piecewise_constant_on_its_pieces():
    pr = get_system("toy2d").problem(nodes=12, theta_pieces=3)
    nom = make_solver("nominal", certify=False).build(pr).solve([1.0, 1.0])
    br = BestResponse(pr, random_starts=1)
    assert br.theta_pieces == 3
    res = br.solve(nom.x0, nom.t, nom.u)
    th = res.scenario.theta[:, 0]
    assert th.shape == (150,)
    for piece in th.reshape(3, 50):
        assert np.ptp(piece) == 0.0
    lo, hi = pr.bounds("theta")
    assert np.all(th >= lo) and np.all(th <= hi)
    # the fine-grid adversary (θ free on every piece) is a superset: started from the coarse
    # optimum it cannot end lower
    fine = BestResponse(pr, random_starts=0, theta_pieces=0).solve(nom.x0, nom.t, nom.u, extra_starts=[res.scenario])
    assert fine.cost >= res.cost - 1e-9


def test_theta_pieces_must_divide_the_certificate_grid():
    pr = get_system("toy2d").problem(nodes=12, theta_pieces=7)
    with pytest.raises(ValueError, match="theta_pieces: must divide"):
        BestResponse(pr)


def test_theta_rounds_settings_are_checked():
    b = get_system("biped3")
    with pytest.raises(SpecError, match="theta_rounds: .*intervals \\(1\\).*theta_pieces \\(5\\)"):
        make_solver("mcp", theta_rounds=2).build(b.problem(nodes=8, theta_pieces=5))
    with pytest.raises(SpecError, match="theta_rounds: .*theta_pieces \\(0"):
        make_solver("mcp", theta_rounds=2).build(b.problem(nodes=5, intervals=5))
    with pytest.raises(SpecError, match="certify=True"):
        make_solver("mcp", theta_rounds=2, certify=False).build(b.problem(nodes=5, intervals=5, theta_pieces=5))


@pytest.fixture(scope="module")
def biped_rounds():
    pr = get_system("biped3").problem(nodes=7, intervals=10, theta_pieces=5)
    nominal = make_solver("nominal").build(pr).solve(X0)
    solver = make_solver("mcp", theta_rounds=4, gap_tol=0.01).build(pr)
    first = solver.solve(X0)
    second = solver.solve(0.9 * X0, warm_start=first)
    return pr, nominal, first, second


@pytest.mark.slow
def test_mcp_rounds_certify_a_robust_biped_control(biped_rounds):
    pr, nominal, sol, _ = biped_rounds
    rounds = sol.extras["theta_rounds"]
    assert sol.status == "certified", (sol.message, rounds)
    assert sol.gap <= 0.01
    # the vertices alone were not enough: the first round's certificate found a θ(t) worse than its claim
    assert len(rounds) >= 2 and rounds[0]["gap"] > 0.1, rounds
    # against the same certificate (θ on 5 pieces), the nominal control's worst case is far higher
    assert nominal.worst_case_cost > 2.0 * sol.worst_case_cost, (nominal.worst_case_cost, sol.worst_case_cost)
    assert np.abs(sol.u).max() <= 500 + 1e-6
    assert sol.extras["saddle_check"]["ok"]
    # the plan re-simulates with Pinocchio under its own (u, w, θ) interpolants
    assert resimulate_pin(pr, sol)[2] < 0.1


@pytest.mark.slow
def test_mcp_rounds_hand_their_signals_to_a_warm_start(biped_rounds):
    _, _, first, second = biped_rounds
    assert len(second.extras["theta_rounds"]) < len(first.extras["theta_rounds"])
    assert second.extras["theta_rounds"][0]["signals"] == len(first.extras["theta_signals"])
    assert second.status == "certified", second.message


def _toy_two_groups():
    # two models, each with its own adversary ("max"), both depending on θ
    return get_system("toy2d").problem("mm_filter", nodes=6, intervals=3, theta_pieces=3, aggregate="max")


def test_signal_scenarios_come_last_so_earlier_scenarios_keep_their_blocks():
    from offline.solvers.mcp.solver import MCPSolver

    pr = _toy_two_groups()
    spec = make_solver("mcp", theta_rounds=2)
    one, two = MCPSolver(spec, pr, signals=1), MCPSolver(spec, pr, signals=2)
    n = len(one.scenarios)
    assert len(two.scenarios) == n + 2  # one more signal for each of the two groups
    for a, b in zip(one.scenarios, two.scenarios):
        assert (a.tag, a.group, a.blocks) == (b.tag, b.group, b.blocks)
    assert all(sc.signal for sc in two.scenarios[n:])
    assert one.scenarios[-1].blocks["W"] == f"W{n - 1}" and one.scenarios[-1].blocks["LAM1"] == f"LAM1s{n - 1}"


def test_rounds_keep_one_sibling_solver_alive():
    # an expanded robot NLP holds gigabytes; on kr5 (5 × 8 nodes) three siblings ran 24 GB out
    import gc
    import weakref

    solver = make_solver("mcp", certify=False).build(_toy_two_groups())
    sib = solver.siblings.get(1)
    sol = sib.solve_once(np.array([1.0, 1.0]))  # builds its saddle check too
    assert sol.success and "saddle_check" in sol.extras, sol.message
    first = weakref.ref(sib)
    del sib, sol
    assert solver.siblings.get(1) is first()  # reused while it is the last one built
    gc.disable()  # freed by reference counting alone: no solver refers to itself
    try:
        second = solver.siblings.get(2)
        assert first() is None and solver.siblings.alive() == [second]
    finally:
        gc.enable()
    assert solver.siblings.get(0) is solver


def test_a_new_signal_scenario_starts_from_the_best_response_and_its_groups_costliest_multipliers():
    pr = _toy_two_groups()
    solver = make_solver("mcp", certify=False).build(pr)
    x0 = np.array([1.0, 1.0])
    warm = solver.solve(x0)
    assert warm.success, warm.message
    raw, costs = warm.extras["raw"], list(warm.extras["scenario_costs"].values())
    sib = solver.siblings.get(1)
    n, n1 = sib.col.n, sib.col.n - 1
    rng = np.random.default_rng(1)
    hint = {"signal": 0, "w": rng.uniform(-1, 1, (pr.nw, n1)),
            "states": {a: rng.uniform(-1, 1, (m.nx, n)) for a, m in enumerate(pr.models)}}
    g = sib.guess(warm, x0 + 0.1, hint=hint)
    fade = 1.0 - sib.col.t / sib.col.t[-1]
    signals = [k for k, sc in enumerate(sib.scenarios) if sc.signal]
    assert len(signals) == 2
    for k, sc in enumerate(sib.scenarios):
        (a,) = sc.group
        if not sc.signal:
            # an old scenario keeps its own states, moved to the new x0 like the reported plan
            shift = pr.models[a].lift @ np.full(2, 0.1)
            np.testing.assert_allclose(g[f"X{a}s{k}"], raw[f"X{a}s{k}"] + shift[:, None] * fade[None, :])
            continue
        np.testing.assert_array_equal(g[f"W{k}"], hint["w"])
        np.testing.assert_array_equal(g[f"X{a}s{k}"], hint["states"][a])
        same = [d for d in range(len(costs)) if sib.scenarios[d].group == sc.group]
        donor = sib.scenarios[max(same, key=lambda d: costs[d])]
        for name in (f"LAM{a}", f"NU{a}"):
            assert np.abs(raw[donor.blocks[name]]).max() > 0
            np.testing.assert_array_equal(g[sc.blocks[name]], raw[donor.blocks[name]])


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("RTLIB_ROBOT_ROUNDS") != "1",
                    reason="biped3 two-model θ(t) rounds take about 4 minutes; set RTLIB_ROBOT_ROUNDS=1")
def test_mcp_rounds_certify_the_two_model_biped_control():
    # the third of bench_robots.py's states (4 digits); its second round had stopped at 500
    # iterations when the new scenario started from zero costates
    x0 = np.array([0.0572, -0.0746, 0.0367, -0.2595, 0.2905, 0.0332])
    pr = get_system("biped3").problem("mm_filter", nodes=7, intervals=10, theta_pieces=5)
    sol = make_solver("mcp", control_modes=3, theta_rounds=3).build(pr).solve(x0)
    rounds = sol.extras["theta_rounds"]
    assert sol.status == "certified", (sol.message, rounds)
    assert len(rounds) >= 2 and rounds[0]["gap"] > 0.1, rounds
    nominal = make_solver("nominal", transcription="square").build(pr).solve(x0)
    assert nominal.worst_case_cost > 1.2 * sol.worst_case_cost, (nominal.worst_case_cost, sol.worst_case_cost)
    assert sol.extras["saddle_check"]["ok"]


def test_cli_solve_takes_problem_settings(tmp_path):
    import json

    import typer
    from typer.testing import CliRunner

    from clients.cli.solve import solve

    app = typer.Typer()
    app.command()(solve)
    runner = CliRunner()
    out = tmp_path / "s.json"
    res = runner.invoke(app, ["--system", "toy2d", "--solver", "nominal", "-p", "nodes=9", "-p", "intervals=2",
                              "-p", "horizon=2.5", "--out", str(out)])
    assert res.exit_code == 0, res.output
    d = json.loads(out.read_text())
    assert len(d["t"]) == 2 * 8 + 1 and abs(d["t"][-1] - 2.5) < 1e-12
    lists = runner.invoke(app, ["--system", "toy2d", "--solver", "nominal", "-p", "nodes=9", "-p", "intervals=2",
                                "-p", "horizon=2.5", "-p", "R=[0.5]", "--out", str(out)])
    assert lists.exit_code == 0, lists.output
    assert json.loads(out.read_text())["cost"] != d["cost"]  # R = 0.5 instead of toy2d's 1 changed the cost
    broken = runner.invoke(app, ["--system", "toy2d", "-p", "R=[0.5"])
    assert broken.exit_code == 2 and "R: not valid JSON" in broken.output
    bad = runner.invoke(app, ["--system", "toy2d", "-p", "nodez=9"])
    assert bad.exit_code == 2 and "nodez: unknown problem setting" in bad.output
    rounds = runner.invoke(app, ["--system", "biped3", "--solver", "mcp", "-p", "theta_pieces=5", "-o", "theta_rounds=2",
                                 "--x0", "0,0,0,0,0,0"])
    assert rounds.exit_code == 2 and "theta_rounds:" in rounds.output and "intervals (1)" in rounds.output
