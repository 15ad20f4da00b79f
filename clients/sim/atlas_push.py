"""atlas15 push recovery in the harness (thesis §6.4): balance controllers about the stand,
the push metrics and figure, and the registration (plant: :mod:`clients.sim.atlas_plant`).

Controllers, both about the stand x_stand with the feedforward u_eq
(:func:`offline.systems.atlas15.stand_torques`):

* ``atlas-pd`` — u = u_eq(q) + K_p(q_stand − q) − K_d q̇ with u_eq at the current q (exact
  gravity compensation) and K_p = ω²M, K_d = 2ζωM, M = M(q_stand) (:func:`pd_gains`);
* ``atlas-lqr`` — LQR of the double-support linearisation: the swing foot held as a
  holonomic constraint, coordinates z on the constraint's tangent space (q = q_stand + N z,
  N an orthonormal basis of ker J_foot), weights Q = 100, 1 on (z, ż) and R = 10⁻⁴ (the
  atlas15 problem's); u = u_eq − K (P(q − q_stand), P q̇) with P = (NᵀMN)⁻¹NᵀM the
  M-orthogonal projection onto the tangent space (it drops the sole's fast motion against
  the ground springs, which the rigid model does not have), clipped to the torque limits;
* ``atlas-lqr-sole`` — the LQR's torque projected onto what the stance foot can transmit
  (:func:`sole_projection`: the closest torque in the M(q)⁻¹ metric whose stance ground
  wrench keeps every support row ≥ 20 N at the current state), then clipped;
* ``atlas-nominal-rhc``, ``atlas-nominal-rhc-sole`` (its torque projected as the LQR's above) —
  :mod:`clients.sim.atlas_rhc` (registered there).

Metrics (:func:`push_metrics`, which set the run's verdict): the torso pitch excursion, the
CoM height drop, the swing sole's horizontal slide, the stance foot's support margin (the
most negative of :meth:`offline.models.contact.StanceSupport.rows` on the ground wrench:
F_z ≥ 0, friction pyramid, centre of pressure in the sole, N) at every control sample, and
the CoM velocity at the end; each bounded by :data:`SUCCESS`.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from clients.sim.atlas_plant import Atlas15Plant, plant
from clients.sim.controllers import Controller

#: success bounds over the whole run: torso pitch excursion (rad), CoM height drop (m),
#: swing sole slide (m), stance support margin (N, ≥), final CoM speed (m/s)
SUCCESS = {"torso_pitch_rad": 0.35, "com_drop_m": 0.10, "foot_slide_m": 0.02, "stance_margin_n": 0.0,
           "final_com_speed_mps": 0.1}
#: PD gains: K_p = ω² M(q_stand), K_d = 2ζω M(q_stand) (ω rad/s, ζ)
PD_GAINS = {"omega": 6.0, "zeta": 1.0}


# ------------------------------------------------------------------ linearisation and LQR
@lru_cache(maxsize=4)
def lqr_design(q_weight: float = 100.0, v_weight: float = 1.0, r_weight: float = 1e-4):
    """(K, A, B, N, u_eq) of the double-support LQR (weights as the atlas15 problem's)."""
    from offline.systems import atlas15

    A, B, N, u0 = atlas15.double_support_linearisation()
    n = atlas15.N
    K = atlas15.stand_lqr([q_weight] * n + [v_weight] * n, [r_weight] * n)[0]
    return K, A, B, N, u0


def pd_gains(omega: float = PD_GAINS["omega"], zeta: float = PD_GAINS["zeta"]):
    """(K_p, K_d) = (ω² M, 2ζω M) with M = M(q_stand): every joint-space mode of the free
    chain gets the same ω and ζ (gains scaled joint by joint, diag M, let the light modes of
    the closed chain through the sampled D term)."""
    from offline.systems import atlas15

    M = atlas15.mass_matrix(atlas15.stand_state()[: atlas15.N])
    return omega**2 * M, 2 * zeta * omega * M


class BalancePD(Controller):
    """Joint PD about the stand with the stand feedforward at the current q (module docstring)."""

    name = "atlas-pd"

    def __init__(self, omega: float = PD_GAINS["omega"], zeta: float = PD_GAINS["zeta"]):
        super().__init__()
        from offline.systems import atlas15

        self.p = plant()
        self.Kp, self.Kd = pd_gains(omega, zeta)
        self.q0 = self.p.x_stand[: self.p.n]
        self.load = atlas15.stand_load()
        self.stand_torques = atlas15.stand_torques
        self.u_lo, self.u_hi = -atlas15.efforts(), atlas15.efforts()

    def control(self, t, x):
        n = self.p.n
        q, v = x[:n], x[n:]
        u = self.stand_torques(q, self.load) + self.Kp @ (self.q0 - q) - self.Kd @ v
        return np.clip(u, self.u_lo, self.u_hi)


class BalanceLQR(Controller):
    """LQR of the double-support linearisation, saturated (module docstring)."""

    name = "atlas-lqr"

    def __init__(self):
        super().__init__()
        from offline.systems import atlas15

        self.K, self.A, self.B, N, self.u0 = lqr_design()
        self.N = N  # (A, B, N): the linearisation the gain was designed on
        self.Pz = atlas15.tangent_projection()  # M-orthogonal projection onto the tangent space
        self.q0 = plant().x_stand[: atlas15.N]
        self.n = atlas15.N
        self.u_lo, self.u_hi = -atlas15.efforts(), atlas15.efforts()

    def control(self, t, x):
        n = self.n
        z = np.concatenate([self.Pz @ (x[:n] - self.q0), self.Pz @ x[n:]])
        return np.clip(self.u0 - self.K @ z, self.u_lo, self.u_hi)


def sole_projection(p: Atlas15Plant, x, u, margin: float = 0.0, metric: np.ndarray | None = None,
                    iterations: int = 500) -> np.ndarray:
    """The torque closest to ``u`` (in the metric H, default M(q)⁻¹: the change of
    accelerations in the kinetic-energy norm) whose stance ground wrench at the state x is
    supportable with ``margin`` N to spare: every :meth:`Atlas15Plant.stance_rows` entry
    ≥ margin (F_z ≥ margin, the friction pyramid, the centre of pressure inside the sole).

    The wrench is affine in u at a given state (q̈ is, and the base wrench of the recursive
    Newton–Euler pass is affine in q̈), W(u + Δu) = W(u) + G Δu with G from 15 unit
    torque changes; so the projection is the QP min ½ΔuᵀHΔu s.t. −R G Δu ≤ R W(u) − margin
    (R the rows' linear map), solved in its 9-dimensional dual by Hildreth's coordinate
    ascent. ``u`` is returned unchanged when it already meets the rows."""
    n = p.n
    x = np.asarray(x, float)
    u = np.asarray(u, float)
    W0 = p.stance_wrench(x, u)
    r0 = p.stance_rows(W0)
    if r0.min() >= margin:
        return u
    G = np.column_stack([p.stance_wrench(x, u + np.eye(n)[i]) - W0 for i in range(n)])
    R = np.column_stack([p.stance_rows(np.eye(6)[i]) for i in range(6)])
    A, b = -R @ G, r0 - margin  # A Δu ≤ b
    if metric is None:
        m, d = p.model_for((0.0,))
        Mq = p.pin.crba(m, d, x[:n])
        Hinv = np.triu(Mq) + np.triu(Mq, 1).T  # H = M⁻¹, so H⁻¹ = M
    else:
        Hinv = np.linalg.inv(metric)
    AH = A @ Hinv
    P = AH @ A.T
    lam = np.zeros(len(b))
    for _ in range(iterations):
        prev = lam.copy()
        for i in range(len(b)):
            if P[i, i] <= 0:
                continue
            lam[i] = max(0.0, lam[i] - (P[i] @ lam + b[i]) / P[i, i])
        if np.max(np.abs(lam - prev)) <= 1e-10 * max(1.0, np.max(np.abs(lam))):
            break
    return u - AH.T @ lam


def sole_limited(p: Atlas15Plant, x, u, u_lo, u_hi, margin: float) -> np.ndarray:
    """``u`` projected onto what the stance foot transmits with ``margin`` N to spare
    (:func:`sole_projection`), then clipped to [u_lo, u_hi]: the torque every ``-sole``
    controller plays."""
    return np.clip(sole_projection(p, x, u, margin), u_lo, u_hi)


class BalanceLQRSole(BalanceLQR):
    """The double-support LQR with its torque projected onto what the stance foot can
    transmit (:func:`sole_projection`, margin :attr:`margin` N), then clipped to the
    torque limits."""

    name = "atlas-lqr-sole"
    margin = 20.0

    def __init__(self):
        super().__init__()
        self.p = plant()

    def control(self, t, x):
        return sole_limited(self.p, x, super().control(t, x), self.u_lo, self.u_hi, self.margin)


# ---------------------------------------------------------------------------- metrics
def push_metrics(scenario, t: np.ndarray, X: np.ndarray, U: np.ndarray, metrics: dict) -> dict:
    """The push-recovery verdict and measures (module docstring); replaces the runner's verdict."""
    p = plant()
    n = p.n
    X = np.asarray(X, float)
    ok = np.all(np.isfinite(X), axis=1)
    Xf, tf = X[ok], np.asarray(t)[ok]
    th = (0.0,)
    pitch = np.array([p.torso_pitch(x[:n]) for x in Xf])
    com = [p.com(x, th) for x in Xf]
    cz = np.array([c[0][2] for c in com])
    cx = np.array([c[0][0] for c in com])
    vc = np.array([c[1] for c in com])
    sole = np.array([p.sole_position(x[:n]) for x in Xf])
    slide = np.linalg.norm(sole[:, :2] - sole[0, :2], axis=1)
    k = min(len(U), len(Xf))
    margins = np.array([p.stance_margin(Xf[i], U[i], th) for i in range(k)])
    dv = {}
    for push in scenario.pushes:
        i = int(np.searchsorted(tf, push.t - 1e-9))
        if i < len(Xf):
            after = p.impulse(Xf[i], th, push.link, np.asarray(push.impulse, float))
            dv = {"push_t": push.t, "push_impulse": list(push.impulse),
                  "com_velocity_change_mps": (p.com(after, th)[1] - p.com(Xf[i], th)[1]).tolist()}
    out = {
        "torso_pitch_excursion_rad": float(np.max(np.abs(pitch - pitch[0]))) if len(pitch) else float("nan"),
        "com_drop_m": float(np.max(cz[0] - cz)) if len(cz) else float("nan"),
        "com_shift_m": float(np.max(np.abs(cx - cx[0]))) if len(cx) else float("nan"),
        "foot_slide_m": float(slide.max()) if len(slide) else float("nan"),
        "stance_margin_min_n": float(margins.min()) if len(margins) else float("nan"),
        "final_com_speed_mps": float(np.linalg.norm(vc[-1])) if len(vc) else float("nan"),
        **dv,
    }
    reason = "ok" if metrics.get("success", True) else metrics.get("reason", "runner failure")
    checks = (("torso_pitch_excursion_rad", "torso_pitch_rad", "torso pitch excursion", "rad"),
              ("com_drop_m", "com_drop_m", "CoM drop", "m"), ("foot_slide_m", "foot_slide_m", "swing sole slide", "m"))
    if reason == "ok" and not np.all(ok):
        reason = "state became non-finite"
    if reason == "ok":
        for key, bound, what, unit in checks:
            if out[key] > SUCCESS[bound]:
                reason = f"{what} {out[key]:.3g} {unit} > {SUCCESS[bound]} {unit}"
                break
    if reason == "ok" and out["stance_margin_min_n"] < SUCCESS["stance_margin_n"]:
        i = int(np.argmax(margins < SUCCESS["stance_margin_n"]))
        reason = (f"stance foot unsupported at t = {tf[i]:.3f} s (support margin {margins[i]:.3g} N: "
                  "its centre of pressure leaves the sole, it slides or it lifts)")
    if reason == "ok" and out["final_com_speed_mps"] > SUCCESS["final_com_speed_mps"]:
        reason = f"CoM still moving at the end ({out['final_com_speed_mps']:.3g} m/s > {SUCCESS['final_com_speed_mps']})"
    return {"success": reason == "ok", "reason": reason, **out}


# ---------------------------------------------------------------------------- figure
def plot_push(records, path: Path, title: str = "") -> Path:
    """Torso pitch and CoM forward shift over time, one line per run."""
    from clients.sim.plots import pyplot, save_figure

    p = plant()
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for rec in records:
        ok = np.all(np.isfinite(rec.x), axis=1)
        X = rec.x[ok]
        pitch = np.array([p.torso_pitch(x[: p.n]) for x in X])
        cx = np.array([p.com(x)[0][0] for x in X])
        lab = getattr(rec, "label", None) or f"{rec.controller} ({'ok' if rec.metrics.get('success') else 'FAIL'})"
        a1.plot(rec.t[ok], pitch - pitch[0], label=lab)
        a2.plot(rec.t[ok], cx - cx[0], label=lab)
    a1.set_ylabel("torso pitch − start [rad]")
    a2.set_ylabel("CoM x − start [m]")
    a2.set_xlabel("t [s]")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a1.legend(fontsize=7)
    fig.suptitle(title or "atlas15 push")
    fig.tight_layout()
    return save_figure(fig, path)


def register(registry) -> None:
    """atlas15's plant, the balance controllers, the push metrics and figure, into ``registry``."""
    registry.add_plant("atlas15", Atlas15Plant)
    registry.add_controller("atlas-pd", lambda sc, ctx: BalancePD())
    registry.add_controller("atlas-lqr", lambda sc, ctx: BalanceLQR())
    registry.add_controller("atlas-lqr-sole", lambda sc, ctx: BalanceLQRSole())
    registry.add_metrics("atlas15", push_metrics)
    registry.add_plot("atlas15", "push", plot_push)
