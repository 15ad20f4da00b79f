"""kr5 in the harness: the true arm, the tracking metrics and the end-effector figure.

The arm tracks the end-effector circle of :mod:`offline.systems.kr5` (thesis eq. 6.27,
scaled into the reach). Metric (thesis Fig. 6.11): the sum of squared end-effector errors
‖p_ee − p_ref‖² over the control samples (``sse``, m²; times the control period it is
∫‖e‖²dt), with the RMS and maximum error. Success: every joint stays within Table 6.3's
ranges and speeds for the whole run and the end effector never leaves a
:data:`TRACK_TOL` tube around the circle.

The runner's end test x(T) → 0 cannot hold here (the arm tracks a circle and the state
carries a clock), so the kr5 scenarios switch it off (``final_tol`` None) and
:func:`tracking_metrics`, registered as kr5's metrics, sets ``success``/``reason``; the
runner's state limits only stop a run early. :func:`register` puts the plant, the
``osc`` controller, the metrics and the figure into a registry.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clients.sim.plants import Plant
from clients.sim.plots import pyplot, save_figure
from clients.sim.scenario import Scenario

TRACK_TOL = 0.05  # m, the tube around the circle a successful run stays in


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
    (:class:`clients.sim.robots.PinPlant`; the tests compare the two), written for speed:
    that one builds a new Pinocchio model for every new θ value, which under a
    continuously varying θ(t) (S2, S3) is most of the simulation time, and evaluates h(x)
    through CasADi. Here the model is built once (θ only rescales M, as the kr5 system's
    mass-matrix parameter offset does), and h(x) = p_ee − p_ref comes from Pinocchio's
    forward kinematics, with the joint speeds and the posture error q − q_ref(τ) appended
    when the options ask for them (as the kr5 system's h does).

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
        out = [e, x[6:12]] if self.options.get("joint_speed_output", 0.0) else [e]
        if self.options.get("posture_output", 0.0):
            from offline.systems.kr5 import posture_reference

            out.append(x[:6] - posture_reference(float(x[12]), self.options))
        return np.concatenate(out)


def plot_ee_path(records, path: Path, title: str = "") -> Path:
    """End-effector paths in the x–z plane (the circle's plane up to its small y tilt) and
    the tracking error over time, one line per controller."""
    from offline.systems import kr5

    plt = pyplot()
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
    return save_figure(fig, path)


def osc_controller(scenario: Scenario, ctx=None, gravity_scale: float = 1.0, mass_scale: float = 1.0, gains=None):
    """The operational-space baseline (thesis §6.3) for ``scenario``'s circle, with the
    gravity and mass scale its model assumes."""
    from clients.sim.osc import OperationalSpaceController

    return OperationalSpaceController(gains, gravity_scale=gravity_scale, mass_scale=mass_scale,
                                      options=scenario.problem.get("options"))


def true_plant(problem_options: dict | None = None, gravity_scale: float = 1.0) -> Kr5TruePlant:
    """The registry's kr5 plant: :class:`Kr5TruePlant` with the scenario's problem options
    (its cost outputs match the controllers' weights) and ``plant_options.gravity_scale``."""
    return Kr5TruePlant(gravity_scale, problem_options)


def register(registry) -> None:
    """kr5's plant (``pin.aba``), the ``osc`` controller, its tracking metrics and the
    end-effector figure, into ``registry`` (a :class:`~clients.sim.registry.Registry`)."""
    registry.add_plant("kr5", true_plant, with_problem_options=True)
    registry.add_controller("osc", osc_controller)
    registry.add_metrics("kr5", tracking_metrics)
    registry.add_plot("kr5", "ee_path", plot_ee_path)
