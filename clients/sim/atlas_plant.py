"""The true atlas15 plant of the harness: the chain on a compliant ground at the swing sole,
with its own integrator, and the stand it balances about (thesis §6.4).

:class:`Atlas15Plant`: ``pin.aba`` of the atlas15 chain (stance foot welded, the model of
:mod:`offline.systems.atlas15`) with, at the left sole's four corners, the compliant ground
of :func:`offline.models.contact.compliant_lambda` in numpy: per corner

    f_n = σ(−φ)·s(k·s(−φ) − σ(−φ)·c·φ̇),   f_t = −μ f_n ṗ_t / √(|ṗ_t|² + v_ε²)

(s a smooth max(·, 0), σ a smooth step over 10 μm; k, c, v_ε, μ the contact model's
``ground_stiffness``, ``ground_damping``, ``slip_velocity`` and ``mu`` unless the plant
options say otherwise). The plant integrates itself (:meth:`Atlas15Plant.advance`,
semi-implicit Euler with the ground's velocity terms implicit) on sub-steps of the
scenario's ``max_step``: the regularised friction on the light foot is too stiff for the
harness's RK4 at sub-steps that a run can afford. A push (:meth:`Atlas15Plant.impulse`) is
an impulse on the lumped torso COM: q̇ jumps by the chain's impulsive response with the
loaded sole corners held (the projection of :func:`clients.sim.atlas_strategies.impulse_state`,
at the current state).

The stand: x_stand of :mod:`offline.systems.atlas15` with its feedforward u_eq(q) = g(q) − J_cᵀf
(:func:`offline.systems.atlas15.stand_torques`), f a swing-sole load that puts the stance foot's
centre of pressure at its sole's centre in y.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from clients.sim.plants import Plant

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
        base = pin.Model(atlas15.framed_model())
        self.foot_joint = base.getJointId(atlas15.SWING_FOOT_JOINT)
        self.torso_joint = base.getJointId("back_bkx")
        self.corner_frames = [base.getFrameId(p.name) for p in atlas15.sole_points("l")]
        self.sole_frame = base.getFrameId("l_sole")
        self.push_frame = base.getFrameId("push_point")
        r = np.array([p.point for p in atlas15.sole_points("l")], float)
        self._corner_skew = np.array([[[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]] for c in r])
        self._push_point = np.asarray(atlas15.push_point(), float)
        self._corner_points = r
        self.base = base
        self._models: dict[float, tuple] = {}
        self.stance = contact.stance
        self.total_mass = atlas15.total_mass()  # the moving bodies (the welded foot is the universe's)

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
        dv = np.linalg.solve(M, self.push_jacobian(q, theta).T @ np.asarray(p, float).reshape(3))
        x[n:] += self.hold_corners(q, dv, theta)  # the held corners' velocities do not jump
        return x

    def hold_corners(self, q, v, theta=(0.0,), loaded_only: bool = True) -> np.ndarray:
        """v less the velocity of the sole corners (those within 1 mm of the ground, or all
        with ``loaded_only`` False) by a plastic impact at them: v − M⁻¹J_cᵀ(J_c M⁻¹J_cᵀ)⁺J_c v,
        the change of least kinetic energy that leaves those corners still."""
        m, d = self.model_for(theta)
        q, v = np.asarray(q, float), np.asarray(v, float)
        Jc = self.contact_jacobian(q, theta, loaded_only=loaded_only)
        if not Jc.size:
            return v.copy()
        M = self.pin.crba(m, d, q)
        Minv = np.linalg.inv(np.triu(M) + np.triu(M, 1).T)
        return v - Minv @ Jc.T @ np.linalg.pinv(Jc @ Minv @ Jc.T, rcond=1e-10) @ (Jc @ v)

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
def settled_stand(p: Atlas15Plant | None = None) -> np.ndarray:
    """x_stand lowered into the ground by the static penetration of the stand's swing-sole load
    (:func:`offline.systems.atlas15.stand_load`): the swing sole's corners sit where the
    ground springs carry that load, a start without the transient of a sole resting on the
    surface."""
    p = p or plant()
    n = p.n
    x = p.x_stand.copy()
    load = p.a.stand_load()
    # penetration per corner δ with k·δ = load (softplus widths are negligible at this load)
    target = -load / p.k
    for _ in range(5):  # Gauss–Newton on the corner heights, swing-leg joints only
        pos, _ = p.corners(x[:n], np.zeros(n))
        J = p.contact_jacobian(x[:n], loaded_only=False)[2::3]
        x[:n] += np.linalg.pinv(J) @ (target - pos[:, 2])
    return x

