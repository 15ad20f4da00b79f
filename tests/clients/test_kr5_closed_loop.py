"""kr5 in closed loop: the operational-space baseline (thesis §6.3), the true plant,
scenarios S1–S3 (Table 6.4) and their tracking metrics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import sqrtm

from clients.sim.catalog import get_scenario
from clients.sim.kr5_runs import build_kr5_system, run_kr5
from clients.sim.kr5_tracking import TRACK_TOL, Kr5TruePlant, tracking_metrics
from clients.sim.osc import OperationalSpaceController, OSCGains, reference_acceleration
from clients.sim.scenario import Scenario
from offline.systems import kr5

KR5_X0 = get_scenario("kr5-s1").x0  # every kr5 scenario starts there
#: the numbers the kr5 scenario files hold: v1's online RHC problem, v2's wrist weight in R, v3's joint-speed weight
KR5_PROBLEM = {"nodes": 8, "horizon": 0.5}
KR5_WRIST_R = 1e-2
KR5_QV = 0.1


def _states_near_reference(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    x0 = np.asarray(KR5_X0)
    out = []
    for _ in range(n):
        x = x0.copy()
        x[:6] += rng.uniform(-0.1, 0.1, 6)
        x[6:12] = rng.normal(scale=0.5, size=6)
        x[12] = rng.uniform(0, 2 * np.pi)
        out.append(x)
    return out


def test_x0_is_the_reference_state():
    np.testing.assert_allclose(KR5_X0, kr5.reference_state(0.0), atol=1e-9)
    assert np.linalg.norm(Kr5TruePlant().h(np.asarray(KR5_X0))) < 1e-9


def test_true_plant_equals_the_system_pinocchio_rhs():
    from clients.sim.robots import PinPlant

    mass, grav = PinPlant("kr5"), PinPlant("kr5", "gravity")
    rng = np.random.default_rng(1)
    for x in _states_near_reference(5):
        u, w = rng.normal(scale=50, size=6), rng.normal(scale=5, size=6)
        th = rng.uniform(-0.2, 0.2)
        np.testing.assert_allclose(Kr5TruePlant().f(x, u, w, [th], 0.0), mass.f(x, u, w, [th], 0.0),
                                   rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(Kr5TruePlant(gravity_scale=2.5).f(x, u, w, [0.0], 0.0),
                                   grav.f(x, u, w, [1.5], 0.0), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(Kr5TruePlant().h(x), mass.h(x), atol=1e-12)


def test_frame_jacobian_time_variation_is_the_classical_acceleration():
    """J̇q̇ from Pinocchio (LOCAL_WORLD_ALIGNED) against a central difference of J along q̇."""
    osc = OperationalSpaceController()
    for x in _states_near_reference(4, seed=2):
        k = osc.terms(x)
        q, v = x[:6], x[6:12]
        eps = 1e-6
        Jp = osc.terms(np.concatenate([q + eps * v, v, x[12:]]))["J"]
        Jm = osc.terms(np.concatenate([q - eps * v, v, x[12:]]))["J"]
        np.testing.assert_allclose(k["dJv"], (Jp - Jm) / (2 * eps) @ v, atol=1e-6)


def test_osc_law_is_peters_formula_with_n_equal_m_minus_2():
    """u = N^{-½}(A M⁻¹ N^{-½})⁺(b − A M⁻¹ F) + N^{-½}(I − B⁺B)N^{½}u₀ with general matrix
    square roots, N = M⁻², F = −nle, u₀ = nle + M q̈_null (the module's null-space term)."""
    osc = OperationalSpaceController(OSCGains(kp=100.0, null_kp=3.0, null_kd=4.0))
    x0 = _states_near_reference(1, seed=3)[0]
    osc.reset(0.0, x0)
    for x in _states_near_reference(4, seed=4):
        k = osc.terms(x)
        M, A, F = k["M"], k["J"], -k["nle"]
        b = osc.task_rhs(x, k)
        Minv = np.linalg.inv(M)
        N = Minv @ Minv
        Nmh = np.real(sqrtm(np.linalg.inv(N)))
        Nh = np.real(sqrtm(N))
        B = A @ Minv @ Nmh
        Bp = np.linalg.pinv(B)
        qdd_null = -3.0 * (x[:6] - x0[:6]) - 4.0 * x[6:12]
        u0 = k["nle"] + M @ qdd_null
        u = Nmh @ Bp @ (b - A @ Minv @ F) + Nmh @ (np.eye(6) - Bp @ B) @ Nh @ u0
        np.testing.assert_allclose(osc.control(0.0, x), u, rtol=1e-7, atol=1e-6)


def test_commanded_acceleration_satisfies_the_task_equation():
    """With the true model, q̈ = ABA(u_osc) solves J q̈ + J̇ q̇ = ẍ_d − K_D ė − K_P e (eq. 6.20)."""
    g = OSCGains(kp=400.0)
    osc = OperationalSpaceController(g)
    model = kr5.dynamics().model
    data = model.createData()
    for x in _states_near_reference(5, seed=5):
        osc.reset(0.0, x)
        u = osc.control(0.0, x)
        qdd = pin.aba(model, data, x[:6], x[6:12], u)
        k = osc.terms(x)
        xd, vd, ad = reference_acceleration(x[12])
        lhs = k["J"] @ qdd + k["dJv"]
        rhs = ad - g.kd_value * (k["v"] - vd) - g.kp * (k["p"] - xd)
        np.testing.assert_allclose(lhs, rhs, atol=1e-7 * max(1.0, np.abs(rhs).max()))
        # a wrong assumed gravity breaks it (the test can fail)
        u2 = OperationalSpaceController(g, gravity_scale=2.0).control(0.0, x)
        qdd2 = pin.aba(model, data, x[:6], x[6:12], u2)
        assert np.abs(k["J"] @ qdd2 + k["dJv"] - rhs).max() > 0.1


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="gravity_scale"):
        OperationalSpaceController(gravity_scale=-1.0)
    with pytest.raises(ValueError, match="mass_scale"):
        OperationalSpaceController(mass_scale=0.0)
    with pytest.raises(ValueError, match="kp"):
        OSCGains(kp=-1.0)
    with pytest.raises(ValueError, match="scenario"):
        run_kr5(get_scenario("toy2d-nodist"), "lqr")


