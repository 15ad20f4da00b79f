"""A library of feedback min–max plans (ProblemSpec.feedback) on toy2d: the problem's
identity, the precompute's lifted storage, the index keyed by the plant state, and the
library controller that plays v(s) + K(x − x̄(s)) over a real uvicorn on 127.0.0.1."""

from __future__ import annotations

import httpx
import numpy as np
import pytest
from pydantic import ValidationError

from clients.client import LibraryClient
from clients.sim.controllers import FeedbackLibraryRHC, LibraryRHC, feedback_of_config, library_controller
from clients.sim.library import build_library
from clients.sim.serverproc import ServerProcess
from library_db import init_db, load_library, make_engine
from library_db.trajectory import interpolate
from offline.models.feedback import FeedbackProblem, lqr_gain
from offline.problem import ProblemSpec, SpecError
from offline.systems import build_problem, get_system
from server.index import LibraryIndex, QueryError

LIB = "toy2d-fb"
FEEDBACK = {"gain": "lqr", "r_scale": 1.0}
PROBLEM = {"nodes": 8, "feedback": FEEDBACK}


def test_feedback_spec_identity_and_refusals():
    toy = get_system("toy2d")
    plain = toy.spec("single", nodes=8)
    assert "feedback" not in plain.model_dump()  # an open-loop problem keeps the identity it had
    built = toy.problem("single", **PROBLEM)
    assert isinstance(built, FeedbackProblem) and built.nominal.nx == 4
    # the built problem's spec pins the gain it used: the plant's LQR gain
    K = np.asarray(built.spec.feedback.K)
    np.testing.assert_allclose(K, lqr_gain(toy.problem("single", nodes=8)), rtol=1e-12, atol=1e-12)
    assert built.spec.config_hash() != plain.config_hash()
    again = build_problem(ProblemSpec.from_json(built.spec.canonical_json()))
    assert again.spec == built.spec and np.array_equal(again.K, built.K)
    with pytest.raises(ValidationError, match="feedback.gain"):
        toy.spec("single", feedback={"gain": "pid"})
    with pytest.raises(ValidationError, match="feedback.r_scale"):
        toy.spec("single", feedback={"r_scale": 0})
    with pytest.raises(SpecError, match=r"feedback\.K: expected shape \(1, 2\)"):
        toy.problem("single", feedback={"K": [[1.0, 2.0, 3.0]]})


SYN = "toy2d-fb-syn"


def _write_synthetic(db, config: dict) -> None:
    """A feedback library of random plans whose x and x̄ halves differ (as a robust plan's
    do under the adversary), with the real library's config (its K and bounds)."""
    from library_db.engine import writer_session
    from library_db.write import add_trajectories, ensure_library
    from offline.collocation import LGL

    engine = init_db(make_engine(db))
    T, N = config["problem"]["horizon"], config["problem"]["nodes"]
    t = LGL(nodes=N).times(T)
    rng = np.random.default_rng(11)
    with writer_session(engine) as s, s.begin():
        ensure_library(s, SYN, system="toy2d", solver="nominal", config=config, horizon=T,
                       state_names=["x1", "x2", "x1_bar", "x2_bar"], control_names=["u"], disturbance_names=["w"],
                       theta_names=["theta"], domain_low=[-0.6] * 4, domain_high=[0.6] * 4, nodes=N, intervals=1,
                       u_lb=[-0.5], u_ub=[0.5])
    rows = []
    for i, x0 in enumerate(rng.uniform(-0.5, 0.5, (5, 2))):
        z = rng.uniform(-0.5, 0.5, (N, 4))
        z[0] = np.concatenate([x0, x0])
        rows.append(dict(grid_index=i, x0=z[0], status="optimal", t=t, x=[z], u=rng.uniform(-0.6, 0.6, (N, 1)),
                         w=np.zeros((N, 1)), theta=np.zeros((N, 1)), cost=1.0, solve_time_s=0.1, iterations=1,
                         message="synthetic"))
    add_trajectories(engine, SYN, rows)
    engine.dispose()


@pytest.fixture(scope="module")
def fb_db(tmp_path_factory):
    db = tmp_path_factory.mktemp("fb") / "fb.sqlite"
    rep = build_library(db, LIB, solver="nominal", solver_options={"certify": False}, problem=PROBLEM, grid="tensor:3",
                        low=[-0.6, -0.6], high=[0.6, 0.6], workers=1, sensitivity=False, progress=False)
    assert rep.grid_points == 9 and rep.done == 9
    _write_synthetic(db, load_library(init_db(make_engine(db)), LIB).config)
    return db


