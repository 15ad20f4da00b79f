"""Disturbance w(t, x) and true-parameter θ(t) signals for the closed-loop harness.

Each signal is declared as a small pydantic spec (so a scenario round-trips through
JSON) and built into a callable. Disturbances may depend on the plant state: the
toy2d "optimal" disturbance w* = x₂² is the maximising player of the §3.4 game
(thesis eq. 3.19 with V = ½(x₁² + x₂²), g₁ = [0, x₂]ᵀ, γ = 1).

Signals that jump (bounded random, piecewise constant) report their jump times
through ``breakpoints`` so the integrator never steps across a discontinuity.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Signal:
    """A built signal: ``value(t, x) -> array`` plus jump times in an interval."""

    dim: int

    def value(self, t: float, x: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def breakpoints(self, t0: float, t1: float) -> list[float]:
        return []

    def reset(self) -> None:
        """Forget any state between runs (random streams restart from their seed)."""


class _Const(Signal):
    def __init__(self, values):
        self.c = np.asarray(values, dtype=float)
        self.dim = self.c.size

    def value(self, t, x):
        return self.c


class _Sine(Signal):
    def __init__(self, amplitude, omega, phase, offset):
        self.a = np.asarray(amplitude, float)
        self.om = np.asarray(omega, float)
        self.ph = np.asarray(phase, float)
        self.off = np.asarray(offset, float)
        self.dim = self.a.size

    def value(self, t, x):
        return self.off + self.a * np.sin(self.om * t + self.ph)


class _Random(Signal):
    """Piecewise-constant uniform noise in [−bound, bound], redrawn every ``hold`` s."""

    def __init__(self, bound, hold, seed):
        self.bound = np.asarray(bound, float)
        self.hold = float(hold)
        self.seed = seed
        self.dim = self.bound.size
        self.reset()

    def reset(self):
        self._values: list[np.ndarray] = []
        self._rng = np.random.default_rng(self.seed)

    def value(self, t, x):
        k = int(np.floor(t / self.hold + 1e-12))
        while len(self._values) <= k:
            self._values.append(self._rng.uniform(-self.bound, self.bound))
        return self._values[k]

    def breakpoints(self, t0, t1):
        k0 = int(np.floor(t0 / self.hold + 1e-9)) + 1
        k1 = int(np.ceil(t1 / self.hold - 1e-9))
        return [k * self.hold for k in range(k0, k1) if t0 < k * self.hold < t1]


class _StateFeedback(Signal):
    """w = Σ coef · x_index^power (toy2d optimal: 1 · x₂²)."""

    def __init__(self, index, power, coef):
        self.index, self.power, self.coef = index, power, coef
        self.dim = 1

    def value(self, t, x):
        return np.array([self.coef * x[self.index] ** self.power])


class _Table(Signal):
    """Node values of an open-loop trajectory, evaluated with its LGL interpolant."""

    def __init__(self, t_nodes, values, after, clip=None):
        self.t = np.asarray(t_nodes, float)
        self.v = np.asarray(values, float)
        if self.v.ndim == 1:
            self.v = self.v[:, None]
        self.dim = self.v.shape[1]
        self.after = after
        self.T = float(self.t[-1] - self.t[0])
        # The polynomial through bang-bang node values overshoots between nodes; a
        # disturbance taken from a bounded solve must stay inside the same bounds.
        self.clip = None if clip is None else (np.asarray(clip[0], float), np.asarray(clip[1], float))

    def value(self, t, x):
        from library_db.trajectory import interpolate

        if t > self.T:
            if self.after == "zero":
                return np.zeros(self.dim)
            if self.after == "hold":
                return self.v[-1]
            t = t % self.T
        v = interpolate(self.t, self.v, [t])[0]
        return v if self.clip is None else np.clip(v, *self.clip)

    def breakpoints(self, t0, t1):
        if self.after == "repeat":
            k0, k1 = int(np.floor(t0 / self.T)) + 1, int(np.ceil(t1 / self.T))
            return [k * self.T for k in range(k0, k1) if t0 < k * self.T < t1]
        return [self.T] if t0 < self.T < t1 else []


# -- specs ---------------------------------------------------------------------------
class NoSignal(_Spec):
    """w ≡ 0 (or θ ≡ its nominal value when used for θ)."""

    kind: Literal["none"] = "none"

    def build(self, dim: int, **_) -> Signal:
        return _Const(np.zeros(dim))


class ConstantSignal(_Spec):
    kind: Literal["constant"] = "constant"
    value: list[float] = Field(description="Constant value per channel.")

    def build(self, dim: int, **_) -> Signal:
        return _Const(_per_channel(self.value, dim, "value"))


class SinusoidSignal(_Spec):
    """offset + amplitude · sin(omega·t + phase), per channel (scalars broadcast)."""

    kind: Literal["sinusoid"] = "sinusoid"
    amplitude: list[float] = Field(description="Amplitude per channel.")
    omega: list[float] = Field([1.0], description="Angular frequency in rad/s per channel.")
    phase: list[float] = Field([0.0], description="Phase in rad per channel.")
    offset: list[float] = Field([0.0], description="Offset per channel.")

    def build(self, dim: int, **_) -> Signal:
        return _Sine(*(_per_channel(getattr(self, k), dim, k) for k in ("amplitude", "omega", "phase", "offset")))


class RandomSignal(_Spec):
    """Bounded random: uniform in [−bound, bound], held constant for ``hold_s`` seconds."""

    kind: Literal["random"] = "random"
    bound: list[float] = Field(description="Bound per channel.")
    hold_s: float = Field(0.1, gt=0, description="Hold time of each random value in seconds.")
    seed: int = Field(0, description="Seed of the random stream (runs are reproducible).")

    def build(self, dim: int, **_) -> Signal:
        return _Random(_per_channel(self.bound, dim, "bound"), self.hold_s, self.seed)


class StateFeedbackSignal(_Spec):
    """w = coef · x[index]^power; toy2d's optimal disturbance is index=1, power=2, coef=1."""

    kind: Literal["state_feedback"] = "state_feedback"
    index: int = Field(1, ge=0, description="Plant state index.")
    power: float = Field(2.0, description="Exponent.")
    coef: float = Field(1.0, description="Gain.")

    def build(self, dim: int, **_) -> Signal:
        if dim != 1:
            raise ValueError(f"disturbance.kind: 'state_feedback' needs a 1-channel disturbance, plant has {dim}")
        return _StateFeedback(self.index, self.power, self.coef)


