"""Served-plan quality of a robust library in its own closed loop (biped3, 6-D).

1. Held-out states: closed-loop rollouts of the library's scenario family (library RHC on
   the full library, in process, another seed than the build's), their replan states
   sampled at random; states that are library points are excluded.
2. For each state: a fresh certified solve with the library's own solver and
   certificate (``offline.precompute.grow.QualityCheck``), and, for each method and each
   library size (nested random subsets of the stored points), the served plan's
   certified worst case: the certificate's best response (``offline.certify``) to the
   served control from that state.
3. ratio = served worst case / fresh worst case; the table gives its median and 90th
   percentile per method and size.

Resumable: every finished state is appended to ``<json>.states.jsonl`` and skipped on a
re-run with the same arguments.

    python benchmarks/bench_served_quality.py --db build/biped3.sqlite --library biped3-robust \\
        --scenario biped3-s1,biped3-s2,biped3-s3,biped3-s4 --states 50
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def load(db: str, name: str):
    from library_db import SERVED_STATUSES, init_db, load_library, make_engine

    eng = init_db(make_engine(db))
    try:
        return load_library(eng, name, statuses=SERVED_STATUSES)
    finally:
        eng.dispose()


def library_problem_and_solver(lib):
    """The library's stored problem and solver, rebuilt from its config."""
    from clients.sim.library import problem_overrides
    from offline.solvers import make_solver
    from offline.systems import get_system

    problem = get_system(lib.system).problem(lib.variant, **problem_overrides(lib.config))
    opts = dict(lib.config["solver"])
    kind = opts.pop("kind")
    return problem, make_solver(kind, **opts)


def held_out_states(lib, problem, scenarios: str, rollouts: int, duration: float, seed: int, n: int,
                    spread: float, push: float, sine: float, mass: float):
    """Replan states of library-RHC rollouts (in process, full library), n of them at random."""
    from clients.grow import FamilySettings, run_rollouts
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from server.index import LibraryIndex

    fam = FamilySettings(scenario=scenarios, rollouts=rollouts, duration=duration, x0_spread=spread, push=push,
                         sine_amplitude=sine, mass_offset=mass, around_scenario=True, robust=True)
    ctx = Context(worst_case_dir=ROOT / "build" / "worst_case")
    scs = [get_scenario(s) for s in fam.scenario_names()]
    index = LibraryIndex.from_library(lib)
    # a feedback library stores (x, x̄) and is keyed by the plant state x: its first n components
    n = getattr(problem, "n_plant", None) or lib.domain_low.size
    low, high, scale, x0 = lib.domain_low[:n], lib.domain_high[:n], lib.state_scale[:n], lib.x0[:, :n]
    res = run_rollouts(fam, scs, ctx, problem, low, high, 1, seed, index=index, progress=True)
    xs = np.asarray([q[0] for q in res.queries], float)
    inside = np.asarray([q[1] for q in res.queries], bool)
    boxed = np.all((xs >= low) & (xs <= high), axis=1)
    z = lambda a: a / scale  # noqa: E731
    d = np.min(np.linalg.norm(z(xs)[:, None] - z(x0)[None], axis=2), axis=1)
    ok = np.flatnonzero(boxed & (d > 1e-9))
    rng = np.random.default_rng([seed, 7])
    pick = rng.choice(ok, size=min(n, ok.size), replace=False)
    info = {"queries": int(xs.shape[0]), "in_domain": float(inside.mean()) if inside.size else float("nan"),
            "in_box": int(boxed.sum()), "unsuccessful": res.unsuccessful, "rollouts": rollouts}
    return xs[np.sort(pick)], inside[np.sort(pick)], info


