"""True plants for the closed-loop harness, integrated numerically.

A :class:`Plant` is the *true* dynamics ẋ = f(x, u, w, θ, t) in plain numpy (robots:
``pin.aba``), written independently of the CasADi models the controllers use, so a
modelling error in one shows up as a closed-loop difference instead of cancelling.

:class:`TrueSystem` wraps a plant with what the controller's model does not know:
actuator saturation, an input delay, a 2nd-order input low-pass filter (thesis
eq. 5.47, §6.2), the disturbance w(t, x) and the true parameter θ(t). It integrates
one control period at a time with classical RK4 on sub-steps ≤ ``max_step`` (or, for a
plant with ``own_integrator``, that plant's :meth:`Plant.advance` on the same sub-steps),
splitting the period at every discontinuity (delayed command switches, jumps of a
piecewise-constant signal) so the fixed-step integrator keeps its 4th order.

A push is an impulse p (N·s, world frame) on a link's centre of mass at time t_p: the
joint velocities jump by Δq̇ = M(q)⁻¹ J(q)ᵀ p (impulse-momentum with the joint
constraints absorbing the rest; J is the linear Jacobian of the pushed point), the
positions do not move, and the integration restarts from the jumped state.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from clients.sim.signals import Signal
from offline.models.augment import lowpass_matrices
from offline.simulate import rk4_numeric, signal_time


class Plant(ABC):
    """True dynamics of one system (numpy)."""

    name: str
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    nw: int
    ntheta: int

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.control_names)

    @abstractmethod
    def f(self, x: np.ndarray, u: np.ndarray, w: np.ndarray, theta: np.ndarray, t: float) -> np.ndarray:
        """ẋ of the true plant."""

    @abstractmethod
    def h(self, x: np.ndarray) -> np.ndarray:
        """Performance output z (the ‖h(x)‖²_Q part of the cost)."""

    def impulse(self, x: np.ndarray, theta: np.ndarray, link: str, p: np.ndarray) -> np.ndarray:
        """State right after an impulse ``p`` (N·s, world x, y, z) on ``link``'s centre of mass."""
        raise ValueError(f"pushes: the {self.name} plant does not model pushes (robot plants do)")

    #: True: :class:`TrueSystem` steps the plant by :meth:`advance` (a plant with a stiff part
    #: its own integrator handles) instead of classical RK4 on :meth:`f`
    own_integrator: bool = False

    def advance(self, x: np.ndarray, u: np.ndarray, w: np.ndarray, theta: np.ndarray, t: float,
                h: float) -> np.ndarray:
        """The state h seconds after x under constant (u, w, θ), by the plant's own integrator."""
        raise NotImplementedError(f"{self.name}: the plant has no integrator of its own")


class Toy2dPlant(Plant):
    """The 2-D uncertain system of thesis §3.4/§4.4 (eq. 4.43–4.45), in numpy.

    ẋ₁ = x₂,  ẋ₂ = −(½ + θ)x₂⁵ − ½x₂³ − x₁ + x₂ w + (1 + θ)u,  h(x) = x₂.
    """

    name = "toy2d"
    state_names = ("x1", "x2")
    control_names = ("u",)
    nw = 1
    ntheta = 1

    def f(self, x, u, w, theta, t):
        x1, x2 = x[0], x[1]
        th = theta[0]
        return np.array([x2, -(0.5 + th) * x2**5 - 0.5 * x2**3 - x1 + x2 * w[0] + (1.0 + th) * u[0]])

    def h(self, x):
        return x[1:2]


@dataclass
class Actuator:
    """What happens between the controller's command and the plant input.

    Order: saturate → delay → low-pass filter (each optional).
    """

    u_lb: np.ndarray
    u_ub: np.ndarray
    delay_s: float = 0.0
    lowpass_hz: float | None = None
    lowpass_zeta: float = 1.0

    def __post_init__(self):
        if self.delay_s < 0:
            raise ValueError(f"delay_s: must be >= 0, got {self.delay_s}")
        self.u_lb = np.asarray(self.u_lb, float)
        self.u_ub = np.asarray(self.u_ub, float)
        if self.lowpass_hz is not None:
            self.A, self.B, self.C = lowpass_matrices(self.lowpass_hz, self.lowpass_zeta, fields=("lowpass_hz", "lowpass_zeta"))

    @property
    def n_filter(self) -> int:
        return 0 if self.lowpass_hz is None else 2 * len(self.u_lb)

    def saturate(self, u: np.ndarray) -> np.ndarray:
        return np.clip(u, self.u_lb, self.u_ub)


@dataclass
class StepResult:
    """Integrals over one control period (for the metrics)."""

    z_cost: float  # ½∫‖h(x)‖²_Q dt
    u_cost: float  # ½∫‖u‖²_R dt
    w_energy: float  # ∫‖w‖² dt


