"""Why online robust RHC (MCP) drifts out of a5's range on kr5: short closed loops with
every replan logged.

Each *arm* runs the first ``--duration`` seconds of a kr5 scenario with robust RHC (the
scenario's controller settings plus the arm's ``robust_problem`` update) and records, per
replan: the measured a5 position and speed, the solve's status, iterations and time, the
plan's costliest scenario (MCP's ``scenario_costs``), the plan's null-space joint speed
max‖(I − J⁺J) q̇‖ over its nodes and at the end of the first replan period (J the flange's
translational Jacobian: the motion the 3-D task does not see) and its a5 speed there, and the
same two for the nominal plan from the same state. One JSON per arm under
``benchmarks/results/diagnose_kr5_robust/``.

    nice -n 5 .venv/bin/python benchmarks/diagnose_kr5_robust.py --arm v3 --duration 2
    nice -n 5 .venv/bin/python benchmarks/diagnose_kr5_robust.py --arm posture10 --duration 2   # v4's robust problem
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from clients.sim.catalog import get_scenario  # noqa: E402
from clients.sim.context import Context  # noqa: E402
from clients.sim.controllers import plan_values  # noqa: E402
from clients.sim.kr5_runs import build_kr5_controller, run_kr5  # noqa: E402
from offline.solution import json_safe  # noqa: E402

OUT = Path(__file__).with_name("results") / "diagnose_kr5_robust"

V3 = {"gamma": 5.0}


def _posture(weight: float, gamma: float = 5.0) -> dict:
    return {"gamma": gamma, "options": {"joint_speed_output": 1.0, "posture_output": 1.0},
            "Q": [1e4] * 3 + [0.1] * 6 + [weight] * 6}


#: arm → (controller, its robust_problem (None: the scenario's own), update of the scenario's problem)
ARMS = {
    "scenario": ("robust-rhc", None, {}),
    # v3's robust problem (γ = 5, the shared cost: flange position and Q_v = 0.1 on q̇)
    "v3": ("robust-rhc", V3, {}),
    "v3-cold": ("robust-rhc-cold", V3, {}),
    # v4's γ without the posture term
    "gamma10": ("robust-rhc", {"gamma": 10.0}, {}),
    # the game against w alone (θ fixed at nominal)
    "v3-w-only": ("robust-rhc", {**V3, "theta_lb": [0.0], "theta_ub": [0.0]}, {}),
    # nominal RHC planning for the robust plans' worst vertex (arm 20 % heavier)
    "nominal-heavy": ("nominal-rhc", None, {"theta_nominal": [0.2]}),
    # the posture error q − q_ref(τ) in the robust controller's cost
    "posture": ("robust-rhc", _posture(1.0), {}),
    "posture10": ("robust-rhc", _posture(10.0, 10.0), {}),
}


def _null_speed(ee, X: np.ndarray) -> np.ndarray:
    """‖(I − J⁺J) q̇‖ at each state row of X."""
    out = []
    for x in X:
        J = np.asarray(ee(x[:6], x[6:12])[2], float)
        N = np.eye(6) - np.linalg.pinv(J) @ J
        out.append(float(np.linalg.norm(N @ x[6:12])))
    return np.asarray(out)


def run_arm(arm: str, scenario: str, duration: float) -> dict:
    controller, robust_problem, problem_update = ARMS[arm]
    sc = get_scenario(scenario).with_(duration=duration)
    if problem_update:
        sc = sc.with_(problem={**sc.problem, **problem_update})
    if robust_problem is not None:
        sc = sc.with_(controllers={**sc.controllers.model_dump(), "robust_problem": robust_problem})
    ctx = Context()
    ctrl = build_kr5_controller(controller, sc, ctx)
    nominal = build_kr5_controller("nominal-rhc", sc, ctx)
    ee = ctrl.problem.extras["ee"]
    period = sc.replan_period
    log: list[dict] = []
    solve = ctrl.built.solve

    def logged(x, warm_start=None, **kw):
        sol = solve(x, warm_start=warm_start, **kw)
        nom = nominal.built.solve(x, warm_start=None)
        row = {"t": round(len(log) * period, 6), "q5": float(x[4]), "dq5": float(x[10]), "status": sol.status,
               "iterations": sol.iterations, "solve_s": sol.solve_time_s, "message": sol.message[:160]}
        row.update(q=np.round(x[:6], 3).tolist())
        costs = sol.extras.get("scenario_costs") or {}
        if costs:
            row["scenario_costs"] = costs
            row["worst"] = max(costs, key=costs.get)
        for tag, s in (("robust", sol), ("nominal", nom)):
            if not s.success:
                continue
            X = np.asarray(s.x[0], float)
            x_end = plan_values(s.t, X, [period])[0]
            row[f"{tag}_null_speed_max"] = float(_null_speed(ee, X).max())
            row[f"{tag}_null_speed_at_period"] = float(_null_speed(ee, x_end[None])[0])
            row[f"{tag}_dq5_at_period"] = float(x_end[10])
            u_first = plan_values(s.t, s.u, np.linspace(0, period, 11))
            row[f"{tag}_u5_first_period_max"] = float(np.abs(u_first[:, 4]).max())
        log.append(row)
        print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()
                       if k not in ("scenario_costs", "message", "q") and "null_speed_max" not in k), flush=True)
        return sol

    ctrl.built.solve = logged
    t0 = time.perf_counter()
    rec = run_kr5(sc, ctrl, ctx)
    q = np.asarray(rec.x, float)
    out = {"arm": arm, "scenario": sc.key, "duration": duration, "controller": controller,
           "robust_problem": robust_problem, "problem_update": problem_update,
           "wall_s": time.perf_counter() - t0, "metrics": rec.metrics, "replans": log,
           "max_abs_q": np.nanmax(np.abs(q[:, :6]), axis=0).tolist(),
           "max_abs_dq": np.nanmax(np.abs(q[:, 6:12]), axis=0).tolist()}
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arm", action="append", required=True, choices=sorted(ARMS))
    ap.add_argument("--scenario", default="kr5-s1")
    ap.add_argument("--duration", type=float, default=2.0)
    a = ap.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    for arm in a.arm:
        res = run_arm(arm, a.scenario, a.duration)
        path = OUT / f"{a.scenario}_{arm}_{a.duration:g}s.json"
        path.write_text(json.dumps(json_safe(res), indent=1))
        m = res["metrics"]
        print(f"{arm}: success={m.get('success')} reason={m.get('reason')} rms={m.get('rms_error'):.3g} "
              f"max|q|={np.round(res['max_abs_q'], 3).tolist()} wall={res['wall_s']:.0f}s -> {path}")


if __name__ == "__main__":
    main()
