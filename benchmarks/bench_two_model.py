"""Two-model (mm_filter) robust solves on biped3: cold starts against continuation.

    .venv/bin/python benchmarks/bench_two_model.py [--states 30] [--spread 0.8] [--max-iter 500]
        [--theta-rounds 0] [--ways old,new,relax] [--eps-path 1e-2,1e-4] [--old-every 1] [--problem JSON] [--solver-options JSON] [--json out.json]
        [--feedback] [--time-budget SECONDS]

Both ways use one built MCP solver (square transcription, 3 control modes per interval,
θ on 5 pieces of the 10 × 7 mesh) and the cheap certificate (θ-upper-bound start,
compiled pieces):

* ``old``: every state from the solver's cold start (the nominal two-model plan);
* ``relax``: each state cold, through solves with the complementarity relaxed to
  μ·slack ≤ ε for each ε of ``--eps-path`` in turn, then at the spec's ε from the last;
* ``new``: the states ordered from the domain centre outwards, each warm started from
  the nearest state solved so far (the centre itself first, from cold), with
  :func:`offline.solvers.continuation.solve_by_continuation` walking the segment from
  that neighbour in 2 or 4 steps when the direct warm start fails.

``--feedback`` solves the feedback min–max form instead
(:func:`offline.models.feedback.with_feedback`: each model plays v + K(Cᵢxᵢ − x̄), K the
LQR gain) from the lifted states (x0, x0), with the ways ``old`` and ``relax``.
``--time-budget`` starts no new state after that many seconds.

States are drawn uniformly in the domain box shrunk by ``--spread``; per state the two
ways run one after the other (paired timings). Prints per state and a summary: converged
fraction, certified fraction (a finite worst case; with gap ≤ 1 % separately), median
and total wall time. The JSON is rewritten after every state, so a long run can be read
while it goes.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from offline.precompute.neighbours import Neighbours
from offline.precompute.worker import limit_blas_threads
from offline.solvers import make_solver
from offline.solvers.continuation import solve_by_continuation
from offline.systems import biped3

PROBLEM = {"nodes": 7, "intervals": 10, "theta_pieces": 5}
SOLVER = {"control_modes": 3, "certify_cold_starts": "theta_ub", "certify_jit": True}


def draw_states(problem, n: int, spread: float, seed: int = 1) -> np.ndarray:
    lo, hi = problem.domain_low, problem.domain_high
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    rng = np.random.default_rng(seed)
    return mid + half * rng.uniform(-spread, spread, (n, len(mid)))


def solve_relaxed_path(solver, x0, eps_path):
    """Cold solves at each relaxed ε in turn, each from the one before, then the solve at
    the spec's ε (with its certificate) from the last; the first relaxed solve that fails
    is skipped (the next one starts from the last success, or cold)."""
    warm, its, tries = None, 0, []
    for eps in eps_path:
        rel = solver.solve_relaxed(x0, eps, warm)
        its += rel.iterations
        tries.append({"eps": eps, "status": rel.status, "iterations": rel.iterations})
        if rel.success:
            warm = rel
    sol = solver.solve(x0, warm_start=warm)
    sol.extras["continuation"] = {"steps": 1, "iterations": its + sol.iterations, "relaxed": tries}
    return sol


def row(sol, wall: float, guess: str) -> dict:
    cont = sol.extras.get("continuation", {})
    return {"status": sol.status, "converged": bool(sol.success), "cost": sol.cost,
            "worst_case": sol.worst_case_cost, "gap": sol.gap,
            "certified": bool(sol.success and np.isfinite(sol.worst_case_cost)),
            "iterations": int(cont.get("iterations", sol.iterations)), "wall_s": wall, "guess": guess,
            "steps": cont.get("steps", 1), "message": sol.message[:300]}


def summary(rows: list[dict], gap_tol: float) -> dict:
    if not rows:
        return {}
    n = len(rows)
    return {"n": n, "converged": sum(r["converged"] for r in rows) / n,
            "certified": sum(r["certified"] for r in rows) / n,
            "gap_ok": sum(r["certified"] and r["gap"] <= gap_tol for r in rows) / n,
            "median_wall_s": float(np.median([r["wall_s"] for r in rows])),
            "total_wall_s": float(sum(r["wall_s"] for r in rows)),
            "median_iterations": float(np.median([r["iterations"] for r in rows]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", type=int, default=30)
    ap.add_argument("--spread", type=float, default=0.8)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-iter", type=int, default=500)
    ap.add_argument("--theta-rounds", type=int, default=0)
    ap.add_argument("--gap-tol", type=float, default=1e-2)
    ap.add_argument("--ways", default="old,new")
    ap.add_argument("--eps-path", default="1e-2,1e-4", help="relaxed ε of the 'relax' way's solves before the strict one")
    ap.add_argument("--old-every", type=int, default=1, help="run the old way on every k-th state only (it is slow)")
    ap.add_argument("--problem", default="{}", metavar="JSON")
    ap.add_argument("--solver-options", default="{}", metavar="JSON")
    ap.add_argument("--feedback", action="store_true", help="the feedback min–max form (ways old, relax)")
    ap.add_argument("--time-budget", type=float, default=float("inf"), help="start no new state after this many s")
    ap.add_argument("--json", default=str(Path(__file__).resolve().parent / "results" / "bench_two_model.json"))
    a = ap.parse_args()
    limit_blas_threads()
    ways = [w.strip() for w in a.ways.split(",")]
    if not set(ways) <= {"old", "new", "relax"} or not ways:
        raise SystemExit(f"--ways: a comma-separated subset of old,new,relax, got {a.ways!r}")
    if a.feedback and "new" in ways:
        raise SystemExit("--ways: 'new' (continuation over plant states) is not wired for --feedback; use old,relax")
    eps_path = [float(v) for v in a.eps_path.split(",")]
    pr = biped3.SYSTEM.problem("mm_filter", **{**PROBLEM, **json.loads(a.problem)})
    plant = pr
    if a.feedback:
        from offline.models.feedback import with_feedback

        pr = with_feedback(pr)
    opts = {**SOLVER, "max_iter": a.max_iter, "gap_tol": a.gap_tol, **json.loads(a.solver_options)}
    if a.theta_rounds:
        opts["theta_rounds"] = a.theta_rounds
    t0 = time.perf_counter()
    solver = make_solver("mcp", certify=True, **opts).build(pr)
    build = time.perf_counter() - t0
    states = draw_states(plant, a.states, a.spread, a.seed)
    nb = Neighbours(plant.domain_low, plant.domain_high)
    order = np.argsort(np.linalg.norm(nb.z(states), axis=1), kind="stable")
    out = {"problem": pr.spec.model_dump(mode="json"), "solver": opts, "build_s": build, "spread": a.spread,
           "feedback": a.feedback, "load_average": os.getloadavg()[0], "anchor": None, "states": [], "old": [], "new": [], "relax": []}
    print(f"load average {os.getloadavg()[0]:.1f}; build {build:.1f} s; {a.states} states, spread {a.spread}")
    if "new" in ways:
        t1 = time.perf_counter()
        centre = (pr.domain_low + pr.domain_high) / 2
        anchor = solve_by_continuation(solver, centre, None)
        out["anchor"] = row(anchor, time.perf_counter() - t1, "cold")
        print(f"anchor (domain centre): {anchor.status} in {out['anchor']['wall_s']:.1f} s")
        if anchor.success:
            nb.add(anchor)
    print(f"{'#':>3s} {'way':4s} {'status':14s} {'iter':>5s} {'wall':>7s} {'worst':>9s} {'gap':>8s} guess")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    for j, i in enumerate(order):
        if time.perf_counter() - t0 > a.time_budget:
            print(f"time budget of {a.time_budget:.0f} s spent: {j} of {a.states} states run")
            break
        x0 = states[i]
        out["states"].append(x0.tolist())
        if a.feedback:
            x0 = pr.lift_state(x0)
        for way in ways:
            if way == "old" and j % a.old_every:
                continue
            t1 = time.perf_counter()
            if way == "old":
                sol = solver.solve(x0)
                guess = "cold"
            elif way == "relax":
                sol, guess = solve_relaxed_path(solver, x0, eps_path), "relaxed"
            else:
                warm = nb.nearest(x0)
                sol = solve_by_continuation(solver, x0, warm)
                guess = "neighbour" if warm is not None else "cold"
                if sol.success:
                    nb.add(sol)
            r = row(sol, time.perf_counter() - t1, guess)
            out[way].append(r)
            print(f"{i:3d} {way:4s} {r['status']:14s} {r['iterations']:5d} {r['wall_s']:7.1f} {r['worst_case']:9.4g} "
                  f"{r['gap']:8.3g} {guess}{'' if r['steps'] == 1 else ' (' + str(r['steps']) + ' steps)'}", flush=True)
        out["summary"] = {w: summary(out[w], a.gap_tol) for w in ways}
        out["load_average_now"] = os.getloadavg()[0]
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1, default=float)
    print(f"{'way':4s} {'n':>3s} {'converged':>9s} {'certified':>9s} {'gap<=tol':>8s} {'median s':>8s} {'total s':>8s} {'med iter':>8s}")
    for w in ways:
        s = out["summary"][w]
        print(f"{w:4s} {s['n']:3d} {s['converged']:9.2f} {s['certified']:9.2f} {s['gap_ok']:8.2f} "
              f"{s['median_wall_s']:8.1f} {s['total_wall_s']:8.1f} {s['median_iterations']:8.0f}")
    print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
