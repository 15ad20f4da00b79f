"""Operational-space control of the kr5 end effector, the baseline of thesis §6.3.

Peters et al.'s unified framework (thesis eq. 6.15–6.18): among all torques u for which
the model M q̈ = u + F (F = −C q̇ − G, eq. 6.11–6.12) satisfies the task A q̈ = b, take the
one minimising uᵀ N u,

    u = N^{-½} (A M⁻¹ N^{-½})⁺ (b − A M⁻¹ F).

With N = M⁻² (eq. 6.30) N^{-½} = M and A M⁻¹ N^{-½} = A, so the law reduces to
u = M A⁺ (b − A M⁻¹ F): the joint accelerations q̈ = A⁺ b + (I − A⁺A)(−M⁻¹ nle) are the
minimum-norm solution of the task plus the unforced null-space motion (nle = −F, the
Coriolis, centrifugal and gravity torques).

The task is the task-space attractor of eq. 6.20 on the end-effector position x = p_ee(q),
A = J (translational frame Jacobian) and

    b = ẍ_d − K_D (ẋ − ẋ_d) − K_P (x − x_d) − J̇ q̇.

Eq. 6.23/6.26 print ``+K_D(ẋ − ẋ_d) + K_P(x − x_d)``; that is a sign slip, since eq. 6.20
``(ẍ − ẍ_d) + K_D(ẋ − ẋ_d) + K_P(x − x_d) = 0`` with positive-definite gains gives the
minus signs used here.

A 6-joint arm on a 3-D task leaves a 3-D null space; without a term for it the arm drifts
(thesis §6.3: "unstable null-space behaviors", Peters [136]). As the thesis's remark on
eq. 6.30 says ("with an additional null-space term"), we add one: the null-space
acceleration −K_N (q − q_N) − D_N q̇ (joint-space damping plus a weak pull to the posture
q_N at reset), projected with I − A⁺A so it cannot disturb the task. The full law is then

    u = nle + M [A⁺ b + (I − A⁺A)(−K_N (q − q_N) − D_N q̇)].

Everything is computed with Pinocchio on the controller's *assumed* model: its gravity
(``gravity_scale``) and its mass matrix scale (``mass_scale``, M → scale·M as in the plant's
θ) may differ from the true plant's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clients.sim.controllers import Controller


@dataclass(frozen=True)
class OSCGains:
    """Gains of the operational-space law (all diagonal, same value per axis/joint).

    Attributes
    ----------
    kp:
        Task stiffness K_P [1/s²] of the end-effector attractor (eq. 6.20).
    kd:
        Task damping K_D [1/s]; the default 2√kp is critical damping.
    null_kp:
        Null-space posture stiffness K_N [1/s²] towards the posture at reset.
    null_kd:
        Null-space joint damping D_N [1/s].
    """

    kp: float = 400.0
    kd: float | None = None
    null_kp: float = 10.0
    null_kd: float = 10.0

    def __post_init__(self):
        for name in ("kp", "null_kp", "null_kd"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if self.kd is not None and not self.kd >= 0:
            raise ValueError(f"kd: must be >= 0 (or None for 2*sqrt(kp)), got {self.kd}")

    @property
    def kd_value(self) -> float:
        return 2.0 * np.sqrt(self.kp) if self.kd is None else float(self.kd)


def reference_acceleration(tau: float, options: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x_d, ẋ_d, ẍ_d of the kr5 circle at phase τ (:func:`offline.systems.kr5.reference`)."""
    from offline.systems import kr5

    o = {**kr5.DEFAULT_OPTIONS, **(options or {})}
    p, v = kr5.reference(float(tau), o)
    centre = np.array([o["ref_cx"], o["ref_cy"], o["ref_cz"]])
    return p, v, -(p - centre)  # the circle is (sin τ, cos τ)-shaped: its second derivative is −(p − c)


class OperationalSpaceController(Controller):
    """Peters' N = M⁻² operational-space law on an assumed kr5 model (see module docstring).

    Parameters
    ----------
    gains:
        :class:`OSCGains`.
    gravity_scale:
        Assumed gravity as a multiple of the URDF's 9.81 m/s² (Fig. 6.11c: 1–3).
    mass_scale:
        Assumed mass-matrix scale (1 = the URDF's M(q)).
    options:
        kr5 reference options (circle centre and scale), as in the problem spec.
    """

    name = "osc"

    def __init__(self, gains: OSCGains | None = None, gravity_scale: float = 1.0, mass_scale: float = 1.0,
                 options: dict | None = None):
        super().__init__()
        import pinocchio as pin

        from offline.systems import kr5

        if not gravity_scale >= 0:
            raise ValueError(f"gravity_scale: must be >= 0, got {gravity_scale}")
        if not mass_scale > 0:
            raise ValueError(f"mass_scale: must be > 0, got {mass_scale}")
        self.pin = pin
        self.gains = gains or OSCGains()
        self.gravity_scale = float(gravity_scale)
        self.mass_scale = float(mass_scale)
        self.options = dict(options or {})
        self.model = pin.Model(kr5.dynamics().model)
        self.model.gravity = pin.Motion(np.concatenate([gravity_scale * kr5.dynamics().model.gravity.linear,
                                                        np.zeros(3)]))
        self.data = self.model.createData()
        self.fid = self.model.getFrameId(kr5.EE_FRAME)
        self.nq = self.model.nv
        self.q_null = np.zeros(self.nq)

    def reset(self, t0, x0):
        super().reset(t0, x0)
        self.q_null = np.asarray(x0, float)[: self.nq].copy()

    def terms(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """The assumed model's quantities at state x = (q, q̇, τ): M, nle, J, J̇q̇, p, ṗ."""
        pin, model, data = self.pin, self.model, self.data
        n = self.nq
        q, v = np.asarray(x[:n], float), np.asarray(x[n:2 * n], float)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T  # Pinocchio fills the upper triangle only
        nle = pin.nonLinearEffects(model, data, q, v).copy()
        pin.computeJointJacobians(model, data, q)
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        pin.updateFramePlacements(model, data)
        frame = pin.LOCAL_WORLD_ALIGNED
        J = pin.getFrameJacobian(model, data, self.fid, frame)[:3]
        dJ = pin.getFrameJacobianTimeVariation(model, data, self.fid, frame)[:3]
        p = data.oMf[self.fid].translation.copy()
        return {"M": self.mass_scale * M, "nle": nle, "J": J, "dJv": dJ @ v, "p": p, "v": J @ v, "q": q, "dq": v}

    def task_rhs(self, x: np.ndarray, k: dict | None = None) -> np.ndarray:
        """b of eq. 6.26 (with the stable sign): the task acceleration minus J̇q̇."""
        k = k or self.terms(x)
        g = self.gains
        xd, vd, ad = reference_acceleration(float(x[2 * self.nq]), self.options)
        return ad - g.kd_value * (k["v"] - vd) - g.kp * (k["p"] - xd) - k["dJv"]

    def control(self, t, x):
        k = self.terms(x)
        b = self.task_rhs(x, k)
        J, M = k["J"], k["M"]
        Jp = np.linalg.pinv(J)
        g = self.gains
        qdd_null = -g.null_kp * (k["q"] - self.q_null) - g.null_kd * k["dq"]
        qdd = Jp @ b + (np.eye(self.nq) - Jp @ J) @ qdd_null
        return k["nle"] + M @ qdd
