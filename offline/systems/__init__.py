"""System registry: ``get_system("toy2d")`` by name; unknown names list the known ones.

Every problem a system builds passes the multi-model checks of
:func:`offline.models.multi_model.check_models` (shared u, w, θ and output sizes,
consistent shapes and lifts, unique names), whichever way the system assembled it.
"""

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


_REGISTRY: dict[str, Callable[[], System]] = {}
_LOADED: dict[str, System] = {}


def register(name: str, loader: Callable[[], System]) -> None:
    """Register a system lazily: ``loader`` runs on first use (robots import pinocchio)."""
    _REGISTRY[name] = loader


def known_systems() -> list[str]:
    return sorted(_REGISTRY)


def get_system(name: str) -> System:
    if name not in _REGISTRY:
        raise SpecError(f"system: unknown system {name!r}; known: {', '.join(known_systems())}")
    if name not in _LOADED:
        _LOADED[name] = _REGISTRY[name]()
    return _LOADED[name]


def build_problem(spec: ProblemSpec) -> RobustProblem:
    """Build the CasADi problem described by ``spec``."""
    return get_system(spec.system).build(spec)


def _toy2d() -> System:
    from offline.systems import toy2d

    return toy2d.SYSTEM


register("toy2d", _toy2d)

import offline.systems.robots  # noqa: E402,F401  (registers biped3 and kr5 lazily)
