"""atlas15: when does the push bound bind? The L2 gain from the torso push to the cost's
output per horizon, held open loop and under the stand's LQR, against atlas15's γ.

The robust problem's inner max_w ½∫(‖h‖²_Q + ‖u‖²_R − γ²‖w‖²) dt is concave near the
stand, with the worst push inside the bound and the same for every bound, when γ is above
the gain (``offline.systems.atlas15.push_gain``, on the double-support linearisation);
below it the push grows to the bound. Table 1: the gain per horizon, open loop (the plan's
torques held) and under the LQR of the problem's weights with R scaled by ``--r-scales``.
Table 2: the spectral radius of the LQR sampled with a zero-order hold (< 1: stable), which
says how fine a sampled feedback's grid must be.

``--check T:γ:w̄`` (repeatable) also runs the nonlinear best response (single shooting on
the compliant ground, 150 pieces, ``--substeps`` RK4 steps each, starts from θ = +10 kg)
against the nominal plan of the quiet stand over T, played through the stand's LQR about
the plan's own states, u = sat(v + K(x − x_plan)) (``offline.models.feedback.with_tracking``,
R scaled by ``--check-r-scale``): the mean |w_x| over the horizon against w̄ tells whether
the push went to the bound. Also reported: the plan's unpushed cost on the compliant ground,
held open loop, tracked, and in ``with_feedback``'s form (x̄ re-integrated under the plan's
torques), with the first fine piece where that run is not finite (over 0.5 s the held plan
falls, x̄ with it, which is why the check tracks x_plan).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_atlas15_push_gain.py
    PYTHONPATH=. .venv/bin/python benchmarks/bench_atlas15_push_gain.py --check 0.1:0.01:20 --check 0.1:0.01:100

Writes benchmarks/results/atlas15_push_gain.json (``--out``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy.linalg import expm

from offline.systems import atlas15


def sampled_radius(r_scale: float, Ts: float, Q, R) -> float:
    """Spectral radius of the double-support linearisation under its LQR held over Ts."""
    A, B, _, _ = atlas15.double_support_linearisation()
    K = atlas15.stand_lqr(Q, r_scale * np.asarray(R, float))[0]
    n, m = A.shape[0], B.shape[1]
    E = expm(np.block([[A, B], [np.zeros((m, n + m))]]) * Ts)
    return float(np.abs(np.linalg.eigvals(E[:n, :n] - E[:n, n:] @ K)).max())


def check(T: float, gamma: float, wbar: float, r_scale: float, substeps: int, max_iter: int) -> dict:
    """Nonlinear best response against the tracked nominal plan (module docstring)."""
    from offline.certify import BestResponse, Scenario
    from offline.models.contact import compliant_problem
    from offline.models.feedback import with_feedback, with_tracking
    from offline.solvers import make_solver

    x0 = atlas15.stand_state()
    pr = atlas15.SYSTEM.problem("contact", horizon=T, nodes=6, intervals=5, gamma=gamma,
                                w_lb=[-wbar, -wbar / 4], w_ub=[wbar, wbar / 4])
    c = time.process_time()
    sol = make_solver("nominal", certify=False, max_iter=400).build(pr).solve(x0)
    nominal_s = time.process_time() - c
    if not sol.success:
        return {"T": T, "gamma": gamma, "wbar": wbar, "status": f"nominal plan: {sol.status}"}
    Q, R = np.asarray(pr.spec.Q), np.asarray(pr.spec.R)
    plant = compliant_problem(pr)
    tp = with_tracking(plant, atlas15.stand_gain(Q, r_scale * R))
    held = BestResponse(plant, intervals=150, substeps=substeps, method="single-shooting", cold_starts="theta_ub",
                        max_iter=max_iter, graph="mx")
    br = BestResponse(tp, intervals=150, substeps=substeps, method="single-shooting", cold_starts="theta_ub",
                      max_iter=max_iter, graph="mx")
    nodes = tp.tracking_nodes(sol.u, sol.x[0])
    quiet = Scenario(np.zeros((150, pr.nw)), np.tile(pr.theta_nominal, (150, 1)))
    quiet_held = held.evaluate(x0, held.controls(sol.t, sol.u), quiet)[0]
    quiet_tracked = br.evaluate(x0, br.controls(sol.t, nodes), quiet)[0]
    fp = with_feedback(plant, K=tp.K)  # the x̄ form: x̄ re-integrated under the plan's torques
    fb = BestResponse(fp, intervals=150, substeps=substeps, method="single-shooting", cold_starts="theta_ub",
                      max_iter=max_iter, graph="mx")
    quiet_xbar, _, xbar_states = fb.evaluate(fp.lift_state(x0), fb.controls(sol.t, sol.u), quiet)
    bad = np.flatnonzero(~np.isfinite(xbar_states[0]).all(axis=1))
    c = time.process_time()
    res = br.solve(x0, sol.t, nodes)
    w = res.scenario.w
    return {"T": T, "gamma": gamma, "wbar": wbar, "r_scale": r_scale, "substeps": substeps,
            "gain": atlas15.push_gain(T, Q, R, r_scale), "nominal_cost": sol.cost, "nominal_cpu_s": nominal_s,
            "unpushed_cost_held": quiet_held, "unpushed_cost_tracked": quiet_tracked,
            "unpushed_cost_xbar_form": quiet_xbar, "xbar_form_first_nonfinite_piece": int(bad[0]) if bad.size else None,
            "worst_cost": res.cost, "best_response_cpu_s": time.process_time() - c,
            "iterations": res.per_start_iterations, "stop": [t.get("status") for t in res.per_start_times],
            "mean_abs_wx": float(np.abs(w[:, 0]).mean()), "share_at_bound": float(np.mean(np.abs(w[:, 0]) > 0.99 * wbar)),
            "impulse_x_Ns": float(w[:, 0].sum() * T / w.shape[0]), "theta": float(res.scenario.theta.mean()),
            "finite": bool(np.all(np.isfinite(res.states[0])))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", nargs="+", type=float, default=[0.05, 0.1, 0.25, 0.5, 1.0])
    ap.add_argument("--r-scales", nargs="+", type=float, default=[1.0, 100.0])
    ap.add_argument("--samples", nargs="+", type=float, default=[0.002, 0.005, 0.01, 0.025])
    ap.add_argument("--check", action="append", default=[], metavar="T:GAMMA:WBAR")
    ap.add_argument("--check-r-scale", type=float, default=1.0)
    ap.add_argument("--substeps", type=int, default=0, help="RK4 steps per piece; 0: ≤ 70 µs steps")
    ap.add_argument("--max-iter", type=int, default=60)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/atlas15_push_gain.json"))
    args = ap.parse_args()
    spec = atlas15.default_spec("contact")
    Q, R = np.asarray(spec.Q), np.asarray(spec.R)
    out = {"gamma_default": spec.gamma, "gains": [], "sampled": [], "checks": []}
    print(f"atlas15 γ = {spec.gamma:g}; L2 gain push → cost output (the push binds for γ below it)")
    print(f"{'T (s)':>6} {'held':>10} " + " ".join(f"{'LQR R×' + format(r, 'g'):>10}" for r in args.r_scales))
    for T in args.horizons:
        row = {"T": T, "held": atlas15.push_gain(T, Q, R), **{f"lqr_r{r:g}": atlas15.push_gain(T, Q, R, r)
                                                              for r in args.r_scales}}
        out["gains"].append(row)
        print(f"{T:6.3g} {row['held']:10.4g} " + " ".join(f"{row[f'lqr_r{r:g}']:10.4g}" for r in args.r_scales))
    A, B, _, _ = atlas15.double_support_linearisation()
    grow = float(np.linalg.eigvals(A).real.max())
    out["held_growth_rate"] = grow
    print(f"\nheld stand: fastest growth {grow:.3g} 1/s (e-fold {1e3 / grow:.3g} ms)")
    for r in args.r_scales:
        fast = float(np.abs(np.linalg.eigvals(A - B @ atlas15.stand_lqr(Q, r * R)[0])).max())
        out[f"lqr_r{r:g}_fastest"] = fast
        print(f"LQR R × {r:g}: fastest closed-loop mode {fast:.4g} 1/s")
    print("\nspectral radius of the LQR sampled every Ts (< 1: stable)")
    print(f"{'R ×':>6} " + " ".join(f"{'Ts=' + format(1e3 * s, 'g') + ' ms':>11}" for s in args.samples))
    for r in args.r_scales:
        row = {"r_scale": r, **{f"{s:g}": sampled_radius(r, s, Q, R) for s in args.samples}}
        out["sampled"].append(row)
        print(f"{r:6g} " + " ".join(f"{row[f'{s:g}']:11.3f}" for s in args.samples))
    for item in args.check:
        T, gamma, wbar = (float(v) for v in item.split(":"))
        substeps = args.substeps or int(np.ceil(T / 150 / 70e-6))
        row = check(T, gamma, wbar, args.check_r_scale, substeps, args.max_iter)
        out["checks"].append(row)
        print(f"\ncheck T={T:g} γ={gamma:g} w̄={wbar:g}: " + json.dumps(row, default=float))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1, default=float))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