def test_scenarios_registered_and_round_trip():
    s1, s2, s3 = (get_scenario(f"kr5-s{i}") for i in (1, 2, 3))
    assert s1.theta.kind == "none" and s1.actuator.delay_s == 0.0
    assert s2.theta.kind == "sinusoid" and s2.actuator.delay_s == 0.0
    assert s3.theta == s2.theta and s3.actuator.delay_s == 0.01
    for s in (s1, s2, s3):
        assert Scenario.from_json(s.to_json()) == s


def test_tracking_metrics_judge_tracking_and_joint_limits():
    sc = get_scenario("kr5-s1")
    t = np.linspace(0, 1, 11)
    X = np.stack([kr5.reference_state(tt) for tt in t])
    ok = tracking_metrics(sc, t, X, None, {"success": True, "reason": "ok"})
    assert ok["success"] and ok["max_error"] < 1e-6 and ok["samples"] == 11
    off = X.copy()
    off[5:, 1] += 0.2  # shoulder off by 0.2 rad: tens of centimetres at the flange
    bad = tracking_metrics(sc, t, off, None, {"success": True, "reason": "ok"})
    assert not bad["success"] and "end-effector error" in bad["reason"] and bad["max_error"] > TRACK_TOL
    assert bad["sse"] == pytest.approx(np.sum((np.linalg.norm(
        np.stack([Kr5TruePlant().h(x) for x in off]), axis=1)) ** 2), rel=1e-9)
    lim = X.copy()
    lim[3:, 4] = kr5.Q_HIGH[4] + 0.01
    res = tracking_metrics(sc, t, lim, None, {"success": True, "reason": "ok"})
    assert not res["success"] and "a5" in res["reason"]