def test_precompute_stores_lifted_plans_keyed_by_the_plant_state(fb_db):
    lib = load_library(init_db(make_engine(fb_db)), LIB)
    assert lib.x0.shape == (9, 4) and lib.x.shape[2] == 4
    np.testing.assert_array_equal(lib.x0[:, :2], lib.x0[:, 2:])  # z(0) = (x0, x0)
    assert lib.domain_low.tolist() == [-0.6] * 4
    index = LibraryIndex.from_library(lib)
    K = lib.config["problem"]["feedback"]["K"]
    assert index.state_dim == 2 and index.feedback["K"] == K
    np.testing.assert_allclose(K, get_system("toy2d").problem("single", **PROBLEM).K, rtol=1e-12)
    j = 4
    r = index.query(lib.x0[j, :2], method="nearest")
    assert r.ids[0] == lib.ids[j] and r.in_domain and r.plan_x.shape == (lib.t.size, 4)
    np.testing.assert_array_equal(r.plan_x, lib.x[j])
    with pytest.raises(QueryError, match=r"state: expected 2 values \(x1, x2\), got 4"):
        index.query(lib.x0[j])
    with pytest.raises(QueryError, match="feedback library"):
        index.query(lib.x0[j, :2], method="tangent")


class _Recording:
    """A LibraryClient that keeps each query's answer."""

    def __init__(self, client):
        self.client, self.answers = client, []

    def query(self, *a, **kw):
        q = self.client.query(*a, **kw)
        self.answers.append(q)
        return q

    def close(self):
        pass


@pytest.mark.parametrize("name", [LIB, SYN])
def test_played_control_is_v_plus_K_deviation_clipped_over_http(fb_db, name):
    with ServerProcess(fb_db, settings={"reload_interval_s": 0}) as srv, LibraryClient(srv.url) as client:
        info = client.library(name)
        with httpx.Client(base_url=srv.url, timeout=10) as c:
            r = c.post(f"/libraries/{LIB}/query", json={"state": [0.1, 0.2, 0.1, 0.2]})
            assert r.status_code == 422 and r.json()["detail"].startswith("state: expected 2 values")
            r = c.post(f"/libraries/{LIB}/query/batch", json={"states": [[0.1, 0.2], [0.1, 0.2, 0.0]]})
            assert r.status_code == 422 and r.json()["detail"].startswith("states[1]: expected 2 values (x1, x2)")
        K, (lo, hi) = feedback_of_config(info.config)
        assert K.shape == (1, 2)
        lib = load_library(init_db(make_engine(fb_db)), name)
        if name == SYN:
            assert not np.allclose(lib.x[:, 1:, :2], lib.x[:, 1:, 2:])  # x̄ is not the plant half
        rec = _Recording(client)
        ctrl = library_controller(rec, name, info.config, 1, replan_period=0.1, method="nearest")
        assert isinstance(ctrl, FeedbackLibraryRHC)
        x0 = lib.x0[4, :2] + np.array([0.01, -0.02])  # not a stored state: the nearest one's plan is served
        ctrl.reset(0.0, x0)
        rng = np.random.default_rng(5)
        checks, clipped = 0, 0
        for step in range(15):
            t = 0.01 * step
            x = x0 + rng.normal(0, 0.3, 2)
            u = ctrl.control(t, x)
            # independently: the served neighbour's stored nodes, interpolated at s = t − t_replan
            q = rec.answers[-1]
            j = int(np.flatnonzero(lib.ids == q.neighbors[0].id)[0])
            s = t - (0.0 if step < 10 else 0.1)
            v = interpolate(lib.t, lib.u[j], [s])[0]
            xbar = interpolate(lib.t, lib.x[j][:, 2:], [s])[0]
            raw = v + np.asarray(info.config["problem"]["feedback"]["K"]) @ (x - xbar)
            want = np.clip(raw, lo, hi)
            np.testing.assert_allclose(u, want, rtol=1e-9, atol=1e-9)
            clipped += bool(np.any(raw != want))
            checks += 1
        assert len(rec.answers) == 2 and checks == 15 and clipped > 0
        # the played control is not the open-loop plan: the feedback term acts
        open_loop = LibraryRHC(client, name, 1, 0.1, method="nearest")
        open_loop.reset(0.0, x0)
        assert not np.allclose(open_loop.control(0.05, x0 + 0.3), ctrl.control(0.05, x0 + 0.3))


def test_library_controller_refusals():
    assert isinstance(library_controller(None, "x", {"problem": {}}, 1), LibraryRHC)
    with pytest.raises(ValueError, match="K: a feedback library must record"):
        feedback_of_config({"problem": {"feedback": {"gain": "lqr"}}})
    cfg = {"problem": {"feedback": {"gain": "lqr", "K": [[1.0, 2.0]]}, "u_lb": [-1.0], "u_ub": [1.0]}}
    with pytest.raises(ValueError, match="per-step"):
        library_controller(None, "x", cfg, 1, per_step=True)
    with pytest.raises(ValueError, match="1 rows, the controllers have 2 controls"):
        library_controller(None, "x", cfg, 2)


