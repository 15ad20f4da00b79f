"""Where one kr5 certificate's time goes: the best response against the MCP control of the
kr5 benchmark state (``bench_targets.KR5_*``, 0 signals, no rounds), start by start, with
IPOPT's timing statistics (function evaluations against the rest) and a cProfile of the
whole certificate.

``--mcp`` profiles the MCP solve before it instead (by cumulative time) and stops.
``--graph`` is the certificate's graph (``BestResponse(graph=...)``: 'auto' gives 'pieces'
on kr5, 'mx' is the graph before it). Prints a table and writes JSON::

    .venv/bin/python benchmarks/profile_kr5_certificate.py --graph auto
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import resource
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_targets import KR5_OPTIONS, KR5_PROBLEM, KR5_X0  # noqa: E402

#: IPOPT's function-evaluation timers (CasADi's ``stats()``), wall seconds.
EVALS = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")


class Recorder:
    """Wraps a built best-response NLP solver: calls it and keeps its stats per call."""

    def __init__(self, solver) -> None:
        self.solver, self.calls = solver, []

    def __call__(self, **kw):
        t0, c0 = time.perf_counter(), time.process_time()
        res = self.solver(**kw)
        st = self.solver.stats()
        self.calls.append({"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                           "iterations": int(st.get("iter_count", 0)), "status": st.get("return_status"),
                           **{k: st.get(f"t_wall_{k}") for k in EVALS},
                           **{f"n_{k}": st.get(f"n_call_{k}") for k in EVALS}})
        return res

    def stats(self):
        return self.solver.stats()


def _row(kind: str, c: dict, tail: str) -> None:
    ev = sum(c[k] or 0.0 for k in EVALS)
    hess, jac = c["nlp_hess_l"] or 0.0, c["nlp_jac_g"] or 0.0
    print(f"{kind:8s} {int(c['iterations']):5d} {c['wall_s']:7.1f} {c['cpu_s']:7.1f} {hess:7.1f} {jac:7.1f} "
          f"{ev - hess - jac:7.1f} {c['wall_s'] - ev:6.1f} {int(c['n_nlp_hess_l'] or 0):6d} {tail}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--graph", default="auto", help="the certificate's graph: auto, pieces, mx, sx")
    ap.add_argument("--jit", action="store_true", help="compile the certificate's piece functions (gcc -O0; in the build time)")
    ap.add_argument("--top", type=int, default=15, help="cProfile rows (by own time)")
    ap.add_argument("--mcp", action="store_true",
                    help="profile the MCP solve instead (one solve_once of the built solver, by cumulative time) and stop")
    ap.add_argument("--json", type=Path, default=HERE / "results" / "profile_kr5_certificate.json")
    args = ap.parse_args(argv)

    import numpy as np

    from offline.certify import BestResponse
    from offline.solution import relative_gap
    from offline.solvers import make_solver
    from offline.systems import kr5

    problem = kr5.SYSTEM.problem("single", **KR5_PROBLEM)
    spec = make_solver("mcp", certify=False, **{**KR5_OPTIONS, "theta_rounds": 0})
    x0 = np.array([float(v) for v in KR5_X0.split(",")])
    t0 = time.perf_counter()
    solver = spec.build(problem)
    mcp_build_s = time.perf_counter() - t0
    if args.mcp:
        prof = cProfile.Profile()
        t0, c0 = time.perf_counter(), time.process_time()
        prof.enable()
        sol = solver.solve(x0)
        prof.disable()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load {os.getloadavg()[0]:.1f}; MCP graph "
              f"{solver.graph}: build {mcp_build_s:.1f} s, solve {wall:.1f} s wall, {cpu:.1f} s CPU, IPOPT "
              f"{sol.solve_time_s:.1f} s, {sol.status}, cost {sol.cost:.8g}")
        pstats.Stats(prof).sort_stats("cumulative").print_stats(args.top)
        return
    t0 = time.perf_counter()
    sol = solver.solve(x0)
    mcp_s = time.perf_counter() - t0
    if not sol.success:
        raise SystemExit(f"the MCP solve failed: {sol.status} {sol.message}")
    settings = {**make_solver("mcp", certify=True, **KR5_OPTIONS).certificate(), "graph": args.graph, "jit": args.jit}
    t0 = time.perf_counter()
    br = BestResponse(problem, **settings)
    build_s = time.perf_counter() - t0
    for built in br._solvers:
        built["solver"] = Recorder(built["solver"])
    prof = cProfile.Profile()
    t0, c0 = time.perf_counter(), time.process_time()
    prof.enable()
    best = br.solve(x0, sol.t, sol.u)
    prof.disable()
    cert_s, cert_cpu = time.perf_counter() - t0, time.process_time() - c0
    calls = [c for built in br._solvers for c in built["solver"].calls]
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(args.top)
    pieces = {}
    for a, (piece, _) in br._piece_cache.items():
        pieces[a] = {k: int(getattr(piece, k).n_instructions()) for k in ("fn", "jac", "hess")}
        pieces[a].update(nz=piece.nz, ny=piece.ny)
    out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_avg_start": os.getloadavg()[0],
           "graph": br.graph, "jit": br.jit, "mcp_solve_s": mcp_s, "mcp_cost": sol.cost, "build_s": build_s,
           "certificate_s": cert_s, "certificate_cpu_s": cert_cpu, "worst_case": best.cost, "gap": relative_gap(best.cost, sol.cost),
           "start_kinds": best.start_kinds, "per_start": best.per_start, "starts": calls,
           "piece_instructions": pieces, "intervals": br.grid.intervals,
           "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, "cprofile": buf.getvalue()}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1, default=float))

    print(f"{out['date']}, load {out['load_avg_start']:.1f}; graph {br.graph}{' compiled' if br.jit else ''}; MCP solve {mcp_s:.1f} s "
          f"(cost {sol.cost:.8g}); certificate build {build_s:.1f} s, solve {cert_s:.1f} s wall, {cert_cpu:.1f} s CPU, "
          f"worst case {best.cost:.8g}")
    # wall seconds; "other f": f, g, ∇f; "rest": IPOPT's own work (linear algebra, line search)
    print(f"{'start':8s} {'iters':>5s} {'wall s':>7s} {'CPU s':>7s} {'hess s':>7s} {'jac_g s':>7s} {'other f':>7s} "
          f"{'rest':>6s} {'n hess':>6s} worst")
    tot = {k: 0.0 for k in ("iterations", "wall_s", "cpu_s", *EVALS, *[f"n_{k}" for k in EVALS])}
    for kind, c, v in zip(best.start_kinds, calls, best.per_start):  # one IPOPT call per start
        tot = {k: tot[k] + (c[k] or 0) for k in tot}
        _row(kind, c, f"{v:.8g}")
    _row("all", tot, "")
    print(f"piece SX instructions (per node): {pieces}; {br.grid.intervals} pieces per evaluation")
    print(buf.getvalue())
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