def test_osc_tracks_the_circle_in_closed_loop_and_degrades_with_mismatch():
    sc = get_scenario("kr5-s1").with_(duration=1.0)
    rec = run_kr5(sc, "osc")
    m = rec.metrics
    assert m["success"], m["reason"]
    # the error left is the 5 ms zero-order hold's; the circle's radius is 0.15 m
    assert m["rms_error"] < 1e-4
    assert m["samples"] == 201
    osc2 = OperationalSpaceController(gravity_scale=2.0)
    m2 = run_kr5(sc, osc2).metrics
    assert m2["sse"] > 100 * m["sse"]


def test_s3_delay_and_s2_mass_variation_reach_the_plant():
    s2 = get_scenario("kr5-s2").with_(duration=0.5)
    s3 = get_scenario("kr5-s3").with_(duration=0.5)
    sys3 = build_kr5_system(s3)
    assert sys3.actuator.delay_s == 0.01
    assert sys3.theta.value(0.5, None)[0] == pytest.approx(0.2 * np.sin(np.pi * 0.5))
    e1 = run_kr5(get_scenario("kr5-s1").with_(duration=0.5), "osc").metrics["sse"]
    e2 = run_kr5(s2, "osc").metrics["sse"]
    e3 = run_kr5(s3, "osc").metrics["sse"]
    assert e1 < e2 < e3


def test_sweep_points_are_reproducible_and_checked():
    from clients.sim.sweeps import SweepSettings, point_scenario

    st = SweepSettings(runs=2, duration=0.5)
    a = point_scenario("delay", 0.01, 1, st)
    b = point_scenario("true_gravity", 2.0, 1, st)
    assert a.x0 == b.x0 and a.x0 != point_scenario("delay", 0.01, 0, st).x0  # same batch for every point
    assert a.actuator.delay_s == 0.01 and b.actuator.delay_s == 0.0
    m = point_scenario("mass", 0.3, 0, st)
    assert m.theta.kind == "sinusoid" and m.theta.amplitude == [0.3]
    g = point_scenario("assumed_gravity", 2.5, 0, st)
    assert g.problem["theta_nominal"] == [1.5] and g.theta.kind == "constant" and g.theta.value == [0.0]
    with pytest.raises(ValueError, match="kind"):
        point_scenario("friction", 0.1, 0, st)
    with pytest.raises(ValueError, match="value"):
        point_scenario("mass", 1.5, 0, st)
    with pytest.raises(ValueError, match="runs"):
        SweepSettings(runs=0)


def test_sweep_batches_merge_into_one_point_summary():
    from clients.sim.sweeps import merge_points, summarise_point

    row = lambda i, sse, t_end, ok: {"run": i, "sse": sse, "t_end": t_end, "success": ok}  # noqa: E731
    a = summarise_point("mass", 0.2, "robust-rhc", [row(0, 1.0, 2.0, True), row(1, 3.0, 2.0, True)], 2.0, 5.0)
    b = summarise_point("mass", 0.2, "robust-rhc", [row(2, 0.5, 0.7, False)], 2.0, 1.0)
    m = merge_points(a, b, 2.0)
    assert (m["runs"], m["completed"], m["wall_s"]) == (3, 2, 6.0)
    assert m["sse_mean"] == 2.0 and m["sse_std"] == 1.0 and m["success_rate"] == pytest.approx(2 / 3)
    assert [r["run"] for r in m["per_run"]] == [0, 1, 2]
    with pytest.raises(ValueError, match="in both"):
        merge_points(a, a, 2.0)
    with pytest.raises(ValueError, match="different points"):
        merge_points(a, {**b, "value": 0.4}, 2.0)
    # a library controller's batches keep their library, and only one
    la, lb = {**a, "library": "kr5-robust"}, {**b, "library": "kr5-robust"}
    assert merge_points(la, lb, 2.0)["library"] == "kr5-robust"
    assert merge_points(a, lb, 2.0)["library"] == "kr5-robust"  # an older batch without one
    with pytest.raises(ValueError, match="different libraries"):
        merge_points(la, {**lb, "library": "kr5-mm"}, 2.0)


