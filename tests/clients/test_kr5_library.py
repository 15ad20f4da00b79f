"""A kr5 library keyed by the clock modulo the reference's period: its points from the
replans of a closed-loop run (clients.sim.kr5_library), built by the real precompute (nominal
solver, two points), served by uvicorn on 127.0.0.1; library RHC wraps its queries' clock
(the system's periodic_states), so a state one revolution later is served the same plan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clients.client import LibraryClient
from clients.sim.catalog import get_scenario
from clients.sim.controllers import LibraryRHC, library_controller, periodic_states_of_config, wrap_periodic
from clients.sim.kr5_library import points_box, replan_states, wrap_clock, write_points
from clients.sim.library import build_library
from clients.sim.serverproc import ServerProcess
from offline.systems import kr5

NAME = "kr5-wrap-test"
NAME_2G = "kr5-wrap-test-2g"  # the same points, the models at 2 g
TAUS = (0.3, 3.0)


def _problem() -> dict:
    p = dict(get_scenario("kr5-s1").problem)  # the scenarios' nominal RHC problem (8 nodes, 0.5 s)
    return p


@pytest.fixture(scope="module")
def db(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("kr5lib")
    states = np.stack([kr5.reference_state(t, _problem().get("options")) for t in TAUS])
    info = write_points(d / "points.npy", states)
    rep = build_library(d / "lib.sqlite", NAME, system="kr5", solver="nominal",
                        solver_options={"certify": False, "max_iter": 200}, problem=_problem(),
                        grid=f"points:{d / 'points.npy'}", workers=1, sensitivity=False, progress=False,
                        low=info["low"], high=info["high"])
    assert rep.done == 2 and rep.failed == 0
    p2 = _problem()
    p2["options"] = {**(p2.get("options") or {}), "gravity_scale": 2.0}
    rep = build_library(d / "lib.sqlite", NAME_2G, system="kr5", solver="nominal",
                        solver_options={"certify": False, "max_iter": 200}, problem=p2,
                        grid=f"points:{d / 'points.npy'}", workers=1, sensitivity=False, progress=False,
                        low=info["low"], high=info["high"])
    assert rep.done == 2 and rep.failed == 0
    return d / "lib.sqlite"


@pytest.fixture(scope="module")
def client(db):
    with ServerProcess(db, settings={"reload_interval_s": 0}) as srv, LibraryClient(srv.url) as c:
        yield c


def test_wrap_periodic_maps_only_the_named_states_into_one_period():
    x = np.array([[7.0, -1.0, 2 * np.pi + 0.25], [1.0, 2.0, -0.5]])
    y = wrap_periodic(x, {2: 2 * np.pi})
    np.testing.assert_allclose(y[:, 2], [0.25, 2 * np.pi - 0.5])
    np.testing.assert_array_equal(y[:, :2], x[:, :2])
    np.testing.assert_array_equal(x[0, 2], 2 * np.pi + 0.25)  # a copy
    np.testing.assert_array_equal(wrap_periodic(x, {}), x)


def test_kr5_declares_its_clock_periodic_and_a_library_config_carries_it():
    assert kr5.SYSTEM.periodic_states == {12: 2 * np.pi}
    assert periodic_states_of_config({"problem": {"system": "kr5"}}) == {12: 2 * np.pi}
    assert periodic_states_of_config({"problem": {"system": "toy2d"}}) == {}
    assert periodic_states_of_config({"problem": {"system": "no-such-system"}}) == {}
    with pytest.raises(ValueError, match="13 values"):
        wrap_clock(np.zeros(12))


def test_points_are_written_with_the_clock_wrapped_inside_their_box(tmp_path):
    x = np.stack([kr5.reference_state(t) for t in (0.1, 2 * np.pi + 0.2, 4 * np.pi + 1.0)])
    info = write_points(tmp_path / "p.npy", x)
    pts = np.load(tmp_path / "p.npy")
    np.testing.assert_allclose(pts[:, 12], [0.1, 0.2, 1.0], atol=1e-12)
    np.testing.assert_array_equal(pts[:, :12], x[:, :12])
    lo, hi = np.array(info["low"]), np.array(info["high"])
    assert info["points"] == 3 and np.all(pts >= lo) and np.all(pts <= hi)
    assert lo[12] == 0.0 and hi[12] == pytest.approx(2 * np.pi)
    np.testing.assert_allclose(points_box(pts)[0], lo)


def test_replan_states_are_the_states_the_controller_replanned_from():
    sc = get_scenario("kr5-s1").with_(duration=0.25)
    states, metrics = replan_states(sc, "nominal-rhc")
    assert states.shape == (3, 13)  # replans at t = 0, 0.1, 0.2
    np.testing.assert_allclose(states[:, 12], [0.0, 0.1, 0.2], atol=1e-9)
    np.testing.assert_allclose(states[0], sc.x0)
    assert not np.allclose(states[1, :12], states[0, :12])  # the arm moved
    assert metrics["success"]


def test_library_rhc_serves_the_same_plan_one_revolution_later(client):
    config = client.library(NAME).config
    ctrl = library_controller(client, NAME, config, 6, 0.1, control_period=0.005, method="nearest")
    assert isinstance(ctrl, LibraryRHC) and ctrl.periodic == {12: 2 * np.pi}
    x = kr5.reference_state(TAUS[0], _problem().get("options"))
    later = x.copy()
    later[12] += 2 * np.pi  # the same arm state a revolution later
    direct = client.query(NAME, x.tolist(), method="nearest")
    assert direct.in_domain
    ctrl.reset(0.0, later)
    u = ctrl.control(0.0, later)
    assert ctrl.stats.replans == 1 and ctrl.stats.out_of_domain == 0
    np.testing.assert_allclose(u, direct.plan.arrays()[1][0], rtol=1e-9, atol=1e-9)
    # unwrapped, the clock lies outside the library's box: out of domain
    plain = library_controller(client, NAME, config, 6, 0.1, control_period=0.005, method="nearest", periodic={})
    plain.reset(0.0, later)
    plain.control(0.0, later)
    assert plain.stats.out_of_domain == 1


def test_the_sweeps_run_library_rhc_on_the_context_server_with_the_library_of_the_assumed_gravity(client):
    import warnings

    from clients.sim.context import Context
    from clients.sim.sweeps import SweepSettings, library_at_gravity, run_point

    settings = SweepSettings(runs=1, duration=0.25)
    cache = {"_ctx": Context(client=client, library=NAME)}
    r = run_point("delay", 0.0, "library-rhc", settings, cache=cache)
    (row,) = r["per_run"]
    assert r["controller"] == "library-rhc" and r["library"] == NAME and row["replans"] == 3
    assert "out_of_domain" in row and row["solve_time_mean_s"] is not None  # the queries' round trips
    # one library per assumed gravity: the 1 g one for the other sweeps, whatever the order
    cache = {"_ctx": Context(client=client, library=NAME_2G), "_libraries": [NAME_2G, NAME]}
    assert library_at_gravity(client, [NAME_2G, NAME], 1.0) == NAME
    assert run_point("mass", 0.2, "library-rhc", settings, cache=cache)["library"] == NAME
    with warnings.catch_warnings():
        # the controller at 2 g is built for the 2 g library's own problem: no "another problem" warning
        warnings.simplefilter("error")
        r = run_point("assumed_gravity", 2.0, "library-rhc", settings, cache=cache)
    assert r["library"] == NAME_2G and r["per_run"][0]["replans"] == 3
    with pytest.raises(ValueError, match=r"none of the libraries was solved for 3 g .*'kr5-wrap-test': 1 g"):
        run_point("assumed_gravity", 3.0, "library-rhc", settings, cache=cache)


def test_tracking_library_rhc_plays_the_plan_plus_the_gain_around_its_own_states(client):
    from clients.sim.controllers import TrackingLibraryRHC, plan_values

    rng = np.random.default_rng(0)
    K = rng.normal(0, 50.0, (6, 13))
    lo, hi = -kr5.TORQUE_MAX, kr5.TORQUE_MAX
    ctrl = TrackingLibraryRHC(client, NAME, K, (lo, hi), 0.1, control_period=0.005, method="nearest",
                              periodic={12: 2 * np.pi})
    x = kr5.reference_state(TAUS[1], _problem().get("options"))
    x[:6] += 0.01
    x[12] += 4 * np.pi  # two revolutions on
    tn, un, xn = client.query(NAME, wrap_clock(x).tolist(), method="nearest").plan.arrays()
    ctrl.reset(0.0, x)
    shift = wrap_clock(x) - x
    for t in (0.0, 0.05):
        y = x + rng.normal(0, 0.01, 13) * (t > 0)
        y[12] = x[12] + t
        u = ctrl.control(t, y)
        xbar = plan_values(np.asarray(tn), np.asarray(xn), [t])[0]
        expect = np.clip(plan_values(np.asarray(tn), np.asarray(un), [t])[0] + K @ (y + shift - xbar), lo, hi)
        np.testing.assert_allclose(u, expect, rtol=1e-9, atol=1e-8)
    assert ctrl.stats.replans == 1 and ctrl.stats.out_of_domain == 0


def test_library_rhc_track_takes_its_gain_from_the_scenarios_r_scale(client):
    from clients.sim.context import Context
    from clients.sim.runner import build_controller
    from clients.sim.sweeps import SweepSettings, point_scenario
    from offline.models.feedback import lqr_gain

    ctx = Context(client=client, library=NAME)
    gains = {}
    for r in (None, 100.0):
        sc = point_scenario("delay", 0.0, 0, SweepSettings(runs=1, track_r_scale=r))
        assert sc.controllers.library_track_r_scale == (10.0 if r is None else r)
        ctrl = build_controller("library-rhc-track", sc, ctx)
        expect = lqr_gain(ctx.problem(sc, robust=True), r_scale=sc.controllers.library_track_r_scale,
                          x=np.asarray(sc.x0, float))
        np.testing.assert_allclose(ctrl.K, expect, rtol=1e-12, atol=1e-12)
        gains[r] = ctrl.K
    # a softer gain: R × 100 instead of × 10
    assert np.abs(gains[100.0]).max() < np.abs(gains[None]).max()
    with pytest.raises(ValueError, match="track_r_scale: must be > 0"):
        SweepSettings(track_r_scale=0.0)


def test_the_table_serves_library_rhc_from_its_db_and_reports_replan_times_and_out_of_domain(db, tmp_path):
    import importlib.util
    import json

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "sweep_kr5.py"
    spec = importlib.util.spec_from_file_location("sweep_kr5_under_test", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "table.json"
    mod.main(["table", "--controllers", "library-rhc", "--rhc-duration", "0.25", "--out", str(tmp_path),
              "--json", str(out), "--db", str(db), "--library", NAME])
    rows = json.loads(out.read_text())["rows"]
    assert [r["scenario"].split("@")[0] for r in rows] == ["kr5-s1", "kr5-s2", "kr5-s3"]
    for r in rows:
        assert r["controller"] == "library-rhc" and r["replans"] == 3
        # the test library's box holds its two points only, not the scenarios' start: counted, not 0
        assert r["out_of_domain"] == 3 and 0 < r["replan_p50_ms"] <= r["replan_p99_ms"]
    with pytest.raises(SystemExit, match="--db"):
        mod.main(["table", "--controllers", "library-rhc", "--rhc-duration", "0.25", "--out", str(tmp_path)])