def test_a_feedback_library_is_not_extended_with_open_loop_plans(fb_db):
    from library_db.write import ConfigMismatch

    with pytest.raises(ConfigMismatch, match=r"problem\.feedback\.gain: stored 'lqr', requested '\(absent\)'"):
        build_library(fb_db, LIB, solver="nominal", solver_options={"certify": False}, problem={"nodes": 8},
                      grid="tensor:3", low=[-0.6, -0.6], high=[0.6, 0.6], workers=1, sensitivity=False, progress=False)
    # the same feedback problem resumes: nothing new to solve
    rep = build_library(fb_db, LIB, solver="nominal", solver_options={"certify": False}, problem=PROBLEM,
                        grid="tensor:3", low=[-0.6, -0.6], high=[0.6, 0.6], workers=1, sensitivity=False, progress=False)
    assert rep.new_points == 0 and rep.done == 0 and rep.already_done == 9


def test_grow_a_feedback_library_in_plant_coordinates(tmp_path):
    from clients.grow import FamilySettings, grow
    from offline.precompute.grow import GrowSettings
    from offline.solvers import make_solver

    db = tmp_path / "g.sqlite"
    fam = FamilySettings(scenario="toy2d-nodist", rollouts=2, duration=1.0)
    settings = GrowSettings(name="g", db=str(db), rounds=2, quality_sample=1, state_scale=[1.0, 2.0], min_distance=0.2,
                            sensitivity=False)
    out = grow(fam, settings, {"feedback": FEEDBACK}, make_solver("nominal", certify_cold_starts="nominal"),
               progress=False, echo=lambda _: None)
    lib = load_library(init_db(make_engine(db)), "g")
    assert out[0]["done"] == lib.ids.size - sum(s["done"] for s in out[1:]) > 0
    assert lib.x0.shape[1] == 4 and lib.state_scale.tolist() == [1.0, 2.0, 1.0, 2.0]
    np.testing.assert_array_equal(lib.x0[:, :2], lib.x0[:, 2:])
    second = out[1]
    # the library round queried with plant states (2 values) and checked a served plan from (x, x)
    assert second["controller"] == "library-rhc" and second["queries"] == 2 * 10
    (check,) = second["quality"]["checks"]
    assert len(check["x0"]) == 2 and check["served_worst_case"] > 0


def test_quality_check_certifies_a_served_plan_around_its_own_nominal_path(fb_db):
    """The served plan's certificate plays u = v + K(x − x̄) with x̄ the served plan's nominal
    path (from the neighbour's x₀), as FeedbackLibraryRHC does, not a path re-anchored at x."""
    from offline.precompute.grow import QualityCheck
    from offline.solvers import make_solver

    lib = load_library(init_db(make_engine(fb_db)), LIB)
    problem = get_system("toy2d").problem("single", **PROBLEM)
    check = QualityCheck(problem, make_solver("nominal", certify_cold_starts="nominal"))
    x = lib.x0[4, :2] + np.array([0.2, -0.15])  # between stored points
    q = LibraryIndex.from_library(lib).query(x, method="nearest")
    nb = lib.x0[int(np.flatnonzero(lib.ids == q.ids[0])[0]), :2]
    assert np.linalg.norm(nb - x) > 0.2
    np.testing.assert_array_equal(check.served_state(x, q.plan_x), np.concatenate([x, nb]))
    np.testing.assert_array_equal(check.fresh_state(x), np.concatenate([x, x]))
    res = check.served(x, q.plan_t, q.plan_u, q.plan_x)
    g = check.br.grid
    tt = np.arange(g.intervals + 1) * g.dt
    z = res.states[0]
    np.testing.assert_array_equal(z[0], np.concatenate([x, nb]))
    # the certificate's nominal path is the served plan's x̄ (up to its collocation error) ...
    xbar_plan = interpolate(q.plan_t, q.plan_x[:, 2:], tt)
    played = np.max(np.abs(z[:, 2:] - xbar_plan))
    # ... whereas re-anchored at (x, x) it would be another path, the plant pulled onto it
    reanchored = check.br.solve(check.fresh_state(x), q.plan_t, q.plan_u)
    other = np.max(np.abs(reanchored.states[0][:, 2:] - xbar_plan))
    assert played < 1e-3 < other, (played, other)
    assert res.cost == pytest.approx(check.served_worst_case(x, q.plan_t, q.plan_u, q.plan_x), rel=1e-9)
    with pytest.raises(ValueError, match="plan_x: a feedback problem"):
        check.served_state(x)
    with pytest.raises(SpecError, match=r"plan_z0: expected 4 values"):
        problem.played_state(x, q.plan_x[0, :2])
