"""Certified open-loop minimax by scenario exchange.

    min_u max_{(w, θ) ∈ S} agg_α J_α(u, w, θ)   (epigraph: min τ s.t. τ ≥ agg_α J_α(s) ∀ s ∈ S)

S is a finite, growing set of concrete adversaries (piecewise-constant (w, θ) on the
fine grid of :mod:`offline.finegrid`). Each round solves the epigraph NLP, computes the
best response to its u on the same fine grid (:class:`offline.certify.BestResponse`),
and adds it to S, until best response − τ ≤ tol·|best response|. Because the scenario
costs and the best response use one discretisation, τ is a lower bound on the min-max
value of that discretisation and the best response an upper bound on the control's
worst case: a small gap certifies the control. The control itself is the LGL
polynomial through its node values, bounded at every fine-grid stage time.
"""

from __future__ import annotations

import time
from typing import Literal

import casadi as ca
import numpy as np
from pydantic import Field

from offline.certify import Scenario, best_response_for
from offline.collocation import interpolate
from offline.problem import RobustProblem
from offline.resim import simulate
from offline.solution import Solution, relative_gap
from offline.solvers.base import Layout, SolverSpec, ipopt_options, run_ipopt, succeeded


class Exchange(SolverSpec):
    """Scenario-exchange minimax solver with a fine-grid certificate."""

    kind: Literal["exchange"] = "exchange"
    gap_tol: float = Field(1e-3, gt=0, lt=1, description="Stop when (best response − bound)/|best response| ≤ gap_tol.")
    max_rounds: int = Field(12, ge=1, le=100, description="Round cap; reaching it leaves the result not_certified.")
    intervals: int = Field(150, ge=150, le=5000, description="Pieces of the fine grid for scenarios and best responses.")
    substeps: int = Field(2, ge=1, le=20, description="RK4 steps per fine-grid piece.")
    graph: Literal["auto", "sx", "mx"] = Field(
        "auto",
        description="Expression graph of the epigraph NLP: 'sx' inlines every piece (fastest for small models), "
        "'mx' maps one piece function over the grid (far smaller graphs for robot dynamics); 'auto' picks "
        "sx below 200k inlined dynamics instructions per scenario.",
    )

    def build(self, problem: RobustProblem) -> "ExchangeSolver":
        return ExchangeSolver(self, problem)


