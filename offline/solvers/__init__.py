"""Robust trajectory solvers: ``make_solver(name, **options).build(problem).solve(x0)``.

* ``nominal`` — w = 0, θ nominal (:mod:`offline.solvers.nominal`);
* ``mcp`` — the thesis's first-order (complementarity) formulation (:mod:`offline.solvers.mcp`);
* ``exchange`` — certified open-loop minimax by scenario exchange (:mod:`offline.solvers.exchange`).

Every spec also accepts ``coarse_nodes`` (coarse-to-fine start, :mod:`offline.solvers.coarse_to_fine`).
What a built solver offers its callers: :mod:`offline.solvers.protocol`.
"""

from __future__ import annotations

from pydantic import ValidationError

from offline.problem import SpecError
from offline.solvers.exchange import Exchange
from offline.solvers.mcp.spec import MCP
from offline.solvers.nominal import Nominal
from offline.solvers.protocol import BuiltSolver, SolverSpec

SOLVERS: dict[str, type[SolverSpec]] = {"nominal": Nominal, "mcp": MCP, "exchange": Exchange}


def make_solver(name: str, **options) -> SolverSpec:
    """Solver settings by name; unknown names or options raise :class:`SpecError`."""
    if name not in SOLVERS:
        raise SpecError(f"solver: unknown solver {name!r}; known: {', '.join(SOLVERS)}")
    cls = SOLVERS[name]
    unknown = set(options) - set(cls.model_fields)
    if unknown:
        key = sorted(unknown)[0]
        hint = f" ({cls.option_hints[key]})" if key in cls.option_hints else ""
        raise SpecError(
            f"{key}: unknown option of solver {name!r}{hint}; allowed: {', '.join(k for k in cls.model_fields if k != 'kind')}"
        )
    try:
        return cls(**options)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise SpecError(f"{'.'.join(map(str, err['loc']))}: {err['msg']}") from None


def solver_from_dict(d: dict) -> SolverSpec:
    """Solver settings from a dict with its ``kind`` (a stored config's ``solver`` entry)."""
    d = dict(d)
    return make_solver(d.pop("kind"), **d)


__all__ = ["make_solver", "solver_from_dict", "SolverSpec", "BuiltSolver", "SOLVERS", "Nominal", "MCP", "Exchange"]
