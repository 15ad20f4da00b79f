"""Library RHC over HTTP against online robust RHC on toy2d (same problem, same solver).

One robust library (exchange, 8 LGL nodes, 5×5 grid over ±0.6) is built by the real
precompute and served by the real server; online RHC solves the library's own problem
every 0.1 s (thesis §4.4 replan period). Library RHC is run for the thesis's full 10 s
and must end within 20 % of its initial deviation (the toy2d problem's short horizon and
P = I make every RHC here settle slowly near the origin: from |x0|∞ = 0.4 the library
controller ends at ≈ 0.056, so an absolute 0.05 would test the tolerance rather than
stability); the cost comparison with online robust RHC uses
3 s runs of both (online RHC costs an exchange solve per replan, the expensive part of
the suite).
"""

from __future__ import annotations

import numpy as np
import pytest

from clients.client import LibraryClient
from clients.sim.experiment import match_library
from clients.sim.library import build_library
from clients.sim.catalog import get_scenario
from clients.sim.context import Context
from clients.sim.runner import run
from clients.sim.serverproc import ServerProcess

LIB = "toy2d-robust-test"
EXCHANGE = {"max_rounds": 3, "substeps": 1, "gap_tol": 1e-2, "certify": False}
X0S = ([0.4, 0.3], [-0.3, 0.4], [0.2, -0.4])


@pytest.fixture(scope="module")
def robust_server(tmp_path_factory):
    db = tmp_path_factory.mktemp("robust") / "robust.db"
    rep = build_library(db, LIB, solver="exchange", solver_options=EXCHANGE, problem={"nodes": 8}, grid="tensor:5",
                        low=[-0.6, -0.6], high=[0.6, 0.6], workers=2, sensitivity=False, progress=False)
    assert rep.grid_points == 25
    with ServerProcess(db, log=db.with_suffix(".log"), settings={"reload_interval_s": 0}) as srv:
        with LibraryClient(srv.url) as client:
            yield client


def _scenario(client, x0, duration=10.0, final_tol=0.05):
    sc = match_library(get_scenario("toy2d-sine-w"), client.library(LIB))
    return sc.with_(x0=list(x0), duration=duration, success={"state_limit": [1.0], "final_tol": final_tol})


def test_scenario_matches_the_library_problem(robust_server):
    sc = _scenario(robust_server, X0S[0])
    assert sc.problem["nodes"] == 8
    assert sc.controllers.robust_solver == "exchange"
    assert sc.controllers.solver_options["certify"] is False
    assert sc.controllers.solver_options["gap_tol"] == pytest.approx(1e-2)


@pytest.mark.slow
@pytest.mark.parametrize("x0", X0S, ids=[f"x0={x}" for x in X0S])
def test_library_rhc_stabilises_and_costs_within_10pct_of_online(robust_server, x0):
    ctx = Context(client=robust_server, library=LIB)
    full = run(_scenario(robust_server, x0, final_tol=0.2 * float(np.max(np.abs(x0)))), "library-rhc", ctx)
    assert full.metrics["success"], full.metrics["reason"]
    assert full.metrics["steps"] == 1000 and full.controller_stats["replans"] == 100
    norms = np.abs(full.x).max(axis=1)
    assert norms[-100:].max() < 0.25 * norms[0]  # settled, not just passing near 0 at the end

    # 3 s of both controllers; "success" here only asks for bounded states
    sc = _scenario(robust_server, x0, duration=3.0, final_tol=1.0)
    lib = run(sc, "library-rhc", ctx)
    online = run(sc, "robust-rhc", ctx)
    assert online.metrics["success"] and lib.metrics["success"]
    assert online.controller_stats["failures"] == 0
    assert lib.controller_stats["out_of_domain"] == 0
    ratio = lib.metrics["cost"] / online.metrics["cost"]
    assert abs(ratio - 1.0) <= 0.10, f"library/online cost ratio {ratio:.3f}"
    # the point of the library: a query is far cheaper than an online solve
    assert lib.metrics["step_time_p99_ms"] < 0.2 * online.metrics["step_time_p99_ms"]


@pytest.mark.slow
def test_library_warm_start_saves_iterations(robust_server):
    """Warm-starting the online solve from the library's plan ("memory of motion")
    needs fewer IPOPT iterations than a cold solve at the same states."""
    sc = _scenario(robust_server, [0.5, -0.5], duration=0.5)
    ctx = Context(client=robust_server, library=LIB)
    warm = run(sc, "warm-rhc", ctx)
    cold = run(sc, "robust-rhc-cold", ctx)
    assert warm.controller_stats["replans"] == cold.controller_stats["replans"] == 5
    assert warm.controller_stats["failures"] == cold.controller_stats["failures"] == 0
    assert warm.controller_stats["iterations_mean"] < cold.controller_stats["iterations_mean"]


def test_match_library_takes_a_stored_theta_class():
    # a library's solver config stores the θ class whole (rate a list); the scenario's
    # controllers must accept it, so `rtlib simulate --match` can copy it
    from types import SimpleNamespace

    theta_class = {"kind": "rate", "pieces": 5, "rate": [31.4]}
    info = SimpleNamespace(config={"solver": {"kind": "mcp", "theta_class": theta_class, "theta_rounds": 3}},
                           solver="mcp")
    sc = match_library(get_scenario("biped3-s2"), info)
    assert sc.controllers.robust_solver == "mcp"
    assert sc.controllers.solver_options["theta_class"] == theta_class
    assert sc.controllers.solver_options["certify"] is False


def test_match_library_keeps_the_plant_problem_of_a_feedback_library():
    # the gain is how a feedback library's plans are played, not the plant's problem: the
    # matched scenario takes the library's mesh but not its feedback (the true system's cost
    # and terminal weight stay on the 6 plant states)
    from types import SimpleNamespace

    problem = {"system": "biped3", "variant": "single", "nodes": 7, "intervals": 10,
               "feedback": {"gain": "lqr", "r_scale": 1.0, "K": [[0.0] * 6] * 3}}
    info = SimpleNamespace(config={"problem": problem, "solver": {"kind": "mcp"}}, solver="mcp")
    sc = match_library(get_scenario("biped3-s2"), info)
    assert sc.problem["nodes"] == 7 and sc.problem["intervals"] == 10
    assert "feedback" not in sc.problem
