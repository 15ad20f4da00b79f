"""KKT sensitivity (offline.solvers.base.KKTSensitivity) on one biped3 robust MCP solve:
the KKT system's size, nnz and rank, which solve path is taken, its time and peak memory,
and a finite-difference check of du/dx0 against re-solves from x0 ± h·e_i.

    nice -n 5 .venv/bin/python benchmarks/bench_kkt_sensitivity.py --capture   # solve once, store the KKT inputs
    nice -n 5 .venv/bin/python benchmarks/bench_kkt_sensitivity.py             # before vs after: time, memory
    nice -n 5 .venv/bin/python benchmarks/bench_kkt_sensitivity.py --fd        # du/dx0 vs re-solves from x0 ± h

"before" is the active set of the multipliers alone (|λ| > 1e-7, the rule until 2026-12-22);
"after" is KKTSensitivity.active_set (also on the bound). Each runs in its own process for
its peak resident memory. Results: benchmarks/results/kkt_sensitivity/*.json.
"""

from __future__ import annotations

import argparse
import json
import pickle
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).with_name("results") / "kkt_sensitivity"
X0 = [0.01, 0.02, -0.01, 0.1, 0.2, -0.1]


def build(scenario: str):
    from clients.sim.builders import _robust_solver
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context

    sc = get_scenario(scenario)
    problem = Context().problem(sc, robust=True)
    return _robust_solver(sc).build(problem)


def capture(scenario: str, x0) -> None:
    """Solve once with sensitivity=True; the KKT inputs of every call are stored and the
    sensitivity itself is skipped (zeros)."""
    import offline.solvers.base as base

    calls, solver_ref = [], []
    orig = base.KKTSensitivity.__call__

    def grab(self, x, p, lam_g, lam_x, lbg, ubg, lbx, ubx):
        import casadi as ca
        import scipy.sparse as sp

        d = {k: np.asarray(v, float) for k, v in dict(x=x, p=p, lam_g=lam_g, lam_x=lam_x, lbg=lbg, ubg=ubg,
                                                             lbx=lbx, ubx=ubx).items()}
        out = self.fn(x, p, lam_g)
        d["mats"] = [sp.csc_matrix(ca.DM(m).sparse()) for m in out[:4]]
        d["g"] = np.asarray(out[4]).ravel()
        d["blocks"] = dict(solver_ref[0].x.blocks) if len(x) == solver_ref[0].x.vec().size1() else None
        calls.append(d)
        return np.zeros((len(x), len(p)))

    base.KKTSensitivity.__call__ = grab
    solver = build(scenario)
    solver_ref.append(solver)
    t0 = time.perf_counter()
    sol = solver.solve(np.asarray(x0, float), sensitivity=True)
    dt = time.perf_counter() - t0
    base.KKTSensitivity.__call__ = orig
    print(sol.summary(), f"{dt:.1f} s, {len(calls)} sensitivity calls")
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / f"capture-{scenario}.pkl", "wb") as f:
        pickle.dump({"calls": calls, "x0": list(x0), "solve_s": dt, "status": sol.status}, f)