class WorstCaseSignal(_Spec):
    """The open-loop worst-case w (or θ) of a robust solution from the scenario's x0.

    Solved once when the scenario is set up (offline solver ``solver``), played
    open-loop from t = 0, clipped to the problem's bounds; after the horizon it is
    ``after`` (zero, hold, repeat). The solve can be stored and reused
    (:func:`clients.sim.runner.worst_case_solution`), keyed by problem, solver and x0.
    """

    kind: Literal["worst_case"] = "worst_case"
    solver: Literal["mcp", "exchange"] = Field("exchange", description="Offline robust solver that provides w.")
    after: Literal["zero", "hold", "repeat"] = Field("repeat", description="What the signal does after the horizon.")
    solver_options: dict[str, float | int | bool | str] = Field(
        default_factory=dict, description="Options of that solve (part of the cache key of the stored solve).")

    def build(self, dim: int, *, solution=None, field: str = "w", bounds=None, **_) -> Signal:
        if solution is None:
            raise ValueError("disturbance.kind: 'worst_case' needs a robust solution (none was provided)")
        return _Table(solution.t, getattr(solution, field), self.after, clip=bounds)


class TableSignal(_Spec):
    """Explicit node values on LGL node times (as stored in a library or a Solution)."""

    kind: Literal["table"] = "table"
    t: list[float]
    values: list[list[float]]
    after: Literal["zero", "hold", "repeat"] = "zero"

    def build(self, dim: int, **_) -> Signal:
        s = _Table(self.t, self.values, self.after)
        if s.dim != dim:
            raise ValueError(f"values: expected {dim} channels, got {s.dim}")
        return s


SignalSpec = Annotated[
    Union[NoSignal, ConstantSignal, SinusoidSignal, RandomSignal, StateFeedbackSignal, WorstCaseSignal, TableSignal],
    Field(discriminator="kind"),
]


def _per_channel(values: list[float], dim: int, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.size == 1:
        return np.full(dim, float(arr[0]))
    if arr.size != dim:
        raise ValueError(f"{name}: expected 1 or {dim} values, got {arr.size}")
    return arr
