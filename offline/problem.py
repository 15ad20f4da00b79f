"""Robust problem description: models, cost, bounds (thesis §1.3, §4.3, §5.4).

Two layers, kept apart on purpose:

* :class:`ProblemSpec` — every number of a problem in one pydantic model. It
  round-trips through canonical JSON, the problem part of a library's identity
  (:mod:`library_db.identity`).
* :class:`Model` / :class:`RobustProblem` — the built, immutable objects with CasADi
  functions that solvers consume. ``build_problem(spec)`` turns the first into the
  second through the system registry (:mod:`offline.systems`).

The cost of one model α, with shared u, w and θ, is

    J_α = ½ ∫₀ᵀ ( ‖h_α(x)‖²_Q + ‖u‖²_R − γ² ‖w‖² ) dt + ½ x_α(T)ᵀ P_α x_α(T),

and several models combine by ``max`` (worst model) or ``sum`` (concatenated
states, thesis eq. 5.36).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from library_db import identity
from offline.collocation import LGL


class SpecError(ValueError):
    """A problem or solver setting is invalid; the message names the field."""


def _finite_list(name: str, values: list[float]) -> list[float]:
    for v in values:
        if isinstance(v, float) and math.isnan(v):
            raise SpecError(f"{name}: NaN is not allowed")
    return values


class FeedbackSpec(BaseModel):
    """The fixed gain of a feedback min–max problem (:func:`offline.models.feedback.with_feedback`):
    played control u = v + K(x − x̄). ``K`` None: the LQR gain of the plant's
    linearisation with R · ``r_scale``, computed at build and pinned into the built
    problem's spec, so a library's config states the gain it was solved with."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gain: Literal["lqr"] = Field("lqr", description="How K is made: 'lqr' (the LQR gain at the equilibrium).")
    r_scale: float = Field(1.0, gt=0, description="R multiplier of the LQR gain (larger: a softer gain).")
    K: list[list[float]] | None = Field(None, description="The gain (controls × plant states); None: computed at build.")

    @field_validator("K")
    @classmethod
    def _finite_gain(cls, v):
        if v is not None and not all(math.isfinite(k) for row in v for k in row):
            raise SpecError("feedback.K: values must be finite")
        return v