def test_sweep_robust_rhc_is_the_scenarios_robust_controller(monkeypatch):
    import clients.sim.controllers as controllers
    from clients.sim.context import Context
    from clients.sim.sweeps import SweepSettings, _controller, point_scenario

    made = {}
    monkeypatch.setattr(controllers, "OnlineRHC", lambda name, problem, solver, *a, **k: made.update(
        problem=problem, solver=solver))
    sc = point_scenario("delay", 0.01, 0, SweepSettings(runs=1))
    _controller("robust-rhc", "delay", 0.01, sc, Context())
    assert made["problem"].gamma == get_scenario("kr5-s1").controllers.robust_problem["gamma"]
    assert made["problem"].nominal.nh == 15  # the posture term of the latest scenarios
    assert type(made["solver"]).__name__.lower().startswith("mcp")


def test_osc_sweep_points_degrade_with_delay_and_gravity_mismatch():
    from clients.sim.sweeps import SweepSettings, run_point

    st = SweepSettings(runs=1, duration=0.5)
    cache: dict = {}
    base = run_point("delay", 0.0, "osc", st, cache=cache)
    assert base["success_rate"] == 1.0 and base["completed"] == 1
    assert run_point("delay", 0.02, "osc", st, cache=cache)["sse_mean"] > 2 * base["sse_mean"]
    for kind in ("assumed_gravity", "true_gravity"):
        assert run_point(kind, 2.0, "osc", st, cache=cache)["sse_mean"] > 100 * base["sse_mean"]
    # the true plant really has the swept gravity
    from clients.sim.sweeps import point_scenario

    sysg = build_kr5_system(point_scenario("true_gravity", 2.0, 0, st), gravity_scale=2.0)
    np.testing.assert_allclose(sysg.plant.model.gravity.linear, [0, 0, -2 * 9.81])


def test_nominal_rhc_replans_and_tracks_one_period():
    """One real online kr5 solve (N = 8, 0.5 s horizon) in closed loop."""
    sc = get_scenario("kr5-s1").with_(duration=0.1)
    rec = run_kr5(sc, "nominal-rhc")
    s = rec.controller_stats
    assert s["replans"] == 1 and s["failures"] == 0, s
    m = rec.metrics
    assert m["success"], m["reason"]
    assert m["max_error"] < 0.01


def test_v2_settings_are_what_the_scenarios_say():
    """kr5 v2: wrist torques weigh 10⁻² in R, the two-model solve is square with 5 modes; v1 keeps its
    numbers, and the sweeps run on the latest settings."""
    from clients.sim.builders import mm_filter_nominal_rhc
    from clients.sim.context import Context, controller_problem
    from clients.sim.sweeps import SweepSettings, point_scenario

    for i in (1, 2, 3):
        v1, v2 = get_scenario(f"kr5-s{i}@v1"), get_scenario(f"kr5-s{i}@v2")
        assert v2.version == 2 and v1.problem == KR5_PROBLEM and v1.controllers.mm_nominal_options == {}
        assert v2.problem["R"] == [1e-5] * 3 + [KR5_WRIST_R] * 3
        assert v2.controllers.mm_nominal_options == {"transcription": "square", "control_modes": 5}
        assert v1.with_(version=2) != v2  # the settings changed, so did the key
        assert Scenario.from_json(v2.to_json()) == v2
    sc = get_scenario("kr5-s1@v2")
    np.testing.assert_allclose(np.diag(controller_problem(sc).R), [1e-5] * 3 + [KR5_WRIST_R] * 3)
    np.testing.assert_allclose(np.diag(controller_problem(sc, "mm_filter").R), [1e-5] * 3 + [KR5_WRIST_R] * 3)
    assert point_scenario("delay", 0.01, 0, SweepSettings(runs=1)).problem == get_scenario("kr5-s1").problem
    ctrl = mm_filter_nominal_rhc(sc, Context())
    assert ctrl.built.spec.transcription == "square" and ctrl.built.spec.control_modes == 5


