"""atlas15 nominal RHC in closed loop: replan times and the verdict of one push run.

:class:`clients.sim.atlas_rhc.AtlasNominalRHC` (contact variant, short horizon, warm started,
LQR on the deviation from the plan unless --open-loop) on scenario ``atlas15-push`` with the
push P at t_p, for ``--duration`` seconds, stopped after ``--budget`` seconds of wall time:

    PYTHONPATH=. nice -n 5 .venv/bin/python benchmarks/bench_atlas15_rhc.py --push 20 --t-push 0.1 --duration 1.0

Prints build time, per-replan IPOPT time and iterations, the run's verdict; writes
benchmarks/results/atlas15_rhc.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


def main() -> None:
    from clients.sim.atlas_rhc import AtlasNominalRHC
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from clients.sim.runner import simulate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--push", type=float, default=20.0)
    ap.add_argument("--t-push", type=float, default=0.1)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--horizon", type=float, default=0.1)
    ap.add_argument("--nodes", type=int, default=6)
    ap.add_argument("--replan", type=float, default=0.1)
    ap.add_argument("--budget", type=float, default=600.0)
    ap.add_argument("--open-loop", action="store_true")
    ap.add_argument("--torque-weight", type=float, default=1e-6, help="R on every joint torque")
    ap.add_argument("--terminal", type=float, default=1.0,
                    help="scale of the plan's Riccati terminal cost (AtlasNominalRHC's terminal); 0: none")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results") / "atlas15_rhc.json")
    args = ap.parse_args()
    t0, c0 = time.perf_counter(), time.process_time()
    ctrl = AtlasNominalRHC(horizon=args.horizon, nodes=args.nodes, replan_period=args.replan,
                           feedback=not args.open_loop, torque_weight=args.torque_weight, terminal=args.terminal)
    build = (time.perf_counter() - t0, time.process_time() - c0)
    print(f"build {build[0]:.1f} s wall ({build[1]:.1f} s CPU)", flush=True)
    sc = get_scenario("atlas15-push").with_(pushes=[{"t": args.t_push, "impulse": [args.push, 0.0, 0.0], "link": "torso"}],
                                            duration=args.duration, replan_period=args.replan)
    rec = simulate(sc, ctrl, Context(), wall_budget_s=args.budget)
    m, st = rec.metrics, ctrl.stats
    out = {"args": vars(args) | {"out": str(args.out)}, "build_wall_s": build[0], "build_cpu_s": build[1],
           "replans": st.replans, "failures": st.failures, "statuses": st.statuses,
           "solve_times_s": st.solve_times, "iterations": st.iterations,
           "replan_wall_max_s": float(np.max(rec.step_time_s)), "run_wall_s": rec.wall_time_s,
           "metrics": {k: v for k, v in m.items() if not isinstance(v, list)}, "load": os.getloadavg()}
    print(f"replans {st.replans} (failed {st.failures}, {st.statuses}); IPOPT s per replan "
          f"{np.round(st.solve_times, 1).tolist()}; iterations {st.iterations}; slowest control call "
          f"{out['replan_wall_max_s']:.1f} s; run wall {rec.wall_time_s:.0f} s")
    print(f"verdict: {'ok' if m['success'] else 'FAIL'} ({m['reason']}); t_end {m['t_end']:.2f} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
