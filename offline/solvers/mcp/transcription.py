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
from offline.pieces import PieceGraph
from offline.solvers.mcp.pieces import NodePieces, comp_piece, extrapolation_matrix

#: Instructions of one evaluation of the models' dynamics from which ``graph="auto"``
#: builds the MX NLP over per-node SX functions instead of the expanded SX one.
MX_FROM_INSTRUCTIONS = 1000


def auto_graph(problem: RobustProblem) -> str:
    """'sx' (the whole NLP expanded) for small dynamics, 'mx' (per-node SX functions in an
    MX graph, :mod:`~offline.solvers.mcp.pieces`) from ``MX_FROM_INSTRUCTIONS`` on: the
    expanded NLP's exact Hessian holds third derivatives of f inlined at every node."""
    size = sum(int(m.f.expand().n_instructions()) for m in problem.models)
    return "sx" if size < MX_FROM_INSTRUCTIONS else "mx"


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
    ``graph``: 'sx' (the NLP expanded whole) or 'mx' (per-node SX pieces,
    :mod:`~offline.solvers.mcp.pieces`); None chooses by size (:func:`auto_graph`). Both
    give the same NLP; the choice is not a setting of the spec, so it leaves a library's
    config hash alone.
    """

    def __init__(self, spec, problem: RobustProblem, signals: int = 0, graph: str | None = None) -> None:
        if graph not in (None, "sx", "mx"):
            raise ValueError(f"graph: None (by size, auto_graph), 'sx' or 'mx', got {graph!r}")
        self.signals = signals
        self.graph = graph or auto_graph(problem)
        self._pieces: dict[int, NodePieces] = {}
        self._graph_opts: dict = {}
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
            if self.graph == "mx":
                const = np.vstack([np.tile(np.where(finite, bound, 0.0)[:, None], (1, n)),
                                   np.tile(finite[:, None].astype(float), (1, n)),
                                   np.full((1, n), 1.0 if side == "L" else -1.0)])
                prod = ca.vec(self._pg.call(comp_piece(len(bound)), ca.vertcat(mu, var), const))
            else:
                prod = ca.vec(mu * slack)
            g.append(prod)
            lbg.append(np.full(prod.size1(), -np.inf))
            ubg.append(np.full(prod.size1(), eps))
        return term

    def _define(self):
        pr, col = self.problem, self.col
        self._setup_nodes()
        self._pg = PieceGraph()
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
            stat_x, grad_w, grad_th = [], 0, 0  # graph "mx": the stationarity conditions term by term
            for a in sc.group:
                m = pr.models[a]
                X = self._model_states(a, f"s{k}")
                xs.append(X)
                lam = self.x.add(f"LAM{a}s{k}", m.nx, n1)
                nu = self.x.add(f"NU{a}s{k}", m.nx, 1)
                if self.graph == "mx":
                    d, Ja, sx, gw, gth = self._node_terms(a, X, U, W, TH, lam, nu)
                    stat_x.append(sx)
                    grad_w, grad_th = grad_w + gw, grad_th + gth
                else:
                    d, Ja = self._defects(m, X, U, W, TH), col.cost(m, X, U, self.full_nodes(W))
                init = self._initial(a, X)
                dyn = ca.vertcat(ca.vec(d), init)
                dyns.append(dyn)
                g.append(dyn)
                lbg.append(np.zeros(dyn.size1()))
                ubg.append(np.zeros(dyn.size1()))
                J = J + Ja
                lag = lag + ca.dot(ca.vec(lam), ca.vec(d)) + ca.dot(nu, init)
            lag = lag + J + self._bounded(f"W{k}", W, w_lo, w_hi, g, lbg, ubg)
            if self.graph == "mx":
                # the μ-terms of ℒ are affine in x: their gradient is exact on the MX graph
                stat = [ca.vec(sx) for sx in stat_x] + [ca.vec(grad_w + ca.gradient(lag - J, W))]
            else:
                stat = [ca.vec(ca.gradient(lag, X)) for X in xs] + [ca.vec(ca.gradient(lag, W))]
            if sc.theta is None and not sc.signal:
                lag = lag + self._bounded(f"TH{k}", TH, th_lo, th_hi, g, lbg, ubg)
                if self.graph == "mx":
                    stat.append(ca.vec(grad_th + ca.gradient(lag - J, TH)))
                else:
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
        if self.graph == "mx":
            if self._checks is not None:  # the base class would append them after IPOPT's derivatives are built
                g.append(self._checks[0])
                lbg.append(self._checks[1])
                ubg.append(self._checks[2])
                self._checks = None
            others = [e for sc in self.scenarios for e in (sc.cost, sc.lag, sc.dyn)]
            f, gv, others, self._graph_opts = self._pg.finish(self.x.vec(), self.x0, f, ca.vertcat(*g), others)
            g = [gv]
            for k, sc in enumerate(self.scenarios):
                sc.cost, sc.lag, sc.dyn = others[3 * k: 3 * k + 3]
        self._pg = None
        self.scenario_cost = ca.Function("scenario_cost", [self.x.vec(), self.x0], [sc.cost for sc in self.scenarios])
        return f, g, lbg, ubg

    def _node_terms(self, a: int, X, U, W, TH, lam, nu):
        """Graph "mx": model ``a``'s defects, cost and its terms of the inner Lagrangian's
        gradient, from the pieces of :class:`~offline.solvers.mcp.pieces.NodePieces`.

        With ℒ = J + Σⱼ λⱼᵀ dⱼ + νᵀ(X₀ − x₀) + μ-terms, d = X Dᵀ − F and J = Σᵢ qᵢ ℓᵢ + φ:
        ∂ℒ/∂X = ∇ₓℓ·diag(q) + λD − [0, ∇ₓ(λᵀF)] + [ν, 0] + [0, ∇φ], and the cost reaches W
        through the node-0 extrapolation W_full = W E. Returns (d, J, ∂ℒ/∂X, its W and Θ
        parts without the μ-terms).
        """
        pr, col = self.problem, self.col
        m = pr.models[a]
        if a not in self._pieces:
            self._pieces[a] = NodePieces(pr, m)
        pc = self._pieces[a]
        nx, _, nw, nq = pc.sizes
        n, n1 = col.n, col.n - 1
        Dk = ca.DM(col.D[self.keep])  # rows: nodes 1 … n − 1
        E = ca.DM(extrapolation_matrix(self.extrap, n))
        Y = self._pg.call(pc.dyn, ca.vertcat(X[:, 1:], U[:, 1:], W, TH, lam), col.t[1:][None, :])
        F, gx, gw, gth = ca.vertsplit(Y, np.cumsum([0, nx, nx, nw, nq]).tolist())
        d = ca.mtimes(X, Dk.T) - F
        S = self._pg.call(pc.stage, ca.vertcat(X, U, ca.mtimes(W, E)))
        ell, lx, lw = ca.vertsplit(S, np.cumsum([0, 1, nx, nw]).tolist())
        T = self._pg.call(pc.terminal, X[:, -1])
        Q = ca.diag(ca.DM(col.q))
        J = ca.mtimes(ell, ca.DM(col.q)) + T[0, 0]
        zero_col, zero_rest = ca.DM.zeros(nx, 1), ca.DM.zeros(nx, n1)
        stat_x = (ca.mtimes(lx, Q) + ca.mtimes(lam, Dk) - ca.horzcat(zero_col, gx)
                  + ca.horzcat(nu, zero_rest) + ca.horzcat(zero_rest, T[1:, :]))
        return d, J, stat_x, ca.mtimes(ca.mtimes(lw, Q), E.T) - gw, -gth

    def signal_bounds(self, signals) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds with each signal scenario's Θ block held at its signal's node
        values (lbx = ubx); ``signals[j]`` is signal j, (q × n − 1)."""
        lb, ub = self.x.lb.copy(), self.x.ub.copy()
        for k, sc in enumerate(self.scenarios):
            if sc.signal:
                o, r, c = self.x.blocks[f"TH{k}"]
                lb[o:o + r * c] = ub[o:o + r * c] = np.asarray(signals[sc.signal_no], float).ravel(order="F")
        return lb, ub
