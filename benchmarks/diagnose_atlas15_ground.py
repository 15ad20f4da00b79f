"""Why atlas15's compliant ground cannot be integrated by RK4 at the exchange solver's steps.

From the stand after a forward torso impulse ``--push`` (N·s), under the stand torques
(:func:`offline.systems.atlas15.stand_torques`, constant) and under zero torques, over
``--horizon`` seconds, the compliant plant of the atlas15 contact problem
(:func:`offline.models.contact.compliant_problem`):

* a reference run by Radau IIA (:func:`offline.models.contact.compliant_run`, tolerance
  10⁻⁷) and the stiffest mode seen along it (spectral radius of ∂f/∂x, 1/s);
* fixed-step RK4 of the same right-hand side for several steps, the error at the end
  against the reference (NaN: the recursion overflowed) and the step's h·ρ;
* the states at the scenario-grid boundaries of one RK4 step per piece (``--pieces``),
  i.e. the run the exchange solver once took as its first guess;
* for comparison, the spectral radius of the epigraph's own contact copy (rigid model,
  forces held at the stand load).

    PYTHONPATH=. nice -n 5 .venv/bin/python benchmarks/diagnose_atlas15_ground.py

Writes benchmarks/results/atlas15_ground.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import casadi as ca
import numpy as np

from offline.systems.atlas15 import stand_load, stand_torques
from clients.sim.atlas_strategies import impulse_state
from offline.models.contact import RK4_REAL_LIMIT, compliant_problem, compliant_run
from offline.systems import atlas15


def rk4(f, x0, horizon: float, n: int) -> tuple[np.ndarray, list[float]]:
    """n RK4 steps; the state's max |x| after each step."""
    h, x, sizes = horizon / n, np.asarray(x0, float).copy(), []
    with np.errstate(all="ignore"):
        for _ in range(n):
            k1 = f(x)
            k2 = f(x + h / 2 * k1)
            k3 = f(x + h / 2 * k2)
            k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            sizes.append(float(np.max(np.abs(x))))
    return x, sizes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--push", type=float, default=10.0)
    ap.add_argument("--horizon", type=float, default=0.05)
    ap.add_argument("--pieces", type=int, default=10)
    ap.add_argument("--steps", type=int, nargs="+", default=[10, 40, 150, 300, 600, 1200])
    args = ap.parse_args()
    pr = atlas15.SYSTEM.problem("contact", horizon=args.horizon, nodes=4, intervals=2)
    c = pr.extras["contact"]
    m = compliant_problem(pr, c).models[0]
    x0 = impulse_state(args.push)
    n = atlas15.N
    out = {"args": vars(args), "cases": {}}
    for name, u in (("stand torques", stand_torques(x0[:n])), ("zero torques", np.zeros(n))):
        ref = compliant_run(c, m, x0, lambda t, u=u: u, np.zeros((1, 2)), np.zeros((1, 1)), [0.0, args.horizon])
        f = lambda x, u=u: np.asarray(m.f(x, u, np.zeros(2), 0.0, 0.0)).ravel()  # noqa: E731
        rows = []
        for k in args.steps:
            xe, _ = rk4(f, x0, args.horizon, k)
            h = args.horizon / k
            err = float(np.max(np.abs(xe - ref.states[-1])))
            rows.append({"steps": k, "h_s": h, "h_rho": h * ref.stiffness, "error": err if np.isfinite(err) else None})
        _, sizes = rk4(f, x0, args.horizon, args.pieces)
        out["cases"][name] = {"stiffness_per_s": ref.stiffness, "rk4_step_limit_s": ref.rk4_step_limit(),
                              "rk4": rows, "one_step_per_piece_max_abs_x": sizes}
        print(f"{name}: stiffest mode {ref.stiffness:.3g} 1/s, RK4 stable for h ≤ {ref.rk4_step_limit():.3g} s")
        print(f"  {'steps':>6} {'h s':>9} {'h·ρ':>7} {'|x_RK4 − x_Radau| at the end':>30}")
        for r in rows:
            e = "NaN (overflow)" if r["error"] is None else f"{r['error']:.3g}"
            print(f"  {r['steps']:6d} {r['h_s']:9.3g} {r['h_rho']:7.2f} {e:>30}")
        print("  one RK4 step per scenario piece, max |x| at the boundaries:",
              " ".join(f"{s:.3g}" for s in sizes))
    # the epigraph's contact copy: rigid model, forces as inputs (held at the stand load)
    lam = np.zeros(c.nlam)
    lam[0::3] = stand_load() / c.force_scale
    xs = ca.SX.sym("x", 2 * n)
    J = ca.Function("J", [xs], [ca.jacobian(c.f(xs, stand_torques(x0[:n]), np.zeros(2), 0.0, 0.0, lam), xs)])
    rho = float(np.max(np.abs(np.linalg.eigvals(np.asarray(J(x0))))))
    out["rigid_copy_stiffness_per_s"] = rho
    print(f"epigraph contact copy (forces as inputs): spectral radius {rho:.3g} 1/s; "
          f"h·ρ at {args.horizon / args.pieces:.3g} s = {rho * args.horizon / args.pieces:.2f} (limit {RK4_REAL_LIMIT})")
    path = Path(__file__).resolve().parent / "results" / "atlas15_ground.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
