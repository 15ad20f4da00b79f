"""System registry: ``get_system("toy2d")`` by name; unknown names list the known ones.

Each system's module is imported on first use (the robots import pinocchio). Every
problem a system builds passes the multi-model checks of
:func:`offline.models.multi_model.check_models` (shared u, w, θ and output sizes,
consistent shapes and lifts, unique names), whichever way the system assembled it.
"""

from __future__ import annotations

from collections.abc import Callable

from offline.problem import ProblemSpec, RobustProblem, SpecError
from offline.systems.base import System


def _toy2d() -> System:
    from offline.systems import toy2d

    return toy2d.SYSTEM


def _biped3() -> System:
    from offline.systems import biped3

    return biped3.SYSTEM


def _kr5() -> System:
    from offline.systems import kr5

    return kr5.SYSTEM


def _atlas15() -> System:
    from offline.systems import atlas15

    return atlas15.SYSTEM


_REGISTRY: dict[str, Callable[[], System]] = {"toy2d": _toy2d, "biped3": _biped3, "kr5": _kr5, "atlas15": _atlas15}
_LOADED: dict[str, System] = {}


def register(name: str, loader: Callable[[], System]) -> None:
    """Register a further system lazily: ``loader`` runs on first use."""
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


__all__ = ["System", "build_problem", "get_system", "known_systems", "register"]