def _short_run_converges(scenario: str, duration: float, controller: str, replans: int) -> dict:
    """A short run in which every replan converged and the run succeeded; its metrics."""
    rec = run_kr5(get_scenario(scenario).with_(duration=duration), controller)
    s, m = rec.controller_stats, rec.metrics
    assert s["replans"] == replans and s["failures"] == 0, s
    assert m["success"], m["reason"]
    return m


def test_v2_nominal_rhc_survives_the_s3_delay_that_v1_did_not():
    """v1's nominal RHC left a4's speed limit early in S3; v2's tracks it (the largest error is the
    10 ms of zero torque at the start, before the first command arrives)."""
    m = _short_run_converges("kr5-s3@v2", 0.5, "nominal-rhc", replans=5)
    assert m["max_error"] < 0.025 and m["rms_error"] < 0.01, m


def test_v2_two_model_rhc_converges_and_tracks_s1():
    """mm-filter-nominal-rhc (38 states, square transcription) in closed loop: every replan converges
    and the arm tracks (with v1's settings a6 left its speed limit within the first second)."""
    m = _short_run_converges("kr5-s1@v2", 0.3, "mm-filter-nominal-rhc", replans=3)
    assert m["max_error"] < 0.004, m


def test_v3_settings_weigh_joint_speeds_and_use_mcp_above_the_gain():
    """kr5 v3: h = (p_ee − p_ref, q̇) with Q_v on q̇ for every controller model and the true plant's
    cost, robust RHC by MCP with γ = 5 (the default 0.05 is below the gain, where MCP refuses)."""
    from clients.sim.context import controller_problem
    from clients.sim.sweeps import SweepSettings, point_scenario

    for i in (1, 2, 3):
        v2, v3 = get_scenario(f"kr5-s{i}@v2"), get_scenario(f"kr5-s{i}@v3")
        assert v3.version == 3 and v3.problem["Q"] == [1e4] * 3 + [KR5_QV] * 6
        assert v3.problem["R"] == v2.problem["R"] == [1e-5] * 3 + [KR5_WRIST_R] * 3
        assert v3.controllers.robust_solver == "mcp" and v3.controllers.robust_problem == {"gamma": 5.0}
        assert Scenario.from_json(v3.to_json()) == v3
    sc = get_scenario("kr5-s1@v3")
    x = np.asarray(KR5_X0, float).copy()
    x[6:12] = 0.3
    for variant, robust in (("single", False), ("mm_filter", False), ("single", True)):
        pr = controller_problem(sc, variant, robust)
        assert pr.nominal.nh == 9, variant
        assert pr.gamma == (5.0 if robust else 0.05)
        np.testing.assert_allclose(np.asarray(pr.nominal.h(x)).ravel()[3:], x[6:12])
    assert controller_problem(sc, "mm_filter").spec.aggregate == "sum"  # the variant's own, not single's
    plant = build_kr5_system(sc).plant
    np.testing.assert_allclose(plant.h(x)[3:], x[6:12])
    assert point_scenario("delay", 0.01, 0, SweepSettings(runs=1)).problem == sc.problem


def test_v3_robust_rhc_by_mcp_tracks_s2():
    """Online robust RHC (MCP, θ at ±0.2 of the mass scale, γ = 5) against S2's varying mass
    matrix: every replan converges and the arm tracks."""
    m = _short_run_converges("kr5-s2@v3", 0.3, "robust-rhc", replans=3)
    assert m["max_error"] < 0.003, m


