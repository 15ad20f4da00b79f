"""Optimizer benchmark: solve time, iterations, claimed cost, certified worst case, gap.

For each solver and N in {10, 20, 30, 50}, toy2d from a few fixed initial states; the
median of ``--repeats`` solves (built solvers reused, build time reported apart).
All solvers run side by side in one process, so their ratios are comparable even on a
shared, noisy machine. Prints one table and writes JSON.

    .venv/bin/python benchmarks/bench_optimizer.py [--nodes 10,20,30,50] [--repeats 5] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from offline.solvers import make_solver  # noqa: E402
from offline.systems import get_system  # noqa: E402

X0S = [(1.0, 1.0), (-0.8, 0.5), (0.3, -1.2)]
TARGETS = {("mcp", 50): 0.05, ("exchange", 50): 0.5}  # seconds: the solve-time targets per (solver, N)


def run(nodes: list[int], repeats: int, solvers: list[str]) -> list[dict]:
    rows = []
    for n in nodes:
        problem = get_system("toy2d").problem(nodes=n)
        for name in solvers:
            t0 = time.perf_counter()
            built = make_solver(name).build(problem)
            build_s = time.perf_counter() - t0
            for x0 in X0S:
                times, sols = [], []
                for _ in range(repeats):
                    sol = built.solve(x0)
                    times.append(sol.solve_time_s)
                    sols.append(sol)
                sol = sols[-1]
                rows.append({
                    "solver": name, "nodes": n, "x0": list(x0), "status": sol.status,
                    "median_solve_s": statistics.median(times), "build_s": build_s,
                    "iterations": sol.iterations, "cost": sol.cost,
                    "worst_case_cost": sol.worst_case_cost, "gap": sol.gap,
                    "certify_s": sol.extras.get("certify_time_s"), "rounds": sol.extras.get("rounds"),
                })
    return rows


def table(rows: list[dict]) -> str:
    head = f"{'solver':9} {'N':>3} {'x0':>12} {'status':>13} {'median s':>9} {'iters':>6} {'claimed':>9} {'worst':>9} {'gap':>9}"
    lines = [head, "-" * len(head)]
    for r in rows:
        x0 = ",".join(f"{v:g}" for v in r["x0"])
        lines.append(
            f"{r['solver']:9} {r['nodes']:>3} {x0:>12} {r['status']:>13} {r['median_solve_s']:9.3f} {r['iterations']:6d} "
            f"{r['cost']:9.4f} {r['worst_case_cost']:9.4f} {r['gap']:9.2e}"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", default="10,20,30,50")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--solvers", default="nominal,mcp,exchange")
    ap.add_argument("--out", default="benchmarks/results/bench_optimizer.json")
    args = ap.parse_args()
    rows = run([int(v) for v in args.nodes.split(",")], args.repeats, args.solvers.split(","))
    print(table(rows))
    for (name, n), target in TARGETS.items():
        med = [r["median_solve_s"] for r in rows if r["solver"] == name and r["nodes"] == n]
        if med:
            print(f"target {name} N={n}: median {np.median(med):.3f} s (target {target} s)")
    ratio = {}
    for n in sorted({r["nodes"] for r in rows}):
        by = {s: np.median([r["median_solve_s"] for r in rows if r["solver"] == s and r["nodes"] == n]) for s in args.solvers.split(",")}
        if "nominal" in by:
            ratio[n] = {s: by[s] / by["nominal"] for s in by}
            print(f"N={n}: time relative to nominal " + ", ".join(f"{s} {v:.1f}x" for s, v in ratio[n].items()))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "ratio_to_nominal": ratio}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
