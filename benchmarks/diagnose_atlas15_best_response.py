"""atlas15's best response on the compliant ground, alone: one maximisation from the
w = 0, θ-nominal start against the nominal plan's control (the warm start of the robust
solve), multiple or single shooting (:class:`offline.certify.BestResponse`, ``method``).

Start: the stand after a forward impulse ``--push`` (N·s); w̄ = 20 N forward, ±5 N sideways;
0.05 s, 4 nodes × 2 intervals; fine grid 150 pieces × ``--substeps`` RK4 steps. Prints the
NLP's size (multiple shooting: IPOPT's header with ``--print-level 5``), the CPU time of a
forward run, of one cost-and-gradient evaluation (single shooting), of the build and of the
maximisation per NLP function, the cost reached and the peak resident memory.

    PYTHONPATH=. nice -n 15 .venv/bin/python benchmarks/diagnose_atlas15_best_response.py --method multiple-shooting --max-iter 5 --print-level 5
    PYTHONPATH=. nice -n 15 .venv/bin/python benchmarks/diagnose_atlas15_best_response.py --method single-shooting
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from clients.sim.atlas_strategies import impulse_state
from offline.certify import BestResponse, Scenario
from offline.models.contact import compliant_problem
from offline.solvers import make_solver
from offline.systems import atlas15


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", choices=["multiple-shooting", "single-shooting"], default="single-shooting")
    ap.add_argument("--push", type=float, default=10.0)
    ap.add_argument("--substeps", type=int, default=6)
    ap.add_argument("--max-iter", type=int, default=200, help="iteration cap of the maximisation")
    ap.add_argument("--print-level", type=int, default=0, help="IPOPT's (multiple shooting)")
    args = ap.parse_args()
    x0 = impulse_state(args.push)
    pr = atlas15.SYSTEM.problem("contact", horizon=0.05, nodes=4, intervals=2, w_lb=[-20, -5], w_ub=[20, 5])
    c0 = time.process_time()
    nom = make_solver("nominal", certify=False, max_iter=500).build(pr).solve(x0)
    print(f"nominal: {nom.status}, cost {nom.cost:.6g}, {time.process_time() - c0:.1f} s CPU", flush=True)
    plant = compliant_problem(pr, pr.extras["contact"])
    c0 = time.process_time()
    ipopt = {"hessian_approximation": "limited-memory", "print_level": args.print_level}
    br = BestResponse(plant, intervals=150, substeps=args.substeps, random_starts=0, graph="mx",
                      cold_starts="nominal,theta_ub", max_iter=args.max_iter, method=args.method,
                      ipopt=ipopt if args.method == "multiple-shooting" else None)
    print(f"build: {time.process_time() - c0:.1f} s CPU", flush=True)
    ust = br.controls(nom.t, nom.u)
    M = br.grid.intervals
    c0 = time.process_time()
    J = br.evaluate(x0, ust, Scenario(np.zeros((M, plant.nw)), np.zeros((M, plant.ntheta))))[0]
    print(f"forward run (w = 0, θ = 0): cost {J:.10g}, {time.process_time() - c0:.2f} s CPU", flush=True)
    if args.method == "single-shooting":
        b = br._solvers[0]
        params = np.concatenate([x0, ust.ravel(order="F"), np.zeros(M * plant.ntheta)])
        c0 = time.process_time()
        Jg, dJ = b["fg"](np.zeros(b["lbx"].size), params)
        print(f"cost and gradient: {float(Jg):.10g}, max |dJ/dz| {np.abs(np.asarray(dJ)).max():.3g}, "
              f"{time.process_time() - c0:.2f} s CPU", flush=True)
    c0 = time.process_time()
    res = br.solve(x0, nom.t, nom.u, full=False)
    print(f"maximisation: {time.process_time() - c0:.1f} s CPU, cost {res.cost:.10g}, "
          f"{res.iterations} iterations, per NLP function {res.per_start_times}", flush=True)
    w, th = res.scenario.w, res.scenario.theta
    print(f"worst case: max |w| {np.abs(w).max(axis=0)} N, θ in [{th.min():.3g}, {th.max():.3g}], "
          f"θ at its upper bound on {np.mean(np.isclose(th, br.th_ub)):.0%} of the pieces")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6:.2f} GB")


if __name__ == "__main__":
    main()
