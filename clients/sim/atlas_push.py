"""atlas15 push recovery in the harness (thesis §6.4): the true plant on a compliant ground,
balance controllers about the stand, and the push metrics.

Plant (:class:`Atlas15Plant`): ``pin.aba`` of the atlas15 chain (stance foot welded, the
model of :mod:`offline.systems.atlas15`) with, at the left sole's four corners, the
compliant ground of :func:`offline.models.contact.compliant_lambda` in numpy: per corner

    f_n = σ(−φ)·s(k·s(−φ) − σ(−φ)·c·φ̇),   f_t = −μ f_n ṗ_t / √(|ṗ_t|² + v_ε²)

(s a smooth max(·, 0), σ a smooth step over 10 μm; k, c, v_ε, μ the contact model's
``ground_stiffness``, ``ground_damping``, ``slip_velocity`` and ``mu`` unless the plant
options say otherwise). The stiff ground is integrated by the harness's RK4 on sub-steps
of the scenario's ``max_step`` (the scenarios use 0.1 ms). A push (:meth:`Atlas15Plant.impulse`)
is an impulse on the lumped torso COM: q̇ jumps by the chain's impulsive response with the
loaded sole corners held (the projection of :func:`clients.sim.atlas_strategies.impulse_state`,
at the current state).

Controllers, both about the stand x_stand with the feedforward u_eq (gravity and a swing-foot
load that puts the stance foot's centre of pressure at its sole's centre, :func:`stand_load`):

* ``atlas-pd`` — u = u_eq(q) + K_p(q_stand − q) − K_d q̇ with u_eq at the current q (exact
  gravity compensation) and K_p = ω²M, K_d = 2ζωM, M = M(q_stand) (:func:`pd_gains`);
* ``atlas-lqr`` — LQR of the double-support linearisation: the swing foot held as a
  holonomic constraint, coordinates z on the constraint's tangent space (q = q_stand + N z,
  N an orthonormal basis of ker J_foot), weights Q = 100, 1 on (z, ż) and R = 10⁻⁴ (the
  atlas15 problem's); u = u_eq − K (P(q − q_stand), P q̇) with P = (NᵀMN)⁻¹NᵀM the
  M-orthogonal projection onto the tangent space (it drops the sole's fast motion against
  the ground springs, which the rigid model does not have), clipped to the torque limits.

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

from clients.sim.controllers import Controller
from clients.sim.plants import Plant

#: success bounds over the whole run: torso pitch excursion (rad), CoM height drop (m),
#: swing sole slide (m), stance support margin (N, ≥), final CoM speed (m/s)
SUCCESS = {"torso_pitch_rad": 0.35, "com_drop_m": 0.10, "foot_slide_m": 0.02, "stance_margin_n": 0.0,
           "final_com_speed_mps": 0.1}
#: PD gains: K_p = ω² diag M(q_stand) + the gravity stiffness diag, K_d = 2ζω diag M (ω rad/s, ζ)
PD_GAINS = {"omega": 6.0, "zeta": 1.0}


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b row-wise for (…, 3) arrays (np.cross costs more than the rest of a step)."""
    a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2]
    b1, b2, b3 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1], axis=-1)


