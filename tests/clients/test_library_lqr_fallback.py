"""Library RHC out of domain, the three choices (``library-rhc``: the served plan;
``library-rhc-lqr``: the LQR; ``library-rhc-solve``: an online solve): toy2d libraries built
by the real precompute (a feedback one and an open-loop one), served by uvicorn on
127.0.0.1. Far outside the domain ``library-rhc-lqr`` plays exactly the ``lqr``
controller's law and ``library-rhc-solve`` on the feedback library plays the online
feedback plan's v + K(x − x̄); inside, both play the library's plan."""

from __future__ import annotations

import numpy as np
import pytest

from clients.client import LibraryClient
from clients.sim.catalog import get_scenario
from clients.sim.context import Context
from clients.sim.controllers import LQR, FeedbackLibraryRHC, LibraryRHC
from clients.sim.experiment import match_library
from clients.sim.library import build_library
from clients.sim.runner import build_controller
from clients.sim.serverproc import ServerProcess
from library_db import init_db, load_library, make_engine
from library_db.trajectory import interpolate

FB, OPEN = "toy2d-fb", "toy2d-open"
BOX = dict(low=[-0.6, -0.6], high=[0.6, 0.6])
FAR = np.array([2.5, -1.8])  # outside the box


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    db = tmp_path_factory.mktemp("lqr") / "lib.sqlite"
    for name, problem in ((FB, {"nodes": 8, "feedback": {"gain": "lqr", "r_scale": 1.0}}), (OPEN, {"nodes": 8})):
        rep = build_library(db, name, solver="nominal", solver_options={"certify": False}, problem=problem,
                            grid="tensor:3", workers=1, sensitivity=False, progress=False, **BOX)
        assert rep.done == 9
    return db


@pytest.fixture(scope="module")
def served(db):
    with ServerProcess(db, settings={"reload_interval_s": 0}) as srv, LibraryClient(srv.url) as client:
        yield client


def _scenario(client, library: str):
    sc = match_library(get_scenario("toy2d-nodist"), client.library(library))
    return sc.with_(controllers={**sc.controllers.model_dump(), "library_method": "nearest"})


def _controller(client, library: str, name: str):
    sc = _scenario(client, library)
    ctx = Context(client=client, library=library)
    return build_controller(name, sc, ctx), build_controller("lqr", sc, ctx)


def _stored_feedback_law(db, x_query, x, s):
    """v(s) + K(x − x̄(s)) of the stored plan nearest to x_query, clipped: from the stored nodes."""
    lib = load_library(init_db(make_engine(db)), FB)
    j = int(np.argmin(np.linalg.norm(lib.x0[:, :2] - x_query, axis=1)))
    K = np.asarray(lib.config["problem"]["feedback"]["K"])
    v = interpolate(lib.t, lib.u[j], [s])[0]
    xbar = interpolate(lib.t, lib.x[j][:, 2:], [s])[0]
    return np.clip(v + K @ (x - xbar), lib.config["problem"]["u_lb"], lib.config["problem"]["u_ub"])


def test_feedback_library_plays_the_lqr_law_out_of_domain_and_its_plan_inside(db, served):
    ctrl, lqr = _controller(served, FB, "library-rhc-lqr")
    assert isinstance(ctrl, FeedbackLibraryRHC) and isinstance(lqr, LQR) and ctrl.out_of_domain_mode == "lqr"
    assert served.query(FB, FAR.tolist(), method="nearest").in_domain is False
    ctrl.reset(0.0, FAR)
    rng = np.random.default_rng(3)
    # the first replan period starts out of domain: the LQR plays at every step of it
    for step in range(10):
        x = FAR + rng.normal(0, 0.2, 2)
        u = ctrl.control(0.01 * step, x)
        np.testing.assert_array_equal(u, lqr.control(0.01 * step, x))
        assert np.all(np.abs(x - FAR) < 1.0)  # still far outside the box
    assert ctrl.stats.replans == 1 and ctrl.stats.out_of_domain == 1 and ctrl.stats.statuses == {"lqr": 1}
    # the next replan is in domain: the library's plan with its gain plays again
    inside = np.array([0.5, 0.05])  # nearest stored state (0.6, 0)
    for step in range(10, 15):
        x = inside + rng.normal(0, 0.02, 2)
        u = ctrl.control(0.01 * step, x)
        np.testing.assert_allclose(u, _stored_feedback_law(db, inside, x, 0.01 * step - 0.1), rtol=1e-9, atol=1e-9)
        assert not np.allclose(u, lqr.control(0.01 * step, x))
    assert ctrl.stats.replans == 2 and ctrl.stats.out_of_domain == 1 and ctrl.stats.statuses == {"lqr": 1}


def test_serve_nearest_plays_the_far_plan_where_the_lqr_choice_plays_the_lqr(db, served):
    nearest, lqr = _controller(served, FB, "library-rhc")
    assert nearest.out_of_domain_mode == "nearest"
    nearest.reset(0.0, FAR)
    u = nearest.control(0.0, FAR)
    np.testing.assert_allclose(u, _stored_feedback_law(db, FAR, FAR, 0.0), rtol=1e-9, atol=1e-9)
    assert not np.allclose(u, lqr.control(0.0, FAR))
    assert nearest.stats.out_of_domain == 1 and nearest.stats.statuses == {}