class ProblemSpec(BaseModel):
    """All numbers of one robust problem; defaults are filled in by the system factory."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    system: str = Field(description="Registered system name, e.g. 'toy2d'.")
    variant: str = Field("single", description="System-specific model set, e.g. 'single', 'mm_theta', 'mm_filter'.")
    horizon: float = Field(gt=0, description="Horizon T in seconds.")
    nodes: int = Field(30, ge=3, le=200, description="LGL nodes per mesh interval.")
    intervals: int = Field(1, ge=1, le=50, description="Number of mesh intervals.")
    gamma: float = Field(gt=0, description="H∞ attenuation level γ.")
    Q: list[float] = Field(description="Diagonal of the output weight Q (one per output of h).")
    R: list[float] = Field(description="Diagonal of the control weight R (one per control).")
    P_scale: float = Field(1.0, ge=0, description="Terminal weight P = P_scale · (system's P).")
    u_lb: list[float] = Field(description="Lower control bounds (−inf allowed).")
    u_ub: list[float] = Field(description="Upper control bounds (inf allowed).")
    w_lb: list[float] = Field(description="Lower disturbance bounds.")
    w_ub: list[float] = Field(description="Upper disturbance bounds.")
    theta_lb: list[float] = Field(description="Lower parameter bounds.")
    theta_ub: list[float] = Field(description="Upper parameter bounds.")
    theta_nominal: list[float] = Field(description="Nominal parameter value (used by the nominal solver).")
    theta_pieces: int = Field(
        0, ge=0, le=5000,
        description="How fast θ may vary in the game: piecewise constant on this many equal pieces of the horizon "
        "(certificate, exchange; must divide the certificate's 150 intervals). 0: as fast as w, one value per "
        "piece of the certificate's fine grid.",
    )
    aggregate: Literal["max", "sum"] = Field("max", description="How costs of several models combine.")
    options: dict[str, float] = Field(default_factory=dict, description="System-specific numbers (filter cutoff, …).")
    feedback: FeedbackSpec | None = Field(
        None, description="A feedback min–max problem on (x, x̄) with played control v + K(x − x̄) "
        "(offline.models.feedback); None: the open-loop problem.")

    @field_validator("Q", "R", "u_lb", "u_ub", "w_lb", "w_ub", "theta_lb", "theta_ub", "theta_nominal")
    @classmethod
    def _no_nan(cls, v: list[float], info) -> list[float]:
        return _finite_list(info.field_name, v)

    @model_validator(mode="after")
    def _check_bounds(self) -> "ProblemSpec":
        for lo, hi, name in (("u_lb", "u_ub", "u"), ("w_lb", "w_ub", "w"), ("theta_lb", "theta_ub", "theta")):
            a, b = getattr(self, lo), getattr(self, hi)
            if len(a) != len(b):
                raise SpecError(f"{lo}/{hi}: lengths differ ({len(a)} vs {len(b)})")
            for i, (x, y) in enumerate(zip(a, b)):
                if x > y:
                    raise SpecError(f"{lo}[{i}] = {x} is above {hi}[{i}] = {y}")
        if len(self.theta_nominal) != len(self.theta_lb):
            raise SpecError(f"theta_nominal: expected {len(self.theta_lb)} values, got {len(self.theta_nominal)}")
        for i, (v, lo, hi) in enumerate(zip(self.theta_nominal, self.theta_lb, self.theta_ub)):
            if not lo <= v <= hi:
                raise SpecError(f"theta_nominal[{i}] = {v} is outside [theta_lb, theta_ub] = [{lo}, {hi}]")
        if len(self.R) != len(self.u_lb):
            raise SpecError(f"R: expected {len(self.u_lb)} values (one per control), got {len(self.R)}")
        if any(q < 0 for q in self.Q) or any(r <= 0 for r in self.R):
            raise SpecError("Q must be ≥ 0 and R > 0 element-wise")
        return self

    def model_dump(self, **kwargs) -> dict:
        # an open-loop problem dumps without the key: its identity (library hashes, worst-case keys) predates it
        out = super().model_dump(**kwargs)
        if out.get("feedback", 0) is None:
            out.pop("feedback")
        return out

    def canonical_json(self) -> str:
        """Every field, defaults included, as canonical JSON (:func:`library_db.identity.canonical_json`);
        ``feedback`` only when set.

        This dict is the ``problem`` part of a library's config
        (:func:`library_db.identity.library_config`), so both spell a problem alike.
        """
        return identity.canonical_json(self.model_dump(mode="json"))

    def config_hash(self) -> str:
        """SHA-256 of :meth:`canonical_json`."""
        return identity.config_hash(self.model_dump(mode="json"))

    @classmethod
    def from_json(cls, text: str) -> "ProblemSpec":
        return cls.model_validate_json(text)

    @property
    def transcription(self) -> LGL:
        return LGL(nodes=self.nodes, intervals=self.intervals)


@dataclass(frozen=True)
class Model:
    """One dynamic system of a (multi-model) robust problem.

    ``f(x, u, w, theta, t) -> xdot`` and ``h(x) -> z`` are CasADi functions. A model
    may ignore the shared θ (``uses_theta=False``) when its parameter is a fixed
    signal of time, as for the "true plant" models of thesis §5.5.
    ``lift`` maps the nominal initial state to this model's initial state
    (x0_α = lift @ x0): added filter or delay states start at zero.
    The terminal cost is ½ (x − x_ref)ᵀ P (x − x_ref); ``x_ref`` None means 0.
    """

    name: str
    f: ca.Function
    h: ca.Function
    state_names: tuple[str, ...]
    x_lb: np.ndarray
    x_ub: np.ndarray
    P: np.ndarray
    lift: np.ndarray
    uses_theta: bool = True
    x_ref: np.ndarray | None = field(default=None, compare=False)

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nh(self) -> int:
        return int(self.h.size1_out(0))


@dataclass(frozen=True)
class RobustProblem:
    """A built problem: models plus shared cost, bounds and transcription."""

    spec: ProblemSpec
    models: tuple[Model, ...]
    control_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    theta_names: tuple[str, ...]
    domain_low: np.ndarray
    domain_high: np.ndarray
    extras: dict = field(default_factory=dict, compare=False)
    #: the control the stage cost weighs u against, ‖u − u_ref‖²_R; None means 0
    u_ref: np.ndarray | None = field(default=None, compare=False)

    @property
    def nominal(self) -> Model:
        return self.models[0]

    @property
    def horizon(self) -> float:
        return self.spec.horizon

    @property
    def transcription(self) -> LGL:
        return self.spec.transcription

    @property
    def nu(self) -> int:
        return len(self.control_names)

    @property
    def nw(self) -> int:
        return len(self.disturbance_names)

    @property
    def ntheta(self) -> int:
        return len(self.theta_names)

    @property
    def Q(self) -> np.ndarray:
        return np.diag(self.spec.Q)

    @property
    def R(self) -> np.ndarray:
        return np.diag(self.spec.R)

    @property
    def gamma(self) -> float:
        return self.spec.gamma

    def bounds(self, which: Literal["u", "w", "theta"]) -> tuple[np.ndarray, np.ndarray]:
        s = self.spec
        lo, hi = {"u": (s.u_lb, s.u_ub), "w": (s.w_lb, s.w_ub), "theta": (s.theta_lb, s.theta_ub)}[which]
        return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)

    @property
    def theta_nominal(self) -> np.ndarray:
        return np.asarray(self.spec.theta_nominal, dtype=float)

    def stage_cost(self, model: Model, x, u, w):
        """½(‖h(x)‖²_Q + ‖u − u_ref‖²_R − γ²‖w‖²), CasADi or numeric."""
        z = model.h(x)
        du = u if self.u_ref is None else u - ca.DM(self.u_ref)
        return 0.5 * (ca.dot(z, ca.mtimes(self.Q, z)) + ca.dot(du, ca.mtimes(self.R, du)) - self.gamma**2 * ca.dot(w, w))

    def terminal_cost(self, model: Model, x):
        d = x if model.x_ref is None else x - ca.DM(model.x_ref)
        return 0.5 * ca.dot(d, ca.mtimes(self.spec.P_scale * model.P, d))

    def check_x0(self, x0) -> np.ndarray:
        """Validate an initial state of the nominal model; raise naming the field."""
        arr = np.asarray(x0, dtype=float).ravel() if not isinstance(x0, str) else None
        if arr is None:
            raise SpecError("x0: expected a list of numbers, got a string")
        n = self.nominal.nx
        if arr.size != n:
            raise SpecError(f"x0: expected {n} values ({', '.join(self.nominal.state_names)}), got {arr.size}")
        if not np.all(np.isfinite(arr)):
            raise SpecError(f"x0: values must be finite, got {arr.tolist()}")
        return arr

    def combine(self, costs):
        """Aggregate per-model costs by the spec's rule (numeric)."""
        costs = list(costs)
        return max(costs) if self.spec.aggregate == "max" else sum(costs)
