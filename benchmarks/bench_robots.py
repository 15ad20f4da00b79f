"""Robot section of the optimiser benchmark: biped3 and kr5 solve times.

    .venv/bin/python benchmarks/bench_robots.py [--cases biped3:single:nominal,...] [--repeats 3]
        [--nodes 30] [--certify] [--max-iter 500] [--solver-options JSON] [--problem JSON] [--chain]
        [--labels JSON] [--json out.json]

A case may carry a label, ``biped3:single:mcp@old``, whose extra solver options
``--labels '{"old": {...}}'`` gives: the same case with and without them, side by side in
one run. A label's ``"problem"`` entry changes the problem instead, on top of ``--problem``:
``--labels '{"coarse": {"problem": {"intervals": 5}}}'``.

Each case builds its solver once and solves from ``repeats`` fixed initial states in the
problem's domain (``--chain``: each warm-started from the previous solution, as a
library precompute or a receding-horizon loop would); it prints median solve time
(IPOPT only; with MCP's ``theta_rounds`` the wall time of all rounds and certificates), iterations, status counts,
the Pinocchio re-simulation defect (max abs over states; ``rel``: each state's error over
max(1, its largest value), so that N·m/s and radians compare) and, with ``--certify``,
the certified gap. The JSON's ``runs`` also hold each state's certified worst case and, with
``theta_rounds``, the IPOPT iterations of every round.
Targets: biped3 MCP ≤ 0.5 s, kr5 single model ≤ 10 s.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from offline.simulate import pin_defect, relative_pin_defect
from offline.solvers import make_solver
from offline.systems import biped3, kr5

DEFAULT_CASES = ("biped3:single:nominal,biped3:single:mcp,biped3:single:exchange,biped3:mm_filter:nominal,"
                 "biped3:mm_filter:mcp,kr5:single:nominal,kr5:single:mcp,kr5:mm_filter:nominal")
SYSTEMS = {"biped3": biped3.SYSTEM, "kr5": kr5.SYSTEM}


def initial_states(problem, n: int) -> list[np.ndarray]:
    """Deterministic states: the domain centre moved towards corners by a fixed pattern."""
    lo, hi = problem.domain_low, problem.domain_high
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        x = mid + half * rng.uniform(-0.8, 0.8, len(mid))
        if problem.spec.system == "kr5":  # start on the reference, at a clock value of the domain
            x = kr5.reference_state(float(x[12]), problem.spec.options)
        out.append(x)
    return out


def run_case(system: str, variant: str, solver_name: str, nodes: int, repeats: int, certify: bool, max_iter: int,
             options: dict | None = None, problem: dict | None = None, chain: bool = False) -> dict:
    pr = SYSTEMS[system].problem(variant, **{"nodes": nodes, **(problem or {})})
    nodes = pr.transcription.n_points
    t0 = time.perf_counter()
    solver = make_solver(solver_name, certify=certify, max_iter=max_iter, **(options or {})).build(pr)
    build = time.perf_counter() - t0
    rows = []
    prev = None
    for x0 in initial_states(pr, repeats):
        t1, c1 = time.perf_counter(), time.process_time()
        sol = solver.solve(x0, warm_start=prev)
        prev = sol if chain and sol.success else None
        wall, cpu = time.perf_counter() - t1, time.process_time() - c1
        rows.append({"status": sol.status, "ipopt_s": sol.solve_time_s, "wall_s": wall, "cpu_s": cpu, "iterations": sol.iterations,
                     "cost": sol.cost, "worst_case": sol.worst_case_cost, "gap": sol.gap,
                     "round_iterations": [rd["iterations"] for rd in sol.extras.get("theta_rounds", [])],
                     "pin_defect": pin_defect(pr, sol) if sol.success else float("nan"),
                     "relative_defect": relative_pin_defect(pr, sol) if sol.success else float("nan"),
                     "message": sol.message})
    med = lambda k: float(np.median([r[k] for r in rows]))  # noqa: E731
    return {"case": f"{system}:{variant}:{solver_name}", "states": sum(m.nx for m in pr.models), "nodes": nodes,
            "build_s": build, "median_ipopt_s": med("ipopt_s"), "median_wall_s": med("wall_s"), "median_cpu_s": med("cpu_s"), "options": options or {},
            "median_iterations": med("iterations"), "statuses": [r["status"] for r in rows],
            "median_gap": med("gap"), "max_pin_defect": float(np.nanmax([r["pin_defect"] for r in rows])) if any(
                r["status"] != "failed" for r in rows) else float("nan"),
            "max_relative_defect": float(np.nanmax([r["relative_defect"] for r in rows])) if any(
                r["status"] != "failed" for r in rows) else float("nan"), "runs": rows}


def _json_object(flag: str, text: str) -> dict:
    try:
        value = json.loads(text)
        if not isinstance(value, dict):
            raise ValueError("not an object")
    except ValueError as exc:
        raise SystemExit(f"{flag}: expected a JSON object, got {text!r} ({exc})") from None
    return value


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default=DEFAULT_CASES)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--nodes", type=int, default=30)
    ap.add_argument("--max-iter", type=int, default=500)
    ap.add_argument("--certify", action="store_true")
    ap.add_argument("--solver-options", default="{}", metavar="JSON",
                    help='extra solver options for every case, e.g. \'{"theta_mode": "nodes"}\'')
    ap.add_argument("--problem", default="{}", metavar="JSON",
                    help='problem overrides for every case, e.g. \'{"nodes": 7, "intervals": 10, "theta_pieces": 5}\'')
    ap.add_argument("--chain", action="store_true", help="warm start each state from the previous solution")
    ap.add_argument("--labels", default="{}", metavar="JSON",
                    help='solver options per case label, e.g. \'{"old": {"ipopt": {"mu_strategy": "monotone"}}}\'')
    ap.add_argument("--json", default=str(Path(__file__).resolve().parent / "results" / "bench_robots.json"))
    a = ap.parse_args()
    options = _json_object("--solver-options", a.solver_options)
    problem = _json_object("--problem", a.problem)
    labels = _json_object("--labels", a.labels)
    results = []
    print(f"load average {os.getloadavg()[0]:.1f}; wall and ipopt times inflate with load, cpu less so")
    print(f"{'case':32s} {'nx':>3s} {'N':>3s} {'build':>7s} {'ipopt':>8s} {'wall':>8s} {'cpu':>8s} {'iter':>5s} {'gap':>9s} {'defect':>9s} {'rel':>9s} statuses")
    for case in a.cases.split(","):
        name, _, label = case.partition("@")
        try:
            system, variant, solver = name.split(":")
        except ValueError:
            raise SystemExit(f"--cases: expected system:variant:solver[@label], got {case!r}") from None
        if label and label not in labels:
            raise SystemExit(f"--cases: label {label!r} of {case!r} is not in --labels (has: {sorted(labels)})")
        extra = dict(labels.get(label, {}))
        extra_problem = extra.pop("problem", {})
        if not isinstance(extra_problem, dict):
            raise SystemExit(f"--labels: {label}.problem must be a JSON object, got {extra_problem!r}")
        r = run_case(system, variant, solver, a.nodes, a.repeats, a.certify, a.max_iter,
                     {**options, **extra}, {**problem, **extra_problem}, a.chain)
        if label:
            r["case"] = case
        results.append(r)
        print(f"{r['case']:32s} {r['states']:3d} {r['nodes']:3d} {r['build_s']:7.2f} {r['median_ipopt_s']:8.3f} "
              f"{r['median_wall_s']:8.3f} {r['median_cpu_s']:8.3f} {r['median_iterations']:5.0f} {r['median_gap']:9.3g} "
              f"{r['max_pin_defect']:9.2g} {r['max_relative_defect']:9.2g} {','.join(r['statuses'])}", flush=True)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    with open(a.json, "w") as fh:
        json.dump(results, fh, indent=1, default=float)
    print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