def test_v4_robust_rhc_weighs_the_posture_and_only_its_problem_changed():
    """kr5 v4: robust RHC's cost adds the posture error q − q_ref(τ) (weight 10 per joint) with γ = 10,
    above the open-loop gain that weight brings; nominal and two-model RHC, and the true plant's
    cost, keep v3's problems (same config hashes)."""
    from clients.sim.context import controller_problem
    from offline.gain import open_loop_gain
    from offline.solvers import make_solver

    for i in (1, 2, 3):
        v3, v4 = get_scenario(f"kr5-s{i}@v3"), get_scenario(f"kr5-s{i}")
        assert v4.version == 4 and v4.problem == v3.problem
        for variant, robust in (("single", False), ("mm_filter", False)):
            assert (controller_problem(v4, variant, robust).spec.config_hash()
                    == controller_problem(v3, variant, robust).spec.config_hash()), (i, variant)
        assert (controller_problem(v4, robust=True).spec.config_hash()
                != controller_problem(v3, robust=True).spec.config_hash())
    sc = get_scenario("kr5-s1")
    pr = controller_problem(sc, robust=True)
    assert pr.nominal.nh == 15 and pr.gamma == 10.0
    tau, delta = 1.0, np.array([0.0, 0.0, 0.0, 0.0, 0.5, 0.0])  # a5 off the circle's joint path
    x = np.concatenate([kr5.posture_reference(tau) + delta, np.zeros(6), [tau]])
    z = np.asarray(pr.nominal.h(x)).ravel()
    np.testing.assert_allclose(z[9:], delta, atol=1e-12)
    assert float(pr.stage_cost(pr.nominal, x, np.zeros(6), np.zeros(6))) >= 0.5 * 10.0 * 0.25
    np.testing.assert_allclose(build_kr5_system(sc).plant.h(x).size, 9)  # the plant's cost is v3's
    # a plant asked for the posture output computes the robust problem's h
    posture_plant = Kr5TruePlant(options=sc.controllers.robust_problem["options"])
    np.testing.assert_allclose(posture_plant.h(x), z, atol=1e-9)
    # γ = 10 clears the open-loop gain along the first plan, so MCP's first replan is not refused
    nominal = make_solver("nominal", certify=False).build(pr).solve(np.asarray(KR5_X0, float))
    gain = open_loop_gain(pr, nominal.t, nominal.x, nominal.u)
    assert 5.0 < gain < pr.gamma, gain  # above v3's γ = 5: the posture weight is why γ rose


def test_the_shared_runner_runs_kr5_with_the_scenarios_cost_outputs():
    # rtlib simulate goes through clients.sim.runner.run, not run_kr5: the registry's plant
    # must carry the scenario's problem options, whose h has the speed and posture outputs
    from clients.sim.runner import run

    sc = get_scenario("kr5-s1").with_(duration=0.2)
    rec = run(sc, "osc")
    assert len(sc.problem["Q"]) > 3  # the flange error alone would be 3 outputs
    assert rec.metrics["success"], rec.metrics["reason"]
    assert rec.metrics["cost"] == pytest.approx(run_kr5(sc, "osc").metrics["cost"], rel=1e-9)


def test_sweep_plot_combines_files_and_names_a_chosen_controller(tmp_path):
    import importlib.util
    import json

    from clients.sim.sweeps import summarise_point

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "sweep_kr5.py"
    spec = importlib.util.spec_from_file_location("sweep_kr5_plot_under_test", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    row = lambda i, sse: {"run": i, "sse": sse, "t_end": 2.0, "success": True}  # noqa: E731
    a = [summarise_point("delay", v, "osc", [row(0, 1e-4 * (1 + v))], 2.0, 1.0) for v in (0.0, 0.02)]
    b = [summarise_point("delay", v, c, [row(0, 1e-2 * (1 + v))], 2.0, 1.0)
         for v in (0.0, 0.02) for c in ("library-rhc-track", "library-rhc")]
    for name, rows in (("a.json", a), ("b.json", b)):
        (tmp_path / name).write_text(json.dumps({"results": rows}))
    out = tmp_path / "all.png"
    mod.main(["plot", "--json", str(tmp_path / "a.json"),
              "--json", f"{tmp_path / 'b.json'}:library-rhc-track=robust RHC, library", "--png", str(out)])
    assert out.stat().st_size > 10_000
    with pytest.raises(SystemExit, match="no points of controller 'robust-rhc'"):
        mod.main(["plot", "--json", f"{tmp_path / 'b.json'}:robust-rhc=x", "--png", str(out)])
    with pytest.raises(SystemExit, match="expected FILE:CONTROLLER=LABEL"):
        mod.main(["plot", "--json", f"{tmp_path / 'b.json'}:robust-rhc", "--png", str(out)])
