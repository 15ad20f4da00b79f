"""Build a trajectory library with the real precompute (offline.precompute); check a library's
problem against a scenario's; library RHC with a choice out of domain (``library-rhc-solve``),
for open-loop and feedback libraries."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def build_library(db: str | Path, name: str, *, system: str = "toy2d", variant: str = "single",
                  solver: str = "exchange", solver_options: dict[str, Any] | None = None,
                  problem: dict[str, Any] | None = None, grid: str = "tensor:11", workers: int = 2,
                  low: list[float] | None = None, high: list[float] | None = None, sensitivity: bool = True,
                  progress: bool = True, state_scale: list[float] | None = None):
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
                                  sensitivity=sensitivity, state_scale=state_scale)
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


#: What ``library-rhc-solve``'s controllers do at a replan whose query is out of domain:
#: play the served plan (``nearest``) or solve online (``solve``).
OUT_OF_DOMAIN = ("nearest", "solve")


def _check_mode(out_of_domain: str) -> None:
    if out_of_domain not in OUT_OF_DOMAIN:
        raise ValueError(f"out_of_domain: must be one of {', '.join(OUT_OF_DOMAIN)}; got {out_of_domain!r}")


def _nearest_guess(client, library: str, problem, x0, q):
    """The nearest stored trajectory of the query ``q`` as a warm start from x0 (its
    controls, states, w and θ); None when the answer names no neighbour."""
    import numpy as np

    from offline.solution import Solution

    traj = client.trajectory(library, q.neighbors[0].id) if q.neighbors else None
    if traj is None:
        return None
    t = np.asarray(traj.t, float)
    return Solution(solver="library", x0=np.asarray(x0, float), t=t, x=[np.asarray(traj.x, float)],
                    u=np.asarray(traj.u, float), w=np.asarray(traj.w, float).reshape(len(t), problem.nw),
                    theta=np.asarray(traj.theta, float).reshape(len(t), problem.ntheta),
                    cost=traj.cost if traj.cost is not None else 0.0)


def library_rhc_class():
    """:class:`LibraryRHC` with a choice out of domain (a function: the controllers import the harness)."""
    import time

    import numpy as np

    from clients.sim.controllers import LibraryRHC, wrap_periodic

    class LibraryOrSolveRHC(LibraryRHC):
        """Library RHC whose out-of-domain replans are the user's choice.

        ``out_of_domain="nearest"``: the server's plan is played and the replan counted in
        ``stats.out_of_domain`` (what :class:`LibraryRHC` does). ``"solve"``: an online solve
        of ``problem`` by ``solver`` from the current state, warm started from the nearest
        stored trajectory (its controls, states, w and θ), is played instead; if that solve
        fails, the served plan is played and the failure counted. The online solves' times
        are part of ``stats.solve_times`` (they are not real time) and counted in
        ``stats.statuses`` as ``online_<status>``.
        """

        def __init__(self, client, library: str, problem, solver, replan_period: float = 0.1,
                     out_of_domain: str = "solve", k=None, method=None, name: str = "library-rhc-solve",
                     control_period: float = 0.01, periodic: dict | None = None):
            _check_mode(out_of_domain)
            super().__init__(client, library, problem.nu, replan_period, k=k, method=method, name=name,
                             control_period=control_period, periodic=periodic)
            self.problem = problem
            self.out_of_domain_mode = out_of_domain
            self.built = solver.build(problem) if out_of_domain == "solve" else None

        def control(self, t, x):
            if not self._due(t):
                return self._play(t, self.nu)
            t0 = time.perf_counter()
            q = self.client.query(self.library, wrap_periodic(x, self.periodic) if self.periodic else x,
                                  k=self.k, method=self.method)
            self.stats.replans += 1
            tn, un, _ = q.plan.arrays()
            if not q.in_domain:
                self.stats.out_of_domain += 1
                if self.built is not None:
                    sol = self.built.solve(np.asarray(x, float),
                                           warm_start=_nearest_guess(self.client, self.library, self.problem, x, q))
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


def feedback_library_rhc_class():
    """:class:`FeedbackLibraryRHC` with a choice out of domain (a function, as :func:`library_rhc_class`)."""
    import time

    from clients.sim.controllers import FeedbackLibraryRHC

    class FeedbackLibraryOrSolveRHC(FeedbackLibraryRHC):
        """Feedback-library RHC whose out-of-domain replans are the user's choice.

        ``problem`` is the :class:`~offline.models.feedback.FeedbackProblem` of the library
        (its gain K and control bounds are the played law's). ``out_of_domain="nearest"``:
        the served plan is played as :class:`FeedbackLibraryRHC` plays it. ``"solve"``: an
        online solve of ``problem`` by ``solver`` from the lifted state (x, x), warm started
        from the nearest stored (lifted) trajectory, gives the feedforward v and the nominal
        states x̄ played as v + K(x − x̄) until the next replan; a failed solve plays the
        served plan and is counted in ``stats.failures``. Solve times are added to the
        replan's ``stats.solve_times`` and statuses counted as ``online_<status>``.
        """

        def __init__(self, client, library: str, problem, solver, replan_period: float = 0.1,
                     out_of_domain: str = "solve", k=None, method=None, name: str = "library-rhc-solve",
                     control_period: float = 0.01, periodic: dict | None = None):
            from offline.models.feedback import FeedbackProblem

            _check_mode(out_of_domain)
            if not isinstance(problem, FeedbackProblem):
                raise ValueError("problem: a feedback library's online solves need its FeedbackProblem "
                                 "(offline.models.feedback.with_feedback)")
            super().__init__(client, library, problem.K, problem.bounds("u"), replan_period, k=k, method=method,
                             name=name, control_period=control_period, periodic=periodic)
            self.problem = problem
            self.out_of_domain_mode = out_of_domain
            self.built = solver.build(problem) if out_of_domain == "solve" else None

        def _replan(self, t, x, q):
            if q.in_domain or self.built is None:
                return super()._replan(t, x, q)
            t0 = time.perf_counter()
            z0 = self.problem.lift_state(x + self._shift)  # in the query's coordinates, as the served x̄
            sol = self.built.solve(z0, warm_start=_nearest_guess(self.client, self.library, self.problem, z0, q))
            self.stats.solve_times[-1] += time.perf_counter() - t0
            self._count(f"online_{sol.status}")
            self.stats.iterations.append(sol.iterations)
            if sol.success:
                self._adopt(t, sol.t, sol.u, self.problem.nominal_states(sol.x[0]))
            else:
                self.stats.failures += 1
                super()._replan(t, x, q)

    return FeedbackLibraryOrSolveRHC


def library_rhc_solve(scenario, ctx):
    """Controller factory ``library-rhc-solve``: library RHC, and out of domain the scenario's
    online robust solver on its robust problem (for a feedback library, that problem with
    the library's gain, :func:`offline.models.feedback.with_feedback`), warm started from the
    nearest stored trajectory."""
    from clients.sim.controllers import feedback_of_config, periodic_states_of_config
    from offline.models.feedback import with_feedback
    from offline.solvers import make_solver

    if ctx.client is None or ctx.library is None:
        raise ValueError("controller: 'library-rhc-solve' needs a library server (--server URL --library NAME)")
    cs = scenario.controllers
    solver = make_solver(cs.robust_solver, **{**cs.solver_options, **cs.robust_options})
    problem = ctx.problem(scenario, robust=True)
    config = ctx.client.library(ctx.library).config
    kw = dict(out_of_domain="solve", k=cs.library_k, method=cs.library_method, control_period=scenario.control_period,
              periodic=periodic_states_of_config(config))
    fb = feedback_of_config(config)
    if fb is None:
        return library_rhc_class()(ctx.client, ctx.library, problem, solver, scenario.replan_period, **kw)
    return feedback_library_rhc_class()(ctx.client, ctx.library, with_feedback(problem, K=fb[0]), solver,
                                        scenario.replan_period, **kw)
