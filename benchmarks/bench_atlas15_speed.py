"""atlas15 nominal contact solve: where the time goes, and what warm starts and
coarse-to-fine save (one process, cases side by side).

Problem: the strategy sweep's (``contact`` variant, stance support on; ``--horizon``,
``--nodes``, ``--intervals``), started from the stand after a forward impulse ``--push``
(N·s) on the torso (:func:`clients.sim.atlas_strategies.impulse_state`). Cases:

* ``cold``: build, then solve from the default guess (x ≡ x0);
* ``warm``: the same built solver from the solution at the neighbouring push ``--from``;
* ``c2f``: coarse-to-fine, ``--coarse-nodes`` per interval first (its own build);
* ``lbfgs``: IPOPT's limited-memory Hessian instead of the exact one (its own build).

Per case: build and solve times (wall, and the process's CPU time, the better measure on
a shared machine), iterations, and IPOPT's split into function evaluations
(objective, constraints, their derivatives, the Hessian of the Lagrangian) and the rest
(linear algebra and IPOPT itself), the NLP's size and the peak resident memory.

    RTLIB_CACHE_DIR=off PYTHONPATH=. .venv/bin/python benchmarks/bench_atlas15_speed.py --cases cold warm c2f lbfgs

(the build cache off, so that build times are builds, not loads).

Writes benchmarks/results/atlas15_speed.json.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np

from clients.sim.atlas_strategies import impulse_state
from offline.solvers import make_solver
from offline.systems import atlas15

FUNS = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")


def profile(solver, total: float) -> dict:
    """IPOPT's function-evaluation wall times (CasADi's stats) and the rest of ``total``."""
    st = solver.stats()
    out = {k: float(st.get(f"t_wall_{k}", 0.0)) for k in FUNS}
    out["total"] = total
    out["functions"] = sum(out[k] for k in FUNS)
    out["rest"] = out["total"] - out["functions"]
    out["calls_hess_l"] = int(st.get("n_call_nlp_hess_l", 0))
    return out


def case(name: str, pr, args, plain: tuple, warm=None) -> dict:
    """One case; ``plain`` = (built exact-Hessian solver, its build time), shared by cold and warm."""
    opts = {"certify": False, "max_iter": args.max_iter}
    if name == "c2f":
        opts["coarse_nodes"] = args.coarse_nodes
    if name == "lbfgs":
        opts["ipopt"] = {"hessian_approximation": "limited-memory"}
    if name in ("cold", "warm"):
        built, build_s, build_cpu = plain
    else:
        t0, c0 = time.perf_counter(), time.process_time()
        built = make_solver("nominal", **opts).build(pr)
        build_s, build_cpu = time.perf_counter() - t0, time.process_time() - c0
    x0 = impulse_state(args.push)
    t1, c1 = time.perf_counter(), time.process_time()
    sol = built.solve(x0, warm_start=warm if name == "warm" else None)
    wall, cpu = time.perf_counter() - t1, time.process_time() - c1
    inner = built.fine if name == "c2f" else built
    row = {"case": name, "build_s": build_s, "build_cpu_s": build_cpu, "ipopt_s": sol.solve_time_s, "wall_s": wall,
           "cpu_s": cpu,
           "iterations": sol.iterations, "status": sol.status, "cost": sol.cost,
           "profile": profile(inner.solver, sol.solve_time_s), "size": {"variables": int(inner.x.size), "constraints": len(inner.lbg)},
           "peak_rss_GB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6}
    if name == "c2f":
        row["coarse"] = sol.extras.get("coarse")
    return row, sol


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["cold", "warm", "c2f", "lbfgs"])
    ap.add_argument("--horizon", type=float, default=0.5)
    ap.add_argument("--nodes", type=int, default=6)
    ap.add_argument("--intervals", type=int, default=5)
    ap.add_argument("--push", type=float, default=40.0)
    ap.add_argument("--from", dest="from_push", type=float, default=25.0)
    ap.add_argument("--coarse-nodes", type=int, default=4)
    ap.add_argument("--max-iter", type=int, default=400)
    args = ap.parse_args()
    pr = atlas15.SYSTEM.problem("contact", horizon=args.horizon, nodes=args.nodes, intervals=args.intervals)
    rows, warm = [], None
    t0, c0 = time.perf_counter(), time.process_time()
    built = make_solver("nominal", certify=False, max_iter=args.max_iter).build(pr)
    plain = (built, time.perf_counter() - t0, time.process_time() - c0)
    if "warm" in args.cases:
        warm = built.solve(impulse_state(args.from_push))
    print(f"{'case':>6} {'build s':>8} {'cpu s':>6} {'ipopt s':>8} {'cpu s':>6} {'it':>4} {'status':>8} {'fun s':>7} {'hess s':>7} {'rest s':>7} "
          f"{'vars':>6} {'cons':>6} {'RSS GB':>6}")
    for name in args.cases:
        r, _ = case(name, pr, args, plain, warm)
        rows.append(r)
        p = r["profile"]
        print(f"{name:>6} {r['build_s']:8.1f} {r['build_cpu_s']:6.1f} {r['ipopt_s']:8.1f} {r['cpu_s']:6.1f} {r['iterations']:4d} {r['status']:>8} "
              f"{p['functions']:7.1f} {p['nlp_hess_l']:7.1f} {p['rest']:7.1f} {r['size']['variables']:6d} "
              f"{r['size']['constraints']:6d} {r['peak_rss_GB']:6.2f}", flush=True)
    out = Path(__file__).resolve().parent / "results" / "atlas15_speed.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1, default=float))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
