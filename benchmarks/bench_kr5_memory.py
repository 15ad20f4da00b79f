"""Memory and build time of the kr5 MCP game's NLPs, expanded SX against MX over per-node
SX pieces (``MCPSolver(..., graph=...)``; the default chooses by size), with 0, 1, 2, … θ(t) signal scenarios.

Each graph runs in a fresh subprocess under an address-space cap (``--mem-gb``, as
``ulimit -v``), niced, one after the other. A thread samples the process's VmRSS every
0.2 s; after each build (and after the optional solve) the script records the build time
and the peak RSS so far. ``--solve`` also runs one solve of the 0-signal game (no
certificate) from the benchmark state, so the two graphs' solutions can be compared.
Prints a table and writes JSON::

    .venv/bin/python benchmarks/bench_kr5_memory.py --graphs mx,sx --signals 0,1,2 --solve
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from bench_targets import KR5_OPTIONS, KR5_PROBLEM, KR5_X0  # noqa: E402


def _rss_gb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1e6
    return float("nan")


class Sampler(threading.Thread):
    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.peak = 0.0

    def run(self) -> None:
        while True:
            self.peak = max(self.peak, _rss_gb())
            time.sleep(0.2)


def worker(graph: str, signals: list[int], solve: bool) -> dict:
    import numpy as np

    from offline.solvers.mcp.solver import MCPSolver
    from offline.solvers import make_solver
    from offline.systems import kr5

    sampler = Sampler()
    sampler.start()
    problem = kr5.SYSTEM.problem("single", **KR5_PROBLEM)
    spec = make_solver("mcp", certify=True, **KR5_OPTIONS)
    rows = []
    x0 = np.array([float(v) for v in KR5_X0.split(",")])
    for k in signals:
        t0 = time.perf_counter()
        solver = MCPSolver(spec, problem, signals=k, graph=graph)
        row = {"signals": k, "graph": solver.graph, "build_s": time.perf_counter() - t0, "rss_gb": _rss_gb(),
               "peak_gb": sampler.peak, "nx": solver.x.size, "ng": int(solver.lbg.size)}
        if solve and k == 0:
            t0 = time.perf_counter()
            sol = solver.solve_once(x0, with_certificate=False)
            st = solver.solver.stats()
            row.update({"solve_s": time.perf_counter() - t0, "ipopt_s": sol.solve_time_s, "status": sol.status,
                        "cost": sol.cost, "iterations": sol.iterations, "u": sol.u.tolist(),
                        "hess_s": st.get("t_wall_nlp_hess_l"), "jac_s": st.get("t_wall_nlp_jac_g"),
                        "peak_gb": sampler.peak, "rss_gb": _rss_gb()})
        rows.append(row)
        del solver
    return {"rows": rows, "peak_gb": sampler.peak, "maxrss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--graphs", default="mx,sx")
    ap.add_argument("--signals", default="0,1,2")
    ap.add_argument("--solve", action="store_true")
    ap.add_argument("--mem-gb", type=float, default=9.0)
    ap.add_argument("--json", type=Path, default=HERE / "results" / "bench_kr5_memory.json")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    signals = [int(s) for s in args.signals.split(",")]
    if args.worker:
        print(json.dumps(worker(args.worker, signals, args.solve), default=float))
        return
    out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_avg_start": os.getloadavg()[0],
           "problem": KR5_PROBLEM, "options": KR5_OPTIONS, "mem_gb": args.mem_gb, "graphs": {}}
    env = {**os.environ, "RTLIB_CACHE_DIR": "off", "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cap = int(args.mem_gb * 1e9)
    for graph in args.graphs.split(","):
        cmd = ["nice", "-n", "5", sys.executable, str(Path(__file__).resolve()), "--worker", graph,
               "--signals", args.signals] + (["--solve"] if args.solve else [])
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True,
                              preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (cap, cap)))
        if proc.returncode:
            res = {"failed": True, "returncode": proc.returncode, "stderr": proc.stderr[-2000:]}
        else:
            res = json.loads(proc.stdout.strip().splitlines()[-1])
        res["process_s"] = time.perf_counter() - t0
        out["graphs"][graph] = res
        print(f"{graph}: {json.dumps(res, default=float)[:3000]}", flush=True)
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1, default=float))
    print(f"\n{out['date']}, cap {args.mem_gb:g} GB, shared machine")
    print(f"{'graph':5s} {'signals':>7s} {'build s':>8s} {'RSS GB':>7s} {'peak GB':>8s} {'solve s':>8s} {'iters':>5s} cost")
    for graph, res in out["graphs"].items():
        if res.get("failed"):
            print(f"{graph:5s} failed: {(res['stderr'].strip().splitlines() or [''])[-1][:100]}")
            continue
        for r in res["rows"]:
            print(f"{graph:5s} {r['signals']:7d} {r['build_s']:8.1f} {r['rss_gb']:7.2f} {r['peak_gb']:8.2f} "
                  f"{r.get('solve_s', float('nan')):8.1f} {r.get('iterations', ''):>5} {r.get('cost', '')}")
    g = out["graphs"]
    if all(k in g and not g[k].get("failed") and "u" in g[k]["rows"][0] for k in ("mx", "sx")):
        import numpy as np

        du = np.abs(np.array(g["mx"]["rows"][0]["u"]) - np.array(g["sx"]["rows"][0]["u"])).max()
        dc = abs(g["mx"]["rows"][0]["cost"] - g["sx"]["rows"][0]["cost"])
        out["mx_vs_sx"] = {"max_abs_du": float(du), "abs_dcost": dc}
        print(f"mx against sx, 0 signals: max |Δu| {du:.2g}, |Δcost| {dc:.2g}")
    args.json.write_text(json.dumps(out, indent=1, default=float))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
