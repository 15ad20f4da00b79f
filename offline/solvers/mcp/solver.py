"""The built MCP solver: guesses, the gain refusal, the reported scenario and the checks
around one solve of the game (:mod:`~offline.solvers.mcp.transcription`)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from offline.problem import RobustProblem
from offline.solution import Solution
from offline.solvers.mcp.rounds import Siblings, solve_rounds
from offline.solvers.mcp.saddle import SaddleCheck
from offline.solvers.mcp.transcription import SquareGame

if TYPE_CHECKING:  # the spec builds this solver, so only annotations name it here
    from offline.solvers.mcp.spec import MCP


class NominalStart:
    """The nominal solve from an initial state, kept for the last one: the cold-start
    guess and the gain check share it, and so do the θ(t) rounds' solvers."""

    def __init__(self, spec: MCP, problem: RobustProblem) -> None:
        self.spec, self.problem = spec, problem
        self._built = None
        self._last: tuple[np.ndarray, Solution] | None = None

    def __call__(self, x0: np.ndarray) -> Solution:
        if self._last is not None and np.array_equal(self._last[0], x0):
            return self._last[1]
        if self._built is None:
            from offline.solvers.nominal import Nominal

            self._built = Nominal(certify=False, max_iter=self.spec.max_iter, tol=self.spec.tol).build(self.problem)
        sol = self._built.solve(x0)
        self._last = (np.array(x0, float), sol)
        return sol


