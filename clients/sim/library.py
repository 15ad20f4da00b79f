"""Build a trajectory library with the real precompute (offline.precompute); check a library's
problem against a scenario's; library RHC with a choice out of domain (``library-rhc-solve``)."""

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


#: What library RHC does at a replan whose query is out of domain.
OUT_OF_DOMAIN = ("serve", "solve")


def library_rhc_class():
    """:class:`LibraryRHC` with a choice out of domain (a function: the controllers import the harness)."""
    import time

    import numpy as np

    from clients.sim.controllers import LibraryRHC

    class LibraryOrSolveRHC(LibraryRHC):
        """Library RHC whose out-of-domain replans are the user's choice.

        ``out_of_domain="serve"``: the server's plan is played and the replan counted in
        ``stats.out_of_domain`` (what :class:`LibraryRHC` does). ``"solve"``: an online solve
        of ``problem`` by ``solver`` from the current state, warm started from the nearest
        stored trajectory (its controls, states, w and θ), is played instead; if that solve
        fails, the served plan is played and the failure counted. The online solves' times
        are part of ``stats.solve_times`` (they are not real time) and counted in
        ``stats.statuses`` as ``online_<status>``.
        """

        def __init__(self, client, library: str, problem, solver, replan_period: float = 0.1,
                     out_of_domain: str = "solve", k=None, method=None, name: str = "library-rhc-solve",
                     control_period: float = 0.01):
            if out_of_domain not in OUT_OF_DOMAIN:
                raise ValueError(f"out_of_domain: must be one of {', '.join(OUT_OF_DOMAIN)}; got {out_of_domain!r}")
            super().__init__(client, library, problem.nu, replan_period, k=k, method=method, name=name,
                             control_period=control_period)
            self.problem = problem
            self.out_of_domain_mode = out_of_domain
            self.built = solver.build(problem) if out_of_domain == "solve" else None

        def _nearest_guess(self, x, q):
            from offline.solution import Solution

            pr = self.problem
            traj = self.client.trajectory(self.library, q.neighbors[0].id) if q.neighbors else None
            if traj is None:
                return None
            t = np.asarray(traj.t, float)
            return Solution(solver="library", x0=np.asarray(x, float), t=t, x=[np.asarray(traj.x, float)],
                            u=np.asarray(traj.u, float), w=np.asarray(traj.w, float).reshape(len(t), pr.nw),
                            theta=np.asarray(traj.theta, float).reshape(len(t), pr.ntheta),
                            cost=traj.cost if traj.cost is not None else 0.0)

        def control(self, t, x):
            if not self._due(t):
                return self._play(t, self.nu)
            t0 = time.perf_counter()
            q = self.client.query(self.library, x, k=self.k, method=self.method)
            self.stats.replans += 1
            tn, un, _ = q.plan.arrays()
            if not q.in_domain:
                self.stats.out_of_domain += 1
                if self.built is not None:
                    sol = self.built.solve(np.asarray(x, float), warm_start=self._nearest_guess(x, q))
                    self._count(f"online_{sol.status}")
                    self.stats.iterations.append(sol.iterations)
                    if sol.success:
                        tn, un = sol.t, sol.u
                    else:
                        self.stats.failures += 1
            self.stats.solve_times.append(time.perf_counter() - t0)
            self._set_plan(t, tn, un)
            return self._play(t, self.nu)

    return LibraryOrSolveRHC


def library_rhc_solve(scenario, ctx):
    """Controller factory ``library-rhc-solve``: library RHC, and out of domain the scenario's
    online robust solver on its robust problem, warm started from the nearest stored trajectory."""
    from offline.solvers import make_solver

    if ctx.client is None or ctx.library is None:
        raise ValueError("controller: 'library-rhc-solve' needs a library server (--server URL --library NAME)")
    cs = scenario.controllers
    solver = make_solver(cs.robust_solver, **{**cs.solver_options, **cs.robust_options})
    return library_rhc_class()(ctx.client, ctx.library, ctx.problem(scenario, robust=True), solver,
                               scenario.replan_period, out_of_domain="solve", k=cs.library_k, method=cs.library_method,
                               control_period=scenario.control_period)
