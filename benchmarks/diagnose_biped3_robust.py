"""Why online robust RHC loses to nominal RHC on biped3: short closed loops with every
replan logged, and ablations of the robust controller's design.

Each *arm* runs the first ``--duration`` seconds of a biped3 scenario with one controller
and records, per replan: the state, the solve's status / certificate / θ(t) signals
(carried in and handed on), the plan's torques over the first replan period, the nominal
plan's from the same state, and the jump from the previous plan (what the previous plan
would have played over the same period). One JSON per arm under
``benchmarks/results/diagnose_biped3_robust/`` (an arm already there is skipped:
resumable); ``--plot`` draws the arms side by side.

    nice -n 5 python benchmarks/diagnose_biped3_robust.py --arm nominal --arm robust-v4 --duration 0.5
    python benchmarks/diagnose_biped3_robust.py --plot docs/findings/biped3-robust-rhc.png
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from clients.sim.catalog import get_scenario
from clients.sim.context import Context
from clients.sim.controllers import plan_values
from clients.sim.runner import build_controller, simulate

OUT = Path(__file__).with_name("results") / "diagnose_biped3_robust"
#: the stored open-loop worst-case w of S3/S4 (an exchange solve of minutes otherwise)
STORED_WORST_CASE = Path(__file__).resolve().parents[1] / "docs" / "results" / "worst_case"
WORST_CASE_DIR = OUT / "worst_case"


def _seed_worst_case(sc, ctx) -> None:
    """Copy the report's stored worst-case solve (docs/results/worst_case) under this
    scenario's key into this script's own directory, where new solves are written."""
    from clients.sim.runner import worst_case_key

    if "worst_case" not in (sc.disturbance.kind, sc.theta.kind):
        return
    key, _ = worst_case_key(sc, ctx)
    stored, target = STORED_WORST_CASE / f"{key}.json", WORST_CASE_DIR / f"{key}.json"
    if stored.exists() and not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(stored, target)
        print(f"worst case: reusing {stored.name}")


#: arm → (controller name, robust_options update, robust_problem update, controller attributes)
ARMS = {
    "nominal": ("nominal-rhc", {}, {}, {}),
    "lqr": ("lqr", {}, {}, {}),
    # the nominal solver on the robust controller's mesh (10 × 7 LGL): transcription vs robustness
    "nominal-mesh": ("nominal-mesh", {}, {}, {}),
    # the same, planning for the robust plans' worst vertex (torso 75 kg) on the 65 kg plant
    "nominal-heavy": ("nominal-mesh", {}, {"theta_nominal": [10.0]}, {}),
    "robust-v4": ("robust-rhc", {}, {}, {}),
    "robust-cold": ("robust-rhc-cold", {}, {}, {}),
    "robust-const": ("robust-rhc", {"theta_class": {"kind": "constant"}}, {}, {}),
    "robust-pieces5": ("robust-rhc", {"theta_class": {"kind": "piecewise", "pieces": 5}}, {}, {}),
    "robust-rate": ("robust-rhc", {"theta_class": {"kind": "rate", "pieces": 5, "rate": [10 * np.pi]}}, {}, {}),
    "robust-fallback": ("robust-rhc", {}, {}, {"fallback": "nominal"}),
    "robust-const-fallback": ("robust-rhc", {"theta_class": {"kind": "constant"}}, {}, {"fallback": "nominal"}),
    # feedback min–max (offline.models.feedback): u = v + K(x − x̄), K the LQR gain
    "fb-nominal": ("feedback-nominal-rhc", {}, {}, {}),
    "fb-v4": ("feedback-rhc", {}, {}, {}),
    "fb-const": ("feedback-rhc", {"theta_class": {"kind": "constant"}}, {}, {}),
    "fb-rate": ("feedback-rhc", {"theta_class": {"kind": "rate", "pieces": 5, "rate": [10 * np.pi]}}, {}, {}),
    "fb-const-fallback": ("feedback-rhc", {"theta_class": {"kind": "constant"}}, {}, {"fallback": "nominal"}),
    # the two-model (input-filter) design in feedback form, as benchmarks/bench_two_model.py --feedback solves it
    "fb-mm-const": ("feedback-mm-filter-rhc", {"theta_class": {"kind": "constant"}, "control_modes": 3}, {}, {}),
}

#: feedback arms with another gain: arm → (base arm, r_scale of lqr_gain)
FEEDBACK_GAINS = {
    "fb-const-soft": ("fb-const", 100.0),
}


def _arm(arm: str) -> tuple:
    return ARMS[FEEDBACK_GAINS[arm][0]] if arm in FEEDBACK_GAINS else ARMS[arm]


def _scenario(name: str, arm: str, duration: float):
    sc = get_scenario(name)
    _, ropt, rprob, _ = _arm(arm)
    cs = sc.controllers.model_copy(update={
        "robust_options": {**sc.controllers.robust_options, **ropt},
        "robust_problem": {**sc.controllers.robust_problem, **rprob},
    })
    return sc.model_copy(update={"controllers": cs, "duration": duration})


class _Logger:
    """Wraps a built solver's ``solve``: every replan's numbers go to ``log``."""

    def __init__(self, ctrl, nominal, period: float, dt: float, partial: Path | None = None) -> None:
        self.ctrl, self.nominal, self.period, self.dt = ctrl, nominal, period, dt
        self.partial = partial  # every replan's record is appended here as it comes (JSON lines)
        self.log: list[dict] = []
        self.grid = np.arange(int(round(period / dt))) * dt
        self._solve = ctrl.built.solve
        self._prev = None  # (t, plan t, plan u) of the last adopted plan
        ctrl.built.solve = self

    def __call__(self, x, warm_start=None, sensitivity=False):
        from offline.models.feedback import FeedbackProblem

        t_now = self.ctrl._t_next if np.isfinite(self.ctrl._t_next) else 0.0
        carried = len(warm_start.extras.get("theta_signals", [])) if warm_start is not None else 0
        c0 = time.perf_counter()
        sol = self._solve(x, warm_start=warm_start, sensitivity=sensitivity)
        wall = time.perf_counter() - c0
        pr = self.ctrl.problem
        fb = isinstance(pr, FeedbackProblem)
        nom = self.nominal.solve(np.asarray(x)[: pr.n_plant] if fb else x)
        rec = {
            "t": float(t_now), "x": np.asarray(x, float).tolist(), "status": sol.status, "message": sol.message[:300],
            "cost": float(sol.cost), "worst_case": float(sol.worst_case_cost), "gap": float(sol.gap),
            "wall_s": wall, "signals_in": carried,
            "signals_out": [np.asarray(s).tolist() for s in sol.extras.get("theta_signals", [])],
            "rounds": sol.extras.get("theta_rounds", []),
            "u_first": plan_values(sol.t, sol.u, self.grid).tolist() if sol.success else None,
            "u_nominal_first": plan_values(nom.t, nom.u, self.grid).tolist(),
            "nominal_cost": float(nom.cost),
        }
        if sol.success and fb:
            # the played control of the plan's reported (worst) scenario: v + K(x − x̄)
            z = plan_values(sol.t, sol.x[0], self.grid)
            rec["u_first_feedforward"] = rec["u_first"]
            rec["u_first"] = [pr.played(zz, np.asarray(vv)).tolist() for zz, vv in zip(z, rec["u_first"])]
        if sol.success:
            from library_db.trajectory import interpolate

            rec["u_first_mesh"] = interpolate(sol.t, sol.u, self.grid).tolist()
            rec["theta_plan"] = np.asarray(sol.theta, float)[:, 0].tolist()
            rec["plan_t"] = np.asarray(sol.t, float).tolist()
        if self._prev is not None and sol.success:
            t0, tn, un = self._prev
            rec["u_prev_same_window"] = plan_values(tn, un, self.grid + (t_now - t0)).tolist()
        if sol.success:
            self._prev = (t_now, sol.t, sol.u)
        self.log.append(rec)
        if self.partial is not None:
            with self.partial.open("a") as fh:
                fh.write(json.dumps(rec) + "\n")
        print(f"  replan t={t_now:.2f} status={sol.status} cost={sol.cost:.4g} worst={sol.worst_case_cost:.4g} "
              f"gap={sol.gap:.3g} signals in={carried} out={len(rec['signals_out'])} wall={wall:.1f}s "
              f"max|u0.1|={np.max(np.abs(rec['u_first'])) if rec['u_first'] else float('nan'):.0f} "
              f"nominal max|u0.1|={np.max(np.abs(rec['u_nominal_first'])):.0f}", flush=True)
        return sol


def run_arm(scenario_name: str, arm: str, duration: float, partial: Path | None = None) -> dict:
    from offline.solvers import make_solver

    sc = _scenario(scenario_name, arm, duration)
    from clients.sim.systems import default_registry

    registry = default_registry()
    ctx = Context(worst_case_dir=WORST_CASE_DIR, registry=registry)
    _seed_worst_case(sc, ctx)
    name, _, _, attrs = _arm(arm)
    if arm in FEEDBACK_GAINS:
        from clients.sim.builders import _robust_solver
        from clients.sim.controllers import FeedbackRHC
        from offline.models.feedback import with_feedback

        ctrl = FeedbackRHC(name, with_feedback(ctx.problem(sc, robust=True), r_scale=FEEDBACK_GAINS[arm][1]),
                           _robust_solver(sc), sc.replan_period, control_period=sc.control_period)
    elif name == "nominal-mesh":
        from clients.sim.controllers import OnlineRHC

        ctrl = OnlineRHC(name, ctx.problem(sc, robust=True), make_solver("nominal", max_iter=300, certify=False), sc.replan_period,
                         control_period=sc.control_period)
    else:
        ctrl = build_controller(name, sc, ctx)
    for k, v in attrs.items():
        setattr(ctrl, k, v)
    nominal = make_solver("nominal", max_iter=300, certify=False).build(ctx.problem(sc))
    logger = _Logger(ctrl, nominal, sc.replan_period, sc.control_period, partial) if hasattr(ctrl, "built") else None
    c0 = time.perf_counter()
    rec = simulate(sc, ctrl, ctx)
    out = {
        "scenario": scenario_name, "arm": arm, "controller": name, "duration": duration,
        "robust_options": sc.controllers.robust_options, "robust_problem": sc.controllers.robust_problem,
        "attrs": attrs, "wall_s": time.perf_counter() - c0, "metrics": rec.metrics,
        "stats": rec.controller_stats, "t": rec.t.tolist(), "x": rec.x.tolist(), "u": rec.u.tolist(),
        "replans": logger.log if logger else [],
    }
    return out


#: θ classes of the replay (robust_options["theta_class"]; "v4" is the scenario's own)
REPLAY_CLASSES = {
    "v4": None,
    "constant": {"kind": "constant"},
    "rate": {"kind": "rate", "pieces": 5, "rate": [10 * np.pi]},
}


def replay(scenario_name: str, x0: np.ndarray, classes: list[str]) -> list[dict]:
    """One cold robust replan from ``x0`` per θ class, and the nominal plan from ``x0``
    certified against the same class (what the robust plan buys against that adversary)."""
    from offline.certify import certify
    from offline.models.uncertainty import ThetaClass
    from offline.solvers import make_solver

    sc = get_scenario(scenario_name)
    ctx = Context()
    pr = ctx.problem(sc, robust=True)
    cs = sc.controllers
    nominal = make_solver("nominal", max_iter=300).build(pr).solve(x0)
    grid = np.arange(int(round(sc.replan_period / sc.control_period))) * sc.control_period
    out = []
    for name in classes:
        cls = REPLAY_CLASSES[name]
        opts = {**cs.solver_options, **cs.robust_options, **({"theta_class": cls} if cls else {})}
        spec = make_solver(cs.robust_solver, **opts)
        c0 = time.perf_counter()
        sol = spec.build(pr).solve(x0)
        wall = time.perf_counter() - c0
        import copy

        nom = copy.deepcopy(nominal)
        worst_nom, _ = certify(pr, nom, **spec.certificate())
        rec = {"class": name, "theta_class": (ThetaClass(**cls) if cls else ThetaClass()).describe(),
               "status": sol.status, "cost": float(sol.cost), "worst_case": float(sol.worst_case_cost),
               "gap": float(sol.gap), "wall_s": wall,
               "max_u_first": np.abs(plan_values(sol.t, sol.u, grid)).max(axis=0).tolist() if sol.success else None,
               "max_u_plan": np.abs(sol.u).max(axis=0).tolist() if sol.success else None,
               "nominal_max_u_first": np.abs(plan_values(nominal.t, nominal.u, grid)).max(axis=0).tolist(),
               "nominal_cost": float(nominal.cost), "nominal_worst_case": float(worst_nom),
               "signals": len(sol.extras.get("theta_signals", []))}
        print(f"  {name:<9} {rec['status']:<13} claim={rec['cost']:.4g} worst={rec['worst_case']:.4g} "
              f"max|u|(0.1 s)={np.round(rec['max_u_first'] or [np.nan], 0)} nominal: worst={worst_nom:.4g} "
              f"max|u|(0.1 s)={np.round(rec['nominal_max_u_first'], 0)} signals={rec['signals']} wall={wall:.0f}s",
              flush=True)
        out.append(rec)
    return out


def summary(d: dict) -> str:
    u = np.abs(np.asarray(d["u"]))
    x = np.abs(np.asarray(d["x"]))
    reps = d["replans"]
    st = {}
    for r in reps:
        st[r["status"]] = st.get(r["status"], 0) + 1
    jumps = [np.max(np.abs(np.asarray(r["u_first"])[0] - np.asarray(r["u_prev_same_window"])[0]))
             for r in reps if r.get("u_prev_same_window") and r["u_first"]]
    return (f"{d['arm']:<22} ok={d['metrics'].get('success')} cost={d['metrics']['cost']:.4g} max|u|={u.max():.0f} max|dq|={x[:, 3:].max():.2f} "
            f"max|q|={x[:, :3].max():.3f} statuses={st} mean jump at replan={np.mean(jumps) if jumps else float('nan'):.0f} "
            f"mean replan={d['stats'].get('solve_time_mean_s') or 0:.2f}s wall={d['wall_s']:.0f}s")


def plot(paths: list[Path], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = [json.loads(p.read_text()) for p in paths]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for d in data:
        t = np.asarray(d["t"])
        x = np.asarray(d["x"])
        u = np.asarray(d["u"])
        axes[0].plot(t[: len(u)], np.max(np.abs(u), axis=1), label=d["arm"])
        axes[1].plot(t, np.max(np.abs(x[:, 3:]), axis=1), label=d["arm"])
        axes[2].plot(t, np.max(np.abs(x[:, :3]), axis=1), label=d["arm"])
    axes[0].set_ylabel("max |u| [N·m]")
    axes[1].set_ylabel("max |q̇| [rad/s]")
    axes[2].set_ylabel("max |q| [rad]")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{data[0]['scenario']}: first {data[0]['duration']:g} s, robust RHC arms vs nominal RHC")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


def plot_replans(logs: list[Path], out: Path) -> None:
    """Per replan: the plan's largest torque over its first period, the nominal plan's from
    the same state and what the previous plan would have played over that period."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for k, path in enumerate(logs):
        recs = [json.loads(line) for line in path.read_text().splitlines()]
        t = np.array([r["t"] for r in recs])
        label = path.name.split("_")[1]
        peak = [np.abs(r["u_first"]).max() if r["u_first"] else np.nan for r in recs]
        nom = [np.abs(r["u_nominal_first"]).max() for r in recs]
        prev = [np.abs(r["u_prev_same_window"]).max() if r.get("u_prev_same_window") else np.nan for r in recs]
        axes[0].plot(t, peak, "o-", label=f"{label}: its plan")
        axes[0].plot(t, nom, "x--", label=f"{label}: nominal plan, same state")
        axes[0].plot(t, prev, "s:", label=f"{label}: previous plan, same window", alpha=0.6)
        axes[1].plot(t, [r["worst_case"] for r in recs], "o-", label=f"{label}: certified worst case")
        axes[1].plot(t, [r["nominal_cost"] for r in recs], "x--", label=f"{label}: nominal plan's cost")
        for r in recs:
            if r["status"] != "certified":
                axes[1].annotate(r["status"], (r["t"], r["worst_case"]), fontsize=7)
    axes[0].set_ylabel("max |u| over the first 0.1 s [N·m]")
    axes[1].set_ylabel("cost to go")
    axes[1].set_xlabel("replan time t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("biped3-s2: robust RHC replans against nominal plans from the same states")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="biped3-s2")
    ap.add_argument("--arm", action="append", choices=sorted({*ARMS, *FEEDBACK_GAINS}), default=[])
    ap.add_argument("--duration", type=float, default=0.5)
    ap.add_argument("--force", action="store_true", help="Re-run arms already stored.")
    ap.add_argument("--plot", type=Path, default=None, help="Draw the stored arms of --scenario into this PNG.")
    ap.add_argument("--replay", type=Path, default=None,
                    help="A .partial.jsonl replan log: replay its replan at --at with each --theta-class.")
    ap.add_argument("--plot-replans", type=Path, nargs="+", default=None,
                    help="Replan logs (.partial.jsonl) to draw; the PNG goes to --plot.")
    ap.add_argument("--at", type=float, default=0.5, help="Replan time to replay [s].")
    ap.add_argument("--theta-class", action="append", choices=sorted(REPLAY_CLASSES), default=[])
    args = ap.parse_args()
    if args.plot_replans:
        plot_replans(args.plot_replans, args.plot)
        return
    if args.replay:
        recs = [json.loads(line) for line in args.replay.read_text().splitlines()]
        rec = min(recs, key=lambda r: abs(r["t"] - args.at))
        print(f"replay of the replan at t = {rec['t']:.2f} s from x = {np.round(rec['x'], 4).tolist()}", flush=True)
        res = replay(args.scenario, np.asarray(rec["x"]), args.theta_class or list(REPLAY_CLASSES))
        path = OUT / f"{args.scenario}_replay_{rec['t']:.2f}s.json"
        old = json.loads(path.read_text()) if path.exists() else {"x": rec["x"], "t": rec["t"], "results": []}
        old["results"] += res
        path.write_text(json.dumps(old))
        return
    OUT.mkdir(parents=True, exist_ok=True)
    for arm in args.arm:
        path = OUT / f"{args.scenario}_{arm}_{args.duration:g}s.json"
        if path.exists() and not args.force:
            print(f"{arm}: stored ({path})")
        else:
            print(f"{arm}: running {args.duration:g} s of {args.scenario}", flush=True)
            partial = path.with_suffix(".partial.jsonl")
            partial.unlink(missing_ok=True)
            path.write_text(json.dumps(run_arm(args.scenario, arm, args.duration, partial)))
        print(summary(json.loads(path.read_text())), flush=True)
    if args.plot:
        paths = sorted(OUT.glob(f"{args.scenario}_*.json"))
        if args.arm:
            paths = [OUT / f"{args.scenario}_{a}_{args.duration:g}s.json" for a in args.arm]
        plot(paths, args.plot)


if __name__ == "__main__":
    main()