def _one(scenario: str, rule: str, call: int = -1) -> dict:
    """One sensitivity solve of the captured KKT system (run in a child process)."""
    import resource

    import scipy.sparse as sp
    from scipy.sparse.csgraph import structural_rank

    from offline.solvers.base import KKTSensitivity, solve_kkt

    with open(OUT / f"capture-{scenario}.pkl", "rb") as f:
        d = pickle.load(f)["calls"][call]
    H, A, Bp, Gp = d["mats"][:4]
    if rule == "before":
        tol = 1e-7
        act_g = np.flatnonzero((d["lbg"] == d["ubg"]) | (np.abs(d["lam_g"]) > tol))
        free = np.flatnonzero(np.abs(d["lam_x"]) <= tol)
    else:
        act_g, free = _rules().active_set(d["g"], d["lam_g"], d["lam_x"], d["lbg"], d["ubg"], d["x"], d["lbx"], d["ubx"])
    Hf, Af = H[free][:, free], A[act_g][:, free]
    kkt = sp.bmat([[Hf, Af.T], [Af, None]], format="csc")
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    sol, path = solve_kkt(Hf, Af, Bp[free], Gp[act_g])
    dt = time.perf_counter() - t0
    rhs = -sp.vstack([Bp[free], Gp[act_g]]).toarray()
    du = np.zeros((H.shape[0], Bp.shape[1]))
    du[free] = sol[: free.size]
    np.save(OUT / f"dx-{scenario}-{rule}.npy", du)
    ineq = d["lbg"] != d["ubg"]
    return {"rule": rule, "n_x": int(H.shape[0]), "n_g": int(A.shape[0]), "free": int(free.size),
            "active_eq": int((~ineq[act_g]).sum()), "active_ineq": int(ineq[act_g].sum()),
            "kkt_n": int(kkt.shape[0]), "kkt_nnz": int(kkt.nnz), "structural_rank": int(structural_rank(kkt)),
            "path": path, "time_s": dt, "residual": float(np.linalg.norm(kkt @ sol - rhs)),
            "peak_rss_mb_before_solve": rss0 / 1024, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def _rules():
    from offline.solvers.base import KKTSensitivity

    k = KKTSensitivity.__new__(KKTSensitivity)
    k.active_tol, k.bound_tol = 1e-7, 1e-7
    return k


def compare(scenario: str, call: int = -1) -> None:
    import subprocess
    import sys

    rows = []
    for rule in ("before", "after"):
        out = subprocess.run([sys.executable, __file__, "--scenario", scenario, "--one", rule, "--call", str(call)], capture_output=True,
                             text=True, check=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
    a, b = (np.load(OUT / f"dx-{scenario}-{r}.npy") for r in ("before", "after"))
    keys = ["rule", "free", "active_eq", "active_ineq", "kkt_n", "kkt_nnz", "structural_rank", "path", "time_s",
            "residual", "peak_rss_mb"]
    print(" | ".join(keys))
    for r in rows:
        print(" | ".join(f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for k in keys))
    diff = float(np.max(np.abs(a - b)))
    print(f"max |dx/dx0 before − after| = {diff:.3g}")
    (OUT / f"compare-{scenario}.json").write_text(json.dumps({"scenario": scenario, "call": call, "rows": rows, "x0": _x0_of(scenario),
                                                              "max_abs_diff": diff}, indent=1))


def _x0_of(scenario: str) -> list:
    with open(OUT / f"capture-{scenario}.pkl", "rb") as f:
        return pickle.load(f)["x0"]


def finite_differences(scenario: str, h: float, x0) -> None:
    """du/dx0 of KKTSensitivity (at the nodes) against (u(x0 + h·e_i) − u(x0 − h·e_i)) / 2h,
    each re-solve warm-started from the solution at x0."""
    solver = build(scenario)
    x0 = np.asarray(x0, float)
    t0 = time.perf_counter()
    base = solver.solve(x0, sensitivity=True)
    t_sens = time.perf_counter() - t0
    t0 = time.perf_counter()
    solver.solve(x0)
    t_plain = time.perf_counter() - t0
    S = base.sensitivity  # (N, m, n)
    cols = []
    for i in range(len(x0)):
        e = np.zeros_like(x0)
        e[i] = h
        up, dn = solver.solve(x0 + e, warm_start=base), solver.solve(x0 - e, warm_start=base)
        fd = (up.u - dn.u) / (2 * h)
        err = float(np.max(np.abs(S[:, :, i] - fd)))
        cols.append({"i": i, "status": [up.status, dn.status], "max_abs_fd": float(np.max(np.abs(fd))),
                     "max_abs_err": err, "rel_err": err / max(float(np.max(np.abs(fd))), 1e-12)})
        print(f"x0[{i}]: |fd|max {cols[-1]['max_abs_fd']:.4g}  |sens − fd|max {err:.3g}  rel {cols[-1]['rel_err']:.3g}  "
              f"({up.status}, {dn.status})", flush=True)
    print(f"solve with sensitivity {t_sens:.1f} s, without {t_plain:.1f} s; status {base.status}")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"fd-{scenario}.json").write_text(json.dumps({"scenario": scenario, "x0": list(x0), "h": h, "status": base.status,
                                                         "solve_with_sensitivity_s": t_sens, "solve_s": t_plain,
                                                         "columns": cols}, indent=1))


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="biped3-s2")
    ap.add_argument("--capture", action="store_true")
    ap.add_argument("--fd", action="store_true")
    ap.add_argument("--h", type=float, default=1e-4)
    ap.add_argument("--one", choices=("before", "after"))
    ap.add_argument("--call", type=int, default=-1, help="which captured sensitivity call (θ round); -1: the last")
    ap.add_argument("--x0", default=",".join(map(str, X0)))
    a = ap.parse_args()
    if a.capture:
        capture(a.scenario, [float(v) for v in a.x0.split(",")])
    elif a.one:
        print(json.dumps(_one(a.scenario, a.one, a.call)))
    elif a.fd:
        finite_differences(a.scenario, a.h, [float(v) for v in a.x0.split(",")])
    else:
        compare(a.scenario, a.call)
