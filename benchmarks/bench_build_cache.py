"""The build cache (offline.buildcache) seen from a fresh ``rtlib solve`` process.

For each solver, fresh subprocesses run

    python -m clients.cli.app solve --system toy2d -p nodes=50 --solver S --x0 1,1

with the cache off (``RTLIB_CACHE_DIR=off``), cold (an empty cache directory) and warm
(the directory the cold run filled), side by side in one run. It prints the solve time
the command reports, the wall time of the whole command, the cache's size and the
ratios to the uncached run, and writes JSON:

    .venv/bin/python benchmarks/bench_build_cache.py                     # nominal, mcp, exchange
    .venv/bin/python benchmarks/bench_build_cache.py --solvers mcp --repeats 3 --nodes 30

Settings are run in the order off, cold, warm, once per repeat (a new empty directory for
every cold run), so a change in the machine's load affects all three alike.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def run_once(solver: str, nodes: int, cache: str, extra: list[str]) -> dict:
    env = {**os.environ, "RTLIB_CACHE_DIR": cache, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "clients.cli.app", "solve", "--system", "toy2d", "-p", f"nodes={nodes}",
           "--solver", solver, "--x0", "1,1", *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    line = proc.stdout.strip().splitlines()[0]
    m = re.search(r"status=(\S+) cost=(\S+) .*iterations=(\d+) time=([\d.]+)s", line)
    if m is None:
        raise SystemExit(f"unexpected output: {line}")
    return {"status": m[1], "cost": float(m[2]), "iterations": int(m[3]), "solve_s": float(m[4]), "wall_s": wall,
            "summary": line}


def cache_size(path: Path) -> float:
    return sum(f.stat().st_size for f in path.glob("*.casadi")) / 1e6


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--solvers", default="nominal,mcp,exchange")
    ap.add_argument("--nodes", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--option", "-o", action="append", default=[], help="Solver option KEY=VALUE for every run.")
    ap.add_argument("--json", type=Path, default=HERE / "results" / "bench_build_cache.json")
    args = ap.parse_args(argv)
    extra = [a for o in args.option for a in ("-o", o)]
    rows = []
    for solver in args.solvers.split(","):
        runs: dict[str, list[dict]] = {"off": [], "cold": [], "warm": []}
        size = 0.0
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory(prefix="rtlib-bench-cache-") as tmp:
                runs["off"].append(run_once(solver, args.nodes, "off", extra))
                runs["cold"].append(run_once(solver, args.nodes, tmp, extra))
                size = cache_size(Path(tmp))
                runs["warm"].append(run_once(solver, args.nodes, tmp, extra))
        med = {s: {k: float(np.median([r[k] for r in rs])) for k in ("solve_s", "wall_s")} for s, rs in runs.items()}
        same = all(r["cost"] == runs["off"][0]["cost"] and r["iterations"] == runs["off"][0]["iterations"]
                   for rs in runs.values() for r in rs)
        rows.append({"solver": solver, "nodes": args.nodes, "repeats": args.repeats, "cache_mb": size,
                     "median": med, "same_cost_and_iterations": same, "runs": runs,
                     "load_avg": os.getloadavg()[0]})
    print(f"toy2d nodes={args.nodes}, median of {args.repeats}; solve = the time the command reports, "
          "wall = the whole command")
    head = f"{'solver':<9} {'setting':<5} {'solve s':>8} {'wall s':>8} {'solve/off':>9} {'wall/off':>9}  same  cache MB"
    print(head)
    print("-" * len(head))
    for row in rows:
        off = row["median"]["off"]
        for s in ("off", "cold", "warm"):
            m = row["median"][s]
            print(f"{row['solver']:<9} {s:<5} {m['solve_s']:8.3f} {m['wall_s']:8.2f} {m['solve_s'] / off['solve_s']:9.2f} "
                  f"{m['wall_s'] / off['wall_s']:9.2f}  {'yes' if row['same_cost_and_iterations'] else 'NO':<4}  "
                  f"{row['cache_mb'] if s != 'off' else 0:8.1f}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "rows": rows}, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
