"""Closed-loop harness: LQR on toy2d, scenario configs, metrics, records and plots."""

import json

import numpy as np
import pytest
from pydantic import ValidationError

from clients.sim.controllers import LQR, Controller
from clients.sim.catalog import default_catalog, get_scenario, scenario_names
from clients.sim.context import Context
from clients.sim.runner import RunRecord, build_controller, run, simulate
from clients.sim.scenario import Scenario
from clients.sim.signals import NoSignal, SinusoidSignal


def _short(name="toy2d-nodist", **changes):
    return get_scenario(name).with_(**changes)


def test_lqr_gain_matches_the_riccati_equation():
    ctx = Context()
    sc = _short()
    lqr = LQR(ctx.problem(sc))
    A, B, P, K = lqr.A, lqr.B, lqr.P, lqr.K
    np.testing.assert_allclose(A, [[0, 1], [-1, 0]], atol=1e-12)  # toy2d linearised at 0
    np.testing.assert_allclose(B, [[0], [1]], atol=1e-12)
    Qx = np.diag([0.0, 1.0])  # h = x2, Q = 1
    res = A.T @ P + P @ A - P @ B @ B.T @ P + Qx
    np.testing.assert_allclose(res, 0.0, atol=1e-10)
    assert np.all(np.linalg.eigvals(A - B @ K).real < 0)


def test_lqr_stabilises_toy2d_from_a_small_state():
    sc = _short(x0=[0.2, -0.1], duration=12.0, success={"state_limit": [1.0], "final_tol": 0.01})
    rec = run(sc, "lqr")
    assert rec.metrics["success"], rec.metrics["reason"]
    assert rec.metrics["final_error"] < 0.01
    # and the state really decays (not just ends small by chance)
    norms = np.linalg.norm(rec.x, axis=1)
    assert norms[-1] < 0.1 * norms[0]


class _Zero(Controller):
    name = "zero"

    def control(self, t, x):
        return np.zeros(1)


def test_uncontrolled_toy2d_fails_under_optimal_disturbance():
    """The success test can fail: without control, w = x2^2 keeps toy2d from settling."""
    sc = _short("toy2d-optimal-w", duration=5.0)
    rec = simulate(sc, _Zero(), Context())
    assert not rec.metrics["success"]


def test_metrics_cost_matches_an_independent_sum():
    sc = _short(x0=[0.5, 0.5], duration=3.0)
    rec = run(sc, "lqr")
    dt = sc.control_period
    # Trapezoid on the 10 ms samples of h(x) = x2 plus exact ZOH sum of u; terminal ½‖x(T)‖².
    z = rec.x[:, 1]
    approx = 0.5 * np.trapezoid(z**2, rec.t) + 0.5 * np.sum(rec.u[:, 0] ** 2) * dt + 0.5 * rec.x[-1] @ rec.x[-1]
    assert rec.metrics["cost"] == pytest.approx(approx, rel=1e-3)
    assert rec.metrics["control_effort"] == pytest.approx(np.sum(rec.u[:, 0] ** 2) * dt, rel=1e-12)
    assert rec.metrics["steps"] == 300
    assert rec.metrics["step_time_p99_ms"] >= rec.metrics["step_time_p50_ms"] > 0


def test_saturation_is_applied():
    sc = _short(x0=[1.4, 1.4], duration=1.0)
    rec = run(sc, "lqr")
    assert np.max(np.abs(rec.u)) <= 0.5 + 1e-12  # toy2d |u| ≤ 0.5 (thesis §4.4)
    assert np.max(np.abs(rec.u)) == pytest.approx(0.5)


def test_record_round_trips(tmp_path):
    rec = run(_short(duration=0.5), "lqr")
    path = rec.save(tmp_path / "run.json")
    back = RunRecord.load(path)
    np.testing.assert_allclose(back.x, rec.x)
    assert back.metrics == json.loads(json.dumps(rec.metrics))
    assert Scenario.model_validate(back.scenario) == _short(duration=0.5)


