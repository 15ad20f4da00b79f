"""Robust trajectory solvers: ``make_solver(name, **options).build(problem).solve(x0)``.

* ``nominal`` — w = 0, θ nominal (:mod:`offline.solvers.nominal`);
* ``mcp`` — the thesis's first-order (complementarity) formulation (:mod:`offline.solvers.mcp`);
* ``exchange`` — certified open-loop minimax by scenario exchange (:mod:`offline.solvers.exchange`).
"""

from __future__ import annotations

from pydantic import ValidationError

from offline.problem import SpecError
from offline.solvers.base import SolverSpec
from offline.solvers.exchange import Exchange
from offline.solvers.mcp import MCP
from offline.solvers.nominal import Nominal

SOLVERS: dict[str, type[SolverSpec]] = {"nominal": Nominal, "mcp": MCP, "exchange": Exchange}


def make_solver(name: str, **options) -> SolverSpec:
    """Solver settings by name; unknown names or options raise :class:`SpecError`."""
    if name not in SOLVERS:
        raise SpecError(f"solver: unknown solver {name!r}; known: {', '.join(SOLVERS)}")
    cls = SOLVERS[name]
    unknown = set(options) - set(cls.model_fields)
    if unknown:
        raise SpecError(
            f"{sorted(unknown)[0]}: unknown option of solver {name!r}; allowed: {', '.join(k for k in cls.model_fields if k != 'kind')}"
        )
    try:
        return cls(**options)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise SpecError(f"{'.'.join(map(str, err['loc']))}: {err['msg']}") from None


def solver_from_dict(d: dict) -> SolverSpec:
    d = dict(d)
    return make_solver(d.pop("kind"), **d)


__all__ = ["make_solver", "solver_from_dict", "SolverSpec", "SOLVERS", "Nominal", "MCP", "Exchange"]
