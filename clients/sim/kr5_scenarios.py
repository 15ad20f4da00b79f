"""kr5 closed-loop scenarios S1–S3 of thesis Table 6.4, their tracking metrics and plots.

The arm tracks the end-effector circle of :mod:`offline.systems.kr5` (thesis eq. 6.27,
scaled into the reach). The thesis gives the scenario *kinds* only; our numbers:

* start on the circle at phase 0 (:data:`KR5_X0`, the exact inverse kinematics of
  ``kr5.reference_state(0)``);
* S1 — nothing; S2 — the true mass matrix varies as M(q)·(1 + 0.2 sin πt) (the plant's θ
  is the mass-matrix scale offset; 0.2 is the edge of the robust problem's θ set);
  S3 — S2 plus a 10 ms input delay (the middle of Fig. 6.11a's 0–20 ms);
* 15 s (thesis), commands held for 5 ms, the plant integrated with RK4 at 1 ms,
  RHC replanning every 0.1 s (thesis); the controllers' settings are v2's (below: wrist
  torques weigh more in R, the two-model solve uses the square transcription);
* metric (thesis Fig. 6.11): the sum of squared end-effector errors ‖p_ee − p_ref‖² over
  the control samples (``sse``, m²; divide by the 200 samples per second for ∫‖e‖²dt),
  with the RMS and maximum error;
* success: every joint stays within Table 6.3's ranges and speeds for the whole run and the
  end effector never leaves a :data:`TRACK_TOL` = 5 cm tube around the circle.

The shared runner's end test x(T) → 0 cannot hold here (the arm tracks a circle and the
state carries a clock), so it is off (``final_tol`` None) and :func:`tracking_metrics`,
installed as the runner's kr5 system metrics, sets ``success``/``reason``; the runner's
state limits (symmetric, max(|low|, |high|)) only stop a run early.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clients.sim.plants import Plant, TrueSystem
from clients.sim.scenarios import ActuatorSpec, ControllerSettings, Scenario, SuccessSpec, register_scenario
from clients.sim.signals import SinusoidSignal

#: kr5.reference_state(0.0) with the default options (checked in the tests).
KR5_X0 = [0.0, -1.588131863968, 1.791179823386, 0.0, 0.23070193201, 0.0,
          0.083195853024, 0.5298516708, -0.482395063744, 0.003381980421, -0.214052662195, 0.0, 0.0]
TRACK_TOL = 0.05  # m
_DEG = np.pi / 180.0
_Q_LIM = np.array([170, 190, 165, 190, 120, 358]) * _DEG  # max(|low|, |high|) of Table 6.3
_V_LIM = np.array([375, 300, 375, 410, 410, 660]) * _DEG
KR5_OK = SuccessSpec(state_limit=[*_Q_LIM.tolist(), *_V_LIM.tolist(), 1e6], final_tol=None)
MASS_VARIATION = SinusoidSignal(amplitude=[0.2], omega=[np.pi])
KR5_CONTROLLERS = ["osc", "nominal-rhc", "robust-rhc", "mm-filter-rhc"]
#: Online RHC settings of kr5 v1 (small N and a short horizon; v2 below changes R).
KR5_PROBLEM = {"nodes": 8, "horizon": 0.5}
KR5_SETTINGS = ControllerSettings(robust_solver="exchange", solver_options={"certify": False, "max_iter": 200})

_BASE = dict(system="kr5", x0=KR5_X0, duration=15.0, control_period=0.005, replan_period=0.1, max_step=1e-3,
             success=KR5_OK, problem=KR5_PROBLEM, controllers=KR5_SETTINGS,
             default_controllers=[c for c in KR5_CONTROLLERS if c != "osc"], library_variant="single")

KR5_SCENARIOS = [
    Scenario(name="kr5-s1", description="kr5 S1: circle tracking, no parametric uncertainty, no unmodelled dynamics",
             thesis_ref="Table 6.4 / Fig. 6.10(a)", **_BASE),
    Scenario(name="kr5-s2", description="kr5 S2: true mass matrix M(q)(1 + 0.2 sin pi t)",
             thesis_ref="Table 6.4 / Fig. 6.10(b)", theta=MASS_VARIATION, **_BASE),
    Scenario(name="kr5-s3", description="kr5 S3: S2 + 10 ms input delay",
             thesis_ref="Table 6.4 / Fig. 6.10(c)", theta=MASS_VARIATION, actuator=ActuatorSpec(delay_s=0.01), **_BASE),
]

# kr5 v2 (all three): the same runs, other controller settings.
# * The wrist torques (a4-a6) weigh 10^-2 in R instead of 10^-5 (the arm's stay 10^-5). The
#   cost only sees the flange position, and with v1's R the planner moved the light wrist
#   freely: its first plan from KR5_X0 ran a5 on its 410 deg/s bound and a6 to 11 rad/s, so any
#   mismatch took a wrist joint past its speed limit (v1 S3 at 0.14 s). With v2's R that plan
#   keeps |q̇| of a4/a6 at most 0.05 rad/s, and IPOPT needs about half the iterations.
# * mm-filter-nominal-rhc (38 states) uses the square transcription with 5 control modes on
#   the same 8-node, 0.5 s interval. With v1's full transcription (and v2's R) the 38 extra
#   conditions per interval fall on the 48 node controls: over 3 s of S1 its replans took
#   0.79 s against 0.28 s on average, and the arm left a5's range at 2.3 s.
# Numbers behind both choices are in docs/results_kr5.md; multi-interval meshes (6 x 2,
# 5 x 3, 6 x 3) were slower here than one interval of 8 nodes.
KR5_WRIST_R = 1e-2
KR5_PROBLEM_V2 = {**KR5_PROBLEM, "R": [1e-5] * 3 + [KR5_WRIST_R] * 3}
KR5_SETTINGS_V2 = ControllerSettings(robust_solver="exchange", solver_options={"certify": False, "max_iter": 200},
                                     mm_nominal_options={"transcription": "square", "control_modes": 5})
KR5_SCENARIOS_V2 = [s.with_(version=2, problem=KR5_PROBLEM_V2, controllers=KR5_SETTINGS_V2.model_dump())
                    for s in KR5_SCENARIOS]

# kr5 v3 (all three): joint speeds in the cost, and online robust RHC by MCP.
# * h(x) = (p_ee − p_ref, q̇) with weight KR5_QV on every joint speed
#   (``options.joint_speed_output``). The flange position alone leaves three directions of
#   the arm free, a6 (the flange's own axis) entirely: under v2 nominal RHC stopped at a6's
#   ±358° range in S2 (14.5 s) and S3 (7.6 s), the two-model controller in S3 (4.4 s);
#   with this term every 15 s run of both passed (docs/results_kr5.md).
# * robust-rhc is MCP with γ = 5: kr5's default γ = 0.05 is far below the arm's open-loop
#   gain (offline/gain.py; 3.0 along the first plan of this 0.5 s problem), where MCP's
#   first-order conditions do not describe the worst case and the solver refuses; θ (the
#   mass-matrix scale) at its vertices ±0.2, 3 control modes (with 5, the plan re-simulated
#   0.13 off). Exchange stays out: one kr5 best response takes minutes.
KR5_QV = 0.1
KR5_PROBLEM_V3 = {**KR5_PROBLEM_V2, "Q": [1e4] * 3 + [KR5_QV] * 6, "options": {"joint_speed_output": 1.0}}
KR5_SETTINGS_V3 = KR5_SETTINGS_V2.model_copy(update={
    "robust_solver": "mcp", "mm_problem": {"options": {"joint_speed_output": 1.0}},
    "robust_problem": {"gamma": 5.0}, "robust_options": {"control_modes": 3, "max_iter": 300}})
KR5_SCENARIOS_V3 = [s.with_(version=3, problem=KR5_PROBLEM_V3, controllers=KR5_SETTINGS_V3.model_dump())
                    for s in KR5_SCENARIOS]
for _s in KR5_SCENARIOS + KR5_SCENARIOS_V2 + KR5_SCENARIOS_V3:
    register_scenario(_s)


# -- metrics -----------------------------------------------------------------------------
_FK: dict = {}


def end_effector_positions(X: np.ndarray) -> np.ndarray:
    """Flange positions (n × 3) of states X (n × 13) by Pinocchio forward kinematics."""
    import pinocchio as pin

    from offline.systems import kr5

    if not _FK:
        model = kr5.dynamics().model
        _FK.update(model=model, data=model.createData(), fid=model.getFrameId(kr5.EE_FRAME))
    m, d, fid = _FK["model"], _FK["data"], _FK["fid"]
    out = np.empty((len(X), 3))
    for i, x in enumerate(np.asarray(X, float)):
        pin.framesForwardKinematics(m, d, x[:6])
        out[i] = d.oMf[fid].translation
    return out


def tracking_metrics(scenario: Scenario, t: np.ndarray, X: np.ndarray, U: np.ndarray, metrics: dict) -> dict:
    """kr5 tracking metrics; replaces the runner's success verdict (see module docstring)."""
    from offline.systems import kr5

    X = np.asarray(X, float)
    opts = {**kr5.DEFAULT_OPTIONS, **(scenario.problem.get("options") or {})}
    finite = np.all(np.isfinite(X), axis=1)
    Xf = X[finite]
    p = end_effector_positions(Xf)
    p_ref = np.stack([kr5.reference(float(c), opts)[0] for c in Xf[:, 12]]) if len(Xf) else np.zeros((0, 3))
    e2 = np.sum((p - p_ref) ** 2, axis=1)
    err = np.sqrt(e2)
    q, dq = Xf[:, :6], Xf[:, 6:12]
    out_q = (q < kr5.Q_LOW - 1e-9) | (q > kr5.Q_HIGH + 1e-9)
    out_v = np.abs(dq) > kr5.V_MAX + 1e-9
    # the runner's own verdict counts only when it stopped the run (a state left its limit
    # or became non-finite); its final-state test is off for kr5 (final_tol None)
    reason = "ok" if metrics.get("success", True) else metrics.get("reason", "runner failure")
    if reason == "ok":
        if not np.all(finite):
            reason = "state became non-finite"
        elif out_q.any() or out_v.any():
            i = int(np.argmax(out_q.any(axis=1) | out_v.any(axis=1)))
            j = int(np.argmax(out_q[i] | out_v[i]))
            what = "position range" if out_q[i, j] else "speed"
            reason = f"joint a{j + 1} left its Table 6.3 {what} at t = {t[i]:.3f} s"
        elif err.size and err.max() > TRACK_TOL:
            i = int(np.argmax(err > TRACK_TOL))
            reason = f"end-effector error {err[i]:.3g} m > {TRACK_TOL} m at t = {t[i]:.3f} s"
    return {
        "success": reason == "ok",
        "reason": reason,
        "sse": float(e2.sum()),
        "ise": float(e2.sum() * scenario.control_period),
        "rms_error": float(np.sqrt(e2.mean())) if e2.size else float("nan"),
        "max_error": float(err.max()) if err.size else float("nan"),
        "final_ee_error": float(err[-1]) if err.size else float("nan"),
        "samples": int(e2.size),
    }