@pytest.mark.parametrize("name", scenario_names())
def test_every_registered_scenario_round_trips(name):
    for sc in default_catalog().versions(name).values():
        text = sc.to_json()
        back = Scenario.from_json(text)
        assert back == sc
        assert back.to_json() == text
        assert get_scenario(sc.key) == sc


def test_scenario_errors_name_the_field():
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        get_scenario("nope")
    with pytest.raises(ValueError, match="no version 99"):
        get_scenario("toy2d-sine-w@v99")
    with pytest.raises(ValidationError, match="replan_period"):
        _short(replan_period=0.001)
    with pytest.raises(ValidationError, match="extra"):
        Scenario.model_validate({**_short().model_dump(), "bogus": 1})
    with pytest.raises(ValidationError, match="kind"):
        _short(disturbance={"kind": "laser", "amplitude": [1.0]})
    with pytest.raises(ValueError, match="controller: unknown controller"):
        build_controller("pid", _short())
    with pytest.raises(ValueError, match="needs a library server"):
        build_controller("library-rhc", _short())


def test_signal_specs_round_trip_inside_a_scenario():
    sc = _short(disturbance=SinusoidSignal(amplitude=[0.3], omega=[2.0], phase=[0.1]).model_dump(),
                theta=NoSignal().model_dump())
    back = Scenario.from_json(sc.to_json())
    assert back.disturbance == SinusoidSignal(amplitude=[0.3], omega=[2.0], phase=[0.1])


def test_plots_are_written(tmp_path):
    from clients.sim.experiment import plot_scenario
    from clients.sim.plots import plot_phase

    recs = [run(_short(duration=0.5), "lqr"), simulate(_short(duration=0.5), _Zero(), Context())]
    paths = plot_scenario(recs, tmp_path, "toy2d-nodist") + [plot_phase(recs, tmp_path / "phase.png")]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_nominal_rhc_ignores_robust_only_solver_options():
    sc = _short(duration=0.2, controllers={"robust_solver": "exchange",
                                           "solver_options": {"certify": False, "gap_tol": 0.01, "max_iter": 50}})
    ctrl = build_controller("nominal-rhc", sc)
    assert ctrl.built.spec.max_iter == 50
    rec = simulate(sc, ctrl, Context())
    assert rec.controller_stats["replans"] == 2


def test_final_tol_none_judges_only_the_state_limits():
    sc = _short(x0=[0.5, 0.5], duration=0.5)
    judged = run(sc.with_(success={"state_limit": [5.0], "final_tol": 0.1}), "lqr")
    assert not judged.metrics["success"] and "final error" in judged.metrics["reason"]
    free = run(sc.with_(success={"state_limit": [5.0], "final_tol": None}), "lqr")
    assert free.metrics["success"], free.metrics["reason"]
    assert free.metrics["final_error"] == pytest.approx(judged.metrics["final_error"])
    with pytest.raises(ValidationError, match="final_tol"):
        _short(success={"state_limit": [5.0], "final_tol": 0.0})


