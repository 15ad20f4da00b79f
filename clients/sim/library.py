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
