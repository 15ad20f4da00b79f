"""Robot models from symbolic rigid-body dynamics (thesis §1.3.2, §6.2, §6.3).

:func:`robot_model` builds ẋ = (q̇, q̈) with q̈ from the articulated-body algorithm of a
Pinocchio model (:mod:`offline.dynamics`); controls and disturbances enter as joint
torques, θ as offsets on named inertial parameters, gravity or a mass-matrix scale
(:class:`ParamOffset`). Every model built here is a :class:`RobotModel`, which also
carries ``numeric(x, u, w, theta, t)``: the same right-hand side from ``pinocchio.aba``
instead of CasADi, so a solution re-simulates independently of the expressions the
optimiser used (:func:`offline.simulate.resimulate_pin`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from offline.dynamics import RigidBodyDynamics
from offline.problem import Model, SpecError


@dataclass(frozen=True)
class ParamOffset:
    """One component of θ and where it enters the dynamics.

    ``param`` is a parameter name of :mod:`offline.dynamics` (``gravity``, ``mass:<body>``,
    ``com:<body>``, ``inertia:<body>``), whose component ``index`` becomes
    ``nominal + scale·θ``; or ``mass_matrix``, meaning M(q) → (1 + scale·θ)·M(q)
    (a uniform mass-matrix variation as in thesis §6.3, after Peters).
    """

    param: str
    index: int = 0
    scale: float = 1.0


@dataclass(frozen=True)
class RobotDescription:
    """Everything needed to (re)build a robot model; kept on the model for augmentations.

    Coordinates: the model's generalised coordinates q map to the URDF's joint positions
    by ``q_joint = coords @ q`` (velocities likewise); controls and disturbances are
    joint torques in the model's input order, ``tau_joint = input_map @ (u + w)``.
    ``output(x, q_joint, v_joint)`` builds h(x) (CasADi). With ``clock`` the state ends
    with a time variable τ, τ̇ = 1, for time-varying references.
    """

    dynamics: RigidBodyDynamics
    name: str
    state_names: tuple[str, ...]
    coords: np.ndarray
    input_map: np.ndarray
    output: Callable
    x_lb: np.ndarray
    x_ub: np.ndarray
    P: np.ndarray
    theta: tuple[ParamOffset, ...] = ()
    ntheta: int = 0
    clock: bool = False


@dataclass(frozen=True)
class RobotModel(Model):
    """A :class:`Model` with a Pinocchio-based numeric right-hand side (``numeric``)."""

    numeric: Callable | None = field(default=None, compare=False)
    robot: RobotDescription | None = field(default=None, compare=False)


def _check_offsets(dyn: RigidBodyDynamics, offsets: Sequence[ParamOffset], ntheta: int) -> None:
    if len(offsets) > ntheta:
        raise SpecError(f"theta: {len(offsets)} offsets need at least {len(offsets)} parameters, got ntheta={ntheta}")
    for k, o in enumerate(offsets):
        if o.param == "mass_matrix":
            continue
        size = dyn.param_size(o.param)
        if not 0 <= o.index < size:
            raise SpecError(f"theta[{k}].index: {o.index} is out of range for {o.param!r} (size {size})")


def substitutions(dyn: RigidBodyDynamics, offsets: Sequence[ParamOffset], th):
    """Parameter values with θ offsets (CasADi or numpy θ), and the mass-matrix factor."""
    vals: dict[str, object] = {}
    factor = 1.0
    for k, o in enumerate(offsets):
        if o.param == "mass_matrix":
            factor = factor + o.scale * th[k]
            continue
        if o.param not in vals:
            nom = dyn.nominal_value(o.param)
            vals[o.param] = [float(v) for v in nom]
        vals[o.param][o.index] = vals[o.param][o.index] + o.scale * th[k]
    out = {}
    for name, comps in vals.items():
        out[name] = comps[0] if len(comps) == 1 else ca.vertcat(*comps)
    return out, factor


def robot_model(desc: RobotDescription) -> RobotModel:
    """Build the CasADi model and its Pinocchio twin from a :class:`RobotDescription`."""
    dyn = desc.dynamics
    n = dyn.nv
    T = np.asarray(desc.coords, dtype=float)
    E = np.asarray(desc.input_map, dtype=float)
    if T.shape != (n, n):
        raise SpecError(f"coords: expected a {n}×{n} matrix, got shape {T.shape}")
    if E.shape[0] != n:
        raise SpecError(f"input_map: expected {n} rows (one per joint), got shape {E.shape}")
    _check_offsets(dyn, desc.theta, desc.ntheta)
    Tinv = np.linalg.inv(T)
    nu = E.shape[1]
    nx = 2 * n + (1 if desc.clock else 0)
    if len(desc.state_names) != nx:
        raise SpecError(f"state_names: expected {nx} names, got {len(desc.state_names)}")

    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    w = ca.SX.sym("w", nu)
    th = ca.SX.sym("theta", desc.ntheta)
    t = ca.SX.sym("t")
    q, qd = x[:n], x[n:2 * n]
    qj, vj = ca.mtimes(ca.DM(T), q), ca.mtimes(ca.DM(T), qd)
    vals, factor = substitutions(dyn, desc.theta, th)
    aj = dyn.aba(qj, vj, ca.mtimes(ca.DM(E), u + w), vals) / factor
    parts = [qd, ca.mtimes(ca.DM(Tinv), aj)]
    if desc.clock:
        parts.append(ca.DM.ones(1))
    f = ca.Function("f", [x, u, w, th, t], [ca.vertcat(*parts)], ["x", "u", "w", "theta", "t"], ["xdot"])
    xh = ca.SX.sym("x", nx)
    qh = ca.mtimes(ca.DM(T), xh[:n])
    vh = ca.mtimes(ca.DM(T), xh[n:2 * n])
    h = ca.Function("h", [xh], [desc.output(xh, qh, vh)], ["x"], ["z"])

    numeric = PinRHS(desc)
    return RobotModel(
        name=desc.name, f=f, h=h, state_names=tuple(desc.state_names),
        x_lb=np.asarray(desc.x_lb, float), x_ub=np.asarray(desc.x_ub, float), P=np.asarray(desc.P, float),
        lift=np.eye(nx), uses_theta=desc.ntheta > 0 and len(desc.theta) > 0, numeric=numeric, robot=desc,
    )


class PinRHS:
    """ẋ from ``pinocchio.aba`` on a model copy whose inertias/gravity carry the θ offsets."""

    def __init__(self, desc: RobotDescription) -> None:
        import pinocchio as pin

        self.pin = pin
        self.desc = desc
        self.T = np.asarray(desc.coords, float)
        self.Tinv = np.linalg.inv(self.T)
        self.E = np.asarray(desc.input_map, float)
        self._cache: dict[tuple, tuple] = {}

    def model_for(self, theta: np.ndarray):
        """(Pinocchio model, its data, mass-matrix factor) with the offsets of ``theta`` applied."""
        key = tuple(np.round(np.asarray(theta, float).ravel(), 15))
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        pin, dyn = self.pin, self.desc.dynamics
        vals, factor = substitutions(dyn, self.desc.theta, np.asarray(theta, float).ravel())
        model = pin.Model(dyn.model)
        for name, value in vals.items():
            value = np.asarray(ca.DM(value), float).ravel() if not np.isscalar(value) else np.array([value])
            kind = name.split(":", 1)[0]
            if kind == "gravity":
                model.gravity = pin.Motion(np.concatenate([value, np.zeros(3)]))
                continue
            jid = dyn.body_index(name.split(":", 1)[1]) + 1
            Y = model.inertias[jid]
            m, c, I = float(Y.mass), np.array(Y.lever), np.array(Y.inertia)
            if kind == "mass":
                m = float(value[0])
            elif kind == "com":
                c = value
            else:
                v = value
                I = np.array([[v[0], v[1], v[3]], [v[1], v[2], v[4]], [v[3], v[4], v[5]]])
            model.inertias[jid] = pin.Inertia(m, c, I)
        hit = (model, model.createData(), float(factor))
        if len(self._cache) < 4096:
            self._cache[key] = hit
        return hit

    def __call__(self, x, u, w, theta, t=0.0) -> np.ndarray:
        x = np.asarray(x, float).ravel()
        n = self.desc.dynamics.nv
        model, data, factor = self.model_for(np.asarray(theta, float).ravel()[: self.desc.ntheta])
        qj, vj = self.T @ x[:n], self.T @ x[n:2 * n]
        tau = self.E @ (np.asarray(u, float).ravel() + np.asarray(w, float).ravel())
        a = self.pin.aba(model, data, qj, vj, tau) / factor
        out = [x[n:2 * n], self.Tinv @ a]
        if self.desc.clock:
            out.append(np.ones(1))
        return np.concatenate(out)


def as_robot(model: Model, what: str) -> RobotModel:
    """``model`` if it carries a Pinocchio twin; else a :class:`SpecError` naming ``what``."""
    if not isinstance(model, RobotModel) or model.numeric is None:
        raise SpecError(f"model: {what} needs a robot model from offline.models.robot.robot_model, got {type(model).__name__}")
    return model


def input_gravity(desc: RobotDescription, x, th):
    """G(q) in the model's input coordinates (least squares through ``input_map``), CasADi."""
    dyn = desc.dynamics
    n = dyn.nv
    qj = ca.mtimes(ca.DM(np.asarray(desc.coords, float)), x[:n])
    vals, _ = substitutions(dyn, desc.theta, th)
    return ca.mtimes(ca.DM(np.linalg.pinv(np.asarray(desc.input_map, float))), dyn.generalized_gravity(qj, vals))


class PinGravity:
    """The same input-coordinate gravity torque from ``pinocchio.computeGeneralizedGravity``."""

    def __init__(self, desc: RobotDescription) -> None:
        self.rhs = PinRHS(desc)
        self.Einv = np.linalg.pinv(np.asarray(desc.input_map, float))

    def __call__(self, x, theta) -> np.ndarray:
        r = self.rhs
        n = r.desc.dynamics.nv
        model, data, _ = r.model_for(np.asarray(theta, float).ravel()[: r.desc.ntheta])
        return self.Einv @ r.pin.computeGeneralizedGravity(model, data, r.T @ np.asarray(x, float).ravel()[:n])
