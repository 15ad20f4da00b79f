"""Coarse-to-fine initialisation (thesis §6.5): solve with few collocation points, then
use that trajectory, interpolated, as the initial guess with many.

The thesis needed this for Atlas (§6.4), where IPOPT/KNITRO did not converge from a
naive guess at full resolution. Here it is a wrapper with the interface of every built
solver (``solve(x0, warm_start=None, sensitivity=False) -> Solution``):

* the coarse problem is the same :class:`~offline.problem.ProblemSpec` with ``nodes``
  (and ``intervals``) replaced, built once through the system registry;
* a coarse solver with the same settings is built once; the fine solve receives the
  coarse :class:`~offline.solution.Solution` as its ``warm_start``, which every solver
  interpolates onto its own nodes (:func:`offline.solvers.base.warm_guess`; exchange
  takes the control and the coarse adversary as its first scenario);
* a failed coarse solve is not hidden: the fine solve then starts cold (or from the
  caller's ``warm_start``) and the coarse status is recorded in ``extras``.

A caller's ``warm_start`` (e.g. a library neighbour) seeds the coarse solve, so the
chain is neighbour → coarse → fine.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from offline.problem import RobustProblem, SpecError
from offline.solution import Solution
from offline.solvers.base import SolverSpec


@dataclass
class CoarseToFineSolver:
    """A built fine solver preceded by a built coarse one.

    Parameters
    ----------
    spec
        Solver settings, used at both levels (certification runs at the fine level only).
    problem
        The fine problem.
    coarse_nodes
        LGL nodes per mesh interval of the coarse problem (≥ 3, below the fine count
        when the mesh is the same).
    coarse_intervals
        Mesh intervals of the coarse problem (default: those of the fine problem).
    """

    spec: SolverSpec
    problem: RobustProblem
    coarse_nodes: int
    coarse_intervals: int | None = None
    coarse_problem: RobustProblem = field(init=False)
    coarse: object = field(init=False)
    fine: object = field(init=False)

    def __post_init__(self) -> None:
        from offline.systems import build_problem

        fine_spec = self.problem.spec
        k = fine_spec.intervals if self.coarse_intervals is None else int(self.coarse_intervals)
        if not 3 <= int(self.coarse_nodes) <= 200:
            raise SpecError(f"coarse_nodes: must be an integer in 3..200, got {self.coarse_nodes!r}")
        if k < 1:
            raise SpecError(f"coarse_intervals: must be ≥ 1, got {k}")
        if k * (self.coarse_nodes - 1) >= fine_spec.intervals * (fine_spec.nodes - 1):
            raise SpecError(
                f"coarse_nodes: the coarse mesh ({k} × {self.coarse_nodes} nodes) must have fewer node values than "
                f"the fine one ({fine_spec.intervals} × {fine_spec.nodes})"
            )
        self.coarse_problem = build_problem(fine_spec.model_copy(update={"nodes": int(self.coarse_nodes), "intervals": k}))
        coarse_spec = self.spec.model_copy(update={"certify": False}) if "certify" in type(self.spec).model_fields else self.spec
        self.coarse = coarse_spec.build(self.coarse_problem)
        self.fine = self.spec.build(self.problem)

    def solve(self, x0, warm_start: Solution | None = None, sensitivity: bool = False) -> Solution:
        t0 = time.perf_counter()
        coarse = self.coarse.solve(x0, warm_start=warm_start)
        t_coarse = time.perf_counter() - t0
        seed = coarse if coarse.success else warm_start
        sol = self.fine.solve(x0, warm_start=seed, sensitivity=sensitivity)
        sol.extras["coarse"] = {
            "nodes": self.coarse_problem.spec.nodes, "intervals": self.coarse_problem.spec.intervals,
            "status": coarse.status, "iterations": coarse.iterations, "solve_time_s": coarse.solve_time_s,
            "wall_s": t_coarse, "message": coarse.message, "used": bool(coarse.success),
        }
        return sol


def coarse_to_fine(spec: SolverSpec, problem: RobustProblem, coarse_nodes: int,
                   coarse_intervals: int | None = None) -> CoarseToFineSolver:
    """Build a :class:`CoarseToFineSolver` (solver settings ``spec`` at both levels)."""
    return CoarseToFineSolver(spec, problem, coarse_nodes, coarse_intervals)