class ExchangeSolver:
    name = "exchange"

    def __init__(self, spec: Exchange, problem: RobustProblem) -> None:
        self.spec = spec
        self.problem = problem
        self.br = best_response_for(problem, intervals=spec.intervals, substeps=spec.substeps,
                                    random_starts=spec.certify_starts)
        self.grid = self.br.grid
        lgl = problem.transcription
        self.t = lgl.times(problem.horizon)
        self.L = lgl.interpolation(problem.horizon, self.grid.stage_times.ravel())  # (M·ns, N)
        self._outer: dict[int, dict] = {}
        self.graph = spec.graph if spec.graph != "auto" else self._auto_graph()
        self._sym = ca.SX if self.graph == "sx" else ca.MX
        self._phi = [fm.phi.expand() if self.graph == "sx" else fm.phi for fm in self.br.fms]

    def _auto_graph(self) -> str:
        """SX for small dynamics. Per scenario, toy2d inlines about 3·10⁴ instructions and
        biped3 about 2·10⁵. A biped3 exchange solve on SX graphs did not finish in
        20 min; on MX it built in 13 s and ran 4 rounds in 55 s (N = 15)."""
        per_eval = sum(int(m.f.expand().n_instructions()) for m in self.problem.models)
        inlined = per_eval * self.grid.intervals * self.grid.substeps * 4
        return "sx" if inlined < 200_000 else "mx"

    # -- the epigraph NLP over k scenarios (built once per k, reused) -------------------
    def _outer_nlp(self, k: int) -> dict:
        if k in self._outer:
            return self._outer[k]
        pr, g_ = self.problem, self.grid
        M, N, m = g_.intervals, len(self.t), pr.nu
        # Pure SX: pieces inline, and the running cost is carried as shooting states C so
        # that no constraint row touches every piece (a dense row made CasADi's derivative
        # set-up ten times slower here).
        X = Layout("x", self._sym)
        u_lo, u_hi = pr.bounds("u")
        U = X.add("U", m, N, u_lo, u_hi)
        tau = X.add("tau", 1, 1)
        P = Layout("p", self._sym)
        x0 = P.add("x0", pr.nominal.nx, 1)
        # Stage controls are variables of their own, tied to the node values linearly:
        # each piece's dynamics then touch only its own columns (a sparse Hessian).
        ust = X.add("US", m * g_.n_stage, M, np.tile(u_lo, g_.n_stage)[:, None], np.tile(u_hi, g_.n_stage)[:, None])
        T0 = ca.DM(g_.starts).T
        g, lbg, ubg = [], [], []
        tie = ca.vec(ust) - ca.vec(ca.mtimes(U, ca.DM(self.L).T))
        g.append(tie)
        lbg.append(np.zeros(tie.size1()))
        ubg.append(np.zeros(tie.size1()))
        for s in range(k):
            W = P.add(f"W{s}", pr.nw, M)
            TH = P.add(f"TH{s}", pr.ntheta, M)
            costs = []
            for a, fm in enumerate(self.br.fms):
                Z = X.add(f"Z{s}_{a}", fm.model.nx, M, fm.model.x_lb, fm.model.x_ub)
                C = X.add(f"C{s}_{a}", 1, M)
                xa0 = ca.mtimes(ca.DM(fm.model.lift), x0)
                xf, run = self._phi[a].map(M)(ca.horzcat(xa0, Z[:, :-1]), ust, W, TH, T0)
                shoot = ca.vertcat(ca.vec(xf - Z), ca.vec(ca.horzcat(self._sym(1, 1), C[:, :-1]) + run - C))
                g.append(shoot)
                lbg.append(np.zeros(shoot.size1()))
                ubg.append(np.zeros(shoot.size1()))
                costs.append(C[0, -1] + pr.terminal_cost(fm.model, Z[:, -1]))
            bounds = [sum(costs)] if pr.spec.aggregate == "sum" else costs
            for c in bounds:
                g.append(tau - c)
                lbg.append(np.zeros(1))
                ubg.append(np.full(1, np.inf))
        nlp = {"x": X.vec(), "p": P.vec(), "f": tau, "g": ca.vertcat(*g)}
        solver = ca.nlpsol(f"exchange{k}", "ipopt", nlp, ipopt_options(self.spec))
        built = {"solver": solver, "X": X, "P": P, "nlp": nlp, "lbg": np.concatenate(lbg), "ubg": np.concatenate(ubg)}
        self._outer[k] = built
        return built

    # -- helpers ----------------------------------------------------------------------------
    def _nominal_scenario(self) -> Scenario:
        M = self.grid.intervals
        w0 = np.clip(np.zeros((M, self.problem.nw)), *self.problem.bounds("w"))
        return Scenario(w0, np.tile(self.problem.theta_nominal, (M, 1)))

    def _scenario_from_nodes(self, sol: Solution) -> Scenario:
        """A warm start's node (w, θ) held piecewise constant on the fine grid."""
        mid = self.grid.starts + self.grid.dt / 2
        w = np.clip(interpolate(sol.t, sol.w, mid), *self.problem.bounds("w"))
        th = np.clip(interpolate(sol.t, sol.theta, mid), *self.problem.bounds("theta"))
        return Scenario(w, th)

    def _guess(self, built, U, tau, scenarios, x0, prev: dict | None = None) -> np.ndarray:
        """Initial point: the previous round's solution where it has the block (same U,
        so its scenario states stand), a forward simulation for each new scenario."""
        vals = dict(prev or {})
        vals.update({"U": U, "tau": np.array([[tau]])})
        ust = vals.setdefault("US", self.br.controls(self.t, U.T))
        for s, sc in enumerate(scenarios):
            if f"Z{s}_0" in vals:
                continue
            _, _, states = self.br.evaluate(x0, ust, sc)
            for a, xs in enumerate(states):
                vals[f"Z{s}_{a}"] = xs[1:].T
                vals[f"C{s}_{a}"] = self._running_costs(a, xs, ust, sc)
        return np.clip(built["X"].pack(vals), built["X"].lb, built["X"].ub)

    def _running_costs(self, a: int, xs: np.ndarray, ust: np.ndarray, sc: Scenario) -> np.ndarray:
        """Cumulative running cost along a simulated trajectory (initial guess for C)."""
        _, run = self.br.fms[a].mapped(xs[:-1].T, ust, sc.w.T, sc.theta.T, self.grid.starts[None, :])
        return np.cumsum(run.full(), axis=1)

    # -- solve --------------------------------------------------------------------------------
    def solve(self, x0, warm_start: Solution | None = None, sensitivity: bool = False) -> Solution:
        pr = self.problem
        x0 = pr.check_x0(x0)
        t_start = time.perf_counter()
        scenarios = [self._nominal_scenario()]
        if warm_start is not None and warm_start.success:
            U = interpolate(warm_start.t, warm_start.u, self.t).T
            scenarios.append(self._scenario_from_nodes(warm_start))
        else:
            U = np.zeros((pr.nu, len(self.t)))
        tau = 0.0
        iters, br_iters, rounds = 0, 0, 0
        status, message, best = "failed", "", None
        res = args = built = prev = None
        for rounds in range(1, self.spec.max_rounds + 1):
            built = self._outer_nlp(len(scenarios))
            pvals = {"x0": x0[:, None]}
            for s, sc in enumerate(scenarios):
                pvals[f"W{s}"] = sc.w.T
                pvals[f"TH{s}"] = sc.theta.T
            args = {
                "x0": self._guess(built, U, tau, scenarios, x0, prev), "p": built["P"].pack(pvals),
                "lbx": built["X"].lb, "ubx": built["X"].ub, "lbg": built["lbg"], "ubg": built["ubg"],
            }
            res, stats, _ = run_ipopt(built["solver"], **args)
            iters += int(stats.get("iter_count", 0))
            if not succeeded(stats) or not np.all(np.isfinite(res["x"])):
                message = f"epigraph NLP failed in round {rounds}: {stats.get('return_status')}"
                status = "failed"
                break
            v = prev = built["X"].unpack(res["x"])
            U, tau = v["U"], float(v["tau"][0, 0])
            # Screen cheaply from the known scenarios; certify only with the full multi-start.
            best = self.br.solve(x0, self.t, U.T, extra_starts=scenarios[-1:], full=False)
            br_iters += best.iterations
            gap = relative_gap(best.cost, tau)
            if gap <= self.spec.gap_tol:
                best = self.br.solve(x0, self.t, U.T, extra_starts=scenarios[1:], full=True)
                br_iters += best.iterations
                gap = relative_gap(best.cost, tau)
            if gap <= self.spec.gap_tol:
                status, message = "certified", f"certified in {rounds} rounds (gap {gap:.2e})"
                break
            scenarios.append(best.scenario)
            status, message = "not_certified", f"round cap {self.spec.max_rounds} reached (gap {gap:.2e})"
        elapsed = time.perf_counter() - t_start
        if status == "failed" or best is None:
            n = len(self.t)
            return Solution(
                solver=self.name, x0=x0, t=self.t.copy(), x=[np.full((n, m.nx), np.nan) for m in pr.models],
                u=np.full((n, pr.nu), np.nan), w=np.full((n, pr.nw), np.nan), theta=np.full((n, pr.ntheta), np.nan),
                cost=float("nan"), status="failed", iterations=iters, solve_time_s=elapsed, message=message,
            )
        sol = self._solution(x0, U, tau, best, status, message, iters, elapsed)
        sol.extras.update({"rounds": rounds, "best_response_iterations": br_iters, "scenarios": len(scenarios)})
        if sensitivity:
            sol.sensitivity = self._sensitivity(built, args, res, x0)
        return sol

    def _sensitivity(self, built: dict, args: dict, res: dict, x0: np.ndarray, eps: float = 1e-4) -> np.ndarray:
        """∂u/∂x₀ at the nodes for the final epigraph NLP with its scenarios held fixed, by
        central differences of warm-started re-solves. (The KKT-system sensitivity used by
        the collocated solvers disagreed with finite differences here: several scenario
        bounds are active at a minimax point and the active set is degenerate.)"""
        o, r, c = built["X"].blocks["U"]
        nx = len(x0)
        out = np.zeros((c, r, nx))
        p0 = np.asarray(args["p"], float)
        for j in range(nx):
            cols = []
            for sign in (1.0, -1.0):
                p = p0.copy()
                p[j] += sign * eps
                kw = dict(args, p=p, x0=res["x"], lam_x0=res["lam_x"], lam_g0=res["lam_g"])
                rr, stats, _ = run_ipopt(built["solver"], **kw)
                if not succeeded(stats):
                    return None
                cols.append(rr["x"][o : o + r * c].reshape(c, r))
            out[:, :, j] = (cols[0] - cols[1]) / (2 * eps)
        return out

    def _solution(self, x0, U, tau, best, status, message, iters, elapsed) -> Solution:
        """Node values under the worst scenario from an independent fine RK4
        (:func:`offline.resim.simulate`); the defect compares it with the fine grid the
        certificate was computed on, at the grid's piece boundaries."""
        pr, g_ = self.problem, self.grid
        sc = best.scenario
        bounds_t = np.append(g_.starts, pr.horizon)
        u_lo, u_hi = pr.bounds("u")
        sig_u = lambda tt: np.clip(interpolate(self.t, U.T, tt), u_lo, u_hi)  # noqa: E731
        sig_w = lambda tt: sc.w[g_.piece_of(tt)]  # noqa: E731
        sig_th = lambda tt: sc.theta[g_.piece_of(tt)]  # noqa: E731
        out_t = np.union1d(self.t, bounds_t)
        xs, defect = [], 0.0
        for a, m in enumerate(pr.models):
            y = simulate(m, m.lift @ x0, pr.horizon, sig_u, sig_w, sig_th, out_t, breaks=bounds_t,
                         steps=8 * g_.intervals * g_.substeps)
            xs.append(y[np.searchsorted(out_t, self.t)])
            defect = max(defect, float(np.max(np.abs(y[np.searchsorted(out_t, bounds_t)] - best.states[a]))))
        idx_nodes = g_.piece_of(self.t)
        return Solution(
            solver=self.name, x0=x0, t=self.t.copy(), x=xs, u=U.T.copy(), w=sc.w[idx_nodes].copy(),
            theta=sc.theta[idx_nodes].copy(), cost=tau, worst_case_cost=best.cost, gap=relative_gap(best.cost, tau),
            status=status, iterations=iters, solve_time_s=elapsed, message=message, defect=defect,
            u_bounds=pr.bounds("u"),
        )
