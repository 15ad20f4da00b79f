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


def Biped3Plant(**options) -> PinPlant:  # noqa: N802 - factory named like the class it returns
    return PinPlant("biped3", **options)


def Kr5Plant(**options) -> PinPlant:  # noqa: N802
    return PinPlant("kr5", **options)