# -- true plant -----------------------------------------------------------------------------
class Kr5TruePlant(Plant):
    """The true kr5 arm for closed-loop runs: ``pin.aba`` with M → (1 + θ)M and gravity ×
    ``gravity_scale``.

    The same dynamics as the kr5 system's numeric right-hand side
    (:class:`clients.sim.robots.PinPlant`; equal to 1e-12 in the tests), written for speed:
    that one builds a new Pinocchio model for every new θ value, which under a
    continuously varying θ(t) (S2, S3) is most of the simulation time, and evaluates h(x)
    through CasADi. Here the model is built once (θ only rescales M, as in
    :class:`offline.augment_robot.ParamOffset` ``mass_matrix``), and h(x) = p_ee − p_ref
    comes from Pinocchio's forward kinematics.

    Parameters
    ----------
    gravity_scale:
        True gravity as a multiple of 9.81 m/s² (Fig. 6.11d: 1–3).
    options:
        kr5 reference options (the circle), as in the problem spec.
    """

    name = "kr5"
    nw = 6
    ntheta = 1

    def __init__(self, gravity_scale: float = 1.0, options: dict | None = None):
        import pinocchio as pin

        from offline.systems import kr5

        if not gravity_scale >= 0:
            raise ValueError(f"gravity_scale: must be >= 0, got {gravity_scale}")
        self.pin = pin
        self.state_names = kr5.STATE_NAMES
        self.control_names = tuple(f"tau_{j}" for j in kr5.JOINTS)
        self.gravity_scale = float(gravity_scale)
        self.options = {**kr5.DEFAULT_OPTIONS, **(options or {})}
        self.model = pin.Model(kr5.dynamics().model)
        self.model.gravity = pin.Motion(np.concatenate([gravity_scale * kr5.dynamics().model.gravity.linear,
                                                        np.zeros(3)]))
        self.data = self.model.createData()
        self.fid = self.model.getFrameId(kr5.EE_FRAME)
        o = self.options
        self._centre = np.array([o["ref_cx"], o["ref_cy"], o["ref_cz"]])
        self._radii = o["ref_scale"] * np.array([0.6, 0.15, 0.6])  # kr5.reference, inlined for speed

    def f(self, x, u, w, theta, t):
        q, v = x[:6], x[6:12]
        a = self.pin.aba(self.model, self.data, q, v, np.asarray(u, float) + np.asarray(w, float))
        return np.concatenate([v, a / (1.0 + float(theta[0])), [1.0]])

    def h(self, x):
        self.pin.framesForwardKinematics(self.model, self.data, x[:6])
        s, c = np.sin(x[12]), np.cos(x[12])
        e = self.data.oMf[self.fid].translation - (self._centre + self._radii * np.array([s, s, c]))
        return np.concatenate([e, x[6:12]]) if self.options.get("joint_speed_output", 0.0) else e