def test_open_loop_library_plays_the_lqr_out_of_domain(served):
    ctrl, lqr = _controller(served, OPEN, "library-rhc-lqr")
    assert type(ctrl) is LibraryRHC
    ctrl.reset(0.0, FAR)
    x = FAR + 0.1
    np.testing.assert_array_equal(ctrl.control(0.0, FAR), lqr.control(0.0, FAR))
    np.testing.assert_array_equal(ctrl.control(0.05, x), lqr.control(0.05, x))
    inside = np.array([0.0, 0.0])
    q = served.query(OPEN, inside.tolist(), method="nearest")
    assert q.in_domain
    tn, un, _ = q.plan.arrays()
    np.testing.assert_allclose(ctrl.control(0.1, inside), interpolate(tn, un, [0.0])[0], rtol=1e-9, atol=1e-12)
    assert ctrl.stats.out_of_domain == 1 and ctrl.stats.statuses == {"lqr": 1} and ctrl.stats.replans == 2
    # per-step queries: the LQR at every step out of domain, the server's u inside
    step = LibraryRHC(served, OPEN, 1, per_step=True, out_of_domain="lqr", lqr=lqr)
    np.testing.assert_array_equal(step.control(0.0, FAR), lqr.control(0.0, FAR))
    np.testing.assert_allclose(step.control(0.01, inside), served.query(OPEN, inside.tolist()).u_array, rtol=1e-12)
    assert step.stats.statuses == {"lqr": 1} and step.stats.replans == 2


def test_the_out_of_domain_choice_is_checked():
    with pytest.raises(ValueError, match="out_of_domain: must be one of nearest, lqr; got 'upright'"):
        LibraryRHC(None, "x", 1, out_of_domain="upright")
    with pytest.raises(ValueError, match="lqr: out_of_domain 'lqr' needs the LQR controller"):
        LibraryRHC(None, "x", 1, out_of_domain="lqr")
    with pytest.raises(ValueError, match="out_of_domain: must be one of nearest, lqr; got 'solve'"):
        FeedbackLibraryRHC(None, "x", [[1.0, 2.0]], ([-1.0], [1.0]), out_of_domain="solve")



@pytest.mark.slow
def test_feedback_library_solves_online_out_of_domain_and_plays_v_plus_K_deviation(db, served):
    from clients.sim.library import _nearest_guess
    from offline.solvers import make_solver

    sc = _scenario(served, FB)
    ctrl = build_controller("library-rhc-solve", sc, Context(client=served, library=FB))
    K = np.asarray(served.library(FB).config["problem"]["feedback"]["K"])
    np.testing.assert_array_equal(ctrl.problem.K, K)  # the online problem plays the library's gain
    x0 = np.array([0.8, -0.7])  # outside the box
    q = served.query(FB, x0.tolist(), method="nearest")
    assert not q.in_domain
    ctrl.reset(0.0, x0)
    u0 = ctrl.control(0.0, x0)
    (status,) = ctrl.stats.statuses
    assert ctrl.stats.out_of_domain == 1 and status.startswith("online_") and ctrl.stats.failures == 0
    # the same solve, independently: the scenario's robust solver on the feedback problem
    # from (x0, x0), warm started from the nearest stored (lifted) trajectory
    cs = sc.controllers
    built = make_solver(cs.robust_solver, **{**cs.solver_options, **cs.robust_options}).build(ctrl.problem)
    z0 = np.concatenate([x0, x0])
    sol = built.solve(z0, warm_start=_nearest_guess(served, FB, ctrl.problem, z0, q))
    assert sol.success and f"online_{sol.status}" == status
    lo, hi = ctrl.problem.bounds("u")
    np.testing.assert_allclose(u0, np.clip(interpolate(sol.t, sol.u, [0.0])[0], lo, hi), rtol=1e-9, atol=1e-9)
    x = x0 + np.array([0.05, -0.1])  # the measured state off the plan: the gain acts on the deviation
    xbar = interpolate(sol.t, sol.x[0][:, 2:], [0.05])[0]
    want = np.clip(interpolate(sol.t, sol.u, [0.05])[0] + K @ (x - xbar), lo, hi)
    np.testing.assert_allclose(ctrl.control(0.05, x), want, rtol=1e-9, atol=1e-9)
    # the served plan (nearest) would have played another control
    nearest = build_controller("library-rhc", sc, Context(client=served, library=FB))
    nearest.reset(0.0, x0)
    assert not np.allclose(nearest.control(0.0, x0), u0)
    # in domain, the served plan with the gain, as library-rhc plays it
    inside = np.array([0.5, 0.05])
    ctrl.reset(0.0, inside)
    np.testing.assert_allclose(ctrl.control(0.0, inside), _stored_feedback_law(db, inside, inside, 0.0), rtol=1e-9,
                               atol=1e-9)
    assert ctrl.stats.out_of_domain == 0 and ctrl.stats.statuses == {}
