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

    def build(self, spec: ProblemSpec) -> RobustProblem:
        """The problem ``builder`` makes of ``spec``, its models checked as a multi-model set."""
        problem = self.builder(spec)
        check_models(problem.models, spec.aggregate)
        return problem

    def spec(self, variant: str = "single", **overrides) -> ProblemSpec:
        """The system's default spec for ``variant`` with ``overrides`` applied."""
        if variant not in self.variants:
            raise SpecError(f"variant: unknown variant {variant!r} of {self.name}; known: {', '.join(self.variants)}")
        base = self.default_spec(variant).model_dump()
        unknown = set(overrides) - set(base)
        if unknown:
            raise SpecError(f"{sorted(unknown)[0]}: unknown problem setting; known: {', '.join(sorted(base))}")
        base.update({k: v for k, v in overrides.items() if v is not None})
        return ProblemSpec(**base)

    def problem(self, variant: str = "single", **overrides) -> RobustProblem:
        return self.build(self.spec(variant, **overrides))