def build_kr5_system(scenario: Scenario, ctx=None, gravity_scale: float = 1.0) -> TrueSystem:
    """The scenario's true system (actuator, signals, weights as the shared runner builds
    them) around :class:`Kr5TruePlant` with the given true gravity."""
    from clients.sim.runner import Context, build_true_system

    ctx = ctx or Context()
    base = build_true_system(scenario, ctx)
    plant = Kr5TruePlant(gravity_scale, scenario.problem.get("options"))
    return TrueSystem(plant, base.actuator, base.disturbance, base.theta, base.Q, base.R, max_step=base.max_step)


# -- running --------------------------------------------------------------------------------
def build_kr5_controller(name: str, scenario: Scenario, ctx=None, gravity_scale: float = 1.0,
                         mass_scale: float = 1.0, osc_gains=None):
    """``osc`` here; every other name (``mm-filter-nominal-rhc`` included) through the shared runner."""
    if name == "osc":
        from clients.sim.osc import OperationalSpaceController

        return OperationalSpaceController(osc_gains, gravity_scale=gravity_scale, mass_scale=mass_scale,
                                          options=scenario.problem.get("options"))
    from clients.sim.runner import build_controller

    return build_controller(name, scenario, ctx)


def run_kr5(scenario: Scenario, controller, ctx=None, system: TrueSystem | None = None):
    """One closed-loop kr5 run: the shared runner on :func:`build_kr5_system` (unless
    ``system`` is given) plus :func:`tracking_metrics`.

    ``controller`` is a name or a built :class:`~clients.sim.controllers.Controller`.
    """
    from clients.sim.runner import Context, simulate

    if scenario.system != "kr5":
        raise ValueError(f"scenario: {scenario.key} is a {scenario.system} scenario, not kr5")
    ctx = ctx or Context()
    ctrl = build_kr5_controller(controller, scenario, ctx) if isinstance(controller, str) else controller
    rec = simulate(scenario, ctrl, ctx, system=system or build_kr5_system(scenario, ctx))
    if "sse" not in rec.metrics:  # the runner may already apply the hook
        rec.metrics.update(tracking_metrics(scenario, rec.t, rec.x, rec.u, rec.metrics))
    return rec


