"""Closed-loop scenarios as validated data (pydantic; they round-trip through JSON).

A scenario fixes everything about a run except the controller: the true plant and its
initial state, disturbance, true parameter signal, unmodelled actuator dynamics, timing
(duration, control period, replan period), the success test and the settings of the
controllers' own problems. Its key is ``name@vN``; changing a scenario's numbers means
adding a version, so stored results stay comparable. The scenarios themselves are data
files read by :mod:`clients.sim.catalog`; :class:`ScenarioFile` is the format of one file.
"""

from __future__ import annotations

import json
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_serializer, model_validator

from clients.sim.signals import NoSignal, SignalSpec

ControllerName = Literal[
    "lqr", "nominal-rhc", "robust-rhc", "robust-rhc-cold", "mm-theta-rhc", "mm-filter-rhc",
    "mm-filter-nominal-rhc", "library-rhc", "library-rhc-step", "library-rhc-lqr", "library-rhc-solve",
    "library-rhc-track", "warm-rhc", "feedback-rhc", "feedback-nominal-rhc", "feedback-mm-filter-rhc",
    "value-function", "osc",
    "atlas-pd", "atlas-lqr", "atlas-lqr-sole", "atlas-nominal-rhc", "atlas-nominal-rhc-sole",
    "atlas-library-rhc", "atlas-library-rhc-sole",
]
CONTROLLERS: tuple[str, ...] = ControllerName.__args__  # type: ignore[attr-defined]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ActuatorSpec(_Spec):
    """Unmodelled input dynamics between the controller and the plant."""

    saturate: bool = Field(True, description="Clip commands to the problem's control bounds (actuator limit).")
    delay_s: float = Field(0.0, ge=0, description="Pure input delay in seconds.")
    lowpass_hz: float | None = Field(None, gt=0, description="Cutoff of a 2nd-order input low-pass filter; None = no filter.")
    lowpass_zeta: float = Field(1.0, gt=0, description="Damping ratio of the input filter.")


class PushSpec(_Spec):
    """An impulse on a link's centre of mass: the joint velocities jump by M(q)⁻¹ J(q)ᵀ p
    at time ``t`` (:class:`clients.sim.plants.TrueSystem`)."""

    t: float = Field(ge=0, description="Time of the push [s].")
    impulse: list[float] = Field(min_length=3, max_length=3, description="Impulse p in world axes (x, y, z) [N·s].")
    link: str = Field("torso", description="The pushed link (its centre of mass).")


class SuccessSpec(_Spec):
    """A run succeeds if every state stays within ±state_limit and (if final_tol is set)
    ends within final_tol of 0."""

    state_limit: list[float] = Field(description="Bound on |x_i| over the whole run (one value broadcasts).")
    final_tol: float | None = Field(
        description="Bound on max_i |x_i(T)| at the end of the run; None = no end test (for scenarios whose "
        "disturbance still acts at T, where the end state measures the disturbance, not the controller).")

    @model_validator(mode="after")
    def _positive(self) -> "SuccessSpec":
        if self.final_tol is not None and not self.final_tol > 0:
            raise ValueError(f"final_tol: must be > 0 or None, got {self.final_tol}")
        return self


#: A solver option's value: a number, flag or name, or a dict: IPOPT options (``ipopt``,
#: ``certify_ipopt``) or a θ class (``theta_class``, whose ``rate`` is a list).
SolverOption = float | int | bool | str | dict[str, float | int | str | list[float]]


class ControllerSettings(_Spec):
    """How the scenario's controllers are configured."""

    robust_solver: Literal["mcp", "exchange"] = Field("exchange", description="Online robust solver.")
    solver_options: dict[str, SolverOption] = Field(
        default_factory=lambda: {"certify": False, "max_iter": 300},
        description="Options of the online solvers (certification is off: a controller needs u, not a certificate).",
    )
    mm_problem: dict[str, Any] = Field(
        default_factory=dict,
        description="ProblemSpec overrides of the multi-model controllers' problems, on top of the scenario's "
        "`problem` (e.g. a mesh of several intervals for the larger NLP).")
    mm_nominal_options: dict[str, SolverOption] = Field(
        default_factory=dict,
        description="Nominal-solver options of mm-filter-nominal-rhc on top of the shared ones of solver_options "
        "(e.g. transcription, control_modes).")
    robust_problem: dict[str, Any] = Field(
        default_factory=dict,
        description="ProblemSpec overrides of the online robust controllers' problems (robust-rhc, warm-rhc, "
        "mm-*-rhc) on top of `problem` (and `mm_problem`), e.g. a mesh and θ pieces for MCP's θ(t) rounds.")
    robust_options: dict[str, SolverOption] = Field(
        default_factory=dict,
        description="Options of the online robust solver on top of `solver_options` (e.g. MCP's theta_rounds, "
        "which need certify=True).")
    library_k: int | None = Field(None, ge=1, description="Neighbours per library query (server default if None).")
    library_method: Literal["nearest", "idw", "tangent"] | None = Field(None, description="Library blending method.")
    library_track_r_scale: float = Field(
        10.0, gt=0, description="R multiplier of library-rhc-track's LQR gain around the served plan (larger: "
        "a softer gain).")


