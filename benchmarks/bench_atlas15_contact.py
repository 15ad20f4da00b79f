"""atlas15 nominal solves with ground contacts: build and solve times, contact conditions
and the open-loop re-simulation defect per mesh.

Start: the stand pose with a forward stance-ankle velocity (``--dq``, rad/s) projected so
that the swing foot stays put. One line per case ``horizon:nodes:intervals:stance``:

    .venv/bin/python benchmarks/bench_atlas15_contact.py                       # the docs/atlas.md cases
    .venv/bin/python benchmarks/bench_atlas15_contact.py --cases 0.05:4:2:1 0.1:6:2:0

Writes benchmarks/results/atlas15_contact.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from offline.solvers import make_solver
from offline.systems import atlas15

DEFAULT_CASES = ["0.05:4:2:1", "0.1:6:1:0", "0.1:6:2:0", "0.1:6:2:1", "0.1:10:1:0", "0.3:6:5:0"]


def start(contact, dq: float) -> np.ndarray:
    x0 = atlas15.stand_state()
    x0[15 + atlas15.JOINTS.index("r_leg_aky")] = dq
    J = np.asarray(contact.numeric.jac(x0[:15]))
    x0[15:] -= np.linalg.pinv(J) @ (J @ x0[15:])
    return x0


def run(case: str, dq: float) -> dict:
    horizon, nodes, intervals, stance = case.split(":")
    t0 = time.perf_counter()
    pr = atlas15.SYSTEM.problem("contact", horizon=float(horizon), nodes=int(nodes), intervals=int(intervals),
                                options={**atlas15.DEFAULT_OPTIONS, "stance_support": float(stance)})
    t1 = time.perf_counter()
    built = make_solver("nominal", certify=False, max_iter=500).build(pr)
    t2 = time.perf_counter()
    c = pr.extras["contact"]
    sol = built.solve(start(c, dq))
    out = {"case": case, "problem_s": t1 - t0, "build_s": t2 - t1, "ipopt_s": sol.solve_time_s,
           "iterations": sol.iterations, "status": sol.status, "defect": sol.defect}
    if sol.status == "optimal":
        lam = sol.extras["raw"]["LAM"].T
        out.update(c.conditions(sol.x[0], lam))
        out["swing_load_min_N"] = float((c.force_scale * lam[:, 0::3].sum(axis=1)).min())
        if c.stance is not None:
            acc = np.array([c.numeric(x, u, w, th, t, lk)[15:]
                            for x, u, w, th, t, lk in zip(sol.x[0], sol.u, sol.w, sol.theta, sol.t, lam)])
            out["stance_margin_N"] = c.stance_conditions(sol.x[0], acc, lam, sol.theta)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=DEFAULT_CASES)
    ap.add_argument("--dq", type=float, default=0.2)
    args = ap.parse_args()
    rows = []
    print(f"{'case':>12} {'build s':>8} {'ipopt s':>8} {'it':>4} {'status':>8} {'defect':>9} {'min gap':>9} "
          f"{'max φλ':>9} {'swing N':>8} {'stance N':>8}")
    for case in args.cases:
        r = run(case, args.dq)
        rows.append(r)
        print(f"{case:>12} {r['build_s']:8.1f} {r['ipopt_s']:8.1f} {r['iterations']:4d} {r['status']:>8} "
              f"{r['defect']:9.2e} {r.get('min_gap', np.nan):9.1e} {r.get('max_gap_force', np.nan):9.2e} "
              f"{r.get('swing_load_min_N', np.nan):8.0f} {r.get('stance_margin_N', np.nan):8.1f}", flush=True)
    out = Path(__file__).resolve().parent / "results" / "atlas15_contact.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(rows, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
