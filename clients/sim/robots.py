"""True robot plants: Pinocchio's articulated-body algorithm (``pin.aba``).

The robot systems (:mod:`offline.systems.biped3`, :mod:`offline.systems.kr5`) carry,
next to their CasADi dynamics, a ``numeric(x, u, w, θ, t)`` right-hand side computed by
``pin.aba`` in C++. The harness integrates that one, so
the plant is not the expression the controllers optimise over. Gravity or mass
mismatch enters through the true θ(t) signal (θ is the system's parameter offset,
e.g. biped3's torso-mass offset in kg).
"""

from __future__ import annotations

import numpy as np

from clients.sim.plants import Plant


def robot_problem(system: str, variant: str = "single", **overrides):
    """The system's RobustProblem."""
    from offline.systems import get_system

    return get_system(system).problem(variant, **overrides)


class PinPlant(Plant):
    """The nominal model of a robot system, integrated through its Pinocchio RHS."""

    def __init__(self, system: str, variant: str = "single", **problem):
        pr = robot_problem(system, variant, **problem)
        m = pr.nominal
        if getattr(m, "numeric", None) is None:
            raise ValueError(f"system: {system!r} has no Pinocchio right-hand side to simulate")
        self.name = system
        self.state_names = tuple(m.state_names)
        self.control_names = tuple(pr.control_names)
        self.nw = pr.nw
        self.ntheta = pr.ntheta
        self._f = m.numeric
        self._h = m.h
        self.extras = pr.extras

    def f(self, x, u, w, theta, t):
        return np.asarray(self._f(x, u, w, theta, t), float).ravel()

    def h(self, x):
        return np.asarray(self._h(x), float).ravel()

    def impulse(self, x, theta, link, p):
        """x with q̇ += M(q)⁻¹ J(q)ᵀ p: J the world-frame linear Jacobian of ``link``'s centre of
        mass, M the (θ-dependent) mass matrix, both in the model's coordinates q (q_joint = T q)."""
        import pinocchio as pin

        rhs = self._f
        dyn = rhs.desc.dynamics
        if link not in dyn.body_names:
            raise ValueError(f"pushes.link: {self.name} has no link {link!r}; known: {', '.join(dyn.body_names)}")
        model, data, factor = rhs.model_for(np.asarray(theta, float).ravel()[: rhs.desc.ntheta])
        n = dyn.nv
        x = np.asarray(x, float).copy()
        qj = rhs.T @ x[:n]
        jid = dyn.body_index(link) + 1
        pin.computeJointJacobians(model, data, qj)
        J6 = pin.getJointJacobian(model, data, jid, pin.ReferenceFrame.LOCAL)
        r = np.asarray(model.inertias[jid].lever, float)
        skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        J = data.oMi[jid].rotation @ (J6[:3] - skew @ J6[3:])  # v_com = v + ω × r, in world axes
        M = pin.crba(model, data, qj)
        M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle
        dv = np.linalg.solve(factor * M, J.T @ np.asarray(p, float).reshape(3))
        x[n : 2 * n] += rhs.Tinv @ dv
        return x


def Biped3Plant(**options) -> PinPlant:  # noqa: N802 - factory named like the class it returns
    return PinPlant("biped3", **options)


def Kr5Plant(**options) -> PinPlant:  # noqa: N802
    return PinPlant("kr5", **options)
