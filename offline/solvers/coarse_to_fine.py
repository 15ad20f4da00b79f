"""Coarse-to-fine start (thesis §6.5): solve with few collocation points, then use that
trajectory, interpolated, as the initial guess with many.

The thesis needed this where IPOPT did not converge from a naive guess at full
resolution (§6.4). Any spec with ``coarse_nodes`` > 0 builds this wrapper, which has the
interface of every built solver (:class:`~offline.solvers.protocol.BuiltSolver`):

* the coarse problem is the same :class:`~offline.problem.ProblemSpec` with ``nodes``
  (and ``intervals``) replaced, built once through the system registry;
* the coarse solver has the same settings without a certificate
  (:meth:`~offline.solvers.protocol.SolverSpec.without_certificate`); the fine solve
  receives the coarse :class:`~offline.solution.Solution` as its ``warm_start``, which
  every solver interpolates onto its own nodes;
* a failed coarse solve is not hidden: the fine solve then starts from the caller's
  ``warm_start`` (or cold) and the coarse status is recorded in ``extras["coarse"]``.

A caller's ``warm_start`` (e.g. a library neighbour) seeds the coarse solve, so the
chain is neighbour → coarse → fine.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from offline.problem import RobustProblem, SpecError
from offline.solution import Solution

if TYPE_CHECKING:  # the spec builds this solver, so only annotations name it here
    from offline.solvers.protocol import SolverSpec


class CoarseToFineSolver:
    """A built fine solver preceded by a built coarse one (``spec.coarse_nodes`` nodes per
    interval on ``spec.coarse_intervals`` intervals, 0: the problem's)."""

    def __init__(self, spec: SolverSpec, problem: RobustProblem) -> None:
        from offline.systems import build_problem

        self.spec, self.problem = spec, problem
        fine = problem.spec
        nodes, k = spec.coarse_nodes, spec.coarse_intervals or fine.intervals
        if k * (nodes - 1) >= fine.intervals * (fine.nodes - 1):
            raise SpecError(
                f"coarse_nodes: the coarse mesh ({k} × {nodes} nodes) must have fewer node values than "
                f"the fine one ({fine.intervals} × {fine.nodes})"
            )
        self.coarse_problem = build_problem(fine.model_copy(update={"nodes": nodes, "intervals": k}))
        self.coarse = spec.without_certificate().build(self.coarse_problem)
        fine_spec = spec.model_copy(update={"coarse_nodes": 0, "coarse_intervals": 0})
        self.fine = fine_spec.build(problem)
        self.name = self.fine.name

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
