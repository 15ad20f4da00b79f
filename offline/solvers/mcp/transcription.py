"""The MCP game's NLP: the square transcription and the inner problems' first-order
conditions, one scenario per (model group, θ) (thesis §4.3, eq. 4.23–4.41).

Every scenario has its own adversary W (and Θ), states, costates Λ, ν and bound
multipliers μ±; the outer problem minimises the largest scenario cost subject to the
collocated dynamics, ∇ℒ = 0 in the inner variables and the relaxed complementarity
μ·slack ≤ ε (thesis eq. 6.38–6.39).
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass

import casadi as ca
import numpy as np

from offline.problem import RobustProblem, SpecError
from offline.solvers.base import node0_extrapolation, square_control_modes, square_rows
from offline.solvers.collocated import CollocatedSolver


@dataclass
class Scenario:
    """One inner maximisation: a group of models, its adversary W and its θ (fixed or free)."""

    group: list[int]
    theta: np.ndarray | None  # constant θ, or None when Θ is a variable (theta_mode="nodes", or a signal)
    tag: str
    cost: object = None
    lag: object = None
    dyn: object = None
    z_blocks: tuple[str, ...] = ()  # layout blocks of the inner variables (X…, W, Θ)
    free_blocks: tuple[str, ...] = ()  # bounded adversary blocks among them
    blocks: dict | None = None  # every layout block of the scenario, by its name without the index
    signal_no: int | None = None  # which θ(t) signal, fixed at the nodes through the variable bounds (theta_rounds)

    @property
    def signal(self) -> bool:
        return self.signal_no is not None


def theta_vertices(problem: RobustProblem) -> list[np.ndarray]:
    """θ nominal, then every vertex of the box [θ_lb, θ_ub] (duplicates removed)."""
    lo, hi = problem.bounds("theta")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise SpecError(
            f"theta_mode: 'vertices' needs finite theta bounds, got theta_lb={lo.tolist()}, theta_ub={hi.tolist()}; "
            "use theta_mode='nodes'"
        )
    if len(lo) > 6:
        raise SpecError(f"theta_mode: 'vertices' enumerates 2^q vertices, q = {len(lo)} is too many (≤ 6); use 'nodes'")
    out = [problem.theta_nominal]
    for corner in itertools.product(*zip(lo, hi)):
        c = np.asarray(corner, float)
        if not any(np.allclose(c, o) for o in out):
            out.append(c)
    return out


class SquareGame(CollocatedSolver):
    """The MCP NLP on the square transcription; :class:`~offline.solvers.mcp.solver.MCPSolver`
    adds the guesses, the result and the checks.

    ``signals``: θ(t) signal scenarios per model group (``theta_rounds``), each a Θ block
    whose values the caller fixes through the variable bounds (:meth:`signal_bounds`).
    """

    def __init__(self, spec, problem: RobustProblem, signals: int = 0) -> None:
        self.signals = signals
        super().__init__(spec, problem)

    def _setup_nodes(self) -> None:
        """Collocated rows and the node-0 extrapolation (see :meth:`_defects`): the
        disturbance and control values at the one node that is not collocated come from
        the polynomial through the others, so every trajectory stays one smooth polynomial."""
        lgl = self.problem.transcription
        self.keep = square_rows(lgl)
        self.extrap = node0_extrapolation(lgl)

    def full_nodes(self, V):
        """Node values on all nodes from values on nodes 1 … n − 1 (CasADi or numpy)."""
        N = self.problem.transcription.nodes
        if isinstance(V, np.ndarray):
            return np.hstack([V[:, : N - 1] @ self.extrap[:, None], V])
        return ca.horzcat(ca.mtimes(V[:, : N - 1], ca.DM(self.extrap)), V)

    def _defects(self, m, X, U, Wc, THc):
        """ẋ − f at every node but the first of each interval (one row per unknown node).

        Collocating all N LGL nodes of an interval and also fixing its first value gives
        N + 1 conditions per state on a polynomial with N coefficients (D has rank N − 1).
        In a nominal solve the control absorbs those nx extra conditions; in the inner
        problem (u fixed) the disturbance would have to, so w = 0 would not be feasible
        there. Without the first row of every interval the system is square: X is a
        function of (U, W, Θ), and the inner problem is a maximisation over the box of (W, Θ).
        """
        return self.col.defects(m, X, U, self.full_nodes(Wc), self.full_nodes(THc), keep=self.keep)

    def _groups(self) -> list[list[int]]:
        n = len(self.problem.models)
        return [[a] for a in range(n)] if self.problem.spec.aggregate == "max" else [list(range(n))]

    def _scenarios(self) -> list[Scenario]:
        """Constant-θ scenarios of every group, then the θ(t) signals, signal by signal.

        Signals come last so that a solver with one more signal keeps every earlier
        scenario's index, and with it the names of its blocks: a warm start from the
        previous round then hands each scenario its own values.
        """
        pr = self.problem
        out, signal_groups = [], []
        for group in self._groups():
            uses_theta = any(pr.models[a].uses_theta for a in group)
            if not uses_theta:
                out.append(Scenario(group, pr.theta_nominal, "theta=nominal"))
            elif self.spec.theta_mode == "nodes":
                out.append(Scenario(group, None, "theta free"))
            else:
                for th in theta_vertices(pr):
                    out.append(Scenario(group, th, f"theta={np.round(th, 6).tolist()}"))
            if uses_theta:
                signal_groups.append(group)
        for j in range(self.signals):
            out += [Scenario(group, None, f"theta(t) #{j + 1}", signal_no=j) for group in signal_groups]
        return out

    def _bounded(self, name: str, var, lo: np.ndarray, hi: np.ndarray, g, lbg, ubg):
        """Multipliers and relaxed complementarity for a box-bounded adversary variable
        (thesis eq. 6.39). Returns the term to add to the inner Lagrangian."""
        n, eps = var.size2(), self.spec.eps
        term = 0
        for side, bound in (("L", lo), ("U", hi)):
            finite = np.isfinite(bound)
            if not finite.any():
                continue
            mu = self.x.add(f"MU{side}{name}", len(bound), n, 0.0, np.where(finite, np.inf, 0.0)[:, None])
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
        self._setup_nodes()
        n1 = col.n - 1
        U = self._controls()
        w_lo, w_hi = pr.bounds("w")
        th_lo, th_hi = pr.bounds("theta")
        g, lbg, ubg = [], [], []
        # The control at node 0 is not collocated either: its top Legendre mode is zero (the
        # same extrapolation as w), and with ``control_modes`` a few more modes are.
        self._limit_modes(U, square_control_modes(pr.transcription.nodes, self.spec.control_modes), g, lbg, ubg)
        self.scenarios = self._scenarios()
        for k, sc in enumerate(self.scenarios):
            first_block = len(self.x.blocks)
            W = self.x.add(f"W{k}", pr.nw, n1, w_lo, w_hi)
            if sc.theta is None:
                # a θ(t) signal is this block with lbx = ubx (IPOPT drops fixed variables)
                TH = self.x.add(f"TH{k}", pr.ntheta, n1, th_lo, th_hi)
            else:
                TH = ca.DM(np.tile(sc.theta[:, None], (1, n1)))
            J, lag, xs, dyns = 0, 0, [], []
            for a in sc.group:
                m = pr.models[a]
                X = self._model_states(a, f"s{k}")
                xs.append(X)
                d = self._defects(m, X, U, W, TH)
                init = self._initial(a, X)
                dyn = ca.vertcat(ca.vec(d), init)
                dyns.append(dyn)
                g.append(dyn)
                lbg.append(np.zeros(dyn.size1()))
                ubg.append(np.zeros(dyn.size1()))
                lam = self.x.add(f"LAM{a}s{k}", m.nx, d.size2())
                nu = self.x.add(f"NU{a}s{k}", m.nx, 1)
                J = J + col.cost(m, X, U, self.full_nodes(W))
                lag = lag + ca.dot(ca.vec(lam), ca.vec(d)) + ca.dot(nu, init)
            lag = lag + J + self._bounded(f"W{k}", W, w_lo, w_hi, g, lbg, ubg)
            stat = [ca.vec(ca.gradient(lag, X)) for X in xs] + [ca.vec(ca.gradient(lag, W))]
            if sc.theta is None and not sc.signal:
                lag = lag + self._bounded(f"TH{k}", TH, th_lo, th_hi, g, lbg, ubg)
                stat.append(ca.vec(ca.gradient(lag, TH)))
            s = ca.vertcat(*stat)
            g.append(s)
            lbg.append(np.zeros(s.size1()))
            ubg.append(np.zeros(s.size1()))
            sc.cost, sc.lag, sc.dyn = J, lag, ca.vertcat(*dyns)
            free_th = (f"TH{k}",) if sc.theta is None and not sc.signal else ()
            sc.z_blocks = tuple(f"X{a}s{k}" for a in sc.group) + (f"W{k}",) + free_th
            sc.free_blocks = (f"W{k}",) + free_th
            # generic name (the scenario index dropped: "LAM1s4" → "LAM1", "MULW4" → "MULW") → block
            sc.blocks = {re.fullmatch(rf"(.*?)s?{k}", nm).group(1): nm for nm in list(self.x.blocks)[first_block:]}
        if len(self.scenarios) == 1:
            f = self.scenarios[0].cost
        else:
            f = self.x.add("tau", 1, 1)
            for sc in self.scenarios:
                g.append(f - sc.cost)
                lbg.append(np.zeros(1))
                ubg.append(np.full(1, np.inf))
        self.scenario_cost = ca.Function("scenario_cost", [self.x.vec(), self.x0], [sc.cost for sc in self.scenarios])
        return f, g, lbg, ubg

    def signal_bounds(self, signals) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds with each signal scenario's Θ block held at its signal's node
        values (lbx = ubx); ``signals[j]`` is signal j, (q × n − 1)."""
        lb, ub = self.x.lb.copy(), self.x.ub.copy()
        for k, sc in enumerate(self.scenarios):
            if sc.signal:
                o, r, c = self.x.blocks[f"TH{k}"]
                lb[o:o + r * c] = ub[o:o + r * c] = np.asarray(signals[sc.signal_no], float).ravel(order="F")
        return lb, ub
