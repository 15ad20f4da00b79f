"""atlas15 push-recovery strategies over a sweep of push sizes (thesis §6.4, Fig. 6.14–6.15).

The push is an impulse P (N·s, forward, on the torso at its lumped COM) applied at t = 0
to the quiet double-support stand: the initial joint velocity is the impulsive response
of the chain with the swing foot held by the ground,

    Δq̇ = (I − M⁻¹J_cᵀ(J_c M⁻¹ J_cᵀ)⁺ J_c) M⁻¹ J_pushᵀ (P, 0, 0)

(J_c the swing-foot corner Jacobian; the ground's impulse keeps the corners still). Each
push size is one nominal solve of the ``contact`` variant (w = 0, θ nominal) from that
state, warm-started from the neighbouring smaller push. Per solve: the forward CoM shift,
the torso pitch and the swing foot's step length and lift, and a strategy label (step,
falling, hip or ankle, in that order of precedence, by :data:`LABEL_THRESHOLDS`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from offline.solution import Solution

#: step: swing-foot travel (m), with lift: the height (m) all four sole corners must reach
#: at some time (a foot sliding or tilting on the ground, unloaded or not, is no step); falling: final forward CoM velocity as a fraction of the
#: initial one (the push is not absorbed within the horizon); hip: excursion (rad) of the torso
#: pitch relative to the stance leg's ankle → hip line (a bend at the hip, not a whole-body lean)
LABEL_THRESHOLDS = {"step": 0.03, "lift": 0.01, "falling": 0.5, "hip": 0.15}
#: thesis §6.4, Fig. 6.15 (CoM forward shift, m; torso pitch, rad)
THESIS = {"ankle": {"com_shift_m": 0.05, "torso_pitch_rad": 0.0},
          "hip": {"com_shift_m": 0.08, "torso_pitch_rad": 0.4},
          "step": {"com_shift_m": 0.14, "torso_pitch_rad": 0.0}}


@dataclass
class SweepSettings:
    impulses: tuple[float, ...] = (10.0, 25.0, 40.0, 55.0, 70.0)
    horizon: float = 0.5
    nodes: int = 6
    intervals: int = 5
    max_iter: int = 400
    cold_check: bool = False  # also solve each push cold, to measure what the warm start saves
    torque_weight: float = 0.0  # R on every joint torque; 0: the system's default
    #: Q on single joint angles, (joint name, weight) pairs, replacing atlas15's 100
    joint_weights: tuple[tuple[str, float], ...] = ()
    #: > 0: pushes start from a stepping guess of this step length (m,
    #: :mod:`clients.sim.atlas_step_guess`) unless the previous push stepped
    step_guess: float = 0.0
    #: with step_guess: hold the swing foot's contact forces at 0 on the nodes inside the
    #: guess's swing window (a fixed contact sequence: the foot must leave the ground)
    hold_swing: bool = False


def swing_bounds(problem, shape) -> dict:
    """``LAM`` bounds that hold every swing-foot force at 0 on the nodes strictly inside
    (t_lift, t_land); elsewhere λn ≥ 0 and the tangential forces free."""
    t = problem.transcription.times(problem.horizon)
    nlam = problem.extras["contact"].nlam
    lo = np.tile(np.array([0.0, -np.inf, -np.inf]), nlam // 3)[:, None] * np.ones((1, len(t)))
    hi = np.full((nlam, len(t)), np.inf)
    air = (t > shape.t_lift) & (t < shape.t_land)
    lo[:, air], hi[:, air] = 0.0, 0.0
    return {"LAM": (lo, hi)}


def problem_overrides(settings: SweepSettings) -> dict:
    """ProblemSpec overrides of the sweep: R on every torque, Q on the named joint angles."""
    from offline.problem import SpecError
    from offline.systems import atlas15

    out = {}
    if settings.torque_weight:
        out["R"] = [settings.torque_weight] * atlas15.N
    if settings.joint_weights:
        Q = list(atlas15.default_spec("contact").Q)
        for name, weight in settings.joint_weights:
            if name not in atlas15.JOINTS:
                raise SpecError(f"joint_weights: unknown joint {name!r}; atlas15's joints are {', '.join(atlas15.JOINTS)}")
            if not weight >= 0:
                raise SpecError(f"joint_weights: the weight of {name} must be ≥ 0, got {weight}")
            Q[atlas15.JOINTS.index(name)] = float(weight)
        out["Q"] = Q
    return out


def impulse_state(P: float, direction: tuple[float, float] = (1.0, 0.0)) -> np.ndarray:
    """The stand state after a horizontal impulse P (N·s) on the torso, swing foot held."""
    import pinocchio as pin

    from offline.systems import atlas15

    x = atlas15.stand_state()
    n = atlas15.N
    q = x[:n]
    model = atlas15.dynamics().model
    M = pin.crba(model, model.createData(), q)
    M = np.triu(M) + np.triu(M, 1).T
    Jp = atlas15.PinAtlas().push_jacobian(q)
    Jc = np.asarray(atlas15.swing_contact({"stance_support": 0.0}).numeric.jac(q))
    Minv = np.linalg.inv(M)
    v_free = Minv @ Jp.T @ np.array([direction[0] * P, direction[1] * P, 0.0])
    A = Jc @ Minv @ Jc.T
    x[n:] = v_free - Minv @ Jc.T @ np.linalg.pinv(A, rcond=1e-10) @ (Jc @ v_free)
    return x


class Kinematics:
    """Side-view points, CoM, torso pitch and swing-foot position from Pinocchio."""

    def __init__(self) -> None:
        import pinocchio as pin

        from offline.systems import atlas15

        self.pin, self.a = pin, atlas15
        self.model = atlas15.dynamics().model
        self.data = self.model.createData()
        self.foot = atlas15.swing_contact({"stance_support": 0.0})
        self.idx = {name: self.model.getJointId(name) for name in atlas15.JOINTS}

    def frame(self, q: np.ndarray) -> dict:
        pin, m, d = self.pin, self.model, self.data
        pin.forwardKinematics(m, d, q)
        pos = {k: d.oMi[i].translation.copy() for k, i in self.idx.items()}
        R = d.oMi[self.idx["back_bkx"]].rotation
        torso_top = pos["back_bkx"] + R @ np.array([0.0, 0.0, 0.55])
        corners = np.asarray(self.foot_pos(q))  # (3, 4): toe out, toe in, heel out, heel in
        com = pin.centerOfMass(m, d, q).copy()
        return {"pos": pos, "torso_top": torso_top, "pitch": float(np.arctan2(R[0, 2], R[2, 2])),
                "l_sole": corners, "com": com}

    def foot_pos(self, q):
        from offline.models.contact import point_functions

        if not hasattr(self, "_pos"):
            self._pos = point_functions(self.a.dynamics(), self.foot.points)[0]
        return self._pos(q)


def metrics(sol: Solution, kin: Kinematics, samples: int = 101) -> dict:
    """CoM forward shift (max and final, m), torso pitch excursion (rad, signed at its
    largest magnitude), swing-foot travel (final x − initial, m) and lift (max sole height, m)."""
    t = np.linspace(sol.t[0], sol.t[-1], samples)
    q = sol.at(t)["x"][:, : kin.a.N]
    fr = [kin.frame(qk) for qk in q]
    cx = np.array([f["com"][0] for f in fr])
    pitch = np.array([f["pitch"] for f in fr])
    sole = np.array([f["l_sole"] for f in fr])  # (T, 3, 4)
    dp = pitch - pitch[0]
    # the stance leg's line (ankle → hip) pitch: the torso's rotation relative to it is the hip bend
    leg = np.array([f["pos"]["r_leg_hpy"] - f["pos"]["r_leg_aky"] for f in fr])
    lean = np.arctan2(leg[:, 0], leg[:, 2])
    bend = dp - (lean - lean[0])
    foot_x = sole[:, 0, :].mean(axis=1)
    com = kin.a.com_function()
    v0, v1 = (float(np.asarray(com(xk, th)[1]).ravel()[0]) for xk, th in ((sol.x[0][0], sol.theta[0]),
                                                                          (sol.x[0][-1], sol.theta[-1])))
    out = {
        "com_shift_m": float(np.max(cx - cx[0])), "com_final_m": float(cx[-1] - cx[0]),
        "com_velocity_start_mps": v0, "com_velocity_end_mps": v1,
        "torso_pitch_rad": float(dp[np.argmax(np.abs(dp))]),
        "hip_bend_rad": float(bend[np.argmax(np.abs(bend))]),
        "step_length_m": float(foot_x[-1] - foot_x[0]),
        "foot_lift_m": float(np.max(sole[:, 2, :].min(axis=1))),
        "com_x": (cx - cx[0]).tolist(), "pitch": dp.tolist(), "t": t.tolist(),
    }
    out["strategy"] = label(out)
    return out


def label(m: dict) -> str:
    if abs(m["step_length_m"]) >= LABEL_THRESHOLDS["step"] and m["foot_lift_m"] >= LABEL_THRESHOLDS["lift"]:
        return "step"
    v0, v1 = m.get("com_velocity_start_mps", 0.0), m.get("com_velocity_end_mps", 0.0)
    if v0 > 0.05 and v1 >= LABEL_THRESHOLDS["falling"] * v0:
        return "falling"
    if abs(m.get("hip_bend_rad", m["torso_pitch_rad"])) >= LABEL_THRESHOLDS["hip"]:
        return "hip"
    return "ankle"


# ----------------------------------------------------------------------- pictures
def _draw(ax, f: dict, color: str, alpha: float = 1.0) -> None:
    p = f["pos"]
    chain_r = [p["r_leg_aky"], p["r_leg_kny"], p["r_leg_hpy"], p["back_bkz"]]
    chain_l = [p["back_bkz"], p["l_leg_hpy"], p["l_leg_kny"], p["l_leg_aky"]]
    torso = [p["back_bkz"], p["back_bkx"], f["torso_top"]]
    swing = "tab:orange"  # the left (swing) leg, drawn over the stance leg in this side view
    for pts, lw, col in ((chain_r, 2.5, color), (chain_l, 1.5, swing), (torso, 4.0, color)):
        a = np.array(pts)
        ax.plot(a[:, 0], a[:, 2], "-o", color=col, lw=lw, ms=3, alpha=alpha)
    sole = f["l_sole"]
    ax.plot([p["l_leg_aky"][0], sole[0, 0], sole[0, 2], p["l_leg_aky"][0]],
            [p["l_leg_aky"][2], sole[2, 0], sole[2, 2], p["l_leg_aky"][2]], "-", color=swing, lw=2, alpha=alpha)
    ax.plot([0.1728, -0.0876], [0, 0], "-", color="k", lw=4)  # the stance sole
    ax.plot(f["com"][0], f["com"][2], "x", color=color, ms=8, alpha=alpha)


def keyframes_png(sol: Solution, kin: Kinematics, path: Path, title: str, frames: int = 6) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.linspace(sol.t[0], sol.t[-1], frames)
    q = sol.at(t)["x"][:, : kin.a.N]
    fig, axes = plt.subplots(1, frames, figsize=(2.2 * frames, 3.8), sharey=True)
    for ax, tk, qk in zip(axes, t, q):
        _draw(ax, kin.frame(qk), "tab:blue")
        ax.set_title(f"t = {tk:.2f} s", fontsize=9)
        ax.set_xlim(-0.45, 0.6)
        ax.set_ylim(-0.05, 1.75)
        ax.set_aspect("equal")
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.set_xlabel("x (m)")
    axes[0].set_ylabel("z (m)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def animation_gif(sol: Solution, kin: Kinematics, path: Path, title: str, fps: int = 20) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    # slowed down 4×: 0.5 s of motion over 2 s of animation
    n = max(2, int(round((sol.t[-1] - sol.t[0]) * fps * 4)))
    t = np.linspace(sol.t[0], sol.t[-1], n)
    q = sol.at(t)["x"][:, : kin.a.N]
    fig, ax = plt.subplots(figsize=(3.6, 4.6))

    def step(k):
        ax.clear()
        _draw(ax, kin.frame(q[k]), "tab:blue")
        ax.set_xlim(-0.45, 0.6)
        ax.set_ylim(-0.05, 1.75)
        ax.set_aspect("equal")
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.set_title(f"{title}\nt = {t[k]:.3f} s (4× slower)", fontsize=8)
        return []

    FuncAnimation(fig, step, frames=n).save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)


def curves_png(rows: list[dict], path: Path) -> None:
    """CoM forward shift and torso pitch over time per push (thesis Fig. 6.15's axes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4))
    for r in rows:
        m = r.get("metrics")
        if not m:
            continue
        lab = f"{r['impulse_Ns']:g} N·s ({m['strategy']})"
        a1.plot(m["t"], m["com_x"], label=lab)
        a2.plot(m["t"], m["pitch"], label=lab)
    a1.set_xlabel("t (s)")
    a1.set_ylabel("CoM forward shift (m)")
    a2.set_xlabel("t (s)")
    a2.set_ylabel("torso pitch − initial (rad)")
    a1.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ----------------------------------------------------------------------- sweep
def _save(path: Path, sol: Solution) -> None:
    raw = sol.extras.get("raw", {})
    np.savez(path, t=sol.t, x0=sol.x0, x=sol.x[0], u=sol.u, w=sol.w, theta=sol.theta,
             LAM=raw.get("LAM", np.zeros((0, 0))), GAP=raw.get("GAP", np.zeros((0, 0))),
             cost=sol.cost, iterations=sol.iterations, solve_time_s=sol.solve_time_s, defect=sol.defect)


def _load(path: Path, u_bounds) -> Solution:
    z = np.load(path)
    return Solution(solver="nominal", x0=z["x0"], t=z["t"], x=[z["x"]], u=z["u"], w=z["w"], theta=z["theta"],
                    cost=float(z["cost"]), iterations=int(z["iterations"]), solve_time_s=float(z["solve_time_s"]),
                    defect=float(z["defect"]), u_bounds=u_bounds,
                    extras={"raw": {"LAM": z["LAM"], "GAP": z["GAP"]}})


def sweep(out: Path, settings: SweepSettings, progress=None) -> list[dict]:
    """Solve every push size (resumable: a solved push's file in ``out/solutions`` is
    reused), write the pictures and ``out/summary.json``; return the rows."""
    from offline.solvers import make_solver
    from offline.systems import atlas15

    out.mkdir(parents=True, exist_ok=True)
    (out / "solutions").mkdir(exist_ok=True)
    t0 = time.perf_counter()
    extra = problem_overrides(settings)
    pr = atlas15.SYSTEM.problem("contact", horizon=settings.horizon, nodes=settings.nodes,
                                intervals=settings.intervals, **extra)
    impulses = sorted(settings.impulses)
    todo = [P for P in impulses if not (out / "solutions" / f"P{P:g}.npz").exists()]
    stepping, bounds = None, None
    if settings.hold_swing and not settings.step_guess:
        from offline.problem import SpecError

        raise SpecError("hold_swing: needs step_guess > 0 (the swing window is the stepping guess's)")
    if settings.step_guess and todo:
        from clients.sim.atlas_step_guess import StepShape, step_guess

        shape = StepShape(length=settings.step_guess)
        stepping = step_guess(pr, shape)
        bounds = swing_bounds(pr, shape) if settings.hold_swing else None
    built = make_solver("nominal", certify=False, max_iter=settings.max_iter).build(pr) if todo else None
    build_s = time.perf_counter() - t0
    kin = Kinematics()
    rows, prev, prev_strategy = [], None, None
    it = progress(impulses) if progress else impulses
    for P in it:
        f = out / "solutions" / f"P{P:g}.npz"
        row = {"impulse_Ns": P, "push": "impulse at t = 0 (nominal contact solver)"}
        x0 = impulse_state(P)
        c = atlas15.com_function()(x0, 0.0)
        row["com_velocity_mps"] = float(np.asarray(c[1]).ravel()[0])
        if f.exists():
            sol = _load(f, pr.bounds("u"))
            row["resumed"] = True
            old = out / "summary.json"  # keep the timings of the run that solved it
            if old.exists():
                for r in json.loads(old.read_text()).get("rows", []):
                    if r["impulse_Ns"] == P:
                        row.update({k: r[k] for k in ("warm_start", "cold") if k in r})
        else:
            stepped = prev is not None and prev_strategy == "step"
            guess = stepping if stepping is not None and not stepped else prev
            sol = built.solve(x0, warm_start=guess, bounds=bounds)
            row["warm_start"] = ("stepping guess" if guess is stepping and guess is not None
                                 else None if guess is None else "neighbouring push")
            if settings.cold_check and prev is not None:
                cold = built.solve(x0)
                row["cold"] = {"status": cold.status, "ipopt_s": cold.solve_time_s, "iterations": cold.iterations,
                               "cost": cold.cost}
            if sol.success:
                _save(f, sol)
        row.update({"status": sol.status, "ipopt_s": sol.solve_time_s, "iterations": sol.iterations,
                    "cost": sol.cost, "resim_defect": sol.defect})
        if sol.success:
            lam = sol.extras["raw"]["LAM"]
            row["swing_load_min_N"] = float((pr.extras["contact"].force_scale * lam[0::3].sum(axis=0)).min())
            row["metrics"] = metrics(sol, kin)
            row["contact"] = pr.extras["contact"].conditions(sol.x[0], lam.T)
            name = f"P{P:g}_{row['metrics']['strategy']}"
            title = f"push {P:g} N·s → {row['metrics']['strategy']}"
            keyframes_png(sol, kin, out / f"{name}.png", title)
            animation_gif(sol, kin, out / f"{name}.gif", title)
            prev, prev_strategy = sol, row["metrics"]["strategy"]
        rows.append(row)
    curves_png(rows, out / "com_and_torso.png")
    summary = {"settings": settings.__dict__, "build_s": build_s, "thesis": THESIS, "rows": rows,
               "label_thresholds": LABEL_THRESHOLDS}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    return rows


def table(rows: list[dict]) -> str:
    """The per-push table beside the thesis's numbers (markdown)."""
    lines = ["| push N·s | guess | CoM vel m/s start → end | status | IPOPT s | it | cost | CoM shift m | torso pitch rad | "
             "hip bend rad | step m | lift m | min gap m | max φ·λn | strategy | thesis CoM shift / pitch |",
             "|" + "---|" * 16]
    for r in rows:
        m, c = r.get("metrics", {}), r.get("contact", {})
        lines.append(
            f"| {r['impulse_Ns']:g} | {r.get('warm_start') or 'cold'} | "
            f"{r['com_velocity_mps']:.3f} → {m.get('com_velocity_end_mps', np.nan):.3f} | "
            f"{r['status']} | {r['ipopt_s']:.1f} | {r['iterations']} | {r['cost']:.4g} | "
            f"{motion_cells(m)} | "
            f"{c.get('min_gap', np.nan):.1e} | {c.get('max_gap_force', np.nan):.1e} | {m.get('strategy', '—')} | "
            f"{thesis_cell(m)} |")
    return "\n".join(lines)


def motion_cells(m: dict) -> str:
    """CoM shift, torso pitch, hip bend, step and lift of :func:`metrics` as table cells."""
    return " | ".join(f"{m.get(k, np.nan):.3f}" for k in ("com_shift_m", "torso_pitch_rad", "hip_bend_rad",
                                                          "step_length_m", "foot_lift_m"))


def thesis_cell(m: dict) -> str:
    """The thesis's CoM shift / torso pitch of the strategy :func:`metrics` labelled."""
    th = THESIS.get(m.get("strategy", ""), {})
    return f"{th['com_shift_m']:.2f} / {th['torso_pitch_rad']:.1f}" if th else "—"