def subset_indexes(lib, sizes: list[float], seed: int):
    """Nested random subsets of the library (fractions of its size), each indexed."""
    from dataclasses import replace

    from server.index import LibraryIndex

    n = lib.ids.size
    order = np.random.default_rng([seed, 11]).permutation(n)
    out = {}
    for f in sizes:
        m = max(2, int(round(f * n)))
        keep = np.sort(order[:m])
        rows = {k: getattr(lib, k)[keep] for k in ("ids", "grid_index", "x0", "u", "x", "w", "theta", "cost",
                                                   "worst_case_cost", "gap", "defect", "status")}
        if lib.sensitivity is not None:
            rows["sensitivity"] = lib.sensitivity[keep]
        out[m] = LibraryIndex.from_library(replace(lib, **rows))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--db", required=True)
    ap.add_argument("--library", required=True)
    ap.add_argument("--scenario", default="biped3-s1,biped3-s2,biped3-s3,biped3-s4")
    ap.add_argument("--states", type=int, default=50)
    ap.add_argument("--rollouts", type=int, default=8)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=1000, help="Rollout seed (the build's is 0).")
    ap.add_argument("--spread", type=float, default=0.1)
    ap.add_argument("--push", type=float, default=30.0)
    ap.add_argument("--sine", type=float, default=30.0)
    ap.add_argument("--mass", type=float, default=5.0)
    ap.add_argument("--methods", default="tangent,idw,nearest")
    ap.add_argument("--sizes", default="0.25,0.5,1", help="Library fractions of the size curve.")
    ap.add_argument("--curve-methods", default="tangent,idw,nearest", help="Methods run at every size (the others at full size only).")
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "bench_served_quality.json"))
    a = ap.parse_args(argv)

    from clients.threads import default_blas_threads
    from offline.precompute.grow import QualityCheck

    default_blas_threads()
    t_start = time.perf_counter()
    lib = load(a.db, a.library)
    problem, solver = library_problem_and_solver(lib)
    print(f"library {a.library!r}: {lib.ids.size} served trajectories ({dict(lib.status_counts)}), solver {solver.kind}", flush=True)
    methods = [m for m in a.methods.split(",") if m]
    curve = [m for m in a.curve_methods.split(",") if m]
    sizes = sorted(float(s) for s in a.sizes.split(","))
    indexes = subset_indexes(lib, sizes, a.seed)
    full = max(indexes)
    xs, inside, info = held_out_states(lib, problem, a.scenario, a.rollouts, a.duration, a.seed, a.states,
                                       a.spread, a.push, a.sine, a.mass)
    print(f"held-out states: {len(xs)} of {info['queries']} library-RHC queries ({info['in_box']} in the box; "
          f"in-domain fraction of all queries {info['in_domain']:.3f})", flush=True)
    if len(xs) < a.states:
        print(f"note: only {len(xs)} states (asked for {a.states})", flush=True)

    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    log = out.with_suffix(".states.jsonl")
    key = hashlib.sha256(json.dumps([vars(a)[k] for k in ("db", "library", "scenario", "states", "rollouts", "duration",
                                                           "seed", "spread", "push", "sine", "mass", "methods", "sizes",
                                                           "curve_methods")]).encode()).hexdigest()[:12]
    done = {}
    if log.exists():
        for line in log.read_text().splitlines():
            r = json.loads(line)
            if r.get("key") == key:
                done[r["i"]] = r
    check = QualityCheck(problem, solver)
    for i, x in enumerate(xs):
        if i in done:
            continue
        t0 = time.perf_counter()
        xl = problem.lift_state(x) if hasattr(problem, "lift_state") else x  # a feedback problem solves from (x, x)
        sol = check.fresh(xl)
        fresh = check.reference(sol)
        row = {"key": key, "i": i, "x0": x.tolist(), "in_domain": bool(inside[i]), "fresh_status": sol.status,
               "fresh_worst_case": fresh, "fresh_claim": float(sol.cost), "served": {}}
        cache: dict[bytes, float] = {}
        for m in methods:
            for size, index in sorted(indexes.items()):
                if size != full and m not in curve:
                    continue
                r = index.query(np.asarray(x, float), method=m)
                tag = np.asarray(r.plan_u, float).tobytes()
                if tag not in cache:
                    cache[tag] = check.served_worst_case(xl, r.plan_t, r.plan_u)
                row["served"][f"{m}@{size}"] = {"worst_case": cache[tag], "in_domain": bool(r.in_domain),
                                                "ratio": cache[tag] / fresh if np.isfinite(fresh) and fresh > 0 else float("nan")}
        row["time_s"] = time.perf_counter() - t0
        with log.open("a") as f:
            f.write(json.dumps(row, default=float) + "\n")
        done[i] = row
        best = row["served"].get(f"{methods[0]}@{full}", {}).get("ratio", float("nan"))
        print(f"state {i + 1}/{len(xs)}: fresh {sol.status} {fresh:.4g}, {methods[0]} ratio {best:.4f} ({row['time_s']:.0f} s)", flush=True)

    rows = [done[i] for i in sorted(done)]
    table = []
    for m in methods:
        for size in sorted(indexes):
            k = f"{m}@{size}"
            r = np.asarray([row["served"][k]["ratio"] for row in rows if k in row["served"]], float)
            r = r[np.isfinite(r)]
            if not r.size:
                continue
            table.append({"method": m, "size": size, "n": int(r.size), "median": float(np.median(r)),
                          "p90": float(np.percentile(r, 90)), "max": float(r.max()), "min": float(r.min()),
                          "below_1": int((r < 1).sum())})
    fresh_status = {}
    for row in rows:
        fresh_status[row["fresh_status"]] = fresh_status.get(row["fresh_status"], 0) + 1
    print(f"\nfresh solves: {fresh_status}; targets: median ≤ 1.02, 90th percentile ≤ 1.10")
    print(f"{'method':8} {'size':>5} {'n':>4} {'median':>8} {'p90':>8} {'max':>8} {'min':>8} {'<1':>4}")
    for t in table:
        print(f"{t['method']:8} {t['size']:5d} {t['n']:4d} {t['median']:8.4f} {t['p90']:8.4f} {t['max']:8.4f} "
              f"{t['min']:8.4f} {t['below_1']:4d}")
    out.write_text(json.dumps({"library": a.library, "db": a.db, "n_library": int(lib.ids.size), "args": vars(a),
                               "held_out": info, "fresh_status": fresh_status, "table": table, "states": rows,
                               "time_s": time.perf_counter() - t_start}, indent=1, default=float))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
