"""atlas15 robust push-bound sweep (thesis §6.4): per bound w̄ on the torso push, one
exchange solve of the contact problem from the quiet stand, its plan the feedforward v of
u = v + K(x − x_stand) under the stand's LQR (:func:`offline.systems.atlas15.stand_gain`,
:mod:`offline.models.state_feedback`).

The push w_x ∈ [0, w̄] N forward (sideways ±w̄/4) acts over the whole horizon; γ is set
below the push's L2 gain to the cost under that LQR (:func:`offline.systems.atlas15.push_gain`),
so the worst push goes out to the bound and the bound shapes the plan. What is labelled is
the motion under the worst case the exchange ends with (the solution's states: the compliant
plant under the best response's push and torso mass), by the labels of
:mod:`clients.sim.atlas_strategies`. Each bound after the first starts from the previous
bound's plan; a solved bound's file in ``out/solutions`` is reused, and a bound stopped
between rounds resumes from its checkpoint there.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from clients.sim.atlas_strategies import (LABEL_THRESHOLDS, THESIS, Kinematics, _load, _save, animation_gif,
                                          curves_png, keyframes_png, metrics, motion_cells, thesis_cell)


@dataclass
class RobustSweepSettings:
    bounds: tuple[float, ...] = (25.0, 50.0, 100.0, 150.0)  # w̄, N
    gamma: float = 0.005
    horizon: float = 0.5
    nodes: int = 6
    intervals: int = 5
    r_scale: float = 100.0  # the LQR's torque weight, × the problem's R
    #: pieces of the epigraph's scenario grid; 0: one per 10 ms (RK4 under the LQR stays stable)
    scenario_intervals: int = 0
    #: pieces of the best response's fine grid, 20 RK4 steps each; 0: eight per scenario piece
    #: (62.5 µs steps on the 0.5 s horizon, inside RK4's limit on the loaded compliant sole), at least 150
    fine: int = 0
    substeps: int = 20
    max_rounds: int = 4
    max_iter: int = 300


def robust_problem(settings: RobustSweepSettings, wbar: float):
    """The contact problem with the push bound ``wbar`` and γ, its control the feedforward
    under the stand's LQR."""
    from offline.models.state_feedback import with_state_feedback
    from offline.systems import atlas15

    pr = atlas15.SYSTEM.problem("contact", horizon=settings.horizon, nodes=settings.nodes,
                                intervals=settings.intervals, gamma=settings.gamma,
                                w_lb=[0.0, -wbar / 4], w_ub=[wbar, wbar / 4])
    K = atlas15.stand_gain(np.asarray(pr.spec.Q), settings.r_scale * np.asarray(pr.spec.R))
    return with_state_feedback(pr, K, atlas15.stand_state())


