"""Served-plan quality of a robust library in its own closed loop (biped3, 6-D).

1. Held-out states: closed-loop rollouts of the library's scenario family with library
   RHC on the full library in the loop (in process, another seed than the build's): the
   scenarios themselves and randomised members (initial-state spread around each
   scenario's x0, a push of random size, channel and time, sinusoidal disturbances of
   random amplitude and phase, a mass offset). Their replan states inside the domain box
   and farther than ``--min-distance`` (the library's scale) from every library point and
   from each other are kept, stratified by their scaled distance from upright
   ‖x / scale‖ into ``--bands`` (equal numbers per band where the rollouts give them).
2. For each state: a fresh certified solve with the library's own solver and
   certificate (``offline.precompute.grow.QualityCheck``), and, for each method and each
   library size (nested random subsets of the stored points), the served plan's
   certified worst case: the certificate's best response to the served plan *as played*.
   For a feedback library that is u = v + K(x − x̄) with x̄ the served plan's own nominal
   path from x̄₀ = the neighbour's x₀, i.e. the certificate from (x, x̄₀) (what library RHC
   plays); ``--reanchored`` also certifies the served v re-anchored at (x, x) (the nominal
   path re-simulated from x), the evaluation earlier versions of this benchmark used, and
   ``--lqr`` the gain alone (v ≡ 0 around x̄ ≡ 0, u = K x) from the same state.
3. ratio = served worst case / fresh worst case, and excess = served − fresh; the table
   gives their median and 90th percentile per method and size, and per band.

``tangent`` needs stored sensitivities; a feedback library has none (its sensitivities
would be with respect to z₀ = (x, x̄)) and the index refuses it, which the table says.

Resumable: the held-out states, every fresh solve and every served evaluation are
appended to ``<json>.held_out.json``, ``<json>.fresh.jsonl`` and ``<json>.served.jsonl``
and reused on a re-run (keyed by the state's values and the library subset), so a run
can be stopped and continued, or extended with other sizes or methods. The work goes in
passes: fresh solves and the full library first, then ``--reanchored``, then the curve.

    python benchmarks/bench_served_quality.py --db build/biped3.sqlite --library biped3-fb-wide \\
        --states 60 --rollouts 24 --methods idw,nearest --sizes 0.25,0.5,1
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


def plant_geometry(lib, problem):
    """Plant-state dimension, box, scale and stored x₀ (a feedback library is keyed by the first n of z)."""
    n = getattr(problem, "n_plant", None) or lib.domain_low.size
    return n, lib.domain_low[:n], lib.domain_high[:n], lib.state_scale[:n], lib.x0[:, :n]


def rollout_states(lib, problem, a):
    """Replan states of library-RHC rollouts of the family (full library, in process)."""
    from clients.grow import FamilySettings, run_rollouts
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from server.index import LibraryIndex

    fam = FamilySettings(scenario=a.scenario, rollouts=a.rollouts, duration=a.duration, x0_spread=a.spread, push=a.push,
                         sine_amplitude=a.sine, mass_offset=a.mass, around_scenario=True, robust=True)
    ctx = Context(worst_case_dir=ROOT / "build" / "worst_case")
    scs = [get_scenario(s) for s in fam.scenario_names()]
    _, low, high, _, _ = plant_geometry(lib, problem)
    res = run_rollouts(fam, scs, ctx, problem, low, high, 1, a.seed, index=LibraryIndex.from_library(lib), progress=True)
    xs = np.asarray([q[0] for q in res.queries], float)
    inside = np.asarray([q[1] for q in res.queries], bool)
    return xs, inside, res.unsuccessful


def pick_held_out(xs, low, high, scale, stored, n: int, min_distance: float, edges: list[float], seed: int):
    """Indices of at most ``n`` states among ``xs``: in the box, farther than ``min_distance``
    (scaled) from every ``stored`` point and from each other, about n / bands from each band
    of ‖x / scale‖ (``edges`` between the bands); fewer from a band that has fewer, the rest
    from the others. Returned in round-robin band order, so a prefix is stratified too."""
    z = xs / scale
    boxed = np.all((xs >= low) & (xs <= high), axis=1)
    far = np.min(np.linalg.norm(z[:, None] - (stored / scale)[None], axis=2), axis=1) > min_distance
    r = np.linalg.norm(z, axis=1)
    band = np.searchsorted(np.asarray(edges, float), r, side="right")
    rng = np.random.default_rng([seed, 7])
    kept: list[int] = []
    per_band: list[list[int]] = []
    for b in range(len(edges) + 1):
        cand = rng.permutation(np.flatnonzero(boxed & far & (band == b)))
        mine = []
        for i in cand:
            if all(np.linalg.norm(z[i] - z[j]) > min_distance for j in kept):
                kept.append(int(i))
                mine.append(int(i))
        per_band.append(mine)
    quota = n // len(per_band)
    take = [m[:quota] for m in per_band]
    rest = [m[quota:] for m in per_band]
    short = n - sum(len(t) for t in take)
    while short > 0 and any(rest):
        for b in range(len(rest)):
            if short and rest[b]:
                take[b].append(rest[b].pop(0))
                short -= 1
    order = []
    for k in range(max(len(t) for t in take)):
        order += [t[k] for t in take if k < len(t)]
    return np.asarray(order, int), band, r, {"boxed": int(boxed.sum()), "far": int((boxed & far).sum()),
                                             "per_band_available": [len(m) for m in per_band]}


def subset_indexes(lib, sizes: list[float], seed: int):
    """Nested random subsets of the library (fractions of its size): {size: (index, key)}."""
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
        key = hashlib.sha256(json.dumps([lib.name, lib.config_hash, rows["ids"].tolist()]).encode()).hexdigest()[:12]
        out[m] = (LibraryIndex.from_library(replace(lib, **rows)), key)
    return out


def state_key(x) -> str:
    return hashlib.sha256(np.asarray(x, float).tobytes()).hexdigest()[:16]


class JsonlCache:
    """Rows of a JSON-lines file by key; ``put`` appends."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: dict[str, dict] = {}
        if path.exists():
            for line in path.read_text().splitlines():
                if line.strip():
                    r = json.loads(line)
                    self.rows[r["key"]] = r

    def get(self, key: str):
        return self.rows.get(key)

    def put(self, row: dict) -> dict:
        with self.path.open("a") as f:
            f.write(json.dumps(row, default=float) + "\n")
        self.rows[row["key"]] = row
        return row


