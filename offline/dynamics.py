"""Symbolic rigid-body dynamics (CasADi) generated from a Pinocchio model.

PyPI's ``pin`` wheels ship without ``pinocchio.casadi``, so the recursive algorithms
are written here once more, on CasADi ``SX`` expressions, following Pinocchio's own
conventions so that the results can be checked number for number against it
(tests/offline/test_dynamics.py):

* spatial motions and forces are 6-vectors with the linear part first;
* every quantity of body *i* is expressed in the frame of joint *i*;
* ``liMi = jointPlacement · X_J(q)`` maps joint-*i* coordinates into its parent's;
* ``model.armature`` (reflected rotor inertia) adds to the diagonal of M, as in Pinocchio;
* gravity enters as the base acceleration ``a₀ = −g`` (Featherstone, *Rigid Body
  Dynamics Algorithms*, 2008, §5.3; the manipulator equation is thesis eq. 6.3).

Supported: fixed base, joints with one degree of freedom, revolute or prismatic,
about any axis (URDF ``revolute``/``prismatic``; ``continuous`` joints become Pinocchio
"unbounded" joints with two configuration variables and are rejected).

Inertial parameters and gravity are optionally symbolic: every algorithm accepts a
gravity 3-vector and per-body ``(mass, com, inertia_at_com)`` overrides, which may be
CasADi expressions (e.g. nominal mass + θ). Parameter names, used by
:meth:`RigidBodyDynamics.functions` and the θ-offset augmentation:

* ``gravity`` (3 values: the linear gravity vector, m/s²);
* ``mass:<body>`` (1), ``com:<body>`` (3, in the joint frame),
  ``inertia:<body>`` (6: Ixx, Ixy, Iyy, Ixz, Iyz, Izz about the COM, joint axes);

where ``<body>`` is the URDF link name of a moving body or the name of its joint.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from offline.problem import SpecError

_REVOLUTE = {"JointModelRX": (0, "R"), "JointModelRY": (1, "R"), "JointModelRZ": (2, "R")}
_PRISMATIC = {"JointModelPX": (0, "P"), "JointModelPY": (1, "P"), "JointModelPZ": (2, "P")}
PARAM_SIZES = {"gravity": 3, "mass": 1, "com": 3, "inertia": 6}


def _skew(p):
    return ca.vertcat(
        ca.horzcat(0, -p[2], p[1]),
        ca.horzcat(p[2], 0, -p[0]),
        ca.horzcat(-p[1], p[0], 0),
    )


def _rodrigues(axis: np.ndarray, angle):
    """Rotation by ``angle`` about the unit ``axis``: I + sin φ [a]ₓ + (1 − cos φ)[a]ₓ²."""
    k = ca.DM(np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]))
    return ca.DM.eye(3) + ca.sin(angle) * k + (1 - ca.cos(angle)) * ca.mtimes(k, k)


def _act_inv_motion(R, p, m):
    """Child-frame motion from a parent-frame one: M⁻¹·(v, ω) = (Rᵀ(v − p×ω), Rᵀω)."""
    v, w = m[:3], m[3:]
    return ca.vertcat(ca.mtimes(R.T, v - ca.cross(p, w)), ca.mtimes(R.T, w))


def _act_force(R, p, f):
    """Parent-frame force from a child-frame one: M·(F, N) = (RF, p×RF + RN)."""
    lin = ca.mtimes(R, f[:3])
    return ca.vertcat(lin, ca.cross(p, lin) + ca.mtimes(R, f[3:]))


def _motion_cross(v, m):
    """v ×ₘ m for spatial motions (linear first)."""
    return ca.vertcat(ca.cross(v[3:], m[:3]) + ca.cross(v[:3], m[3:]), ca.cross(v[3:], m[3:]))


def _force_cross(v, f):
    """v ×* f for a spatial motion v and force f (linear first)."""
    return ca.vertcat(ca.cross(v[3:], f[:3]), ca.cross(v[3:], f[3:]) + ca.cross(v[:3], f[:3]))


def _inertia_matrix(mass, com, inertia):
    """6×6 spatial inertia about the joint origin, linear-first (Pinocchio's ``Inertia.matrix()``)."""
    c = _skew(com)
    return ca.vertcat(
        ca.horzcat(mass * ca.DM.eye(3), -mass * c),
        ca.horzcat(mass * c, inertia - mass * ca.mtimes(c, c)),
    )


def _motion_matrix_inv(R, p):
    """6×6 matrix of :func:`_act_inv_motion`; its transpose is that of :func:`_act_force`."""
    Rt = R.T
    return ca.vertcat(ca.horzcat(Rt, -ca.mtimes(Rt, _skew(p))), ca.horzcat(ca.DM.zeros(3, 3), Rt))


def _sym_inertia(v):
    """3×3 symmetric inertia from (Ixx, Ixy, Iyy, Ixz, Iyz, Izz)."""
    return ca.vertcat(
        ca.horzcat(v[0], v[1], v[3]),
        ca.horzcat(v[1], v[2], v[4]),
        ca.horzcat(v[3], v[4], v[5]),
    )


@dataclass(frozen=True)
class _Joint:
    name: str
    body: str
    parent: int  # 0 = universe
    kind: str  # "R" | "P"
    axis: np.ndarray
    R0: np.ndarray
    p0: np.ndarray
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    S: np.ndarray


@dataclass(frozen=True)
class DynamicsFunctions:
    """Named CasADi functions of one parameterisation; ``p`` holds the symbolic parameters.

    ``rnea(q, v, a, p) -> tau``, ``mass_matrix(q, p) -> M``, ``bias(q, v, p) -> b``,
    ``gravity(q, p) -> g``, ``forward(q, v, tau, p) -> a`` (ABA; equal to M⁻¹(τ − b)).
    """

    param_names: tuple[str, ...]
    p_nominal: np.ndarray
    rnea: ca.Function
    mass_matrix: ca.Function
    bias: ca.Function
    gravity: ca.Function
    forward: ca.Function


class RigidBodyDynamics:
    """Symbolic RNEA, CRBA, ABA and kinematics of a fixed-base Pinocchio model.

    Parameters
    ----------
    model
        A ``pinocchio.Model`` (from ``pin.buildModelFromUrdf`` or built in code). Each
        joint must have one degree of freedom (revolute or prismatic, any axis).
    """

    def __init__(self, model) -> None:
        import pinocchio as pin

        self.model = model
        self.nv = int(model.nv)
        if model.nq != model.nv or model.njoints - 1 != model.nv:
            raise SpecError(
                f"model: every joint must have exactly one degree of freedom (nq={model.nq}, nv={model.nv}, "
                f"joints={model.njoints - 1}); continuous (unbounded) and multi-DoF joints are not supported"
            )
        bodies = {}
        for fr in model.frames:
            if fr.type == pin.FrameType.BODY and fr.parentJoint > 0:
                bodies.setdefault(int(fr.parentJoint), fr.name)
        joints = []
        for i in range(1, model.njoints):
            jm = model.joints[i]
            short = jm.shortname()
            jd = jm.createData()
            jm.calc(jd, np.zeros(1), np.zeros(1))
            S = np.asarray(jd.S).reshape(6)
            if short in _REVOLUTE or short == "JointModelRevoluteUnaligned":
                kind, axis = "R", S[3:].copy()
            elif short in _PRISMATIC or short == "JointModelPrismaticUnaligned":
                kind, axis = "P", S[:3].copy()
            else:
                raise SpecError(f"model: joint {model.names[i]!r} has unsupported type {short}; "
                                "supported: revolute and prismatic joints with one degree of freedom")
            if model.idx_vs[i] != i - 1:
                raise SpecError(f"model: joint {model.names[i]!r} has velocity index {model.idx_vs[i]}, expected {i - 1}")
            Y = model.inertias[i]
            pl = model.jointPlacements[i]
            joints.append(_Joint(
                name=model.names[i], body=bodies.get(i, model.names[i]), parent=int(model.parents[i]), kind=kind,
                axis=axis, R0=np.array(pl.rotation), p0=np.array(pl.translation), mass=float(Y.mass),
                com=np.array(Y.lever), inertia=np.array(Y.inertia), S=S,
            ))
        self.joints: tuple[_Joint, ...] = tuple(joints)
        #: reflected rotor inertia per joint (``model.armature``), added to M's diagonal
        self.armature = np.array(model.armature, dtype=float).ravel()
        self.gravity0 = np.array(model.gravity.linear)
        self._frames = {fr.name: (int(fr.parentJoint), np.array(fr.placement.rotation), np.array(fr.placement.translation))
                        for fr in model.frames}

    # ------------------------------------------------------------------ names
    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def body_names(self) -> tuple[str, ...]:
        return tuple(j.body for j in self.joints)

    def body_index(self, body: str) -> int:
        """0-based index of a moving body, by URDF link name or joint name."""
        for k, j in enumerate(self.joints):
            if body in (j.body, j.name):
                return k
        raise SpecError(f"body: unknown body {body!r}; known: {', '.join(self.body_names)}")

    def param_size(self, name: str) -> int:
        kind = name.split(":", 1)[0]
        if kind not in PARAM_SIZES or (kind == "gravity") != (name == "gravity"):
            raise SpecError(f"parameter: unknown parameter {name!r}; use 'gravity', 'mass:<body>', "
                            "'com:<body>' or 'inertia:<body>'")
        if kind != "gravity":
            self.body_index(name.split(":", 1)[1])
        return PARAM_SIZES[kind]

    def nominal_value(self, name: str) -> np.ndarray:
        """The model's value of a named parameter (flattened as in the module docstring)."""
        self.param_size(name)
        if name == "gravity":
            return self.gravity0.copy()
        kind, body = name.split(":", 1)
        j = self.joints[self.body_index(body)]
        if kind == "mass":
            return np.array([j.mass])
        if kind == "com":
            return j.com.copy()
        I = j.inertia
        return np.array([I[0, 0], I[0, 1], I[1, 1], I[0, 2], I[1, 2], I[2, 2]])

    def resolve(self, values: Mapping[str, object] | None = None):
        """Gravity and per-body inertial parameters with the named ``values`` substituted.

        Returns ``(gravity, inertias)`` where ``inertias[k] = (mass, com, inertia3x3)``.
        """
        values = dict(values or {})
        for k in values:
            self.param_size(k)
        g = values.get("gravity", ca.DM(self.gravity0))
        out = []
        for j in self.joints:
            m = values.get(f"mass:{j.body}", values.get(f"mass:{j.name}", j.mass))
            c = values.get(f"com:{j.body}", values.get(f"com:{j.name}", ca.DM(j.com)))
            iv = values.get(f"inertia:{j.body}", values.get(f"inertia:{j.name}"))
            inertia = ca.DM(j.inertia) if iv is None else _sym_inertia(iv)
            out.append((m, c, inertia))
        return g, out

    # ------------------------------------------------------------ kinematics
    def _joint_transform(self, k: int, qk):
        j = self.joints[k]
        R0, p0 = ca.DM(j.R0), ca.DM(j.p0)
        if j.kind == "R":
            return ca.mtimes(R0, _rodrigues(j.axis, qk)), p0
        return R0, p0 + ca.mtimes(R0, ca.DM(j.axis)) * qk

    def _local(self, q):
        return [self._joint_transform(k, q[k]) for k in range(self.nv)]

    def joint_placements(self, q):
        """World placements (R, p) of every joint frame (Pinocchio's ``data.oMi[1:]``)."""
        loc = self._local(q)
        out = []
        for k, j in enumerate(self.joints):
            R, p = loc[k]
            if j.parent > 0:
                Rp, pp = out[j.parent - 1]
                R, p = ca.mtimes(Rp, R), pp + ca.mtimes(Rp, p)
            out.append((R, p))
        return out

    def frame_placement(self, q, frame: str):
        """World placement (R, p) of a named frame (``data.oMf`` after ``updateFramePlacements``)."""
        if frame not in self._frames:
            raise SpecError(f"frame: unknown frame {frame!r}; known: {', '.join(self._frames)}")
        parent, Rf, pf = self._frames[frame]
        if parent == 0:
            return ca.DM(Rf), ca.DM(pf)
        R, p = self.joint_placements(q)[parent - 1]
        return ca.mtimes(R, ca.DM(Rf)), p + ca.mtimes(R, ca.DM(pf))

    def center_of_mass(self, q, values: Mapping[str, object] | None = None):
        """World position of the centre of mass of the moving bodies (``pin.centerOfMass``)."""
        _, inert = self.resolve(values)
        total, acc = 0, ca.DM.zeros(3)
        for (R, p), (m, c, _) in zip(self.joint_placements(q), inert):
            total = total + m
            acc = acc + m * (p + ca.mtimes(R, c))
        return acc / total

    # ------------------------------------------------------------ algorithms
    def _body_forces(self, q, v, a, values: Mapping[str, object] | None = None):
        """Forward pass of recursive Newton–Euler: each joint's local placement and the
        net spatial force its body needs for the motion (q, q̇, q̈) under gravity."""
        g, inert = self.resolve(values)
        loc = self._local(q)
        n = self.nv
        vel, acc, force = [None] * n, [None] * n, [None] * n
        a0 = ca.vertcat(-g, ca.DM.zeros(3))
        for k, j in enumerate(self.joints):
            R, p = loc[k]
            S = ca.DM(j.S)
            vp = ca.DM.zeros(6) if j.parent == 0 else vel[j.parent - 1]
            ap = a0 if j.parent == 0 else acc[j.parent - 1]
            vj = S * v[k]
            vel[k] = _act_inv_motion(R, p, vp) + vj
            acc[k] = _act_inv_motion(R, p, ap) + S * a[k] + _motion_cross(vel[k], vj)
            I6 = _inertia_matrix(*inert[k])
            force[k] = ca.mtimes(I6, acc[k]) + _force_cross(vel[k], ca.mtimes(I6, vel[k]))
        return loc, force

    def rnea(self, q, v, a, values: Mapping[str, object] | None = None):
        """Inverse dynamics τ = M(q)a + C(q, v)v + G(q) (recursive Newton–Euler)."""
        loc, force = self._body_forces(q, v, a, values)
        n = self.nv
        tau = [None] * n
        for k in reversed(range(n)):
            j = self.joints[k]
            tau[k] = ca.dot(ca.DM(j.S), force[k]) + self.armature[k] * a[k]
            if j.parent > 0:
                R, p = loc[k]
                force[j.parent - 1] = force[j.parent - 1] + _act_force(R, p, force[k])
        return ca.vertcat(*tau)

    def base_wrench(self, q, v, a, values: Mapping[str, object] | None = None):
        """World wrench (force; moment about the world origin) the fixed base exerts on the
        chain for the motion (q, q̇, q̈) with gravity and no other external force: the base
        force of recursive Newton–Euler (Featherstone 2008, §5.3)."""
        loc, force = self._body_forces(q, v, a, values)
        total = ca.DM.zeros(6)
        for k in reversed(range(self.nv)):
            j = self.joints[k]
            R, p = loc[k]
            if j.parent > 0:
                force[j.parent - 1] = force[j.parent - 1] + _act_force(R, p, force[k])
            else:
                total = total + _act_force(R, p, force[k])
        return total

    def mass_matrix(self, q, values: Mapping[str, object] | None = None):
        """Joint-space inertia M(q) by the composite-rigid-body algorithm (symmetric)."""
        _, inert = self.resolve(values)
        loc = self._local(q)
        n = self.nv
        X = [_motion_matrix_inv(*loc[k]) for k in range(n)]
        Ic = [_inertia_matrix(*inert[k]) for k in range(n)]
        for k in reversed(range(n)):
            par = self.joints[k].parent
            if par > 0:
                Ic[par - 1] = Ic[par - 1] + ca.mtimes([X[k].T, Ic[k], X[k]])
        M = [[None] * n for _ in range(n)]
        for k in range(n):
            F = ca.mtimes(Ic[k], ca.DM(self.joints[k].S))
            M[k][k] = ca.dot(ca.DM(self.joints[k].S), F) + self.armature[k]
            i = k
            while self.joints[i].parent > 0:
                F = ca.mtimes(X[i].T, F)
                i = self.joints[i].parent - 1
                M[k][i] = M[i][k] = ca.dot(ca.DM(self.joints[i].S), F)
        return ca.vertcat(*[ca.horzcat(*[0 if e is None else e for e in row]) for row in M])

    def bias(self, q, v, values: Mapping[str, object] | None = None):
        """b(q, v) = C(q, v)v + G(q) (RNEA with zero acceleration)."""
        return self.rnea(q, v, ca.DM.zeros(self.nv), values)

    def generalized_gravity(self, q, values: Mapping[str, object] | None = None):
        """G(q) (RNEA with zero velocity and acceleration)."""
        z = ca.DM.zeros(self.nv)
        return self.rnea(q, z, z, values)

    def aba(self, q, v, tau, values: Mapping[str, object] | None = None):
        """Forward dynamics a = M(q)⁻¹(τ − b(q, v)) by the articulated-body algorithm."""
        g, inert = self.resolve(values)
        loc = self._local(q)
        n = self.nv
        X = [_motion_matrix_inv(*loc[k]) for k in range(n)]
        vel, cor, IA, pA = [None] * n, [None] * n, [None] * n, [None] * n
        for k, j in enumerate(self.joints):
            S = ca.DM(j.S)
            vp = ca.DM.zeros(6) if j.parent == 0 else vel[j.parent - 1]
            vj = S * v[k]
            vel[k] = ca.mtimes(X[k], vp) + vj
            cor[k] = _motion_cross(vel[k], vj)
            IA[k] = _inertia_matrix(*inert[k])
            pA[k] = _force_cross(vel[k], ca.mtimes(IA[k], vel[k]))
        U, D, u = [None] * n, [None] * n, [None] * n
        for k in reversed(range(n)):
            j = self.joints[k]
            S = ca.DM(j.S)
            U[k] = ca.mtimes(IA[k], S)
            D[k] = ca.dot(S, U[k]) + self.armature[k]
            u[k] = tau[k] - ca.dot(S, pA[k])
            if j.parent > 0:
                Ia = IA[k] - ca.mtimes(U[k], U[k].T) / D[k]
                pa = pA[k] + ca.mtimes(Ia, cor[k]) + U[k] * (u[k] / D[k])
                IA[j.parent - 1] = IA[j.parent - 1] + ca.mtimes([X[k].T, Ia, X[k]])
                pA[j.parent - 1] = pA[j.parent - 1] + ca.mtimes(X[k].T, pa)
        acc, qdd = [None] * n, [None] * n
        a0 = ca.vertcat(-g, ca.DM.zeros(3))
        for k, j in enumerate(self.joints):
            ap = a0 if j.parent == 0 else acc[j.parent - 1]
            a_ = ca.mtimes(X[k], ap) + cor[k]
            qdd[k] = (u[k] - ca.dot(U[k], a_)) / D[k]
            acc[k] = a_ + ca.DM(j.S) * qdd[k]
        return ca.vertcat(*qdd)

    # ------------------------------------------------------------- functions
    def functions(self, params: Sequence[str] = ()) -> DynamicsFunctions:
        """CasADi functions with the named parameters as one symbolic input ``p``.

        ``p`` is the concatenation of the parameters' values in the given order; the
        model's own values are ``DynamicsFunctions.p_nominal``.
        """
        params = tuple(params)
        sizes = [self.param_size(n) for n in params]
        if len(set(params)) != len(params):
            raise SpecError(f"params: duplicate names in {list(params)}")
        n = self.nv
        q, v, a, tau = (ca.SX.sym(s, n) for s in ("q", "v", "a", "tau"))
        p = ca.SX.sym("p", sum(sizes))
        vals, off = {}, 0
        for name, sz in zip(params, sizes):
            vals[name] = p[off] if (sz == 1) else p[off:off + sz]
            off += sz
        p_nom = np.concatenate([self.nominal_value(nm) for nm in params]) if params else np.zeros(0)
        return DynamicsFunctions(
            param_names=params,
            p_nominal=p_nom,
            rnea=ca.Function("rnea", [q, v, a, p], [self.rnea(q, v, a, vals)], ["q", "v", "a", "p"], ["tau"]),
            mass_matrix=ca.Function("mass_matrix", [q, p], [self.mass_matrix(q, vals)], ["q", "p"], ["M"]),
            bias=ca.Function("bias", [q, v, p], [self.bias(q, v, vals)], ["q", "v", "p"], ["b"]),
            gravity=ca.Function("gravity", [q, p], [self.generalized_gravity(q, vals)], ["q", "p"], ["g"]),
            forward=ca.Function("forward", [q, v, tau, p], [self.aba(q, v, tau, vals)], ["q", "v", "tau", "p"], ["a"]),
        )


def load_urdf(path) -> "RigidBodyDynamics":
    """Parse a URDF with ``pin.buildModelFromUrdf`` and wrap it."""
    import pinocchio as pin

    return RigidBodyDynamics(pin.buildModelFromUrdf(str(path)))