class MCPSolver(SquareGame):
    """``solve(x0, warm_start, sensitivity)``: one solve of the game, or the θ(t) rounds
    when the spec asks for them (``theta_rounds`` with ``certify``).

    ``signals`` and ``nominal`` are for the rounds' siblings: the number of θ(t) signal
    scenarios, and the shared :class:`NominalStart`; ``graph``: see :class:`SquareGame`.
    """

    name = "mcp"
    spec: MCP

    def __init__(self, spec: MCP, problem: RobustProblem, signals: int = 0,
                 nominal: NominalStart | None = None, graph: str | None = None) -> None:
        self.nominal = nominal or NominalStart(spec, problem)
        self.siblings = Siblings(self, MCPSolver._sibling)
        self._saddle: SaddleCheck | None = None
        super().__init__(spec, problem, signals=signals, graph=graph)

    def _sibling(self, k: int) -> "MCPSolver":
        """The same game with ``k`` θ(t) signal scenarios (same graph, shared nominal start)."""
        return MCPSolver(self.spec, self.problem, signals=k, nominal=self.nominal, graph=self.graph)

    def _ipopt_extra(self) -> dict:
        # METIS ordering, MUMPS without its own scaling and IPOPT's adaptive barrier update:
        # fewer iterations and less time on the game's KKT systems, same optima.
        return {**super()._ipopt_extra(), "expand": self.graph == "sx", **self._graph_opts,
                "ipopt.mumps_pivot_order": 5, "ipopt.mumps_scaling": 0, "ipopt.mu_strategy": "adaptive"}

    # Solve -----------------------------------------------------------------------------
    def solve(self, x0, warm_start: Solution | None = None, sensitivity: bool = False) -> Solution:
        if self.spec.theta_rounds and self.spec.certify:
            return solve_rounds(self, x0, warm_start, sensitivity)
        return self.solve_once(x0, warm_start, sensitivity)

    def solve_once(self, x0, warm_start: Solution | None = None, sensitivity: bool = False,
                   with_certificate: bool | None = None, signals=None, hint: dict | None = None) -> Solution:
        """One solve of the game. ``signals``: node values of the θ(t) signals (see
        :meth:`signal_bounds`); ``hint``: a guess for a new signal's scenario (see :meth:`guess`)."""
        x0 = self.problem.check_x0(x0)
        if warm_start is None and self.spec.gain_check:
            refused = self._gain_refusal(x0)
            if refused is not None:
                return refused
        lbx, ubx = self.signal_bounds(signals) if signals else (self.x.lb, self.x.ub)
        sol = self._run(x0, self.guess(warm_start, x0, hint), lbx, ubx, sensitivity, with_certificate)
        chk = sol.extras.get("saddle_check")
        if sol.success and chk is not None and not chk["ok"]:
            # Certified numbers stay: they say how far from a saddle point the answer is.
            sol.status = "failed"
            sol.message = f"not a saddle point ({sol.message}): " + "; ".join(chk["reasons"])
        return sol

    def solve_relaxed(self, x0, eps: float, warm_start: Solution | None = None) -> Solution:
        """One solve of the game with the complementarity relaxed to μ·slack ≤ ``eps``
        (thesis eq. 6.39 with a larger ε), no certificate and no saddle-point verdict: a
        start for the solve at the spec's ε (Scholtes-type relaxation continuation)."""
        x0 = self.problem.check_x0(x0)
        strict = self.ubg
        relaxed = np.where(np.asarray(strict) == self.spec.eps, float(eps), strict)
        try:
            self.ubg = relaxed
            return self._run(x0, self.guess(warm_start, x0), self.x.lb, self.x.ub, False, False)
        finally:
            self.ubg = strict

    def saddle_check(self, xopt, x0, claimed: float, U: np.ndarray) -> dict:
        """:class:`~offline.solvers.mcp.saddle.SaddleCheck` of this NLP (built on first use)."""
        if self._saddle is None:
            self._saddle = SaddleCheck(self)
        return self._saddle(xopt, x0, claimed, U)

    def _gain_refusal(self, x0) -> Solution | None:
        """A failed Solution when γ does not exceed the open-loop gain along the nominal plan."""
        from offline.gain import open_loop_gain

        start = time.perf_counter()
        nominal = self.nominal(x0)
        if not nominal.success:
            return None
        gain = open_loop_gain(self.problem, nominal.t, nominal.x, nominal.u)
        if gain < self.problem.gamma:
            return None
        sol = Solution(
            solver=self.name, x0=x0, t=nominal.t, x=nominal.x, u=nominal.u, w=nominal.w, theta=nominal.theta,
            cost=float("nan"), status="failed", u_bounds=nominal.u_bounds, solve_time_s=time.perf_counter() - start,
            message=(f"gamma: {self.problem.gamma:g} is not above {gain:.3g}, the open-loop L2 gain from w to the "
                     f"cost's output along the nominal plan from this x0: the inner maximisation over w is not "
                     f"concave there and MCP's first-order conditions need not describe its maximum. Use the "
                     f"exchange solver, raise gamma above {gain:.3g} (or shorten the horizon), or set "
                     f"gain_check=False to solve anyway"),
        )
        sol.extras["open_loop_gain"] = gain
        return sol

    # Guess -----------------------------------------------------------------------------
    def _guess(self, warm, x0):
        return self.guess(warm, x0)

    def guess(self, warm: Solution | None, x0: np.ndarray, hint: dict | None = None) -> dict:
        """Initial point of the NLP by block name, from a warm start or the nominal optimum.

        ``hint``: ``{"signal": j, "w": (p × n − 1), "states": {model: (nx × n)}}``, the
        certificate's best response for signal j, used for that signal's new scenario.
        """
        if warm is None:
            # Cold start from the nominal optimum (w = 0, θ nominal, multipliers 0): IPOPT
            # converges from there where a constant guess can fail.
            nominal = self.nominal(x0)
            warm = nominal if nominal.success else None
        g = super()._guess(warm, x0)
        own = warm is not None and warm.solver == self.name and np.array_equal(warm.t, self.col.t)
        raw = warm.extras.get("raw", {}) if own else {}
        fade = (1.0 - self.col.t / self.col.t[-1])[None, :]
        for k, sc in enumerate(self.scenarios):
            for a in sc.group:
                name = f"X{a}s{k}"
                if name in raw and name in g:
                    # the scenario's own states in the warm solve, moved to the new x0 as X{a} is
                    g[name] = raw[name] + (self.problem.models[a].lift @ (x0 - warm.x0))[:, None] * fade
                else:
                    g[name] = g[f"X{a}"]
        self._guess_missing_scenarios(g, raw, warm, hint or {})
        for k, sc in enumerate(self.scenarios):
            g.setdefault(f"W{k}", g["W"][:, 1:])
            if sc.theta is None:
                g.setdefault(f"TH{k}", g["TH"][:, 1:])  # a signal's block is then clipped to its value
        if "tau" in self.x.blocks and warm is not None:
            g["tau"] = np.array([[max(warm.cost, warm.worst_case_cost if np.isfinite(warm.worst_case_cost) else warm.cost)]])
        return g

    def _guess_missing_scenarios(self, g: dict, raw: dict, warm, hint: dict) -> None:
        """Guesses for scenarios the warm solve did not have (a new θ(t) signal).

        The adversary and states come from ``hint`` when it describes the scenario's
        signal: the certificate's best response, the inner problem's maximiser against the
        warm control. Multipliers and costates are copied from the warm solve's costliest
        scenario of the same model group; left at zero they start far from their solution.
        """
        costs = list(warm.extras.get("scenario_costs", {}).values()) if raw else []
        for k, sc in enumerate(self.scenarios):
            if not raw or f"W{k}" in raw:
                continue
            donors = [d for d in range(min(k, len(costs))) if self.scenarios[d].group == sc.group]
            if donors:
                donor = self.scenarios[max(donors, key=lambda d: costs[d])]
                for gen, nm in sc.blocks.items():
                    src = donor.blocks.get(gen)
                    if src in g and np.shape(g[src]) == self.x.blocks[nm][1:]:
                        g[nm] = np.array(g[src], float)
            if sc.signal and sc.signal_no == hint.get("signal"):
                g[f"W{k}"] = hint["w"]
                for a in sc.group:
                    g[f"X{a}s{k}"] = hint["states"][a]

    # Result ----------------------------------------------------------------------------
    def _solution(self, x0, res, stats, dt, ok):
        v = self.x.unpack(res["x"])
        costs = [float(c) for c in self.scenario_cost.call([res["x"], x0])]
        pr, n = self.problem, self.col.n
        # Report the costliest scenario (under "sum", its group holds every model).
        k = int(np.argmax(costs))
        sc = self.scenarios[k]
        v["W"] = self.full_nodes(v[f"W{k}"])
        v["TH"] = self.full_nodes(v[f"TH{k}"]) if f"TH{k}" in v else np.tile(sc.theta[:, None], (1, n))
        for a in range(len(pr.models)):
            # Models outside the reported group: their own costliest scenario's states.
            kk = k if a in sc.group else max((j for j, s in enumerate(self.scenarios) if a in s.group), key=lambda j: costs[j])
            v[f"X{a}"] = v[f"X{a}s{kk}"]
        sol = self._solution_from(v, x0, res, stats, dt, ok)
        sol.extras["scenario_costs"] = {s.tag + (f" models={s.group}" if len(self.scenarios) > 1 else ""): c
                                        for s, c in zip(self.scenarios, costs)}
        sol.extras["x_opt"] = np.asarray(res["x"], float).copy()  # the whole NLP point, for checks
        if ok:
            sol.extras["saddle_check"] = self.saddle_check(res["x"], x0, sol.cost, v["U"])
        return sol
