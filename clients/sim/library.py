"""Build a trajectory library with the real precompute (offline.precompute)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def build_library(db: str | Path, name: str, *, system: str = "toy2d", variant: str = "single",
                  solver: str = "exchange", solver_options: dict[str, Any] | None = None,
                  problem: dict[str, Any] | None = None, grid: str = "tensor:11", workers: int = 2,
                  low: list[float] | None = None, high: list[float] | None = None, sensitivity: bool = True,
                  progress: bool = True):
    """Precompute (or resume) library ``name`` in ``db``; returns the PrecomputeReport.

    Re-running with the same arguments solves nothing new (the jobs table says every
    point is done), which is what lets ``rtlib demo`` reuse its library. Sensitivities
    ∂u/∂x₀ are stored by default: the server's best blend (``tangent``) needs them.
    """
    from offline.precompute import PrecomputeSettings, run_precompute
    from offline.solvers import make_solver
    from offline.systems import get_system

    spec = get_system(system).spec(variant, **(problem or {}))
    solver_spec = make_solver(solver, **(solver_options or {}))
    settings = PrecomputeSettings(name=name, db=str(db), grid=grid, workers=workers, low=low, high=high,
                                  sensitivity=sensitivity)
    return run_precompute(spec, solver_spec, settings, progress=progress)


def problem_overrides(config: dict) -> dict[str, Any]:
    """ProblemSpec overrides that reproduce a library's stored problem (its ``config``)
    from the system defaults, so online controllers solve exactly the library's problem."""
    p = dict(config.get("problem", config))
    for k in ("system", "variant"):
        p.pop(k, None)
    # JSON has no ±inf: the stored config carries unbounded bounds as null.
    for k, v in list(p.items()):
        if isinstance(v, list) and k.endswith(("_lb", "_ub")):
            fill = float("-inf") if k.endswith("_lb") else float("inf")
            p[k] = [fill if e is None else e for e in v]
    return p


def problem_differences(library_config: dict, problem_spec) -> list[str]:
    """The fields in which a library's stored problem differs from ``problem_spec`` (a
    :class:`~offline.problem.ProblemSpec`), each as ``"field: library …, scenario …"``.

    A library serves the plans of the problem it was solved for; a controller whose own
    problem differs (horizon, mesh, weights, bounds, γ) replans with plans of another problem.
    """
    import json

    stored = problem_overrides(library_config)
    stored.update({k: library_config.get("problem", library_config).get(k) for k in ("system", "variant")})
    mine = json.loads(problem_spec.canonical_json())
    norm = lambda v: json.loads(json.dumps(v, default=float))  # noqa: E731 - tuples and inf as the JSON sees them
    out = []
    for k in sorted(set(stored) | set(mine)):
        a, b = norm(stored.get(k)), norm(mine.get(k))
        if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
            same = all(x == y or (x is None and y in (float("inf"), float("-inf"))) for x, y in zip(a, b))
        else:
            same = a == b
        if not same:
            out.append(f"{k}: library {a!r}, scenario {b!r}")
    return out


def check_library_problem(library_config: dict, problem_spec, *, strict: bool) -> list[str]:
    """Refuse (``strict``: ValueError naming the fields) or return the differences, for a warning."""
    diff = problem_differences(library_config, problem_spec)
    if diff and strict:
        raise ValueError("library: its problem differs from the scenario's controller problem; differing fields:\n  "
                         + "\n  ".join(diff))
    return diff