def plot_ee_path(records, path: Path, title: str = "") -> Path:
    """End-effector paths in the x–z plane (the circle's plane up to its small y tilt) and
    the tracking error over time, one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from offline.systems import kr5

    fig, (ap, ae) = plt.subplots(1, 2, figsize=(10, 4.2))
    tau = np.linspace(0, 2 * np.pi, 200)
    opts = {**kr5.DEFAULT_OPTIONS, **(records[0].scenario.get("problem", {}).get("options") or {})}
    ref = np.stack([kr5.reference(float(s), opts)[0] for s in tau])
    ap.plot(ref[:, 0], ref[:, 2], "k--", lw=1, label="reference")
    for rec in records:
        ok = np.all(np.isfinite(rec.x), axis=1)
        p = end_effector_positions(rec.x[ok])
        pr = np.stack([kr5.reference(float(c), opts)[0] for c in rec.x[ok, 12]])
        m = rec.metrics
        name = f"{rec.controller}, {rec.t[-1]:.3g} s"
        lab = f"{name} ({'ok' if m.get('success') else 'FAIL'}, SSE={m.get('sse', float('nan')):.3g} m²)"
        ap.plot(p[:, 0], p[:, 2], lw=1, label=lab)
        ae.semilogy(rec.t[ok], np.maximum(np.linalg.norm(p - pr, axis=1), 1e-9), lw=1, label=name)
    ap.set_xlabel("x [m]")
    ap.set_ylabel("z [m]")
    ap.set_aspect("equal", adjustable="datalim")
    ap.legend(fontsize=7)
    ap.grid(alpha=0.3)
    ae.set_xlabel("t [s]")
    ae.set_ylabel("|p_ee − p_ref| [m]")
    ae.grid(alpha=0.3, which="both")
    ae.legend(fontsize=7)
    fig.suptitle(title or "end-effector path")
    fig.tight_layout()
    from clients.sim.plots import _save

    return _save(fig, path)


def install_runner_hooks() -> None:
    """Make the shared runner (``rtlib simulate``) know ``osc`` and kr5's tracking metrics. Called at the end of :mod:`clients.sim.runner`, so it works
    whichever of runner/scenarios is imported first."""
    from clients.sim import runner

    runner.EXTRA_CONTROLLERS.setdefault("osc", lambda sc, ctx: build_kr5_controller("osc", sc, ctx))
    runner.SYSTEM_METRICS.setdefault("kr5", tracking_metrics)
