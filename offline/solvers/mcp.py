"""The thesis's robust formulation (§4.3, eq. 4.23–4.41; relaxation eq. 6.38–6.39).

The inner maximisation over (w, θ) is replaced by its discrete first-order conditions:
with the inner Lagrangian

    ℒ = J(X, U, W, Θ) + Σ_α ⟨Λ_α, Ẋ_α − f_α⟩ + ⟨ν_α, X_α(0) − x0_α⟩
        + ⟨μ⁻, Θ − θ_lb⟩ + ⟨μ⁺, θ_ub − Θ⟩   (same for bounded w),

the outer problem minimises J subject to the collocated dynamics, ∇_X ℒ = 0 (costate
equations), ∇_W ℒ = 0 and ∇_Θ ℒ = 0 (stationarity), μ± ≥ 0 and the relaxed
complementarity μ⁻·(Θ − θ_lb) ≤ ε, μ⁺·(θ_ub − Θ) ≤ ε. The conditions are necessary,
not sufficient, so the claimed cost can lie below the true worst case of the control;
``certify`` reports by how much.

With ``aggregate = "max"`` every model gets its own adversary (max_w max_α J_α =
max_α max_w J_α) and the outer problem is an epigraph over models; with ``sum`` one
adversary acts on the concatenated models (thesis eq. 5.36).
"""

from __future__ import annotations

from typing import Literal

import casadi as ca
import numpy as np
from pydantic import Field

from offline.problem import RobustProblem
from offline.solvers.nominal import CollocatedSolver, CollocatedSpec


class MCP(CollocatedSpec):
    """First-order (complementarity) robust solver of thesis §4.3."""

    kind: Literal["mcp"] = "mcp"
    eps: float = Field(1e-6, gt=0, le=1, description="Complementarity relaxation ε in Gᵢ·Hᵢ ≤ ε (thesis eq. 6.39).")

    def build(self, problem: RobustProblem) -> "MCPSolver":
        return MCPSolver(self, problem)


class MCPSolver(CollocatedSolver):
    name = "mcp"

    _nominal = None

    def _groups(self) -> list[list[int]]:
        n = len(self.problem.models)
        return [[a] for a in range(n)] if self.problem.spec.aggregate == "max" else [list(range(n))]

    def _bounded(self, name: str, g_idx: int, var, lo: np.ndarray, hi: np.ndarray, g, lbg, ubg):
        """Multipliers and relaxed complementarity for a box-bounded adversary variable.

        Returns the term to add to the inner Lagrangian.
        """
        n, eps = self.col.n, self.spec.eps
        term = 0
        for side, bound in (("L", lo), ("U", hi)):
            finite = np.isfinite(bound)
            if not finite.any():
                continue
            mu = self.x.add(f"MU{side}{name}{g_idx}", len(bound), n, 0.0, np.where(finite, np.inf, 0.0)[:, None])
            b = ca.DM(np.where(finite, bound, 0.0)).reshape((-1, 1))
            slack = (var - ca.repmat(b, 1, n)) if side == "L" else (ca.repmat(b, 1, n) - var)
            slack = slack * ca.DM(np.tile(finite[:, None].astype(float), (1, n)))
            term = term + ca.dot(ca.vec(mu), ca.vec(slack))
            prod = ca.vec(mu * slack)
            g.append(prod)
            lbg.append(np.full(prod.size1(), -np.inf))
            ubg.append(np.full(prod.size1(), eps))
        return term

    def _define(self):
        pr, col = self.problem, self.col
        U = self._controls()
        w_lo, w_hi = pr.bounds("w")
        th_lo, th_hi = pr.bounds("theta")
        g, lbg, ubg, group_costs = [], [], [], []
        self.groups = self._groups()
        for gi, group in enumerate(self.groups):
            W = self.x.add(f"W{gi}", pr.nw, col.n, w_lo, w_hi)
            uses_theta = any(pr.models[a].uses_theta for a in group)
            TH = self.x.add(f"TH{gi}", pr.ntheta, col.n, th_lo, th_hi) if uses_theta else ca.DM(
                np.tile(pr.theta_nominal[:, None], (1, col.n)))
            J, lag, xs = 0, 0, []
            for a in group:
                m = pr.models[a]
                X = self._model_states(a)
                xs.append(X)
                d = col.defects(m, X, U, W, TH)
                init = self._initial(a, X)
                dyn = ca.vertcat(ca.vec(d), init)
                g.append(dyn)
                lbg.append(np.zeros(dyn.size1()))
                ubg.append(np.zeros(dyn.size1()))
                lam = self.x.add(f"LAM{a}", m.nx, d.size2())
                nu = self.x.add(f"NU{a}", m.nx, 1)
                Ja = col.cost(m, X, U, W)
                J = J + Ja
                lag = lag + ca.dot(ca.vec(lam), ca.vec(d)) + ca.dot(nu, init)
            lag = lag + J
            lag = lag + self._bounded("W", gi, W, w_lo, w_hi, g, lbg, ubg)
            stat = [ca.vec(ca.gradient(lag, X)) for X in xs] + [ca.vec(ca.gradient(lag, W))]
            if uses_theta:
                lag_th = lag + self._bounded("TH", gi, TH, th_lo, th_hi, g, lbg, ubg)
                stat.append(ca.vec(ca.gradient(lag_th, TH)))
            s = ca.vertcat(*stat)
            g.append(s)
            lbg.append(np.zeros(s.size1()))
            ubg.append(np.zeros(s.size1()))
            group_costs.append(J)
        self.group_cost = ca.Function("group_cost", [self.x.vec(), self.x0], group_costs)
        if len(group_costs) == 1:
            return group_costs[0], g, lbg, ubg
        tau = self.x.add("tau", 1, 1)
        for c in group_costs:
            g.append(tau - c)
            lbg.append(np.zeros(1))
            ubg.append(np.full(1, np.inf))
        return tau, g, lbg, ubg

    def _ipopt_extra(self) -> dict:
        return {"expand": True}

    def _guess(self, warm, x0):
        if warm is None:
            # Cold start from the nominal optimum (w = 0, θ nominal, multipliers 0): from a
            # constant guess IPOPT failed at N = 50 on toy2d; from here it converges.
            if self._nominal is None:
                from offline.solvers.nominal import Nominal

                self._nominal = Nominal(certify=False, max_iter=self.spec.max_iter, tol=self.spec.tol).build(self.problem)
            nominal = self._nominal.solve(x0)
            warm = nominal if nominal.success else None
        g = super()._guess(warm, x0)
        for gi in range(len(self.groups)):
            g.setdefault(f"W{gi}", g["W"])
            g.setdefault(f"TH{gi}", g["TH"])
        return g

    def _solution(self, x0, res, stats, dt, ok):
        v = self.x.unpack(res["x"])
        # Report the adversary of the costliest group (max) or the shared one (sum).
        costs = [float(c) for c in self.group_cost.call([res["x"], x0])]
        gi = int(np.argmax(costs))
        v["W"] = v[f"W{gi}"]
        if f"TH{gi}" in v:
            v["TH"] = v[f"TH{gi}"]
        return self._solution_from(v, x0, res, stats, dt, ok)
