"""Library RHC on biped3 S1–S4 (or kr5 S1–S3) over HTTP, beside nominal RHC and saturated LQR.

Serves the library with the real server (a subprocess on a free loopback port) and runs
each scenario with ``library-rhc`` (and the controllers of ``--controllers``) through the
harness, as ``rtlib simulate --scenario biped3-sN --controller library-rhc --server URL
--library NAME --no-match`` does: the scenarios keep their own problems, worst-case
signals and controllers; the library was solved for their online robust RHC problem.

Per run: success (did not fall; S1 also ends upright), cost J, the replan wall times
(the controller calls at replan instants: one HTTP query each for library RHC) p50 / p99,
and the in-domain fraction of the library's queries; for kr5 scenarios (run on the kr5 plant
by :func:`clients.sim.kr5_runs.run_kr5`) the end-effector SSE, RMS and largest error too.
Writes JSON.

    python benchmarks/bench_library_rhc.py --db build/biped3.sqlite --library biped3-robust
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def replan_times(rec) -> np.ndarray:
    """Wall times of the controller calls at the replan instants (every replan period)."""
    every = max(1, int(round(rec.scenario["replan_period"] / rec.scenario["control_period"])))
    return np.asarray(rec.step_time_s, float)[::every]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--db", required=True)
    ap.add_argument("--library", required=True)
    ap.add_argument("--scenarios", default="biped3-s1,biped3-s2,biped3-s3,biped3-s4")
    ap.add_argument("--controllers", default="library-rhc,nominal-rhc,lqr")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "library_rhc"))
    ap.add_argument("--worst-case-dir", default=str(ROOT / "build" / "worst_case"))
    ap.add_argument("--serve-uncertified", action="store_true")
    ap.add_argument("--wall-budget", type=float, default=None, help="Seconds of wall time per run (online solvers).")
    a = ap.parse_args(argv)

    from clients.client import LibraryClient
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from clients.sim.kr5_runs import run_kr5
    from clients.sim.runner import build_controller, simulate
    from clients.sim.serverproc import ServerProcess

    out = Path(a.out)
    (out / "worst_case").mkdir(parents=True, exist_ok=True)
    for f in Path(a.worst_case_dir).glob("*.json"):
        shutil.copy(f, out / "worst_case" / f.name)
    rows = []
    settings = {"reload_interval_s": 0, "serve_uncertified": a.serve_uncertified}
    with ServerProcess(a.db, log=out / "server.log", settings=settings) as srv, LibraryClient(srv.url) as client:
        info = client.library(a.library)
        print(f"library {a.library!r}: {info.n_trajectories} served trajectories, server {srv.url}", flush=True)
        for name in a.scenarios.split(","):
            sc = get_scenario(name)
            ctx = Context(client=client, library=a.library, worst_case_dir=out / "worst_case")
            for ctrl in a.controllers.split(","):
                t0 = time.perf_counter()
                kw = {} if a.wall_budget is None else {"wall_budget_s": a.wall_budget}
                if sc.system == "kr5":  # the tracking metrics (SSE) on the kr5 plant
                    rec = run_kr5(sc, build_controller(ctrl, sc, ctx), ctx)
                else:
                    rec = simulate(sc, build_controller(ctrl, sc, ctx), ctx, **kw)
                rec.save(out / name / f"{ctrl}.json")
                rt = replan_times(rec) * 1e3
                st = rec.controller_stats
                q = st.get("replans", 0)
                row = {"scenario": name, "controller": ctrl, "success": bool(rec.metrics["success"]),
                       "reason": rec.metrics["reason"], "cost": rec.metrics.get("cost", float("nan")),
                       "max_dev": rec.metrics.get("max_deviation", float("nan")), "t_end": float(rec.t[-1]),
                       **{k: rec.metrics[k] for k in ("sse", "rms_error", "max_error") if k in rec.metrics},
                       "replan_p50_ms": float(np.percentile(rt, 50)), "replan_p99_ms": float(np.percentile(rt, 99)),
                       "replans": q, "out_of_domain": st.get("out_of_domain", 0), "statuses": st.get("statuses", {}),
                       "in_domain": (1 - st.get("out_of_domain", 0) / q) if q and ctrl.startswith("library") else None,
                       "wall_s": time.perf_counter() - t0}
                rows.append(row)
                ind = "" if row["in_domain"] is None else f" in-domain {row['in_domain']:.3f}"
                if "sse" in row:
                    ind += f" SSE={row['sse']:.4g} m² RMS={row['rms_error']:.3g} m max={row['max_error']:.3g} m"
                print(f"{name} {ctrl}: success={row['success']} J={row['cost']:.4g} max|x|={row['max_dev']:.3f} "
                      f"t_end={row['t_end']:.2f} replan p50/p99 {row['replan_p50_ms']:.2f}/{row['replan_p99_ms']:.2f} ms"
                      f"{ind} {row['reason']}", flush=True)
    print(f"\n{'scenario':10} {'controller':16} {'ok':>3} {'J':>9} {'max|x|':>7} {'p50 ms':>8} {'p99 ms':>8} {'in-domain':>9}  note")
    for r in rows:
        ind = "-" if r["in_domain"] is None else f"{r['in_domain']:.3f}"
        print(f"{r['scenario']:10} {r['controller']:16} {'yes' if r['success'] else 'no':>3} {r['cost']:9.4g} "
              f"{r['max_dev']:7.3f} {r['replan_p50_ms']:8.2f} {r['replan_p99_ms']:8.2f} {ind:>9}  {r['reason']}")
    (out / "summary.json").write_text(json.dumps({"library": a.library, "db": a.db, "rows": rows}, indent=1, default=float))
    print(f"wrote {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
