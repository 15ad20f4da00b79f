"""BLAS threads per solver process when several solvers share the cores.

A library build runs one solver per core. IPOPT's MUMPS calls CasADi's OpenBLAS, which by
default starts one thread per core; rtlib's entry points that start solver processes ask
for one thread unless ``OPENBLAS_NUM_THREADS`` is set. This benchmark starts ``--workers`` copies of
``bench_robots.py`` at once, for each thread count in ``--threads``, and prints the median
per-solve times over all copies and the ratio to the first thread count:

    .venv/bin/python benchmarks/bench_blas_threads.py                       # biped3 MCP, 2 workers, 1 vs 2 threads
    .venv/bin/python benchmarks/bench_blas_threads.py --workers 1           # one solver alone
    .venv/bin/python benchmarks/bench_blas_threads.py --case kr5:single:nominal --problem '{"nodes": 11, "intervals": 3}'

``wall`` is a whole solve as a library build sees it (MCP: cold nominal guess, gain
check, IPOPT, saddle check, re-simulation); ``ipopt`` is IPOPT alone; ``cpu`` counts
every thread of the process, so cpu > wall means BLAS threads were running.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def run_setting(threads: int, workers: int, case: str, problem: str, repeats: int, tmp: Path) -> dict:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": str(threads)}
    procs, outs = [], []
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    for k in range(workers):
        out = tmp / f"t{threads}_w{k}.json"
        cmd = [sys.executable, str(HERE / "bench_robots.py"), "--cases", case, "--repeats", str(repeats),
               "--problem", problem, "--json", str(out)]
        procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
        outs.append(out)
    for p in procs:
        _, err = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"bench_robots.py failed with OPENBLAS_NUM_THREADS={threads}:\n{err[-2000:]}")
    elapsed = time.perf_counter() - t0
    runs = [r for out in outs for case_row in json.loads(out.read_text()) for r in case_row["runs"]]
    med = lambda k: float(np.median([r[k] for r in runs]))  # noqa: E731
    return {"threads": threads, "workers": workers, "solves": len(runs), "median_wall_s": med("wall_s"),
            "median_ipopt_s": med("ipopt_s"), "median_cpu_s": med("cpu_s"), "median_iterations": med("iterations"),
            "statuses": sorted({r["status"] for r in runs}), "elapsed_s": elapsed, "load_avg_start": load0}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", default="biped3:single:mcp")
    ap.add_argument("--problem", default='{"nodes": 7, "intervals": 10, "theta_pieces": 5}')
    ap.add_argument("--workers", type=int, default=2, help="solver processes started at once")
    ap.add_argument("--threads", default="1,2", help="OpenBLAS thread counts to compare; the first is the reference")
    ap.add_argument("--repeats", type=int, default=5, help="solves per process")
    ap.add_argument("--json", type=Path, default=HERE / "results" / "bench_blas_threads.json")
    args = ap.parse_args(argv)
    counts = [int(t) for t in args.threads.split(",")]
    with tempfile.TemporaryDirectory() as d:
        rows = [run_setting(t, args.workers, args.case, args.problem, args.repeats, Path(d)) for t in counts]
    ref = rows[0]
    print(f"{args.case}, {args.workers} solver processes at once, {args.repeats} solves each, {os.cpu_count()} cores")
    print(f"{'threads':>7} {'solves':>6} {'wall':>7} {'ipopt':>7} {'cpu':>7} {'iter':>5} {'wall/ref':>8} {'ipopt/ref':>9} statuses")
    for r in rows:
        print(f"{r['threads']:>7} {r['solves']:>6} {r['median_wall_s']:>7.3f} {r['median_ipopt_s']:>7.3f} {r['median_cpu_s']:>7.3f} "
              f"{r['median_iterations']:>5.0f} {r['median_wall_s'] / ref['median_wall_s']:>8.2f} "
              f"{r['median_ipopt_s'] / ref['median_ipopt_s']:>9.2f} {','.join(r['statuses'])}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"case": args.case, "problem": json.loads(args.problem), "rows": rows}, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