@dataclass
class TrueSystem:
    """Plant + actuator + disturbance + true θ, integrated with segment-wise RK4.

    The full integrated state is ``[plant states, filter states]``; the controller
    observes only the plant states (full-state feedback, as in the thesis).
    """

    plant: Plant
    actuator: Actuator
    disturbance: Signal
    theta: Signal
    Q: np.ndarray
    R: np.ndarray
    max_step: float = 1e-3
    pushes: list[tuple[float, str, np.ndarray]] = field(default_factory=list)  # (t_p, link, impulse)
    _history: list[tuple[float, np.ndarray]] = field(default_factory=list, repr=False)

    def __post_init__(self):
        if not self.max_step > 0:
            raise ValueError(f"max_step: must be > 0, got {self.max_step}")
        if self.disturbance.dim != self.plant.nw:
            raise ValueError(f"disturbance: expected {self.plant.nw} channels, got {self.disturbance.dim}")
        if self.theta.dim != self.plant.ntheta:
            raise ValueError(f"theta: expected {self.plant.ntheta} channels, got {self.theta.dim}")

    # -- state ------------------------------------------------------------------------
    def reset(self, x0) -> np.ndarray:
        x0 = np.asarray(x0, float)
        if x0.shape != (self.plant.nx,):
            raise ValueError(f"x0: expected {self.plant.nx} values ({', '.join(self.plant.state_names)}), got {x0.size}")
        self._history = []
        self.disturbance.reset()
        self.theta.reset()
        xf = np.zeros(self.actuator.n_filter)
        return np.concatenate([x0, xf])

    def observe(self, xfull: np.ndarray) -> np.ndarray:
        return xfull[: self.plant.nx].copy()

    # -- input path ---------------------------------------------------------------------
    def _delayed(self, tau: float) -> np.ndarray:
        """Command reaching the filter/plant at time τ (zero before the first command)."""
        target = tau - self.actuator.delay_s
        u = np.zeros(self.plant.nu)
        for tk, uk in reversed(self._history):
            if tk <= target + 1e-12:
                u = uk
                break
        return u

    def _rhs(self, t: float, y: np.ndarray, u_in: np.ndarray, u_cmd: np.ndarray,
             seg: tuple[float, float] | None = None) -> np.ndarray:
        nx, nf = self.plant.nx, self.actuator.n_filter
        # Signals are read strictly inside the current segment: at a segment's end a
        # piecewise-constant signal already holds its next value, which the RK4 stage
        # at the end point must not see (it would cost an O(h) error per jump).
        ts = t if seg is None else signal_time(t, seg[0], seg[1], 1e-7)
        x = y[:nx]
        if nf:
            xi = y[nx : nx + nf].reshape(self.plant.nu, 2)
            u_plant = xi @ self.actuator.C
            dxi = xi @ self.actuator.A.T + np.outer(u_in, self.actuator.B)
        else:
            u_plant = u_in
        w = self.disturbance.value(ts, x)
        th = self.theta.value(ts, x)
        dx = self.plant.f(x, u_plant, w, th, t)
        z = self.plant.h(x)
        quad = [0.5 * z @ self.Q @ z, 0.5 * u_cmd @ self.R @ u_cmd, float(w @ w)]
        parts = [dx] + ([dxi.ravel()] if nf else []) + [np.asarray(quad)]
        return np.concatenate(parts)

    def _advance(self, a: float, b: float, y: np.ndarray, u_in: np.ndarray, u_cmd: np.ndarray, n: int) -> np.ndarray:
        """n sub-steps of the plant's own integrator over [a, b]; the cost integrals by the
        left-point rule (no input filter: its states would need the plant's integrator too)."""
        if self.actuator.n_filter:
            raise ValueError(f"actuator.lowpass_hz: the {self.plant.name} plant integrates itself; it takes no input filter")
        nx, h = self.plant.nx, (b - a) / n
        x, quad = y[:nx].copy(), y[nx:].copy()
        for i in range(n):
            s = a + i * h
            ts = signal_time(s, a, b, 1e-7)
            w, th = self.disturbance.value(ts, x), self.theta.value(ts, x)
            z = self.plant.h(x)
            quad += h * np.array([0.5 * z @ self.Q @ z, 0.5 * u_cmd @ self.R @ u_cmd, float(w @ w)])
            x = self.plant.advance(x, u_in, w, th, s, h)
        return np.concatenate([x, quad])

    def step(self, t: float, xfull: np.ndarray, u_cmd: np.ndarray, dt: float) -> tuple[np.ndarray, StepResult]:
        """Hold the (already saturated) command ``u_cmd`` for ``dt`` seconds from ``t``."""
        u_cmd = np.asarray(u_cmd, float)
        self._history.append((t, u_cmd.copy()))
        # Drop history the delay can no longer reach (keep one entry before the window).
        horizon = t - self.actuator.delay_s - 1.0
        while len(self._history) > 2 and self._history[1][0] < horizon:
            self._history.pop(0)
        cuts = {t, t + dt}
        d = self.actuator.delay_s
        if d > 0:
            cuts.update(tk + d for tk, _ in self._history if t < tk + d < t + dt)
        cuts.update(self.disturbance.breakpoints(t, t + dt))
        cuts.update(self.theta.breakpoints(t, t + dt))
        kicks = sorted((k for k in self.pushes if t - 1e-12 <= k[0] < t + dt - 1e-12), key=lambda k: k[0])
        cuts.update(max(tp, t) for tp, _, _ in kicks)
        cuts = sorted(cuts)
        y = np.concatenate([xfull, np.zeros(3)])
        for a, b in zip(cuts[:-1], cuts[1:]):
            while kicks and max(kicks[0][0], t) <= a + 1e-12:  # a push acts at the start of its segment
                _, link, p = kicks.pop(0)
                x = y[: self.plant.nx]
                y[: self.plant.nx] = self.plant.impulse(x, self.theta.value(a, x), link, p)
            if b - a < 1e-13:
                continue
            u_in = self._delayed(0.5 * (a + b))
            n = max(1, math.ceil((b - a) / self.max_step - 1e-9))
            h = (b - a) / n
            if self.plant.own_integrator:
                y = self._advance(a, b, y, u_in, u_cmd, n)
            else:
                y = rk4_numeric(lambda s, yy: self._rhs(s, yy, u_in, u_cmd, (a, b)), a, y, h, n)
        n = xfull.size
        return y[:n], StepResult(float(y[n]), float(y[n + 1]), float(y[n + 2]))