def test_worst_case_disturbance_is_stored_and_reused(tmp_path):
    from clients.sim.runner import build_true_system, worst_case_key, worst_case_solution

    sc = _short("toy2d-nodist", x0=[0.8, 0.4], duration=0.3, problem={"nodes": 8, "horizon": 1.0},
                disturbance={"kind": "worst_case", "solver": "exchange", "after": "zero",
                             "solver_options": {"max_rounds": 3, "gap_tol": 0.05}})
    first = worst_case_solution(sc, Context(worst_case_dir=tmp_path))
    files = list(tmp_path.glob("*.json"))
    assert len(files) == 1 and first.extras["stored"] is False
    again = worst_case_solution(sc, Context(worst_case_dir=tmp_path))  # a new context: read from disk
    assert again.extras["stored"] is True
    np.testing.assert_allclose(again.w, first.w)
    assert again.status == first.status
    # the key names the problem, the solver and x0: a different start is a different solve
    assert worst_case_key(sc, Context())[0] != worst_case_key(sc.with_(x0=[0.7, 0.4]), Context())[0]
    # the played signal is the solve's w, clipped to the problem's bounds, zero after the horizon
    ctx = Context(worst_case_dir=tmp_path)
    system = build_true_system(sc, ctx)
    lo, hi = ctx.problem(sc).bounds("w")
    vals = np.array([system.disturbance.value(t, None) for t in np.linspace(0, 1.0, 101)])
    assert np.all(vals >= lo - 1e-12) and np.all(vals <= hi + 1e-12)
    assert np.allclose(system.disturbance.value(0.0, None), np.clip(first.w[0], lo, hi))
    assert np.all(system.disturbance.value(1.5, None) == 0.0)
    rec = simulate(sc, LQR(ctx.problem(sc)), ctx, system)
    assert rec.metrics["worst_case"]["status"] == first.status


@pytest.mark.slow
def test_biped3_s1_start_is_outside_lqr_but_recoverable():
    """S1 (v2): saturated LQR loses x0, a trajectory optimiser and nominal RHC recover it;
    from 0.9·x0 LQR still balances (so the LQR check can pass and x0 sits just outside)."""
    from offline.solvers import make_solver
    from offline.systems import biped3

    sc = get_scenario("biped3-s1")
    x0 = np.asarray(sc.x0)
    ctx = Context()
    lqr_out = run(sc, "lqr", ctx)
    assert not lqr_out.metrics["success"] and "left" in lqr_out.metrics["reason"]
    assert run(sc.with_(x0=list(0.9 * x0)), "lqr", ctx).metrics["success"]
    # A 2 s trajectory optimisation (nominal, N = 40) keeps every bound and ends near upright.
    pr = biped3.SYSTEM.problem("single", horizon=2.0, nodes=40)
    sol = make_solver("nominal", certify=False, max_iter=300).build(pr).solve(x0)
    assert sol.status == "optimal", sol.message
    assert np.all(np.abs(sol.x[0]) <= 0.9 * biped3.X_UB)
    assert np.abs(sol.x[0][-1]).max() < 0.15 * np.abs(x0).max()
    # and the 3 s closed loop of nominal RHC (N = 10 to keep the test short) stands up
    rhc = run(sc.with_(problem={"nodes": 10}), "nominal-rhc", ctx)
    assert rhc.metrics["success"], rhc.metrics["reason"]
    assert rhc.controller_stats["failures"] == 0


def test_biped3_runs_get_a_com_phase_plot(tmp_path):
    from clients.sim.experiment import plot_scenario
    from clients.sim.plots import com_trajectory
    from offline.systems.biped3 import com_function

    sc = get_scenario("biped3-s2").with_(duration=0.2)
    rec = run(sc, "lqr")
    paths = plot_scenario([rec], tmp_path, sc.name)
    assert any(p.name == "biped3-s2_com.png" for p in paths)
    c = com_trajectory(rec)
    assert c.shape == (len(rec.t), 2)
    k = len(rec.t) // 2
    np.testing.assert_allclose(c[k], [float(v) for v in com_function()(rec.x[k], rec.theta[k])], atol=1e-12)


def test_wall_budget_stops_a_run_and_says_so():
    sc = _short(duration=1.0)
    rec = simulate(sc, LQR(Context().problem(sc)), Context(), wall_budget_s=0.0)
    assert rec.metrics["aborted"] and not rec.metrics["success"]
    assert rec.metrics["reason"].startswith("aborted: wall-clock budget")
    assert rec.metrics["steps"] < 100
    full = simulate(sc, LQR(Context().problem(sc)), Context())
    assert not full.metrics["aborted"] and full.metrics["steps"] == 100