class Atlas15Plant(Plant):
    """The atlas15 chain on a compliant ground at the swing sole (see the module docstring).

    Plant options: ``ground_stiffness`` (N/m per corner), ``ground_damping`` (N·s/m),
    ``slip_velocity`` (m/s), ``mu``; default: the contact model's.
    """

    name = "atlas15"
    nw = 2
    ntheta = 1

    def __init__(self, **options: float):
        import pinocchio as pin

        from offline.systems import atlas15

        contact = atlas15.swing_contact({"stance_support": 1.0})
        defaults = {"ground_stiffness": contact.ground_stiffness, "ground_damping": contact.ground_damping,
                    "slip_velocity": contact.slip_velocity, "mu": contact.mu}
        unknown = set(options) - set(defaults)
        if unknown:
            raise ValueError(f"plant_options.{sorted(unknown)[0]}: unknown atlas15 plant option; known: "
                             f"{', '.join(defaults)}")
        o = {**defaults, **{k: float(v) for k, v in options.items()}}
        if min(o.values()) <= 0:
            raise ValueError(f"plant_options: every atlas15 ground constant must be > 0, got {o}")
        self.k, self.c, self.v_eps, self.mu = o["ground_stiffness"], o["ground_damping"], o["slip_velocity"], o["mu"]
        self.pin, self.a, self.contact = pin, atlas15, contact
        self.state_names = atlas15.STATE_NAMES
        self.control_names = tuple(f"tau_{j}" for j in atlas15.JOINTS)
        self.n = atlas15.N
        self.x_stand = atlas15.stand_state()
        base = pin.Model(atlas15.dynamics().model)
        self.foot_joint = base.getJointId("l_leg_akx")
        self.torso_joint = base.getJointId("back_bkx")
        self.corner_frames = [base.addFrame(pin.Frame(p.name, self.foot_joint, pin.SE3(np.eye(3), np.array(p.point)),
                                                      pin.FrameType.OP_FRAME)) for p in atlas15.sole_points("l")]
        sole = np.mean([p.point for p in atlas15.sole_points("l")], axis=0)
        self.sole_frame = base.addFrame(pin.Frame("l_sole", self.foot_joint, pin.SE3(np.eye(3), sole),
                                                  pin.FrameType.OP_FRAME))
        self.push_frame = base.addFrame(pin.Frame("push_point", self.torso_joint,
                                                  pin.SE3(np.eye(3), atlas15.push_point()), pin.FrameType.OP_FRAME))
        r = np.array([p.point for p in atlas15.sole_points("l")], float)
        self._corner_skew = np.array([[[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]] for c in r])
        self._push_point = np.asarray(atlas15.push_point(), float)
        self._corner_points = r
        self.base = base
        self._models: dict[float, tuple] = {}
        self.stance = contact.stance
        self.total_mass = float(sum(Y.mass for Y in base.inertias[1:]))  # the moving bodies (the welded foot is the universe's)

    # -- models ---------------------------------------------------------------------------
    def model_for(self, theta) -> tuple:
        """(model, data) with the torso mass + θ (kg)."""
        key = round(float(np.asarray(theta, float).ravel()[0]), 12)
        if key not in self._models:
            m = self.pin.Model(self.base)
            Y = m.inertias[self.torso_joint]
            m.inertias[self.torso_joint] = self.pin.Inertia(float(Y.mass) + key, np.array(Y.lever), np.array(Y.inertia))
            self._models[key] = (m, m.createData())
        return self._models[key]

    # -- ground ---------------------------------------------------------------------------
    def corners(self, q, v, theta=(0.0,)) -> tuple[np.ndarray, np.ndarray]:
        """World positions and velocities (4 × 3) of the swing sole's corners."""
        m, d = self.model_for(theta)
        self.pin.forwardKinematics(m, d, q, v)
        M = d.oMi[self.foot_joint]
        R, o = M.rotation, M.translation
        vj = d.v[self.foot_joint]  # local frame
        r = self._corner_points  # (4, 3), joint frame
        vel_local = vj.linear + _cross(vj.angular, r)
        return r @ R.T + o, vel_local @ R.T

    def ground_forces(self, pos: np.ndarray, vel: np.ndarray, jacobian: bool = False):
        """World forces (4 × 3, N) of the compliant ground on the corners; with ``jacobian``
        also ∂F_i/∂ṗ_i (4 × 3 × 3) at fixed positions."""
        phi, dphi = pos[:, 2], vel[:, 2]
        y = -phi / 1e-5
        pen = 1e-5 * (np.maximum(y, 0.0) + np.log1p(np.exp(-np.abs(y))))
        weight = 0.5 * (1.0 + np.tanh(y))
        arg = self.k * pen - self.c * dphi * weight
        e = np.exp(-np.abs(arg))
        fn = weight * (np.maximum(arg, 0.0) + np.log1p(e))
        vx, vy = vel[:, 0], vel[:, 1]
        speed = np.sqrt(vx * vx + vy * vy + self.v_eps**2)
        g = self.mu * fn / speed
        F = np.column_stack([-g * vx, -g * vy, fn])
        if not jacobian:
            return F
        sig = np.where(arg >= 0, 1.0 / (1.0 + e), e / (1.0 + e))  # softplus' = logistic
        dfn = -weight * weight * self.c * sig  # ∂f_n/∂ṗ_z
        s2 = speed * speed
        D = np.zeros((4, 3, 3))
        D[:, 0, 0] = -g * (1.0 - vx * vx / s2)
        D[:, 1, 1] = -g * (1.0 - vy * vy / s2)
        D[:, 0, 1] = D[:, 1, 0] = g * vx * vy / s2
        D[:, 0, 2] = -self.mu * vx / speed * dfn
        D[:, 1, 2] = -self.mu * vy / speed * dfn
        D[:, 2, 2] = dfn
        return F, D

    def _fext(self, m, d, pos: np.ndarray, F: np.ndarray, w):
        """External forces per joint (local frames) of the corner forces and the push w
        (kinematics of the current q in ``d``)."""
        pin = self.pin
        fext = pin.StdVec_Force()
        fext.extend([pin.Force.Zero()] * m.njoints)
        fext[self.foot_joint] = d.oMi[self.foot_joint].actInv(pin.Force(F.sum(axis=0), _cross(pos, F).sum(axis=0)))
        w = np.asarray(w, float).ravel()
        if w[0] != 0.0 or w[1] != 0.0:
            Fp = np.array([w[0], w[1], 0.0])
            Mt = d.oMi[self.torso_joint]
            pt = Mt.translation + Mt.rotation @ self._push_point
            fext[self.torso_joint] = Mt.actInv(pin.Force(Fp, _cross(pt, Fp)))
        return fext

    # -- Plant interface --------------------------------------------------------------------
    def f(self, x, u, w, theta, t):
        n = self.n
        q, v = x[:n], x[n:]
        m, d = self.model_for(theta)
        pos, vel = self.corners(q, v, theta)
        F = self.ground_forces(pos, vel)
        a = self.pin.aba(m, d, q, v, np.asarray(u, float), self._fext(m, d, pos, F, w))
        return np.concatenate([v, a])

    def h(self, x):
        return np.asarray(x, float) - self.x_stand

    own_integrator = True

    def advance(self, x, u, w, theta, t, h):
        """Semi-implicit Euler: q̇⁺ = q̇ + h M⁻¹(u − b + J_cᵀF(q, J_c q̇⁺) + J_pᵀw), the ground
        forces linearised in the corner velocities (the damping and the regularised friction,
        the stiff part, implicit), then q⁺ = q + h q̇⁺ (the ground spring explicit)."""
        pin, n = self.pin, self.n
        q, v = x[:n], x[n:]
        m, d = self.model_for(theta)
        pos, vel = self.corners(q, v, theta)
        F, D = self.ground_forces(pos, vel, jacobian=True)
        tau0 = pin.rnea(m, d, q, v, np.zeros(n), self._fext(m, d, pos, F, w))  # b − Jᵀf_ext
        pin.computeJointJacobians(m, d, q)
        Jj = pin.getJointJacobian(m, d, self.foot_joint, pin.ReferenceFrame.LOCAL)
        R = d.oMi[self.foot_joint].rotation
        Jc = R @ (Jj[:3] - self._corner_skew @ Jj[3:])  # (4, 3, n): corner i's world velocity R(v + ω × r_i)
        M = pin.crba(m, d, q)
        M = np.triu(M) + np.triu(M, 1).T
        DJ = D @ Jc
        K = Jc.reshape(12, n).T @ DJ.reshape(12, n)
        dv = np.linalg.solve(M - h * K, h * (np.asarray(u, float) - tau0))
        v1 = v + dv
        return np.concatenate([q + h * v1, v1])

    def contact_jacobian(self, q, theta=(0.0,), loaded_only: bool = True, gap: float = 1e-3) -> np.ndarray:
        """Stacked world linear Jacobians (3·k × 15) of the corners within ``gap`` of the ground."""
        pin = self.pin
        m, d = self.model_for(theta)
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        rows = [pin.getFrameJacobian(m, d, f, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
                for f in self.corner_frames if not loaded_only or d.oMf[f].translation[2] < gap]
        return np.vstack(rows) if rows else np.zeros((0, self.n))

    def push_jacobian(self, q, theta=(0.0,)) -> np.ndarray:
        pin = self.pin
        m, d = self.model_for(theta)
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        return pin.getFrameJacobian(m, d, self.push_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]

    def impulse(self, x, theta, link, p):
        """x with q̇ += (I − M⁻¹J_cᵀ(J_c M⁻¹J_cᵀ)⁺J_c) M⁻¹ J_pᵀ p: the impulse ``p`` (N·s, world) on
        the lumped torso COM, the sole corners within 1 mm of the ground held by its impulse."""
        if link not in ("torso", self.a.TORSO):
            raise ValueError(f"pushes.link: atlas15 is pushed at its torso ('torso' or {self.a.TORSO!r}), not {link!r}")
        pin, n = self.pin, self.n
        x = np.asarray(x, float).copy()
        q = x[:n]
        m, d = self.model_for(theta)
        M = pin.crba(m, d, q)
        M = np.triu(M) + np.triu(M, 1).T
        Minv = np.linalg.inv(M)
        dv = Minv @ self.push_jacobian(q, theta).T @ np.asarray(p, float).reshape(3)
        Jc = self.contact_jacobian(q, theta)
        if Jc.size:  # the held corners' velocities do not jump
            dv = dv - Minv @ Jc.T @ np.linalg.pinv(Jc @ Minv @ Jc.T, rcond=1e-10) @ (Jc @ dv)
        x[n:] += dv
        return x

    # -- what the metrics read --------------------------------------------------------------
    def com(self, x, theta=(0.0,)) -> tuple[np.ndarray, np.ndarray]:
        """World CoM of the moving bodies and its velocity."""
        pin, n = self.pin, self.n
        m, d = self.model_for(theta)
        pin.centerOfMass(m, d, np.asarray(x[:n], float), np.asarray(x[n:], float))
        return d.com[1].copy(), d.vcom[1].copy()  # subtree of the first joint: every moving body

    def stance_wrench(self, x, u, theta=(0.0,)) -> np.ndarray:
        """Ground wrench on the welded stance foot (F; moment about the world origin), with the
        chain's motion under u and the swing sole's ground forces, plus the foot's own weight."""
        pin, n = self.pin, self.n
        x = np.asarray(x, float)
        q, v = x[:n], x[n:]
        m, d = self.model_for(theta)
        a = self.f(x, u, np.zeros(2), theta, 0.0)[n:]
        pos, vel = self.corners(q, v, theta)
        fext = self._fext(m, d, pos, self.ground_forces(pos, vel), np.zeros(2))
        pin.rnea(m, d, q, v, a, fext)
        W = d.oMi[1].act(d.f[1])
        s = self.stance
        weight = np.array([0.0, 0.0, s.foot_mass * float(-m.gravity.linear[2])])
        return np.concatenate([W.linear + weight, W.angular + np.cross(np.array(s.foot_com), weight)])

    def stance_rows(self, W: np.ndarray) -> np.ndarray:
        """:meth:`offline.models.contact.StanceSupport.rows` (N) of a ground wrench W, in numpy."""
        s = self.stance
        Fx, Fy, fz, Nx, Ny = W[0], W[1], W[2], W[3], W[4]
        return np.array([fz, s.mu * fz - Fx, s.mu * fz + Fx, s.mu * fz - Fy, s.mu * fz + Fy, -Ny - s.x_min * fz,
                         s.x_max * fz + Ny, Nx - s.y_min * fz, s.y_max * fz - Nx])

    def stance_margin(self, x, u, theta=(0.0,)) -> float:
        """Most negative support row (N) of :meth:`stance_wrench` (≥ 0: the foot can hold it)."""
        return float(self.stance_rows(self.stance_wrench(x, u, theta)).min())

    def torso_pitch(self, q) -> float:
        m, d = self.model_for((0.0,))
        self.pin.forwardKinematics(m, d, np.asarray(q, float))
        R = d.oMi[self.torso_joint].rotation
        return float(np.arctan2(R[0, 2], R[2, 2]))

    def sole_position(self, q) -> np.ndarray:
        m, d = self.model_for((0.0,))
        self.pin.framesForwardKinematics(m, d, np.asarray(q, float))
        return d.oMf[self.sole_frame].translation.copy()


@lru_cache(maxsize=1)
def plant() -> Atlas15Plant:
    """A shared default plant (for controllers and metrics; the runner builds its own)."""
    return Atlas15Plant()


# ------------------------------------------------------------------------ the stand
def stand_load(p: Atlas15Plant | None = None) -> np.ndarray:
    """Vertical corner forces (4,) at the stand: the swing sole carries the share of the
    weight that puts the stance foot's centre of pressure at its sole's centre in y, at the
    CoM's x, spread over the corners by least norm."""
    p = p or plant()
    q = p.x_stand[: p.n]
    c, _ = p.com(p.x_stand)
    s = p.stance
    pos, _ = p.corners(q, np.zeros(p.n))
    y_r, y_l = 0.5 * (s.y_min + s.y_max), pos[:, 1].mean()
    weight = (p.total_mass + s.foot_mass) * 9.81
    F_l = weight * (c[1] - y_r) / (y_l - y_r)
    # corners: Σf = F_l, Σf·x = F_l·c_x, Σf·y = F_l·y_l, least norm
    A = np.vstack([np.ones(4), pos[:, 0], pos[:, 1]])
    return np.linalg.lstsq(A, F_l * np.array([1.0, c[0], y_l]), rcond=None)[0]


def stand_torques(q, p: Atlas15Plant | None = None, load: np.ndarray | None = None) -> np.ndarray:
    """u_eq(q) = g(q) − J_cᵀ f: gravity of the chain less the swing-sole load ``load``
    (vertical per corner; default :func:`stand_load`)."""
    p = p or plant()
    load = stand_load(p) if load is None else load
    m, d = p.model_for((0.0,))
    g = p.pin.computeGeneralizedGravity(m, d, np.asarray(q, float))
    Jc = p.contact_jacobian(np.asarray(q, float), loaded_only=False)
    F = np.zeros((4, 3))
    F[:, 2] = load
    return g - Jc.T @ F.ravel()


def settled_stand(p: Atlas15Plant | None = None) -> np.ndarray:
    """x_stand lowered into the ground by the static penetration of :func:`stand_load` (the
    swing sole's corners sit where the ground springs carry that load; a start without the
    initial transient of a sole resting on the surface)."""
    p = p or plant()
    n = p.n
    x = p.x_stand.copy()
    load = stand_load(p)
    # penetration per corner δ with k·δ = load (softplus widths are negligible at this load)
    target = -load / p.k
    for _ in range(5):  # Gauss–Newton on the corner heights, swing-leg joints only
        pos, _ = p.corners(x[:n], np.zeros(n))
        J = p.contact_jacobian(x[:n], loaded_only=False)[2::3]
        x[:n] += np.linalg.pinv(J) @ (target - pos[:, 2])
    return x


# ------------------------------------------------------------------ linearisation and LQR
def constrained_acceleration(p: Atlas15Plant, q, v, u) -> np.ndarray:
    """q̈ with the swing sole held rigidly (6-D foot constraint; J̇q̇ dropped, zero at v = 0)."""
    pin = p.pin
    m, d = p.model_for((0.0,))
    M = pin.crba(m, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    b = pin.rnea(m, d, q, v, np.zeros(p.n))
    pin.computeJointJacobians(m, d, q)
    pin.updateFramePlacements(m, d)
    J = pin.getFrameJacobian(m, d, p.sole_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    Minv = np.linalg.inv(M)
    a_free = Minv @ (u - b)
    lam = -np.linalg.solve(J @ Minv @ J.T, J @ a_free)
    return a_free + Minv @ J.T @ lam


def double_support_linearisation(p: Atlas15Plant | None = None, eps: float = 1e-6):
    """(A, B, N, u_eq): ż = A z + B (u − u_eq) on z = (Nᵀ(q − q_stand), Nᵀq̇), N (15 × 9) an
    orthonormal basis of the swing sole's constraint tangent space (central differences)."""
    import scipy.linalg as sla

    p = p or plant()
    pin, n = p.pin, p.n
    q0 = p.x_stand[:n]
    m, d = p.model_for((0.0,))
    pin.computeJointJacobians(m, d, q0)
    pin.updateFramePlacements(m, d)
    J = pin.getFrameJacobian(m, d, p.sole_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    N = sla.null_space(J)
    r = N.shape[1]
    u0 = stand_torques(q0, p)
    v0 = np.zeros(n)

    def acc(z, dz, du):
        return N.T @ constrained_acceleration(p, q0 + N @ z, N @ dz, u0 + du)

    K_q, K_v, K_u = np.zeros((r, r)), np.zeros((r, r)), np.zeros((r, n))
    for i in range(r):
        e = np.zeros(r)
        e[i] = eps
        K_q[:, i] = (acc(e, np.zeros(r), v0) - acc(-e, np.zeros(r), v0)) / (2 * eps)
        K_v[:, i] = (acc(np.zeros(r), e, v0) - acc(np.zeros(r), -e, v0)) / (2 * eps)
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps
        K_u[:, i] = (acc(np.zeros(r), np.zeros(r), e) - acc(np.zeros(r), np.zeros(r), -e)) / (2 * eps)
    A = np.block([[np.zeros((r, r)), np.eye(r)], [K_q, K_v]])
    B = np.vstack([np.zeros((r, n)), K_u])
    return A, B, N, u0


@lru_cache(maxsize=4)
def lqr_design(q_weight: float = 100.0, v_weight: float = 1.0, r_weight: float = 1e-4):
    """(K, A, B, N, u_eq) of the double-support LQR (weights as the atlas15 problem's)."""
    from scipy.linalg import solve_continuous_are

    A, B, N, u0 = double_support_linearisation()
    r = N.shape[1]
    Q = np.block([[q_weight * np.eye(r), np.zeros((r, r))], [np.zeros((r, r)), v_weight * np.eye(r)]])
    R = r_weight * np.eye(B.shape[1])
    P = solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    return K, A, B, N, u0


def stand_mass_matrix(p: Atlas15Plant | None = None) -> np.ndarray:
    """M(q_stand), symmetric."""
    p = p or plant()
    m, d = p.model_for((0.0,))
    M = p.pin.crba(m, d, p.x_stand[: p.n])
    return np.triu(M) + np.triu(M, 1).T


def pd_gains(p: Atlas15Plant | None = None, omega: float = PD_GAINS["omega"], zeta: float = PD_GAINS["zeta"]):
    """(K_p, K_d) = (ω² M, 2ζω M) with M = M(q_stand): every joint-space mode of the free
    chain gets the same ω and ζ (gains scaled joint by joint, diag M, let the light modes of
    the closed chain through the sampled D term)."""
    M = stand_mass_matrix(p)
    return omega**2 * M, 2 * zeta * omega * M


class BalancePD(Controller):
    """Joint PD about the stand with the stand feedforward at the current q (module docstring)."""

    name = "atlas-pd"

    def __init__(self, omega: float = PD_GAINS["omega"], zeta: float = PD_GAINS["zeta"]):
        super().__init__()
        from offline.systems import atlas15

        self.p = plant()
        self.Kp, self.Kd = pd_gains(self.p, omega, zeta)
        self.q0 = self.p.x_stand[: self.p.n]
        self.load = stand_load(self.p)
        self.u_lo, self.u_hi = -atlas15.efforts(), atlas15.efforts()

    def control(self, t, x):
        n = self.p.n
        q, v = x[:n], x[n:]
        u = stand_torques(q, self.p, self.load) + self.Kp @ (self.q0 - q) - self.Kd @ v
        return np.clip(u, self.u_lo, self.u_hi)


class BalanceLQR(Controller):
    """LQR of the double-support linearisation, saturated (module docstring)."""

    name = "atlas-lqr"

    def __init__(self):
        super().__init__()
        from offline.systems import atlas15

        self.K, _, _, N, self.u0 = lqr_design()
        M = stand_mass_matrix()
        self.Pz = np.linalg.solve(N.T @ M @ N, N.T @ M)  # M-orthogonal projection onto the tangent space
        self.q0 = plant().x_stand[: atlas15.N]
        self.n = atlas15.N
        self.u_lo, self.u_hi = -atlas15.efforts(), atlas15.efforts()

    def control(self, t, x):
        n = self.n
        z = np.concatenate([self.Pz @ (x[:n] - self.q0), self.Pz @ x[n:]])
        return np.clip(self.u0 - self.K @ z, self.u_lo, self.u_hi)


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


def _nominal_rhc(scenario, ctx):
    from clients.sim.atlas_rhc import AtlasNominalRHC

    return AtlasNominalRHC(replan_period=scenario.replan_period)


def register(registry) -> None:
    """atlas15's plant, the balance controllers, the push metrics and figure, into ``registry``."""
    registry.add_plant("atlas15", Atlas15Plant)
    registry.add_controller("atlas-pd", lambda sc, ctx: BalancePD())
    registry.add_controller("atlas-lqr", lambda sc, ctx: BalanceLQR())
    registry.add_controller("atlas-nominal-rhc", _nominal_rhc)
    registry.add_metrics("atlas15", push_metrics)
    registry.add_plot("atlas15", "push", plot_push)
