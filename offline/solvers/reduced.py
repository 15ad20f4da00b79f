"""Nominal collocation with the kinematic states eliminated (a smaller, exactly equivalent NLP).

On one LGL interval the collocated trajectory is a polynomial and every defect row
holds at every node (thesis §4.3, eq. 4.29–4.32). A state whose right-hand side is
another state, ẋ_j = x_i (a joint velocity next to its angle, the ẏ of an input filter
next to its y), therefore satisfies X_j = X_i D_Tᵀ at every node: X_j is not a free
variable, and its defect row is identically zero once it is substituted. A clock state
(ẋ = 1) is exactly x(0) + t. Substituting both

* removes those variables and their defect rows; the initial condition of X_j stays,
  as the linear row (X_i D_Tᵀ)(0) = x0_j, and its bounds become linear rows;
* leaves the feasible set, the cost and the optimum unchanged (same polynomials);
* shrinks the dense block of the KKT system. With one interval the LGL differentiation
  matrix couples all nodes, so MUMPS factors an essentially dense matrix whose size is
  (free states + controls)·N + defect rows; for kr5 (13 states, 6 of them free) that is
  613 rather than 973 rows at N = 30, a quarter of the factorisation flops.

On a mesh of several intervals, a shared end node is collocated from both sides: X_j
is taken from the first row that collocates each node and the second row stays as a
linear continuity condition on X_i, so the NLP is again the original one.

Detection is structural: row i of the expanded right-hand side must be exactly the
symbol x_j (or the constant 1 for a clock); nothing is assumed about a model's names.

This module implements the nominal solver only (``ReducedNominal``). The MCP
formulation needs the same substitution inside its inner Lagrangian (gradients with
respect to the free states); see docs/TEAM_NOTES.md, Requests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from offline.problem import Model
from offline.solvers.nominal import Nominal, NominalSolver


@dataclass(frozen=True)
class KinematicStructure:
    """Which states of a model are eliminated and how.

    ``free``: indices of the states kept as variables; ``derived``: pairs (j, i) where
    the model says ẋ_i = x_j, so x_j = d/dt x_i with x_i free; ``clocks``: states with
    ẋ = 1.
    """

    free: tuple[int, ...]
    derived: tuple[tuple[int, int], ...]  # (j, i): x_j = d/dt x_i, x_i free
    clocks: tuple[int, ...]


def kinematic_structure(model: Model) -> KinematicStructure:
    """Find rows ẋ_i = x_j (j then derived from the free x_i) and clock rows ẋ_i = 1."""
    f = model.f.expand()
    x, u, w, th, t = f.sx_in()
    xdot = f(x, u, w, th, t)
    nx = model.nx
    derived: dict[int, int] = {}
    clocks: list[int] = []
    for i in range(nx):
        e = xdot[i]
        if e.is_constant() and float(ca.evalf(e)) == 1.0:
            clocks.append(i)
            continue
        if e.is_symbolic():
            for j in range(nx):
                if j != i and ca.is_equal(e, x[j]) and j not in derived:
                    derived[j] = i
                    break
    # A derived state's source must itself be free (no chains q → v → a here).
    for j in list(derived):
        if derived[j] in derived or derived[j] in clocks:
            del derived[j]
    gone = set(derived) | set(clocks)
    free = tuple(k for k in range(nx) if k not in gone)
    return KinematicStructure(free=free, derived=tuple(sorted(derived.items())), clocks=tuple(clocks))


class ReducedNominal(Nominal):
    """The nominal solver on the reduced NLP (same problem, fewer variables)."""

    kind: Literal["nominal"] = "nominal"

    def build(self, problem) -> "ReducedNominalSolver":
        return ReducedNominalSolver(self, problem)


class ReducedNominalSolver(NominalSolver):
    name = "nominal"

    def _full_states(self, a: int) -> tuple[ca.MX, KinematicStructure, list, list, list]:
        """Free-state variables of model ``a`` and the full state matrix built from them.

        Returns (X_full, structure, extra constraints, lbg, ubg); the extra rows are the
        bounds of derived states and the continuity rows of shared mesh nodes.
        """
        m = self.problem.models[a]
        ks = kinematic_structure(m)
        col = self.col
        n = col.n
        free = list(ks.free)
        Xf = self.x.add(f"X{a}", len(free), n, m.x_lb[free], m.x_ub[free])
        rows_of = {k: Xf[r, :] for r, k in enumerate(free)}
        D = np.asarray(col.D)
        first = np.unique(col.rows, return_index=True)[1]  # first collocation row of each node
        D1 = ca.DM(D[first])  # (n, n)
        dup = np.setdiff1d(np.arange(len(col.rows)), first)
        g, lbg, ubg = [], [], []
        for j, i in ks.derived:
            rows_of[j] = ca.mtimes(rows_of[i], D1.T)
            if len(dup):  # shared mesh nodes: the other side's derivative must agree
                c = ca.mtimes(rows_of[i], ca.DM(D[dup]).T) - rows_of[j][:, col.rows[dup]]
                g.append(c.T)
                lbg.append(np.zeros(len(dup)))
                ubg.append(np.zeros(len(dup)))
            lo, hi = m.x_lb[j], m.x_ub[j]
            if np.isfinite(lo) or np.isfinite(hi):
                g.append(rows_of[j].T)
                lbg.append(np.full(n, lo))
                ubg.append(np.full(n, hi))
        x0_full = ca.mtimes(ca.DM(m.lift), self.x0)
        for k in ks.clocks:
            rows_of[k] = x0_full[k] + ca.DM(col.t).T
        X = ca.vertcat(*[rows_of[k] for k in range(m.nx)])
        return X, ks, g, lbg, ubg

    def _define(self):
        pr, col = self.problem, self.col
        U = self._controls()
        W = ca.DM.zeros(pr.nw, col.n)
        TH = ca.DM(np.tile(pr.theta_nominal[:, None], (1, col.n)))
        g, lbg, ubg, costs = [], [], [], []
        self._structures, self._full = [], []
        for a, m in enumerate(pr.models):
            X, ks, ge, le, ue = self._full_states(a)
            self._structures.append(ks)
            self._full.append(X)
            sources = {i for _, i in ks.derived}  # rows ẋ_i = x_j hold identically once x_j = D x_i
            keep = [k for k in range(m.nx) if k not in sources and k not in ks.clocks]
            d = col.defects(m, X, U, W, TH)[keep, :]
            init_rows = [k for k in range(m.nx) if k not in ks.clocks]
            init = self._initial(a, X)[init_rows]
            dyn = ca.vertcat(ca.vec(d), init)
            g += [dyn] + ge
            lbg += [np.zeros(dyn.size1())] + le
            ubg += [np.zeros(dyn.size1())] + ue
            costs.append(col.cost(m, X, U, W))
        self._full_fn = ca.Function("full_states", [self.x.vec(), self.x0], self._full)
        return self._aggregate(costs, g, lbg, ubg), g, lbg, ubg

    def _guess(self, warm, x0):
        g = super()._guess(warm, x0)
        for a, ks in enumerate(self._structures):
            g[f"X{a}"] = np.asarray(g[f"X{a}"])[list(ks.free), :]
        return g

    def _solution(self, x0, res, stats, dt, ok):
        v = self.x.unpack(res["x"])
        full = self._full_fn.call([res["x"], x0])
        for a, X in enumerate(full):
            v[f"X{a}"] = np.asarray(X, float)
        return self._solution_from(v, x0, res, stats, dt, ok)
