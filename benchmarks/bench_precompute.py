"""Precompute throughput and warm-start benefit on toy2d.

Runs the same library (default: an 11×11 tensor grid, nominal solver with certification)
four times into fresh SQLite files:

* local process pool, 1 worker (warm start on)   — the baseline
* local process pool, 2 workers (warm start on)  — speed-up over the baseline
* dask LocalCluster, 2 workers (warm start on)
* local process pool, 2 workers, warm start off  — IPOPT iterations without neighbours

and prints wall time, trajectories per second, speed-up and mean IPOPT iterations with
and without the neighbour warm start, plus the worker CPU seconds per point and the
share of a core each worker really got while solving (CPU time / wall time inside the
task: 1.0 on idle cores); the numbers also go to
``benchmarks/results/bench_precompute.json``. Wall times include starting the worker
processes (and the dask cluster), as a user would see them. The machine's load average
is printed too: on shared cores the speed-up says as much about the neighbours as
about the code.

    python benchmarks/bench_precompute.py                 # 11×11, nominal
    python benchmarks/bench_precompute.py --grid tensor:5 # quick
    python benchmarks/bench_precompute.py --solver exchange --grid tensor:3
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def run_case(label: str, spec, solver, grid: str, workers: int, backend: str, warm: bool, tmp: Path) -> dict:
    from offline.precompute import PrecomputeSettings, run_precompute

    db = tmp / f"{label}.sqlite"
    settings = PrecomputeSettings(name="bench", db=str(db), grid=grid, workers=workers, backend=backend, warm_start=warm, batch_size=32)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    rep = run_precompute(spec, solver, settings, progress=False)
    wall = time.perf_counter() - t0
    its = rep.iterations_warm + rep.iterations_cold
    return {
        "case": label,
        "backend": backend,
        "workers": workers,
        "warm_start": warm,
        "points": rep.done + rep.failed,
        "done": rep.done,
        "failed": rep.failed,
        "wall_s": wall,
        "traj_per_s": (rep.done + rep.failed) / wall,
        "mean_iterations": float(np.mean(its)) if its else float("nan"),
        "mean_iterations_warm_started": float(np.mean(rep.iterations_warm)) if rep.iterations_warm else float("nan"),
        "warm_started": rep.warm_started,
        "solver_time_s": rep.solve_time_s,
        "worker_cpu_s": rep.worker_cpu_s,
        "worker_wall_s": rep.worker_wall_s,
        # fraction of a core a worker got while solving: 1.0 on idle cores, less when time-sliced
        "cpu_share": rep.worker_cpu_s / rep.worker_wall_s if rep.worker_wall_s > 0 else float("nan"),
        "load_avg_start": load0,
        "load_avg_end": os.getloadavg()[0],
    }


def _code_state() -> str:
    """The commit measured, marked dirty when tracked files differ from it."""
    import subprocess

    try:
        root = Path(__file__).resolve().parent.parent
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True).stdout.strip()
        return head + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", default="tensor:11")
    ap.add_argument("--solver", default="nominal", choices=["nominal", "mcp", "exchange"])
    ap.add_argument("--nodes", type=int, default=20)
    ap.add_argument("--cases", default="local1,local2,dask2,cold2", help="Comma-separated subset of local1, local2, dask2, cold2.")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results") / "bench_precompute.json")
    args = ap.parse_args(argv)

    from offline.solvers import make_solver
    from offline.systems import get_system

    spec = get_system("toy2d").spec("single", nodes=args.nodes)
    solver = make_solver(args.solver)
    cases = {
        "local1": ("local", 1, True),
        "local2": ("local", 2, True),
        "dask2": ("dask", 2, True),
        "cold2": ("local", 2, False),
    }
    chosen = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = set(chosen) - set(cases)
    if unknown:
        ap.error(f"--cases: unknown {sorted(unknown)}; choose from {', '.join(cases)}")
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for c in chosen:
            backend, workers, warm = cases[c]
            print(f"running {c} ({backend}, {workers} worker(s), warm start {'on' if warm else 'off'}) …", flush=True)
            results.append(run_case(c, spec, solver, args.grid, workers, backend, warm, Path(tmp)))
    base = next((r for r in results if r["case"] == "local1"), None)
    for r in results:
        r["speedup_vs_local1"] = base["wall_s"] / r["wall_s"] if base else float("nan")

    code = _code_state()
    print(f"\ntoy2d {args.grid}, solver {args.solver}, N = {args.nodes} nodes, {os.cpu_count()} CPUs, code {code}")
    head = f"{'case':8} {'backend':7} {'wk':>2} {'warm':>4} {'points':>6} {'failed':>6} {'wall s':>8} {'traj/s':>7} {'speed-up':>8} {'mean it':>7} {'cpu/pt':>6} {'share':>5} {'load':>9}"
    print(head)
    print("-" * len(head))
    for r in results:
        print(
            f"{r['case']:8} {r['backend']:7} {r['workers']:>2} {'on' if r['warm_start'] else 'off':>4} {r['points']:>6} {r['failed']:>6} "
            f"{r['wall_s']:>8.1f} {r['traj_per_s']:>7.2f} {r['speedup_vs_local1']:>8.2f} {r['mean_iterations']:>7.1f} "
            f"{r['worker_cpu_s'] / max(r['points'], 1):>6.2f} {r['cpu_share']:>5.2f} "
            f"{r['load_avg_start']:>4.1f}→{r['load_avg_end']:<4.1f}"
        )
    warm = [r for r in results if r["warm_start"]]
    cold = [r for r in results if not r["warm_start"]]
    summary = {}
    if warm and cold:
        w = float(np.mean([r["mean_iterations_warm_started"] for r in warm]))
        c = cold[0]["mean_iterations"]
        summary = {"mean_iterations_warm_started": w, "mean_iterations_cold": c, "iteration_saving": 1 - w / c}
        print(f"\nmean IPOPT iterations: {w:.1f} warm started from the nearest solved neighbour vs {c:.1f} cold ({100 * (1 - w / c):.0f}% fewer)")
    out = {"code": code, "grid": args.grid, "solver": args.solver, "nodes": args.nodes, "cpus": os.cpu_count(), "results": results, **summary}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
