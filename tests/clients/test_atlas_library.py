"""The atlas15 push-recovery library: its points (rigid-consistent states after pushes under
atlas-lqr-sole), a two-point library of nominal plans built by the real precompute and served
by uvicorn on 127.0.0.1, and the library RHC that tracks the served plan with the balance LQR."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clients.client import LibraryClient
from clients.sim.atlas_library import AtlasLibraryRHC, AtlasLibraryRHCSole
from clients.sim.atlas_points import push_states
from clients.sim.atlas_rhc import rigid_state
from clients.sim.controllers import plan_values
from clients.sim.library import build_library
from clients.sim.serverproc import ServerProcess
from offline.systems import atlas15

NAME = "atlas15-test"
PROBLEM = {"horizon": 0.05, "nodes": 4, "intervals": 2}
#: the libraries' state metric (configs/library-atlas15-*.toml): 0.01 rad ≙ 0.1 rad/s; scaled by
#: the box instead, a pushed state 2 ms on is nearer the stand than its speed says
SCALE = [0.01] * atlas15.N + [0.1] * atlas15.N


@pytest.fixture(scope="module")
def points() -> np.ndarray:
    return push_states([20.0], [0.002])


@pytest.fixture(scope="module")
def client(tmp_path_factory, points):
    d = tmp_path_factory.mktemp("atlaslib")
    np.save(d / "points.npy", points)
    low = np.concatenate([atlas15.limits()[0], np.full(atlas15.N, -12.0)])
    high = np.concatenate([atlas15.limits()[1], np.full(atlas15.N, 12.0)])
    rep = build_library(d / "lib.sqlite", NAME, system="atlas15", variant="contact", solver="nominal",
                        solver_options={"certify": False, "max_iter": 500}, problem=PROBLEM,
                        grid=f"points:{d / 'points.npy'}", workers=1, sensitivity=False, progress=False,
                        low=low.tolist(), high=high.tolist(), state_scale=SCALE)
    assert rep.done == 2 and rep.failed == 0
    with ServerProcess(d / "lib.sqlite", settings={"reload_interval_s": 0}) as srv, LibraryClient(srv.url) as c:
        yield c


def test_the_points_are_the_stand_and_rigid_consistent_pushed_states(points):
    from clients.sim.atlas_plant import plant

    p = plant()
    n = atlas15.N
    assert points.shape == (2, 2 * n)
    np.testing.assert_allclose(points[0], rigid_state(atlas15.stand_state()), atol=1e-12)
    for x in points:
        pos, vel = p.corners(x[:n], x[n:])
        assert np.abs(pos[:, 2]).max() < 1e-9 and np.abs(vel).max() < 1e-9  # the sole on the ground, at rest
    # 2 ms after a 20 N·s forward push the torso moves forward: ẋ_CoM ≈ P / m
    c, v = p.com(points[1])
    assert 0.5 * 20.0 / p.total_mass < v[0] < 1.5 * 20.0 / p.total_mass
    with pytest.raises(ValueError, match="delays: must be > 0"):
        push_states([20.0], [0.0])


def test_the_library_rhc_tracks_the_served_plan_with_the_balance_lqr(client, points):
    from clients.sim.atlas_push import BalanceLQR

    lqr = BalanceLQR()
    n = atlas15.N
    ctrl = AtlasLibraryRHC(client, NAME, replan_period=0.01)
    x = points[1].copy()
    x[:n] += 1e-3 * np.sin(np.arange(n))  # off the point and off the rigid contact: the query is made rigid
    ctrl.reset(0.0, x)
    served = client.query(NAME, rigid_state(x).tolist(), method="nearest", k=1)
    tn, un, xn = (np.asarray(a, float) for a in served.plan.arrays())
    np.testing.assert_allclose(xn[0], points[1], atol=1e-6)  # the pushed point's plan, not the stand's
    for t in (0.0, 0.004):
        y = x + 1e-3 * t * np.cos(np.arange(2 * n))
        u = ctrl.control(t, y)
        xp = plan_values(tn, xn, [t])[0]
        z = np.concatenate([lqr.Pz @ (y[:n] - xp[:n]), lqr.Pz @ (y[n:] - xp[n:])])
        expect = np.clip(plan_values(tn, un, [t])[0] - lqr.K @ z, lqr.u_lo, lqr.u_hi)
        np.testing.assert_allclose(u, expect, rtol=1e-9, atol=1e-8)
    assert ctrl.stats.replans == 1


def test_the_projected_library_rhc_keeps_the_stance_foot_supported_after_a_push(client):
    from clients.sim.atlas_push import sole_projection

    from clients.sim.atlas_plant import plant
    from clients.sim.atlas_push import BalanceLQRSole

    p = plant()
    # a sideways push, which the library's forward plans do not know: the LQR term asks too much
    x = p.impulse(p.x_stand, (0.0,), "torso", np.array([0.0, 20.0, 0.0]))
    plain, sole = AtlasLibraryRHC(client, NAME), AtlasLibraryRHCSole(client, NAME)
    plain.reset(0.0, x)
    sole.reset(0.0, x)
    u_plain, u_sole = plain.control(0.0, x), sole.control(0.0, x)
    assert p.stance_margin(x, u_plain) < 0  # what the plain controller asks the foot cannot hold
    assert p.stance_margin(x, u_sole) >= 0  # the projection's dual ascent ends near its 20 N margin
    np.testing.assert_allclose(u_sole, np.clip(sole_projection(p, x, u_plain, BalanceLQRSole.margin),
                                               sole.balance.u_lo, sole.balance.u_hi), rtol=1e-12, atol=1e-9)


def test_the_library_controllers_need_a_library():
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from clients.sim.runner import build_controller

    with pytest.raises(ValueError, match="'atlas-library-rhc' plays a library; give --server URL and --library NAME"):
        build_controller("atlas-library-rhc", get_scenario("atlas15-push"), Context())



def test_a_library_controllers_runs_give_the_next_round_of_points(client, points):
    from clients.sim.context import Context

    grown = push_states([20.0], [0.002, 0.02], controller="atlas-library-rhc-sole",
                        ctx=Context(client=client, library=NAME), stand=False)
    assert grown.shape == (2, 2 * atlas15.N)
    from clients.sim.atlas_plant import plant

    # 2 ms after the same push, under another controller: the CoM moves forward, the joints otherwise
    p = plant()
    assert p.com(grown[0])[1][0] > 0.5 * 20.0 / p.total_mass
    assert not np.allclose(grown[0], points[1], atol=1e-6)
    assert np.linalg.norm(grown[1] - grown[0]) > 1e-3  # 18 ms later the body has moved on
