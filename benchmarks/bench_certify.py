"""Certificate speed: today's best response against the faster settings, side by side.

For ``--states`` Sobol states of the system's domain, solve the nominal problem once
(IPOPT, no certificate) and certify its control with each configuration, in turn on the
same point so that the shared machine's noise falls on all of them alike:

* ``old``   — the certificate as the solvers run it today (every cold start: w = 0 with θ
  nominal and at each bound, one random start; SX virtual machine);
* ``start`` — only the cold starts named by ``--cold-starts`` (default θ at its upper
  bound, the start that wins on biped3), same evaluation as ``old``;
* ``new``   — ``start`` with the piece functions and their derivatives compiled (``jit``);
* ``check`` — the independent check, on every ``--check-every``-th point: cold starts
  only, all of them plus ``--check-random`` random ones, ``--check-substeps`` RK4 steps
  per piece (a finer integration of the same 150 pieces).

Build times (once per process) are reported apart from the per-point times. Prints a
table — median and max time per certified point (nominal solve + certificate), the worst
case of each configuration relative to ``old``, and ``check / new`` (the guard: at most
1.01) — and writes JSON (``--out``).

    .venv/bin/python benchmarks/bench_certify.py                    # biped3, 12 states
    .venv/bin/python benchmarks/bench_certify.py --states 20 --check-every 4
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def configs(args) -> dict[str, dict]:
    return {
        "old": {"random_starts": 1},
        "start": {"random_starts": 1, "cold_starts": args.cold_starts},
        "new": {"random_starts": 1, "cold_starts": args.cold_starts, "jit": True},
        "check": {"random_starts": args.check_random, "substeps": args.check_substeps, "jit": True, "seed": 1},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="biped3")
    ap.add_argument("--states", type=int, default=12)
    ap.add_argument("--cold-starts", default="theta_ub")
    ap.add_argument("--check-every", type=int, default=2)
    ap.add_argument("--check-random", type=int, default=3)
    ap.add_argument("--check-substeps", type=int, default=4)
    ap.add_argument("--skip", default="", help="comma-separated configurations not to run (e.g. start)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_certify.json"))
    args = ap.parse_args()

    from scipy.stats import qmc

    from offline.certify import BestResponse
    from offline.solvers import make_solver
    from offline.systems import get_system

    problem = get_system(args.system).problem()
    t0 = time.perf_counter()
    nominal = make_solver("nominal", certify=False).build(problem)
    build = {"nominal": time.perf_counter() - t0}
    cfgs = {k: v for k, v in configs(args).items() if k not in args.skip.split(",")}
    brs = {}
    for name, kw in cfgs.items():
        t0 = time.perf_counter()
        brs[name] = BestResponse(problem, **kw)
        build[name] = time.perf_counter() - t0
        print(f"build {name:6s} {build[name]:6.1f} s", flush=True)

    lo, hi = problem.domain_low, problem.domain_high
    states = lo + (hi - lo) * qmc.Sobol(len(lo), seed=0).random(args.states)
    rows = []
    for i, x0 in enumerate(states):
        t0 = time.perf_counter()
        sol = nominal.solve(x0)
        solve_s = time.perf_counter() - t0
        if sol.status == "failed":
            print(f"point {i}: nominal solve failed, skipped", flush=True)
            continue
        row = {"index": i, "x0": [float(v) for v in x0], "status": sol.status, "cost": sol.cost, "solve_s": solve_s}
        for name, br in brs.items():
            if name == "check" and i % args.check_every:
                continue
            res = br.solve(sol.x0, sol.t, sol.u)
            row[name] = {"worst": res.cost, "cert_s": res.solve_time_s, "iterations": res.iterations,
                         "starts": list(zip(res.start_kinds, res.per_start, res.per_start_iterations))}
        rows.append(row)
        print(f"point {i}: " + "  ".join(f"{n}={row[n]['worst']:.5f} ({row[n]['cert_s']:.2f} s)"
                                         for n in brs if n in row), flush=True)

    summary = {}
    print(f"\n{args.system}: {len(rows)} certified nominal points, one process")
    print(f"{'config':7s} {'build s':>8s} {'median s/pt':>12s} {'max s/pt':>9s} {'iters/pt':>9s} "
          f"{'worst/old min':>14s} {'max':>7s} {'check/this max':>15s}")
    for name in brs:
        have = [r for r in rows if name in r]
        times = [r["solve_s"] + r[name]["cert_s"] for r in have]
        ratio = [r[name]["worst"] / r["old"]["worst"] for r in have if "old" in r]
        chk = [r["check"]["worst"] / r[name]["worst"] for r in have if "check" in r]
        summary[name] = {
            "build_s": build[name], "points": len(have), "median_point_s": float(np.median(times)),
            "max_point_s": float(np.max(times)), "median_iterations": float(np.median([r[name]["iterations"] for r in have])),
            "worst_over_old_min": min(ratio, default=float("nan")), "worst_over_old_max": max(ratio, default=float("nan")),
            "check_over_this_max": max(chk, default=float("nan")),
        }
        s = summary[name]
        print(f"{name:7s} {s['build_s']:8.1f} {s['median_point_s']:12.2f} {s['max_point_s']:9.2f} "
              f"{s['median_iterations']:9.0f} {s['worst_over_old_min']:14.4f} {s['worst_over_old_max']:7.4f} "
              f"{s['check_over_this_max']:15.4f}")
    if "old" in summary and "new" in summary:
        print(f"speed-up new vs old (median per point): {summary['old']['median_point_s'] / summary['new']['median_point_s']:.1f}x")
    out = {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "system": args.system,
           "argv": sys.argv[1:], "configs": cfgs, "summary": summary, "build_s": build, "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1, default=float))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
