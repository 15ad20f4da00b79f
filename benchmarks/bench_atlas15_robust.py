"""atlas15 robust solve with contacts: the exchange solver (scenario copies with their own
contact forces, best response on the compliant ground) per push bound.

Start: the stand after a forward impulse ``--push`` (N·s) on the torso. Per push bound
w̄ (N, forward; sideways ±w̄/4) one problem and one exchange build; with ``--warm`` each
bound after the first starts from the previous bound's solution (its u and worst
scenario); with ``--warm-nominal`` the first bound starts from a nominal solve of the same
contact problem (its u and the w = 0 scenario). Reports build, epigraph and best-response times (wall; and the process's CPU time,
which on a shared machine is the better measure of the work), rounds, gap, status, the
worst contact conditions over the epigraph's scenarios and the peak resident memory.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_atlas15_robust.py --bounds 50 100 --warm

The fine grid's RK4 step must be within RK4's stability limit on the compliant ground
(its loaded sole has modes of a few 10⁴ 1/s, so steps ≤ ~70 µs: ``--substeps`` 6 on 150
pieces of 0.05 s); the exchange solver checks this and fails at once otherwise.

Writes benchmarks/results/atlas15_robust.json (``--out``); with the per-round record of τ, each
scenario's cost in the epigraph and on the compliant plant, and the best response.
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import time
from pathlib import Path

import numpy as np

from clients.sim.atlas_strategies import impulse_state
from offline.solvers import make_solver
from offline.systems import atlas15


def worst(conds: list[dict]) -> dict:
    keys = conds[0].keys()
    return {k: (min(c[k] for c in conds) if k.startswith("min") else max(c[k] for c in conds)) for k in keys}


def closed_loop(pr, r_scale: float):
    """``pr`` itself (``r_scale`` 0) or its feedforward under the stand's LQR with R × r_scale."""
    if not r_scale:
        return pr
    from offline.models.state_feedback import with_state_feedback

    K = atlas15.stand_gain(np.asarray(pr.spec.Q), r_scale * np.asarray(pr.spec.R))
    return with_state_feedback(pr, K, atlas15.stand_state())


def worst_case_motion(pr, sol, kin) -> dict:
    """The sweep's figures of a solved bound (clients.sim.atlas_robust_sweep.motion_figures),
    flat, with the worst-case node states and push."""
    from clients.sim.atlas_robust_sweep import motion_figures

    f = motion_figures(pr, sol, kin)
    m = {k: v for k, v in f["metrics"].items() if k not in ("com_x", "pitch", "t")}
    return {**m, **f["push"], "max_torque_ratio": f["max_torque_ratio"],
            "t": sol.t.tolist(), "x": sol.x[0].tolist(), "w": sol.w.tolist()}