class Scenario(_Spec):
    """One closed-loop experiment without its controller."""

    name: str = Field(description="Scenario name, e.g. 'toy2d-sine-w'.")
    version: int = Field(1, ge=1, description="Bumped whenever a number changes.")
    description: str = ""
    thesis_ref: str = Field("", description="Thesis figure/table this reproduces.")
    system: str = Field(description="Registered system (plant and controller models).")
    problem: dict[str, Any] = Field(default_factory=dict, description="ProblemSpec overrides for the controllers' problems.")
    x0: list[float] = Field(description="Initial plant state.")
    duration: float = Field(gt=0, description="Simulated time in seconds.")
    control_period: float = Field(0.01, gt=0, description="Controller call period in seconds (zero-order hold).")
    replan_period: float = Field(0.1, gt=0, description="RHC replan period in seconds (thesis: 0.1 s).")
    max_step: float = Field(1e-3, gt=0, description="Largest RK4 step of the plant integration.")
    disturbance: SignalSpec = Field(default_factory=NoSignal, description="w(t, x) acting on the true plant.")
    theta: SignalSpec = Field(default_factory=NoSignal, description="True θ(t); 'none' = nominal θ.")
    actuator: ActuatorSpec = Field(default_factory=ActuatorSpec)
    plant_options: dict[str, float] = Field(default_factory=dict, description="True-plant parameters (gravity, mass scale…).")
    pushes: list[PushSpec] = Field(default_factory=list, description="Impulses on the true plant (robot plants only).")
    success: SuccessSpec
    controllers: ControllerSettings = Field(default_factory=ControllerSettings)
    default_controllers: list[ControllerName] = Field(
        default_factory=lambda: ["lqr", "robust-rhc", "library-rhc"], description="Controllers the report runs."
    )
    library_variant: str = Field("single", description="Problem variant a library for this scenario must have.")

    @model_validator(mode="after")
    def _check(self) -> "Scenario":
        if self.replan_period < self.control_period - 1e-12:
            raise ValueError(f"replan_period: {self.replan_period} is shorter than control_period {self.control_period}")
        if self.max_step > self.control_period + 1e-12:
            raise ValueError(f"max_step: {self.max_step} is longer than control_period {self.control_period}")
        return self

    @model_serializer(mode="wrap")
    def _without_empty_pushes(self, handler):
        # scenarios without pushes serialise as before, so stored files and records keep their text
        data = handler(self)
        if not data.get("pushes"):
            data.pop("pushes", None)
        return data

    @property
    def key(self) -> str:
        return f"{self.name}@v{self.version}"

    def with_(self, **changes) -> "Scenario":
        """A modified copy (validated); for tests, sweeps and smoke runs."""
        data = self.model_dump()
        data.update(changes)
        return Scenario.model_validate(data)

    def to_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), sort_keys=True, indent=2)

    @classmethod
    def from_json(cls, text: str) -> "Scenario":
        return cls.model_validate_json(text)


class ScenarioFile(_Spec):
    """One file of the catalog: a scenario's name, every version of it, and why its numbers are what they are."""

    name: str = Field(description="Scenario name; the file is named <name>.json.")
    notes: list[str] = Field(default_factory=list, description="Where each version's numbers come from, in words.")
    versions: list[Scenario] = Field(min_length=1, description="Every version, each a complete scenario.")

    @model_validator(mode="after")
    def _check(self) -> "ScenarioFile":
        for sc in self.versions:
            if sc.name != self.name:
                raise ValueError(f"versions: version {sc.version} is named {sc.name!r}, not {self.name!r}")
        numbers = [sc.version for sc in self.versions]
        if len(set(numbers)) != len(numbers):
            raise ValueError(f"versions: a version number appears twice in {numbers}")
        return self

    def to_json(self) -> str:
        """The file's text: JSON, one line per value where it fits (readable and diffable)."""
        return _format(self.model_dump(mode="json"), 0) + "\n"


def _format(value, level: int) -> str:
    one_line = json.dumps(value, ensure_ascii=False, separators=(", ", ": "))
    if len(one_line) + 2 * level <= 100 or not isinstance(value, (dict, list)) or not value:
        return one_line
    pad, end = "  " * (level + 1), "  " * level
    if isinstance(value, list) and not any(isinstance(v, (dict, list)) for v in value):
        lines, line = [], ""
        for item in (json.dumps(v, ensure_ascii=False) for v in value):  # scalars: fill lines
            if line and len(pad) + len(line) + len(item) + 2 > 100:
                lines.append(line.rstrip())
                line = ""
            line += item + ", "
        lines.append(line.rstrip(", "))
        return "[\n" + ",\n".join(pad + ln.rstrip(",") for ln in lines) + "\n" + end + "]"
    if isinstance(value, dict):
        items = [f"{pad}{json.dumps(k, ensure_ascii=False)}: {_format(v, level + 1)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + end + "}"
    return "[\n" + ",\n".join(pad + _format(v, level + 1) for v in value) + "\n" + end + "]"
