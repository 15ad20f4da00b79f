"""Certification: the best response of (w, θ) to a fixed control (thesis §4.3, eq. 4.24).

The MCP formulation keeps only first-order conditions of the inner maximisation, which
do not make it a maximum, so its claimed cost can sit well below what an adversary can
actually reach against its control. ``certify`` measures that: a multi-start IPOPT
maximisation of the cost over piecewise-constant (w, θ) on a fine uniform grid
(:mod:`offline.finegrid`), with the control taken from the solution's LGL interpolant
and clipped to its bounds (an actuator saturates). Every start's result is re-evaluated
by a forward simulation, so the reported worst case is the cost of a concrete
admissible (w, θ), never a solver's claim.

The maximisation is a multiple-shooting NLP by default (the states at the piece
boundaries are decisions, tied by one equality row per piece). ``method="single-shooting"``
keeps only (w, θ) as decisions: the cost is one forward run of the grid (the piece
function ``mapaccum``-ed over the pieces), its gradient CasADi's reverse mode through that
run, and the maximiser scipy's L-BFGS-B on the box of the bounds (in coordinates scaled to
it). That NLP has no state variables and no Jacobian of the dynamics; it suits a horizon
short enough for a forward run to stay well conditioned, and it cannot carry the rows of a
rate-bounded θ class.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from library_db.trajectory import interpolate
from offline.finegrid import (FineGrid, FineModel, auto_graph, fine_models, jit_available,
                              simulate_cost, stage_controls)
from offline.models.uncertainty import ThetaClass
from offline.pieces import Piece, PieceGraph, casadi_name
from offline.problem import RobustProblem
from offline.solution import Solution, relative_gap

#: the cold starts of :class:`BestResponse` by name (``cold_starts`` picks a subset)
COLD_STARTS = ("nominal", "theta_ub", "theta_lb", "random")

#: how :class:`BestResponse` maximises (its ``method``)
METHODS = ("multiple-shooting", "single-shooting")
#: single shooting's L-BFGS-B stops when an iteration gains less than this fraction of the
#: cost, or when the projected gradient of the scaled problem (box [−1, 1], cost 1 at the
#: start) is below GTOL everywhere
SINGLE_SHOOTING_FTOL, SINGLE_SHOOTING_GTOL = 1e-10, 1e-8
#: L-BFGS-B's number of stored correction pairs
SINGLE_SHOOTING_MEMORY = 10
#: smallest ratio of a θ entry's gradient to the largest at the start that still widens its
#: scale (:meth:`BestResponse._maximise_single`)
SINGLE_SHOOTING_THETA_SPREAD = 1e-4

IPOPT_QUIET = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.mumps_pivot_order": 6}


#: Instructions of one evaluation of the models' dynamics from which ``graph="auto"`` with
#: ``jit`` compiles the 'pieces' graph's own derivatives instead of the 'mx' graph.
PIECES_JIT_FROM = 1000


def certificate_graph(problem: RobustProblem, grid: FineGrid, graph: str, jit: bool) -> str:
    """The graph :class:`BestResponse` builds for its ``graph`` and ``jit`` arguments."""
    if graph != "auto":
        return graph
    chosen = auto_graph(problem, grid)
    size = sum(int(m.f.expand().n_instructions()) for m in problem.models)
    if chosen == "mx" and (not jit or size >= PIECES_JIT_FROM):
        return "pieces"  # the same NLP as 'mx', with cheaper derivatives
    return chosen


@dataclass
class Scenario:
    """A concrete adversary: piecewise-constant w (M, p) and θ (M, q) on a fine grid."""

    w: np.ndarray
    theta: np.ndarray


@dataclass
class BestResponseResult:
    cost: float
    scenario: Scenario
    model_costs: list[float]
    states: list[np.ndarray]
    iterations: int
    starts: int
    solve_time_s: float
    per_start: list[float] = field(default_factory=list)
    #: which start each entry of ``per_start`` came from ('warm', 'nominal', 'theta_ub', 'theta_lb', 'random', 'extra')
    start_kinds: list[str] = field(default_factory=list)
    per_start_iterations: list[int] = field(default_factory=list)
    #: per start, the CPU seconds of the IPOPT call ('total') and of each NLP function it
    #: evaluated ('nlp_f', 'nlp_g', 'nlp_grad_f', 'nlp_jac_g', 'nlp_hess_l'); the rest of
    #: 'total' is IPOPT's own (the linear solves). Single shooting: 'total' of the L-BFGS-B
    #: call, 'nlp_grad_f' of its cost-and-gradient evaluations, their number ('evaluations')
    #: and its stop message ('status')
    per_start_times: list[dict] = field(default_factory=list)


class BestResponse:
    """Built best-response workspace for one problem (build once, certify many controls).

    Parameters
    ----------
    problem:
        The robust problem.
    intervals, substeps:
        The fine grid (default 150 pieces, 2 RK4 steps each).
    random_starts:
        Extra random starts besides w = 0 with θ at its nominal value and at each bound.
    max_iter:
        IPOPT iteration cap per start.
    graph:
        'sx' inlines every piece into one SX NLP (small models); 'mx' maps one piece
        function over the grid (robots); 'pieces' maps it too, with IPOPT's Jacobian and
        Hessian assembled from the piece's own (:class:`offline.pieces.PieceGraph`); 'auto'
        chooses by size (:func:`offline.finegrid.auto_graph`), 'pieces' where that gives
        'mx' without ``jit``, and with ``jit`` from ``PIECES_JIT_FROM`` instructions of the
        dynamics on (there compiling CasADi's own derivatives of the mapped piece is slower).
    jit:
        Compile the piece function and its derivatives to C (with an 'mx' graph, or
        'pieces' named explicitly; gcc -O0). With 'pieces' the piece's function and Jacobian
        are shared libraries of the build cache (:func:`offline.buildcache.compiled_function`):
        compiled by the first process that needs them, loaded by later ones; its Hessian
        stays SX (:meth:`offline.pieces.Piece.build`). With 'mx' CasADi compiles them once
        per process.
        ``None`` means False: compiling is a noticeable one-off cost.
    theta_pieces:
        θ(t) is piecewise constant on this many equal pieces (must divide ``intervals``);
        ``None``: those of ``theta_class``, by default the problem's ``theta_pieces``, where 0
        means one value per grid piece.
    theta_class:
        The class of θ(t) searched (:class:`offline.models.uncertainty.ThetaClass`), the one
        the solver defends against; ``None``: the problem's pieces, no rate bound.
    cold_starts:
        Which cold starts run: 'all' (the full multi-start: w = 0 with θ at its nominal value
        ('nominal') and at each bound ('theta_ub', 'theta_lb'), plus ``random_starts`` random
        ones ('random')), or a comma-separated subset of those names, e.g. 'theta_ub' where
        a library's measurements show the others never win.
    reuse_last:
        Also start from the worst case of this workspace's previous :meth:`solve` (a library
        worker's previous point) when no ``warm`` start is given.
    ipopt:
        Extra IPOPT options by IPOPT's names (no 'ipopt.' prefix), applied after the defaults
        (checked by :func:`offline.solvers.protocol.check_ipopt_options` where a spec carries them);
        multiple shooting only.
    method:
        'multiple-shooting' (IPOPT over (w, θ) and the states at the piece boundaries) or
        'single-shooting' (L-BFGS-B over (w, θ) alone, the gradient by reverse mode through
        one forward run; ``max_iter`` caps its iterations per start; ``graph`` only chooses
        whether the piece function is compiled, with ``jit`` and 'mx'). Single shooting
        needs a θ class without a rate bound.
    """

    def __init__(self, problem: RobustProblem, *, intervals: int = 150, substeps: int = 2,
                 random_starts: int = 1, max_iter: int = 200, seed: int = 0, graph: str = "auto",
                 jit: bool | None = None, theta_pieces: int | None = None, cold_starts: str = "all",
                 reuse_last: bool = False, ipopt: dict | None = None,
                 theta_class: ThetaClass | None = None, method: str = "multiple-shooting") -> None:
        if method not in METHODS:
            raise ValueError(f"method: allowed values are {', '.join(map(repr, METHODS))}, got {method!r}")
        self.method = method
        if intervals < 150:
            raise ValueError(f"intervals: the certificate needs a fine grid of ≥ 150 pieces, got {intervals}")
        if graph not in ("auto", "sx", "mx", "pieces"):
            raise ValueError(f"graph: allowed values are 'auto', 'sx', 'mx', 'pieces', got {graph!r}")
        kinds = COLD_STARTS if cold_starts == "all" else tuple(k.strip() for k in cold_starts.split(","))
        if not kinds or any(k not in COLD_STARTS for k in kinds):
            raise ValueError(f"cold_starts: 'all' or a comma-separated subset of {', '.join(COLD_STARTS)}, "
                             f"got {cold_starts!r}")
        self.cold_starts = kinds
        self.reuse_last = bool(reuse_last)
        self.last: Scenario | None = None
        self.problem = problem
        self.grid = FineGrid(problem.horizon, intervals, substeps)
        self.theta_class = theta_class or ThetaClass()
        if theta_pieces is not None and self.theta_class.kind != "problem":
            raise ValueError("theta_pieces: give the θ pieces through theta_class or theta_pieces, not both")
        pieces = self.theta_class.pieces_for(problem) if theta_pieces is None else theta_pieces
        self.theta_step = self.theta_class.step_bound(problem)  # |θ_{k+1} − θ_k| ≤ this, or None
        self.theta_pieces = pieces or intervals
        if intervals % self.theta_pieces:
            raise ValueError(f"theta_pieces: must divide the certificate's {intervals} intervals, got {pieces}")
        if method == "single-shooting" and self.theta_step is not None and self.theta_pieces > 1 \
                and any(m.uses_theta for m in problem.models):
            raise ValueError("method: 'single-shooting' bounds only (w, θ) themselves; a rate-bounded θ class "
                             "needs 'multiple-shooting'")
        self.graph = certificate_graph(problem, self.grid, graph, bool(jit))
        if jit and self.graph not in ("mx", "pieces"):
            raise ValueError("jit: compiled piece functions need graph='mx' or 'pieces' (an SX graph inlines every piece)")
        self.jit = bool(jit)
        if self.jit and not jit_available():
            raise RuntimeError("jit: no C compiler (gcc/cc) on the PATH; use jit=False")
        # 'pieces' compiles its own piece functions (_pieces); the simulations stay SX there
        self.fms = fine_models(problem, self.grid, jit=self.jit and self.graph == "mx")
        self.random_starts = random_starts
        self.max_iter = max_iter
        self.ipopt = dict(ipopt or {})
        self.rng = np.random.default_rng(seed)
        self.w_lb, self.w_ub = problem.bounds("w")
        self.th_lb, self.th_ub = problem.bounds("theta")
        agg = problem.spec.aggregate
        # max: each model has its own adversary (max_w max_α = max_α max_w); sum: one shared.
        self.targets = [[a] for a in range(len(problem.models))] if agg == "max" else [list(range(len(problem.models)))]
        self._piece_cache: dict[int, tuple[Piece, Piece]] = {}
        self._solvers = [self._build(t) for t in self.targets]

    def _build(self, target: list[int]):
        if self.method == "single-shooting":
            return self._build_single(target)
        pr, g = self.problem, self.grid
        M, p, q = g.intervals, pr.nw, pr.ntheta
        uses_theta, TH, grid_th = self._theta_decisions(target)
        x0 = ca.MX.sym("x0", pr.nominal.nx)
        U = ca.MX.sym("U", pr.nu * g.n_stage, M)
        W = ca.MX.sym("W", p, M)
        K = self.theta_pieces
        th_fixed = ca.MX.sym("THfix", q, M)
        T0 = ca.DM(g.starts).T
        dec, g_eq, J = [W], [], 0
        g_rate = []
        if TH is not None:
            dec.append(TH)
            if self.theta_step is not None and K > 1:  # the rate class: bounded steps between pieces
                g_rate.append(ca.vec(TH[:, 1:] - TH[:, :-1]))
            TH = grid_th  # each θ piece spans M / K pieces of the grid
        zs = []
        pg = PieceGraph() if self.graph == "pieces" else None
        for a in target:
            fm = self.fms[a]
            Z = ca.MX.sym(f"Z{a}", fm.model.nx, M)
            zs.append(Z)
            dec.append(Z)
            xa0 = ca.mtimes(ca.DM(fm.model.lift), x0)
            starts = ca.horzcat(xa0, Z[:, :-1])
            th_a = TH if TH is not None else th_fixed
            if pg is None:
                xf, run = fm.mapped(starts, U, W, th_a, T0)
                J = J + ca.sum2(run) + pr.terminal_cost(fm.model, Z[:, -1])
            else:
                piece, terminal = self._pieces(a)
                Y = pg.call(piece, ca.vertcat(starts, W, th_a), ca.vertcat(U, T0))
                xf, run = Y[: fm.model.nx, :], Y[fm.model.nx, :]
                J = J + ca.sum2(run) + pg.call(terminal, Z[:, -1])[0, 0]
            g_eq.append(ca.vec(xf - Z))
        xvec = ca.vertcat(*[ca.vec(d) for d in dec])
        params = ca.vertcat(x0, ca.vec(U), ca.vec(th_fixed))
        f, gv, extra = -J, ca.vertcat(*g_eq, *g_rate), {}
        if pg is not None:
            f, gv, _, extra = pg.finish(xvec, params, f, gv, [])
        nlp = {"x": xvec, "p": params, "f": f, "g": gv}
        opts = dict(IPOPT_QUIET, **{"ipopt.max_iter": self.max_iter, "ipopt.tol": 1e-8, "expand": self.graph == "sx"},
                    **extra)
        opts.update({f"ipopt.{k}": v for k, v in self.ipopt.items()})
        solver = ca.nlpsol("best_response", "ipopt", nlp, opts)
        inf = np.inf
        lbx = [np.tile(self.w_lb[:, None], (1, M)).ravel(order="F")]
        ubx = [np.tile(self.w_ub[:, None], (1, M)).ravel(order="F")]
        if uses_theta:
            lbx.append(np.tile(self.th_lb[:, None], (1, K)).ravel(order="F"))
            ubx.append(np.tile(self.th_ub[:, None], (1, K)).ravel(order="F"))
        for a in target:
            n = pr.models[a].nx * M
            lbx.append(np.full(n, -inf))
            ubx.append(np.full(n, inf))
        n_eq = sum(int(e.size1()) for e in g_eq)
        step = np.tile(self.theta_step, K - 1) if g_rate else np.zeros(0)
        return {
            "solver": solver, "target": target, "uses_theta": uses_theta,
            "lbx": np.concatenate(lbx), "ubx": np.concatenate(ubx), "ng": int(nlp["g"].size1()),
            "lbg": np.concatenate([np.zeros(n_eq), -step]), "ubg": np.concatenate([np.zeros(n_eq), step]),
        }

    def _theta_decisions(self, target: list[int]):
        """(uses_theta, TH decision symbol (q × K) or None, θ on the grid (q × M) as MX or None)."""
        pr, M, K = self.problem, self.grid.intervals, self.theta_pieces
        uses_theta = any(pr.models[a].uses_theta for a in target)
        if not uses_theta:
            return False, None, None
        TH = ca.MX.sym("TH", pr.ntheta, K)
        grid_th = TH if K == M else ca.mtimes(TH, ca.DM(np.kron(np.eye(K), np.ones((1, M // K)))))
        return True, TH, grid_th

    def _build_single(self, target: list[int]) -> dict:
        """Single shooting: (cost, ∂cost/∂z) of the decisions z = (vec W, vec TH) as one
        CasADi Function (the piece function mapaccum-ed over the grid, the gradient by reverse
        mode), and the box of z."""
        pr, g = self.problem, self.grid
        M, p = g.intervals, pr.nw
        uses_theta, TH, grid_th = self._theta_decisions(target)
        x0 = ca.MX.sym("x0", pr.nominal.nx)
        U = ca.MX.sym("U", pr.nu * g.n_stage, M)
        W = ca.MX.sym("W", p, M)
        th_fixed = ca.MX.sym("THfix", pr.ntheta, M)
        T0 = ca.DM(g.starts).T
        J = 0
        for a in target:
            fm = self.fms[a]
            xa0 = ca.mtimes(ca.DM(fm.model.lift), x0)
            xs, run = fm.accum(xa0, U, W, grid_th if uses_theta else th_fixed, T0)
            J = J + ca.sum2(run) + pr.terminal_cost(fm.model, xs[:, -1])
        z = ca.vertcat(ca.vec(W), *([ca.vec(TH)] if uses_theta else []))
        params = ca.vertcat(x0, ca.vec(U), ca.vec(th_fixed))
        fg = ca.Function("best_response_single", [z, params], [J, ca.gradient(J, z)], ["z", "p"], ["J", "dJ"])
        lbx = [np.tile(self.w_lb[:, None], (1, M)).ravel(order="F")]
        ubx = [np.tile(self.w_ub[:, None], (1, M)).ravel(order="F")]
        if uses_theta:
            K = self.theta_pieces
            lbx.append(np.tile(self.th_lb[:, None], (1, K)).ravel(order="F"))
            ubx.append(np.tile(self.th_ub[:, None], (1, K)).ravel(order="F"))
        return {"fg": fg, "solver": None, "target": target, "uses_theta": uses_theta,
                "lbx": np.concatenate(lbx), "ubx": np.concatenate(ubx)}

    def _maximise_single(self, built: dict, z0: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, int, dict]:
        """L-BFGS-B from z0 on the box of ``built``, maximising the cost divided by its value
        at z0, in scaled coordinates: w by the curvature of the cost's −½γ²‖w‖² term (so that
        term alone has unit curvature; the width of the box without it), θ by the half-width
        of its box (L-BFGS starts from a multiple of the identity, which suits variables of one
        curvature). Returns (z, iterations, times: CPU seconds of the call ('total') and of the
        cost-and-gradient evaluations ('nlp_grad_f'), their number and the stop message)."""
        from scipy.optimize import minimize

        lb, ub = built["lbx"], built["ubx"]
        fg, t_fg, n_fg = built["fg"], [0.0], [0]
        c0 = time.process_time()

        def value(z):
            c = time.process_time()
            J, dJ = fg(z, params)
            t_fg[0] += time.process_time() - c
            n_fg[0] += 1
            return float(J), np.asarray(dJ).ravel()

        z0 = np.clip(z0, lb, ub)
        J0, g0 = value(z0)
        ref = max(abs(J0), 1e-12) if np.isfinite(J0) else 1.0
        finite = np.isfinite(lb) & np.isfinite(ub) & (ub > lb)
        scale = np.ones(len(lb))
        scale[finite] = 0.5 * (ub[finite] - lb[finite])
        nw = self.problem.nw * self.grid.intervals
        curvature = self.problem.gamma ** 2 * self.grid.dt * len(built["target"])
        if curvature > 0:
            scale[:nw] = np.sqrt(ref / curvature)
        th = np.arange(len(lb)) >= nw
        gmax = np.max(np.abs(g0[th]), initial=0.0)
        if gmax > 0 and np.all(np.isfinite(g0)):
            scale[th] /= np.sqrt(np.maximum(np.abs(g0[th]) / gmax, SINGLE_SHOOTING_THETA_SPREAD))

        def neg(y):
            J, dJ = value(scale * y)
            return -J / ref, -scale * dJ / ref

        bounds = [(None if not np.isfinite(a) else a, None if not np.isfinite(b) else b)
                  for a, b in zip(lb / scale, ub / scale)]
        res = minimize(neg, z0 / scale, jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": self.max_iter, "ftol": SINGLE_SHOOTING_FTOL,
                                "gtol": SINGLE_SHOOTING_GTOL, "maxcor": SINGLE_SHOOTING_MEMORY})
        z = np.clip(scale * res.x, lb, ub)
        return z, int(res.nit), {"total": time.process_time() - c0, "nlp_grad_f": t_fg[0], "evaluations": n_fg[0],
                                 "status": str(res.message)}

    def _pieces(self, a: int) -> tuple[Piece, Piece]:
        """Graph "pieces": model ``a``'s grid piece Φ(x, w, θ; U_stage, t0) -> (x_end, cost)
        and its terminal cost φ(x), as :class:`offline.pieces.Piece` (built once)."""
        if a not in self._piece_cache:
            fm, pr = self.fms[a], self.problem
            x, us = ca.SX.sym("x", fm.model.nx), ca.SX.sym("U", pr.nu * self.grid.n_stage)
            w, th, t0 = ca.SX.sym("w", pr.nw), ca.SX.sym("theta", pr.ntheta), ca.SX.sym("t0")
            xf, cost = fm.phi(x, us, w, th, t0)
            name = f"{fm.model.name}_{self.grid.intervals}x{self.grid.substeps}"
            tag = casadi_name(name)
            piece = Piece.build(f"br_phi_{tag}", ca.vertcat(x, w, th), ca.vertcat(us, t0), ca.vertcat(xf, cost),
                                compiled=self.jit)
            terminal = Piece.build(f"br_terminal_{tag}", x, ca.SX.sym("none", 0),
                                   ca.SX(pr.terminal_cost(fm.model, x)))
            self._piece_cache[a] = (piece, terminal)
        return self._piece_cache[a]

    # -- evaluation -------------------------------------------------------------------
    def controls(self, t_nodes: np.ndarray, u_nodes: np.ndarray) -> np.ndarray:
        """Stage controls from the node interpolant, clipped to the control bounds."""
        lo, hi = self.problem.bounds("u")
        us = stage_controls(t_nodes, u_nodes, self.grid, interpolate)
        lo_t = np.tile(lo, self.grid.n_stage)[:, None]
        hi_t = np.tile(hi, self.grid.n_stage)[:, None]
        return np.clip(us, lo_t, hi_t)

    def coarse_theta(self, theta: np.ndarray) -> np.ndarray:
        """θ on the grid (M, q) made piecewise constant on the θ pieces (mean over each piece)."""
        M, K = self.grid.intervals, self.theta_pieces
        if K == M:
            return theta
        return np.repeat(theta.reshape(K, M // K, -1).mean(axis=1), M // K, axis=0)

    def evaluate(self, x0, ustage, scenario: Scenario) -> tuple[float, list[float], list[np.ndarray]]:
        costs, states = simulate_cost(self.problem, self.fms, self.grid, np.asarray(x0, float), ustage,
                                      scenario.w, scenario.theta)
        return self.problem.combine(costs), costs, states

    def _start_scenarios(self, extra: list[Scenario], full: bool = True,
                         warm: Scenario | None = None) -> list[tuple[str, Scenario]]:
        """(kind, scenario) of every start, in order: warm, the deterministic cold ones, random, extra."""
        M, p = self.grid.intervals, self.problem.nw
        th_nom = self.problem.theta_nominal
        w0 = np.clip(np.zeros((M, p)), self.w_lb, self.w_ub)
        out = [] if warm is None else [("warm", warm)]
        cands = [("nominal", th_nom), ("theta_ub", self.th_ub), ("theta_lb", self.th_lb)]
        cands = cands[:1] if not full else [c for c in cands if c[0] in self.cold_starts]
        seen = []
        for kind, th in cands:
            if np.all(np.isfinite(th)) and not any(np.allclose(th, s) for s in seen):
                seen.append(th)
                out.append((kind, Scenario(w0.copy(), np.tile(th, (M, 1)))))
        if full and "random" in self.cold_starts:
            for _ in range(self.random_starts):
                lo = np.where(np.isfinite(self.th_lb), self.th_lb, th_nom - 1)
                hi = np.where(np.isfinite(self.th_ub), self.th_ub, th_nom + 1)
                wlo = np.where(np.isfinite(self.w_lb), self.w_lb, -0.5)
                whi = np.where(np.isfinite(self.w_ub), self.w_ub, 0.5)
                out.append(("random", Scenario(self.rng.uniform(wlo, whi, (M, p)),
                                               self.rng.uniform(lo, hi, (M, len(th_nom))))))
        return out + [("extra", sc) for sc in extra]

    def solve(self, x0, t_nodes, u_nodes, extra_starts: list[Scenario] | None = None,
              full: bool = True, warm: Scenario | None = None,
              skip: tuple[str, ...] = ()) -> BestResponseResult | None:
        """Worst (w, θ) against the control u(t) interpolated from (t_nodes, u_nodes).

        ``warm`` is a (w, θ) guess on the grid tried first (a neighbour's worst case);
        with ``reuse_last`` the previous solve's worst case stands in when it is None.
        ``full=False`` runs only the w = 0, θ-nominal start, ``warm`` and ``extra_starts``
        (a cheap screen used between exchange rounds); a certificate always uses ``full=True``.
        ``skip``: start kinds not run (those a screen against the same control already ran;
        the caller keeps the larger of the two results); None when no start is left.
        """
        start = time.perf_counter()
        x0 = np.asarray(x0, float)
        ustage = self.controls(np.asarray(t_nodes, float), np.asarray(u_nodes, float))
        M = self.grid.intervals
        th_nom_grid = np.tile(self.problem.theta_nominal, (M, 1))
        best: BestResponseResult | None = None
        iters, per_start, n_starts, kinds, per_iters, per_times = 0, [], 0, [], [], []
        if warm is None and self.reuse_last:
            warm = self.last
        if warm is not None:
            warm = self._checked(warm)
        for built in self._solvers:
            starts = self._start_scenarios(extra_starts or [], full, warm)  # fresh random draws per target
            if skip:
                starts = [(kind, sc) for kind, sc in starts if kind not in skip]
                if not starts:
                    continue
            if not starts:
                raise ValueError(f"cold_starts: {','.join(self.cold_starts)!r} gives no start for this problem "
                                 "(an infinite θ bound) and no warm start was given")
            for kind, sc in starts:
                n_starts += 1
                kinds.append(kind)
                th_init = self.coarse_theta(sc.theta) if built["uses_theta"] else th_nom_grid
                x_init = [sc.w.T.ravel(order="F")]
                if built["uses_theta"]:
                    x_init.append(th_init[::M // self.theta_pieces].T.ravel(order="F"))
                params = np.concatenate([x0, ustage.ravel(order="F"), th_nom_grid.T.ravel(order="F")])
                if built["solver"] is None:  # single shooting: (w, θ) are the only decisions
                    xopt, it, times = self._maximise_single(built, np.concatenate(x_init), params)
                else:
                    _, _, states = self.evaluate(x0, ustage, Scenario(sc.w, th_init))
                    for a in built["target"]:
                        x_init.append(states[a][1:].ravel())  # (M, nx) rows → column-major of (nx, M)
                    xg = np.clip(np.concatenate(x_init), built["lbx"], built["ubx"])
                    c0 = time.process_time()
                    res = built["solver"](x0=xg, p=params, lbx=built["lbx"], ubx=built["ubx"], lbg=built["lbg"],
                                          ubg=built["ubg"])
                    stats = built["solver"].stats()
                    it = int(stats.get("iter_count", 0))
                    times = {"total": time.process_time() - c0,
                             **{k: float(stats.get(f"t_proc_{k}", float("nan")))
                                for k in ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")}}
                    xopt = np.asarray(res["x"]).ravel()
                iters += it
                per_iters.append(it)
                per_times.append(times)
                p, q = self.problem.nw, self.problem.ntheta
                w = np.clip(xopt[: p * M].reshape(M, p), self.w_lb, self.w_ub)
                if built["uses_theta"]:
                    K = self.theta_pieces
                    # projected onto the class: the scenario evaluated is admissible even when IPOPT stopped early
                    th = np.repeat(self.theta_class.project(xopt[p * M : p * M + q * K].reshape(K, q), self.problem),
                                   M // K, axis=0)
                else:
                    th = th_nom_grid
                scen = Scenario(w, th)
                total, costs, states = self.evaluate(x0, ustage, scen)
                value = total  # the aggregated cost of a concrete admissible (w, θ)
                per_start.append(value)
                if np.isfinite(value) and (best is None or value > best.cost):
                    best = BestResponseResult(value, scen, costs, states, 0, 0, 0.0)
        if best is None and skip and n_starts == 0:
            return None
        if best is None:
            raise RuntimeError(f"best response: no start gave a finite cost (per start: {per_start})")
        best.iterations, best.starts = iters, n_starts
        best.solve_time_s = time.perf_counter() - start
        best.per_start, best.start_kinds, best.per_start_iterations = per_start, kinds, per_iters
        best.per_start_times = per_times
        self.last = best.scenario
        return best

    def _checked(self, sc: Scenario) -> Scenario:
        """A warm start on this grid, clipped to the bounds; a wrong shape is an error."""
        M, p, q = self.grid.intervals, self.problem.nw, self.problem.ntheta
        w, th = np.asarray(sc.w, float), np.asarray(sc.theta, float)
        if w.shape != (M, p) or th.shape != (M, q):
            raise ValueError(f"warm: needs w of shape {(M, p)} and theta of shape {(M, q)} on the certificate's "
                             f"grid, got {w.shape} and {th.shape}")
        return Scenario(np.clip(w, self.w_lb, self.w_ub), np.clip(th, self.th_lb, self.th_ub))


def best_response_for(problem: RobustProblem, *, intervals: int = 150, substeps: int = 2,
                      random_starts: int = 1, graph: str = "auto", jit: bool | None = None,
                      cold_starts: str = "all", reuse_last: bool = False, ipopt: dict | None = None,
                      theta_class: ThetaClass | None = None, method: str = "multiple-shooting") -> BestResponse:
    """The problem's best-response workspace for these grid settings, built on first use
    and cached on the problem (one per distinct setting)."""
    cache = problem.extras.setdefault("_best_response", {})
    key = (intervals, substeps, random_starts, graph, jit, cold_starts, reuse_last,
           tuple(sorted((ipopt or {}).items())), None if theta_class is None else theta_class.model_dump_json(), method)
    if key not in cache:
        cache[key] = BestResponse(problem, intervals=intervals, substeps=substeps, random_starts=random_starts,
                                  graph=graph, jit=jit, cold_starts=cold_starts, reuse_last=reuse_last, ipopt=ipopt,
                                  theta_class=theta_class, method=method)
    return cache[key]


def certify(problem: RobustProblem, solution: Solution, warm: Scenario | None = None, **settings) -> tuple[float, float]:
    """Fill ``solution.worst_case_cost`` and ``solution.gap``; return both. ``warm``: a (w, θ)
    guess on the certificate's grid tried first (:meth:`BestResponse.solve`); ``settings``:
    those of :func:`best_response_for` (a solver spec's :meth:`~offline.solvers.protocol.SolverSpec.certificate`)."""
    if solution.status == "failed":
        return float("nan"), float("nan")
    br = best_response_for(problem, **settings)
    res = br.solve(solution.x0, solution.t, solution.u, warm=warm)
    solution.worst_case_cost = res.cost
    solution.gap = relative_gap(res.cost, solution.cost)
    solution.extras["certify_time_s"] = res.solve_time_s
    return solution.worst_case_cost, solution.gap