def ipopt_extra(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs:
        key, _, val = pair.partition("=")
        try:
            out[key] = int(val)
        except ValueError:
            try:
                out[key] = float(val)
            except ValueError:
                out[key] = val
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bounds", nargs="+", type=float, default=[50.0, 100.0])
    ap.add_argument("--horizon", type=float, default=0.05)
    ap.add_argument("--nodes", type=int, default=4)
    ap.add_argument("--intervals", type=int, default=2)
    ap.add_argument("--push", type=float, default=10.0)
    ap.add_argument("--gamma", type=float, default=None, help="the game's γ (default: the atlas15 problem's, 5)")
    ap.add_argument("--fine", type=int, default=150)
    ap.add_argument("--substeps", type=int, default=6, help="RK4 steps per fine piece (see the module docstring)")
    ap.add_argument("--scenario-intervals", type=int, default=10)
    ap.add_argument("--scenario-substeps", type=int, default=0,
                    help="RK4 steps per scenario piece (0: --substeps); the epigraph's contact copy takes its "
                         "forces as decisions, so its steps need only resolve the chain's own modes")
    ap.add_argument("--max-rounds", type=int, default=4)
    ap.add_argument("--gap-tol", type=float, default=1e-2)
    ap.add_argument("--warm", action="store_true")
    ap.add_argument("--warm-nominal", action="store_true", help="start the first bound from a nominal solve")
    ap.add_argument("--max-iter", type=int, default=500, help="IPOPT iteration cap of each epigraph NLP")
    ap.add_argument("--print-level", type=int, default=0, help="IPOPT print level of the epigraph NLPs")
    ap.add_argument("--ipopt", nargs="*", default=[], metavar="KEY=VALUE",
                    help="further IPOPT options of the epigraph NLPs (numbers are parsed)")
    ap.add_argument("--hessian", choices=["exact", "limited-memory", "pieces"], default="limited-memory",
                    help="of the epigraph NLP (exact second derivatives of the 150-piece atlas grid need more "
                         "than 9 GB to build; a coarse scenario grid is far smaller; pieces: the exact one assembled per "
                         "scenario piece)")
    ap.add_argument("--control-bounds", choices=["stages", "bernstein"], default="stages",
                    help="how the epigraph NLP bounds u between the nodes (exchange's control_bounds)")
    ap.add_argument("--relax", type=float, default=None,
                    help="complementarity relaxation ε of the contact rows (atlas15 option relax; default the system's)")
    ap.add_argument("--br-hessian", choices=["exact", "limited-memory"], default="limited-memory",
                    help="of the best response on the fine grid")
    ap.add_argument("--best-response", choices=["multiple-shooting", "single-shooting"], default="multiple-shooting",
                    help="how the best response maximises (exchange's best_response)")
    ap.add_argument("--theta-pieces", type=int, default=0,
                    help="θ (the torso-mass offset) piecewise constant on this many pieces of the horizon; 1: a "
                         "constant parameter; 0: one value per fine piece (the problem's default)")
    ap.add_argument("--contact-gap", choices=["plant", "bound"], default="plant",
                    help="what the best response is compared with to stop (exchange's contact_gap)")
    ap.add_argument("--epigraph-warm-start", action="store_true",
                    help="later rounds' epigraph NLPs start from the previous round's multipliers")
    ap.add_argument("--stand-feedback", type=float, default=0.0, metavar="R_SCALE",
                    help="plan the feedforward v under u = v + K(x − x_stand), K the stand's LQR with R × R_SCALE "
                         "(offline.models.state_feedback); 0: the open-loop game")
    ap.add_argument("--one-sided", action="store_true",
                    help="forward pushes only: w_x in [0, w̄] (default [−w̄, w̄]); sideways ±w̄/4 either way")
    ap.add_argument("--nominal-max-iter", type=int, default=500, help="IPOPT cap of the --warm-nominal solve")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "atlas15_robust.json")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    x0 = impulse_state(args.push)
    opts = {} if args.relax is None else {"options": {**atlas15.DEFAULT_OPTIONS, "relax": args.relax}}
    if args.theta_pieces:
        opts["theta_pieces"] = args.theta_pieces
    if args.gamma is not None:
        opts["gamma"] = args.gamma
    rows, prev, nominal = [], None, None
    if args.stand_feedback:
        from clients.sim.atlas_strategies import Kinematics

        kin = Kinematics()
    else:
        kin = None
    if args.warm_nominal:
        pr = closed_loop(atlas15.SYSTEM.problem("contact", horizon=args.horizon, nodes=args.nodes,
                                                intervals=args.intervals, **opts), args.stand_feedback)
        t0, c0 = time.perf_counter(), time.process_time()
        built = make_solver("nominal", certify=False, max_iter=args.nominal_max_iter).build(pr)
        b_s, b_cpu = time.perf_counter() - t0, time.process_time() - c0
        t1, c1 = time.perf_counter(), time.process_time()
        prev = built.solve(x0)
        nominal = {"build_s": b_s, "build_cpu_s": b_cpu, "solve_s": time.perf_counter() - t1,
                   "solve_cpu_s": time.process_time() - c1, "status": prev.status, "iterations": prev.iterations,
                   "cost": prev.cost}
        print(f"nominal: build {b_s:.1f} s ({b_cpu:.1f} CPU), solve {nominal['solve_s']:.1f} s "
              f"({nominal['solve_cpu_s']:.1f} CPU), {prev.iterations} it, {prev.status}, cost {prev.cost:.4g}", flush=True)
        del built
    print(f"{'w̄ N':>6} {'build s':>8} {'solve s':>8} {'epi s':>7} {'br s':>7} {'rounds':>6} {'gap':>9} {'status':>14} "
          f"{'min gap m':>10} {'max φλ':>9} {'RSS GB':>6}")
    for wb in args.bounds:
        pr = closed_loop(atlas15.SYSTEM.problem("contact", horizon=args.horizon, nodes=args.nodes,
                                                intervals=args.intervals, w_lb=[0.0 if args.one_sided else -wb, -wb / 4],
                                                w_ub=[wb, wb / 4], **opts), args.stand_feedback)
        t0, c0 = time.perf_counter(), time.process_time()
        built = make_solver("exchange", intervals=args.fine, substeps=args.substeps,
                            scenario_intervals=args.scenario_intervals,
                            scenario_substeps=args.scenario_substeps, max_rounds=args.max_rounds,
                            gap_tol=args.gap_tol, graph="mx", certify_starts=0,
                            certify_cold_starts="nominal,theta_ub", certify_extra_starts=1, hessian=args.hessian,
                            control_bounds=args.control_bounds, best_response=args.best_response,
                            contact_gap=args.contact_gap, epigraph_warm_start=args.epigraph_warm_start,
                            certify_ipopt={"hessian_approximation": args.br_hessian}, max_iter=args.max_iter,
                            ipopt={"print_level": args.print_level, **ipopt_extra(args.ipopt)}).build(pr)
        build_s, build_cpu = time.perf_counter() - t0, time.process_time() - c0
        t1, c1 = time.perf_counter(), time.process_time()
        warm = prev if (args.warm or (args.warm_nominal and not rows)) else None
        sol = built.solve(x0, warm_start=warm)
        solve_s, solve_cpu = time.perf_counter() - t1, time.process_time() - c1
        tm = sol.extras.get("timing", {})
        c = worst(sol.extras["contact"]["conditions"]) if sol.success else {}
        r = {"w_bound_N": wb, "build_s": build_s, "solve_s": solve_s, "build_cpu_s": build_cpu, "solve_cpu_s": solve_cpu, "status": sol.status, "message": sol.message,
             "cost": sol.cost, "worst_case_cost": sol.worst_case_cost, "gap": sol.gap, "defect": sol.defect,
             "rounds": sol.extras.get("rounds"), "timing": tm, "conditions": c,
             "warm": warm is not None, "iterations": sol.iterations,
             "peak_rss_GB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6}
        if kin is not None and sol.success:
            r["worst_case"] = worst_case_motion(pr, sol, kin)
        rows.append(r)
        print(f"{wb:6g} {build_s:8.1f} {solve_s:8.1f} {tm.get('epigraph_s', np.nan):7.1f} "
              f"{tm.get('best_response_s', np.nan):7.1f} {r['rounds'] or 0:6d} {sol.gap:9.2e} {sol.status:>14} "
              f"{c.get('min_gap', np.nan):10.1e} {c.get('max_gap_force', np.nan):9.2e} {r['peak_rss_GB']:6.2f}",
              flush=True)
        if "worst_case" in r:
            m = r["worst_case"]
            print(f"  worst case: push mean {m['mean_push_x_N']:.3g} N ({m['share_at_bound']:.0%} at the bound), "
                  f"θ {m['theta_kg']:.3g} kg; CoM {m['com_shift_m']:.4f} m, torso {m['torso_pitch_rad']:.3f} rad, "
                  f"hip bend {m['hip_bend_rad']:.3f} rad, step {m['step_length_m']:.3f} m, lift {m['foot_lift_m']:.4f} m: "
                  f"{m['strategy']}; played |u|/effort ≤ {m['max_torque_ratio']:.2f}", flush=True)
        if sol.success:
            prev = sol
    out = args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"args": {**vars(args), "out": str(args.out)}, "nominal": nominal, "rows": rows}, indent=1, default=float))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
