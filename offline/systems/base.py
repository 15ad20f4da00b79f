"""The system type: default spec per variant and a builder from a spec."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from offline.models.multi_model import check_models
from offline.problem import ProblemSpec, RobustProblem, SpecError


@dataclass(frozen=True)
class System:
    """A registered system: default spec per variant and a builder from a spec."""

    name: str
    description: str
    variants: tuple[str, ...]
    default_spec: Callable[..., ProblemSpec]
    builder: Callable[[ProblemSpec], RobustProblem]
    extras: dict = field(default_factory=dict)
    #: index in the (nominal model's) plant state → period: states along which the problem repeats, so that the plan from x
    #: is the plan from x with any of these states shifted by whole periods (a clock that
    #: is the phase of a periodic reference); a library keyed by them modulo the period serves
    #: every repetition
    periodic_states: dict = field(default_factory=dict)

    def build(self, spec: ProblemSpec) -> RobustProblem:
        """The problem ``builder`` makes of ``spec``, its models checked as a multi-model set;
        with ``spec.feedback``, the feedback min–max problem of it
        (:func:`offline.models.feedback.with_feedback`), whose spec carries the gain K used."""
        plant = spec if spec.feedback is None else spec.model_copy(update={"feedback": None})
        problem = self.builder(plant)
        check_models(problem.models, spec.aggregate)
        if spec.feedback is None:
            return problem
        return _with_feedback(problem, spec)

    def spec(self, variant: str = "single", **overrides) -> ProblemSpec:
        """The system's default spec for ``variant`` with ``overrides`` applied."""
        if variant not in self.variants:
            raise SpecError(f"variant: unknown variant {variant!r} of {self.name}; known: {', '.join(self.variants)}")
        base = {"feedback": None, **self.default_spec(variant).model_dump()}
        unknown = set(overrides) - set(base)
        if unknown:
            raise SpecError(f"{sorted(unknown)[0]}: unknown problem setting; known: {', '.join(sorted(base))}")
        base.update({k: v for k, v in overrides.items() if v is not None})
        return ProblemSpec(**base)

    def problem(self, variant: str = "single", **overrides) -> RobustProblem:
        return self.build(self.spec(variant, **overrides))


def _with_feedback(problem: RobustProblem, spec: ProblemSpec) -> RobustProblem:
    """``problem`` (built from ``spec`` without its feedback) with the feedback of ``spec``
    applied; the result's spec is ``spec`` with K filled in."""
    from dataclasses import replace

    import numpy as np

    from offline.models.feedback import with_feedback

    fb = spec.feedback
    K = None if fb.K is None else np.asarray(fb.K, float)
    if K is not None and K.shape != (problem.nu, problem.nominal.nx):
        raise SpecError(f"feedback.K: expected shape {(problem.nu, problem.nominal.nx)} (controls × plant states), "
                        f"got {K.shape}")
    fp = with_feedback(problem, K=K, r_scale=fb.r_scale)
    pinned = spec.model_copy(update={"feedback": fb.model_copy(update={"K": fp.K.tolist()})})
    return replace(fp, spec=pinned)