def stats(v) -> dict:
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if not v.size:
        return {"n": 0}
    return {"n": int(v.size), "median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
            "min": float(v.min()), "max": float(v.max())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--db", required=True)
    ap.add_argument("--library", required=True)
    ap.add_argument("--scenario", default="biped3-s1,biped3-s2,biped3-s3,biped3-s4")
    ap.add_argument("--states", type=int, default=60)
    ap.add_argument("--rollouts", type=int, default=24, help="The first (one per scenario) are the scenarios unperturbed.")
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=1000, help="Rollout seed (the build's is 0).")
    ap.add_argument("--spread", type=float, default=0.2, help="Initial state: scenario x0 ± spread·half-width of the box.")
    ap.add_argument("--push", type=float, default=40.0, help="Push amplitude uniform in [push/2, push], 0.1 s.")
    ap.add_argument("--sine", type=float, default=30.0)
    ap.add_argument("--mass", type=float, default=5.0)
    ap.add_argument("--min-distance", type=float, default=0.1, help="Scaled distance a held-out state keeps from "
                    "library points and from the other held-out states.")
    ap.add_argument("--bands", default="1,3", help="Edges of the ‖x/scale‖ bands the states are stratified by.")
    ap.add_argument("--methods", default="tangent,idw,nearest")
    ap.add_argument("--sizes", default="0.25,0.5,1", help="Library fractions of the size curve.")
    ap.add_argument("--curve-methods", default="tangent,idw,nearest", help="Methods run at every size (the others at full size only).")
    ap.add_argument("--reanchored", action="store_true", help="Also certify a feedback plan re-anchored at (x, x) (full size).")
    ap.add_argument("--lqr", action="store_true", help="Also certify the gain alone, u = K x (v ≡ 0 around x̄ ≡ 0), "
                    "from each state of a feedback library (with the re-anchored pass).")
    ap.add_argument("--max-states", type=int, default=None, help="Evaluate only the first this many held-out states.")
    ap.add_argument("--extra-states", type=int, default=None, help="Run the re-anchored and curve passes on only the "
                    "first this many held-out states (a stratified prefix); default: all.")
    ap.add_argument("--report-only", action="store_true", help="Solve nothing: tabulate what the caches hold.")
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "bench_served_quality.json"))
    a = ap.parse_args(argv)

    from clients.threads import default_blas_threads
    from library_db.trajectory import interpolate
    from offline.precompute.grow import QualityCheck
    from server.index import QueryError

    default_blas_threads()
    t_start = time.perf_counter()
    lib = load(a.db, a.library)
    problem, solver = library_problem_and_solver(lib)
    feedback = hasattr(problem, "played_state")
    n, low, high, scale, stored = plant_geometry(lib, problem)
    print(f"library {a.library!r}: {lib.ids.size} served trajectories ({dict(lib.status_counts)}), solver {solver.kind}"
          f"{', feedback (x, x̄)' if feedback else ''}", flush=True)
    methods = [m for m in a.methods.split(",") if m]
    curve = [m for m in a.curve_methods.split(",") if m]
    sizes = sorted(float(s) for s in a.sizes.split(","))
    edges = [float(e) for e in a.bands.split(",") if e]
    indexes = subset_indexes(lib, sizes, a.seed)
    full = max(indexes)

    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    held_path = out.with_suffix(".held_out.json")
    held_key = hashlib.sha256(json.dumps([a.db, a.library, lib.config_hash, lib.ids.tolist(), a.scenario, a.rollouts,
                                          a.duration, a.seed, a.spread, a.push, a.sine, a.mass]).encode()).hexdigest()[:12]
    held = json.loads(held_path.read_text()) if held_path.exists() else {}
    if held.get("key") != held_key:
        t0 = time.perf_counter()
        xs, inside, unsuccessful = rollout_states(lib, problem, a)
        held = {"key": held_key, "xs": xs.tolist(), "inside": inside.tolist(), "unsuccessful": unsuccessful,
                "time_s": time.perf_counter() - t0}
        held_path.write_text(json.dumps(held))
    xs_all, inside_all = np.asarray(held["xs"], float), np.asarray(held["inside"], bool)
    pick, band_all, r_all, avail = pick_held_out(xs_all, low, high, scale, stored, a.states, a.min_distance, edges, a.seed)
    if a.max_states is not None:
        pick = pick[: a.max_states]
    dist_all = np.min(np.linalg.norm((xs_all / scale)[:, None] - (stored / scale)[None], axis=2), axis=1)
    info = {"queries": int(xs_all.shape[0]), "in_domain": float(inside_all.mean()) if inside_all.size else float("nan"),
            "rollouts": a.rollouts, "unsuccessful": held["unsuccessful"], "rollout_time_s": held.get("time_s"), **avail,
            "picked": int(pick.size), "picked_per_band": [int((band_all[pick] == b).sum()) for b in range(len(edges) + 1)]}
    print(f"held-out states: {pick.size} of {info['queries']} library-RHC queries from {a.rollouts} rollouts "
          f"({info['boxed']} in the box, {info['far']} of them > {a.min_distance:g} from every library point; "
          f"available per band {avail['per_band_available']}, picked {info['picked_per_band']}; "
          f"in-domain fraction of all queries {info['in_domain']:.3f}; {held['unsuccessful']} rollouts failed their test)",
          flush=True)
    if pick.size < a.states:
        print(f"note: only {pick.size} states (asked for {a.states})", flush=True)

    fresh_cache = JsonlCache(out.with_suffix(".fresh.jsonl"))
    served_cache = JsonlCache(out.with_suffix(".served.jsonl"))
    lib_key = hashlib.sha256(json.dumps([lib.name, lib.config_hash]).encode()).hexdigest()[:12]
    check = None

    def get_check():
        nonlocal check
        if check is None:
            check = QualityCheck(problem, solver)
        return check

    def fresh_of(x):
        k = f"{lib_key}:{state_key(x)}"
        row = fresh_cache.get(k)
        if row is None and a.report_only:
            return None
        if row is None:
            t0 = time.perf_counter()
            c = get_check()
            sol = c.fresh(x)
            row = fresh_cache.put({"key": k, "x0": x.tolist(), "status": sol.status, "worst_case": c.reference(sol),
                                   "claim": float(sol.cost), "time_s": time.perf_counter() - t0})
        return row

    def served_of(x, method, size, mode):
        index, ikey = indexes[size]
        k = f"{ikey}:{state_key(x)}:{method}:{mode}"
        row = served_cache.get(k)
        if row is not None:
            return row
        if mode == "lqr":  # the gain alone: v ≡ 0 around x̄ ≡ 0 (the upright equilibrium), u = K x
            if a.report_only:
                return {"key": k, "missing": True}
            t0 = time.perf_counter()
            c = get_check()
            res = c.br.solve(np.concatenate([x, np.zeros(n)]), lib.t - lib.t[0], np.zeros_like(lib.u[0]))
            return served_cache.put({"key": k, "worst_case": float(res.cost), "neighbours": [],
                                     "time_s": time.perf_counter() - t0})
        try:
            q = index.query(np.asarray(x, float), method=method)
        except QueryError as exc:
            return {"key": k, "refused": str(exc)}
        if a.report_only:
            return {"key": k, "missing": True}
        t0 = time.perf_counter()
        c = get_check()
        z0 = c.served_state(x, q.plan_x) if mode == "played" else c.fresh_state(x)
        res = c.br.solve(z0, q.plan_t, q.plan_u)
        row = {"key": k, "worst_case": float(res.cost), "in_domain": bool(q.in_domain), "neighbours": [int(i) for i in q.ids],
               "time_s": time.perf_counter() - t0}
        if feedback:
            # how far the certificate's nominal path (re-simulated from z0 under v) is from the served x̄ the
            # library controller plays around: 0 up to integration error for nearest, the blend's error for idw
            g = c.br.grid
            tt = np.arange(g.intervals + 1) * g.dt
            xbar_sim = res.states[0][:, n:2 * n]
            xbar_plan = interpolate(np.asarray(q.plan_t), np.asarray(q.plan_x)[:, n:2 * n], tt)
            row["xbar_deviation"] = float(np.max(np.abs(xbar_sim - xbar_plan) / scale))
            row["xbar0_distance"] = float(np.linalg.norm((np.asarray(q.plan_x)[0, n:2 * n] - x) / scale))
        return served_cache.put(row)

    # passes: (1) fresh + full library as played, (2) re-anchored, (3) the curve
    jobs = [(m, full, "played") for m in methods]
    jobs2 = [(m, full, "reanchored") for m in methods] if a.reanchored and feedback else []
    if a.lqr and feedback:
        jobs2.append(("lqr", full, "lqr"))
    jobs3 = [(m, s, "played") for m in methods if m in curve for s in sorted(indexes) if s != full]
    xs = xs_all[pick]
    for pas, js in enumerate((jobs, jobs2, jobs3), 1):
        if not js or a.report_only:
            continue
        for i, x in enumerate(xs if pas == 1 or a.extra_states is None else xs[: a.extra_states]):
            t0 = time.perf_counter()
            fr = fresh_of(x)
            parts = []
            for m, s, mode in js:
                row = served_of(x, m, s, mode)
                if "worst_case" in row:
                    parts.append(f"{m}@{s}/{mode[0]} {row['worst_case'] / fr['worst_case'] if fr['worst_case'] > 0 else float('nan'):.4g}")
            print(f"pass {pas} state {i + 1}/{len(xs)} (band {band_all[pick[i]]}, ‖x/s‖ {r_all[pick[i]]:.2f}): fresh "
                  f"{fr['status']} {fr['worst_case']:.4g}; ratios " + ", ".join(parts) + f" ({time.perf_counter() - t0:.0f} s)",
                  flush=True)

    # ---------------------------------------------------------------- the tables
    stored_wc = {int(i): float(c) for i, c in zip(lib.ids, lib.worst_case_cost)}
    rows = []
    for i, j in enumerate(pick):
        x = xs_all[j]
        fr = fresh_of(x)
        if fr is None:
            continue
        row = {"x0": x.tolist(), "band": int(band_all[j]), "scaled_norm": float(r_all[j]),
               "library_distance": float(dist_all[j]), "in_domain": bool(inside_all[j]), "fresh_status": fr["status"],
               "fresh_worst_case": fr["worst_case"], "fresh_claim": fr["claim"], "fresh_time_s": fr["time_s"], "served": {}}
        for m, s, mode in jobs + jobs2 + jobs3:
            if mode != "played" or s != full:
                if a.extra_states is not None and i >= a.extra_states:
                    continue
            sv = served_of(x, m, s, mode)
            tag = f"{m}@{s}" + ("" if mode == "played" else f"/{mode}")
            if sv.get("missing"):
                continue
            if "refused" in sv:
                row["served"][tag] = {"refused": sv["refused"]}
                continue
            f = fr["worst_case"]
            ok = np.isfinite(f) and f > 0
            row["served"][tag] = {**{k: v for k, v in sv.items() if k != "key"},
                                  "neighbour_worst_case": stored_wc.get(sv["neighbours"][0], float("nan"))
                                  if sv["neighbours"] else float("nan"),
                                  "ratio": sv["worst_case"] / f if ok else float("nan"),
                                  "excess": sv["worst_case"] - f if np.isfinite(f) else float("nan")}
        rows.append(row)

    band_names = [f"[{lo:g}, {hi:g})" for lo, hi in zip([0.0] + edges, edges + [float("inf")])]
    table, by_band, refused = [], [], {}
    tags = []
    for m, s, mode in jobs + jobs2 + jobs3:
        tags.append((m, s, mode, f"{m}@{s}" + ("" if mode == "played" else f"/{mode}")))
    for m, s, mode, tag in sorted(tags, key=lambda t: (t[2], t[0], t[1])):
        vals = [r["served"][tag] for r in rows if tag in r["served"]]
        ref = [v["refused"] for v in vals if "refused" in v]
        if ref:
            refused[tag] = ref[0]
            continue
        ratio = [v["ratio"] for v in vals]
        excess = [v["excess"] for v in vals]
        e = {"method": m, "size": s, "mode": mode, "ratio": stats(ratio), "excess": stats(excess),
             "below_1": int(np.sum(np.asarray(ratio) < 1)),
             "within_1.02": int(np.sum(np.asarray(ratio) <= 1.02)), "within_1.10": int(np.sum(np.asarray(ratio) <= 1.10))}
        if feedback:
            e["xbar_deviation"] = stats([v.get("xbar_deviation", np.nan) for v in vals])
        table.append(e)
        for b, name in enumerate(band_names):
            bv = [r["served"][tag] for r in rows if tag in r["served"] and r["band"] == b]
            fb = [r["fresh_worst_case"] for r in rows if tag in r["served"] and r["band"] == b]
            by_band.append({"method": m, "size": s, "mode": mode, "band": name, "ratio": stats([v["ratio"] for v in bv]),
                            "excess": stats([v["excess"] for v in bv]), "fresh": stats(fb),
                            "served": stats([v["worst_case"] for v in bv]),
                            "neighbour": stats([v["neighbour_worst_case"] for v in bv])})
    # the size curve on the states that have every size (paired)
    curve_rows = []
    for m in [m for m in methods if m in curve and not any(t.startswith(f"{m}@") for t in refused)]:
        tagz = [f"{m}@{s}" for s in sorted(indexes)]
        both = [r for r in rows if all(t in r["served"] and "ratio" in r["served"][t] for t in tagz)]
        for s, t in zip(sorted(indexes), tagz):
            curve_rows.append({"method": m, "size": s, "ratio": stats([r["served"][t]["ratio"] for r in both]),
                               "excess": stats([r["served"][t]["excess"] for r in both]),
                               "by_band": [stats([r["served"][t]["ratio"] for r in both if r["band"] == b])
                                           for b in range(len(band_names))]})
    fresh_status: dict[str, int] = {}
    for r in rows:
        fresh_status[r["fresh_status"]] = fresh_status.get(r["fresh_status"], 0) + 1

    fmt = lambda d, k: f"{d[k]:9.4g}" if d.get("n") else f"{'–':>9}"  # noqa: E731
    print(f"\nfresh solves: {fresh_status}; targets: median ratio ≤ 1.02, 90th percentile ≤ 1.10")
    print(f"{'method':8} {'size':>4} {'mode':10} {'n':>3} {'median':>9} {'p90':>9} {'max':>9} {'min':>9} {'≤1.02':>5} "
          f"{'≤1.10':>5} {'excess med':>10} {'excess p90':>10}" + (f" {'x̄ dev med':>9} {'x̄ dev max':>9}" if feedback else ""))
    for t in table:
        if not t["ratio"].get("n"):
            continue
        print(f"{t['method']:8} {t['size']:4d} {t['mode']:10} {t['ratio'].get('n', 0):3d} {fmt(t['ratio'], 'median')} "
              f"{fmt(t['ratio'], 'p90')} {fmt(t['ratio'], 'max')} {fmt(t['ratio'], 'min')} {t['within_1.02']:5d} "
              f"{t['within_1.10']:5d} {fmt(t['excess'], 'median'):>10} {fmt(t['excess'], 'p90'):>10}"
              + (f" {fmt(t['xbar_deviation'], 'median')} {fmt(t['xbar_deviation'], 'max')}" if feedback else ""))
    for tag, msg in refused.items():
        print(f"{tag}: refused ({msg})")
    print(f"\nby band of ‖x / scale‖ (scale {scale.tolist()}):")
    print(f"{'method':8} {'size':>4} {'mode':10} {'band':10} {'n':>3} {'ratio med':>9} {'ratio p90':>9} "
          f"{'excess med':>10} {'fresh med':>9} {'served med':>10} {'nb J med':>9}")
    for t in by_band:
        if not t["ratio"].get("n"):
            continue
        print(f"{t['method']:8} {t['size']:4d} {t['mode']:10} {t['band']:10} {t['ratio'].get('n', 0):3d} "
              f"{fmt(t['ratio'], 'median')} {fmt(t['ratio'], 'p90')} {fmt(t['excess'], 'median'):>10} "
              f"{fmt(t['fresh'], 'median')} {fmt(t['served'], 'median'):>10} {fmt(t['neighbour'], 'median')}")
    if curve_rows:
        print("\nsize curve, paired (the states with every size):")
        print(f"{'method':8} {'size':>4} {'n':>3} {'median':>9} {'p90':>9} {'excess med':>10} "
              + " ".join(f"{'med ' + nm:>14}" for nm in band_names))
        for c in curve_rows:
            if not c["ratio"].get("n"):
                continue
            print(f"{c['method']:8} {c['size']:4d} {c['ratio'].get('n', 0):3d} {fmt(c['ratio'], 'median')} "
                  f"{fmt(c['ratio'], 'p90')} {fmt(c['excess'], 'median'):>10} "
                  + " ".join(f"{fmt(bb, 'median'):>14}" for bb in c["by_band"]))
    out.write_text(json.dumps({"library": a.library, "db": a.db, "n_library": int(lib.ids.size), "args": vars(a),
                               "feedback": feedback, "held_out": info, "bands": band_names, "fresh_status": fresh_status,
                               "table": table, "by_band": by_band, "curve": curve_rows, "refused": refused, "states": rows,
                               "time_s": time.perf_counter() - t_start}, indent=1, default=float))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