def grids(settings: RobustSweepSettings) -> tuple[int, int]:
    """(scenario pieces, fine pieces) of the exchange (see :class:`RobustSweepSettings`)."""
    scen = settings.scenario_intervals or max(1, round(settings.horizon / 0.01))
    return scen, settings.fine or scen * max(8, -(-150 // scen))  # the exchange takes ≥ 150


def exchange(settings: RobustSweepSettings):
    from offline.solvers import make_solver

    scen, fine = grids(settings)
    return make_solver("exchange", intervals=fine, substeps=settings.substeps,
                       scenario_intervals=scen, scenario_substeps=1,
                       max_rounds=settings.max_rounds, gap_tol=1e-2, graph="mx", certify_starts=0,
                       certify_cold_starts="nominal,theta_ub", certify_extra_starts=1, hessian="pieces",
                       control_bounds="bernstein", best_response="single-shooting", contact_gap="plant",
                       epigraph_warm_start=True, cold_start="nominal", max_iter=settings.max_iter)


def worst_push(pr, sol) -> dict:
    """The worst push at the nodes against the bound, its impulse and the worst torso mass."""
    wb = pr.bounds("w")[1][0]
    wx = sol.w[:, 0]
    return {"mean_push_x_N": float(wx.mean()), "share_at_bound": float(np.mean(wx > 0.99 * wb)),
            "impulse_x_Ns": float(np.trapezoid(wx, sol.t)), "theta_kg": float(sol.theta.mean())}


def motion_figures(pr, sol, kin: Kinematics) -> dict:
    """What a row reports of a solved bound: the worst-case motion's :func:`metrics`, the
    worst push (:func:`worst_push`) and the played torques' largest share of the efforts."""
    from offline.systems import atlas15

    return {"metrics": metrics(sol, kin), "push": worst_push(pr, sol),
            "max_torque_ratio": float(np.max(np.abs(pr.played(sol.x[0], sol.u)) / atlas15.efforts()))}


def robust_sweep(out: Path, settings: RobustSweepSettings, progress=None) -> list[dict]:
    """Solve every bound, write the pictures and ``out/summary.json``; return the rows."""
    from offline.systems import atlas15

    out.mkdir(parents=True, exist_ok=True)
    (out / "solutions").mkdir(exist_ok=True)
    kin = Kinematics()
    x0 = atlas15.stand_state()
    solver = exchange(settings)
    old = {}
    if (out / "summary.json").exists():
        old = {r["w_bound_N"]: r for r in json.loads((out / "summary.json").read_text()).get("rows", [])}
    rows, prev = [], None
    bounds = sorted(settings.bounds)
    for wb in progress(bounds) if progress else bounds:
        f = out / "solutions" / f"W{wb:g}.npz"
        pr = robust_problem(settings, wb)
        if f.exists() and wb in old:
            sol, row = _load(f, pr.bounds("u")), dict(old[wb], resumed=True)
        else:
            row = {"w_bound_N": wb, "warm_start": "neighbouring bound" if prev is not None else "nominal solve"}
            t0, c0 = time.perf_counter(), time.process_time()
            # the state after each round: a stopped bound resumes at its next round
            sol = solver.build(pr).solve(x0, warm_start=prev, checkpoint=out / "solutions" / f"W{wb:g}.rounds.npz")
            row.update({"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "status": sol.status,
                        "message": sol.message, "rounds": sol.extras.get("rounds"), "tau": sol.cost,
                        "worst_case_cost": sol.worst_case_cost,
                        "plant_gap": sol.extras.get("contact", {}).get("plant_gap"),
                        "timing": {k: v for k, v in sol.extras.get("timing", {}).items()
                                   if k in ("epigraph_cpu_s", "best_response_cpu_s", "epigraphs", "rounds")}})
            if sol.status == "failed":
                rows.append(row)
                continue
            _save(f, sol)
        row.update(motion_figures(pr, sol, kin))
        name = f"W{wb:g}_{row['metrics']['strategy']}"
        title = f"push bound {wb:g} N, worst case → {row['metrics']['strategy']}"
        keyframes_png(sol, kin, out / f"{name}.png", title)
        animation_gif(sol, kin, out / f"{name}.gif", title)
        prev = sol
        rows.append(row)
    curves_png([{**r, "impulse_Ns": r["w_bound_N"]} for r in rows], out / "com_and_torso.png")
    summary = {"settings": asdict(settings), "thesis": THESIS, "rows": rows, "label_thresholds": LABEL_THRESHOLDS}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    return rows


def table(rows: list[dict]) -> str:
    """Per bound: the solve, the worst push and the worst-case motion beside the thesis (markdown)."""
    lines = ["| w̄ N | status | rounds | CPU s | τ | worst case | plant gap | push mean N (at bound) | impulse N·s | "
             "θ kg | CoM shift m | torso pitch rad | hip bend rad | step m | lift m | max \\|u\\|/effort | strategy | "
             "thesis CoM shift / pitch |", "|" + "---|" * 18]
    for r in rows:
        m, p = r.get("metrics", {}), r.get("push", {})
        lines.append(
            f"| {r['w_bound_N']:g} | {r.get('status', '—')} | {r.get('rounds') or 0} | {r.get('cpu_s', np.nan):.0f} | "
            f"{r.get('tau', np.nan):.5g} | {r.get('worst_case_cost', np.nan):.5g} | {r.get('plant_gap') or np.nan:.1e} | "
            f"{p.get('mean_push_x_N', np.nan):.3g} ({p.get('share_at_bound', np.nan):.0%}) | "
            f"{p.get('impulse_x_Ns', np.nan):.3g} | {p.get('theta_kg', np.nan):.3g} | {motion_cells(m)} | "
            f"{r.get('max_torque_ratio', np.nan):.2f} | {m.get('strategy', '—')} | {thesis_cell(m)} |")
    return "\n".join(lines)
