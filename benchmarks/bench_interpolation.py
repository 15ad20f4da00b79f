"""Interpolation quality: served plans against fresh solves from held-out states (toy2d).

1. Build toy2d libraries of several densities with the real precompute (tensor grids,
   sensitivities stored).
2. Solve ≥ 200 held-out uniformly random states of the domain with the same problem and
   solver (also through the precompute, into its own library).
3. For every held-out state and every (method, k), take the plan the server's index
   serves and compare it with the fresh solve:

   * first control: |u(0) − u*(0)| as a fraction of the control range;
   * cost: (J(plan) − J*) / |J*|, both evaluated the same way — open-loop fine-grid RK4
     simulation (``offline.finegrid``) of the nominal model (w = 0, θ nominal) for
     ``--cost nominal``, or the fine-grid best response of (w, θ)
     (``offline.certify``) for ``--cost worst``, the robust measure.

Prints one table per density and which method wins (lowest median cost excess), and
writes JSON (``--out``).

    .venv/bin/python benchmarks/bench_interpolation.py                       # nominal, 5×5 and 9×9
    .venv/bin/python benchmarks/bench_interpolation.py --solver exchange --cost worst --densities 5
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

VARIANTS = [("nearest", 1), ("idw", 2), ("idw", 4), ("idw", 8), ("tangent", 1), ("tangent", 2), ("tangent", 4), ("tangent", 8)]


def build(db: str, name: str, grid: str, spec, solver, workers: int) -> float:
    from offline.precompute import PrecomputeSettings, run_precompute

    t0 = time.perf_counter()
    rep = run_precompute(spec, solver, PrecomputeSettings(name=name, db=db, grid=grid, workers=workers, sensitivity=True), progress=False)
    print(f"  {rep.summary()}", flush=True)
    return time.perf_counter() - t0


class CostEvaluator:
    """J(plan) from x0 for a plan given at the library's node times."""

    def __init__(self, problem, kind: str) -> None:
        from library_db.trajectory import interpolate
        from offline.finegrid import FineGrid, fine_models

        self.problem, self.kind, self.interp = problem, kind, interpolate
        if kind == "worst":
            from offline.certify import best_response_for

            self.br = best_response_for(problem)
        else:
            self.grid = FineGrid(problem.horizon, 300, 2)
            self.fms = fine_models(problem, self.grid)

    def __call__(self, x0, t, u) -> float:
        from offline.finegrid import simulate_cost, stage_controls

        if self.kind == "worst":
            return float(self.br.solve(x0, t, u).cost)
        M = self.grid.intervals
        ustage = stage_controls(t, u, self.grid, self.interp)
        w = np.zeros((M, self.problem.nw))
        theta = np.tile(self.problem.theta_nominal, (M, 1))
        costs, _ = simulate_cost(self.problem, self.fms, self.grid, np.asarray(x0, float), ustage, w, theta)
        return float(self.problem.combine(costs))


def stats(values) -> dict:
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "max": float(a.max()), "mean": float(a.mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solver", default="nominal", help="nominal | mcp | exchange (same for library and fresh solves)")
    ap.add_argument("--cost", choices=["nominal", "worst"], default=None, help="default: worst for robust solvers, nominal for nominal")
    ap.add_argument("--nodes", type=int, default=20, help="LGL nodes (toy2d default is 30)")
    ap.add_argument("--densities", default="5,9", help="tensor grid points per axis, comma separated")
    ap.add_argument("--held-out", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--db", default=None, help="reuse/keep this SQLite file (default: a temporary one)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_interpolation.json"))
    args = ap.parse_args()

    from library_db import load_library, make_engine
    from offline.solvers import make_solver
    from offline.systems import build_problem, get_system
    from server.index import IndexOptions, LibraryIndex

    cost_kind = args.cost or ("nominal" if args.solver == "nominal" else "worst")
    spec = get_system("toy2d").spec("single", nodes=args.nodes)
    solver = make_solver(args.solver, certify=False)
    problem = build_problem(spec)
    lo, hi = problem.domain_low, problem.domain_high
    u_lb, u_ub = problem.bounds("u")
    u_range = float(np.max(u_ub - u_lb))
    densities = [int(s) for s in args.densities.split(",")]

    tmp = tempfile.TemporaryDirectory()
    db = args.db or os.path.join(tmp.name, "interp.sqlite")
    held = np.random.default_rng(args.seed).uniform(lo, hi, (args.held_out, lo.size))
    csv = os.path.join(tmp.name, "held_out.csv")
    np.savetxt(csv, held, delimiter=",")
    print(f"# bench_interpolation: toy2d, solver {args.solver}, nodes {args.nodes}, cost {cost_kind}, {args.held_out} held-out states; load average {os.getloadavg()[0]:.2f}")
    build_times = {}
    print("fresh solves of the held-out states:", flush=True)
    build_times["held_out"] = build(db, "held_out", f"points:{csv}", spec, solver, args.workers)
    for n in densities:
        print(f"library tensor:{n}:", flush=True)
        build_times[f"tensor:{n}"] = build(db, f"tensor{n}", f"tensor:{n}", spec, solver, args.workers)

    engine = make_engine(db)
    ref = load_library(engine, "held_out")
    evaluate = CostEvaluator(problem, cost_kind)
    fresh_cost = np.array([evaluate(x0, ref.t, u) for x0, u in zip(ref.x0, ref.u)])
    n_failed_fresh = args.held_out - ref.n_trajectories
    results = []
    for n in densities:
        data = load_library(engine, f"tensor{n}")
        index = LibraryIndex.from_library(data, IndexOptions())
        rows = []
        for method, k in VARIANTS:
            k = min(k, index.n_trajectories)
            du, dj, inside = [], [], 0
            for x0, u_star, j_star in zip(ref.x0, ref.u, fresh_cost):
                r = index.query(x0, method=method, k=k)
                du.append(abs(float(r.plan_u[0, 0] - u_star[0, 0])) / u_range)
                dj.append((evaluate(x0, index.t, r.plan_u) - j_star) / max(abs(j_star), 1e-9))
                inside += r.in_domain
            row = {"density": n, "trajectories": index.n_trajectories, "method": method, "k": k, "u0_error": stats(du), "cost_excess": stats(dj), "in_domain": inside / len(du)}
            rows.append(row)
        results.extend(rows)
        print(f"\nlibrary tensor:{n} ({index.n_trajectories} trajectories, {data.status_counts.get('failed', 0)} failed), vs {ref.n_trajectories} fresh solves ({n_failed_fresh} failed, excluded)")
        print(f"{'method':>8} {'k':>3} | {'|Δu(0)|/range  median':>22} {'p90':>7} {'max':>7} | {'ΔJ/J*  median':>14} {'p90':>8} {'max':>8} {'mean':>8}")
        for r in rows:
            a, b = r["u0_error"], r["cost_excess"]
            print(f"{r['method']:>8} {r['k']:>3} | {a['median']:>22.4f} {a['p90']:>7.4f} {a['max']:>7.4f} | {b['median']:>14.5f} {b['p90']:>8.5f} {b['max']:>8.4f} {b['mean']:>8.5f}")
        best = min(rows, key=lambda r: r["cost_excess"]["median"])
        print(f"winner (lowest median cost excess): {best['method']} k={best['k']}")
    engine.dispose()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"solver": args.solver, "cost": cost_kind, "nodes": args.nodes, "held_out": args.held_out, "fresh_failed": n_failed_fresh, "build_s": build_times, "results": results}, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
