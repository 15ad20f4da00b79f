"""Certified open-loop minimax by scenario exchange.

    min_u max_{(w, θ) ∈ S} agg_α J_α(u, w, θ)   (epigraph: min τ s.t. τ ≥ agg_α J_α(s) ∀ s ∈ S)

S is a finite, growing set of concrete adversaries, piecewise constant in (w, θ) on the
*scenario grid* (:mod:`offline.finegrid`). Each round solves the epigraph NLP, computes
the best response to its u on the *fine grid* (≥ 150 pieces, :class:`offline.certify.BestResponse`),
and adds it to S, until best response − τ ≤ tol·|best response|.

What the two numbers mean:

* The best response is the cost of a concrete admissible (w, θ) against the (saturated)
  control on the fine grid: the control's worst case is at least this much, and equals
  it when the multi-start finds the global maximum (it is a local search, so that is
  not proven). The reported ``worst_case_cost`` is this number, whatever the scenario grid.
* τ is the min over u of the max over S. With the default scenario grid equal to the
  fine grid, S is a subset of the adversaries the best response searches and τ is a
  lower bound on the min-max value of that discretisation, so a small gap certifies the
  control. With a coarser scenario grid (``scenario_intervals``, each coarse piece a
  union of fine pieces) S is still a subset of the fine adversaries, but τ is computed
  with fewer RK4 steps: it bounds the min-max value of the coarse discretisation, and
  the fine one only up to the RK4 difference between the grids. The solution reports
  that difference for its worst scenario (``extras["integration_mismatch"]``). A best
  response added to S is projected onto the coarse pieces (its mean over each piece).

The control is the LGL polynomial through its node values, bounded at the nodes and either
at every stage time of the fine grid (``control_bounds="stages"``; the certificate
saturates it in between) or through the Bernstein coefficients of each mesh interval's
polynomial (``"bernstein"``: lo ≤ c_k ≤ hi for every coefficient keeps the polynomial in
[lo, hi] on the whole interval, a sufficient condition, exact at the interval's ends;
(n − 2)·m rows per interval instead of one per stage time).

The epigraph's exact Hessian is CasADi's of the whole NLP (``hessian="exact"``) or the sum
of one SX Hessian per scenario piece (``"pieces"``: every nonlinear row of the NLP belongs to
one piece of one scenario copy, or is a τ ≥ J row, so the Lagrangian's Hessian is the sum of
the pieces' Hessians of their multiplier-weighted rows).

By default the scenario grid is the fine grid and nothing is compiled; a coarser scenario
grid, SX or MX graphs and compiled piece functions are options (the trade-offs are in
docs/solvers.md).

Contacts (``problem.extras["contact"]``, :mod:`offline.models.contact`): every scenario
copy carries its own contact forces, constant per scenario piece, with the complementarity,
friction, no-slip (and stance-support) rows of :func:`offline.models.contact.shooting_rows`
(eq. 6.37–6.39), so the forces react to that scenario's push. The best response cannot
take the forces as decisions (the adversary would choose them), so it runs on the compliant
ground of :func:`offline.models.contact.compliant_problem`, where the forces follow from the
state. τ then bounds the rigid-contact min-max and the best response is on another plant:
their gap is no certificate, and such solves end ``not_certified`` even when it closes.
The same scenario costs more on the compliant plant than in its rigid copy (the open-loop
plant is unstable, so a small difference in the contact grows), so the gap to τ has a
floor; by default (``contact_gap="plant"``) the exchange stops instead when the best
response is no worse than the scenario set's own worst on the compliant plant under the
same control: adding scenarios could no longer raise the adversary's value there.
The compliant ground is stiff (a loaded contact's modes are orders faster than the motion):
the contact copy's initial guess comes from an implicit run of it (or from a contact warm
start's own plan), and a solve whose fine-grid RK4 step is beyond RK4's stability limit for
the stiffest mode along that run fails at once, naming the ``substeps`` it needs.

The best response is a multiple-shooting NLP by default; ``best_response="single-shooting"``
maximises over (w, θ) alone (:class:`offline.certify.BestResponse`, its ``method``), the same
starts and the same forward re-evaluation of every start's result.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import ClassVar, Literal

import casadi as ca
import numpy as np
from pydantic import Field, field_validator

from offline.buildcache import build_key, cached_nlpsol
from offline.certify import Scenario, best_response_for
from offline.finegrid import FineGrid, auto_graph, fine_models, simulate_cost, stage_controls
from offline.models.contact import (RK4_REAL_LIMIT, CompliantRun, compliant_problem, compliant_run, piece_function,
                                    shooting_conditions, shooting_rows)
from library_db.trajectory import interpolate
from offline.problem import RobustProblem
from offline.simulate import simulate
from offline.solution import Solution, relative_gap
from offline.solvers import exchange_checkpoint
from offline.solvers.base import Layout, ipopt_options, run_ipopt, succeeded
from offline.solvers.protocol import SolverSpec

log = logging.getLogger(__name__)


#: IPOPT options of a warm-started epigraph NLP: start from the given multipliers, with the
#: barrier begun small and the given point pushed off its bounds by little
WARM_IPOPT = {"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4, "ipopt.warm_start_bound_push": 1e-6,
              "ipopt.warm_start_slack_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6}


def bernstein_matrix(lgl, horizon: float) -> np.ndarray:
    """Matrix B with c = B @ p(nodes): the interior Bernstein coefficients of each mesh
    interval's interpolating polynomial (degree n − 1 for n nodes), intervals·(n − 2)
    rows. The end coefficients are the interval's end values (its end nodes), so with
    the node values bounded, lo ≤ B @ p ≤ hi bounds the polynomial on the whole horizon
    (the polynomial lies in the convex hull of its coefficients)."""
    from math import comb

    n, d = lgl.nodes, lgl.nodes - 1
    h = horizon / lgl.intervals
    s = (np.arange(n) + 0.5) / n  # n distinct points inside each interval
    basis = np.array([[comb(d, k) * sj ** k * (1 - sj) ** (d - k) for k in range(n)] for sj in s])
    rows = []
    for i in range(lgl.intervals):
        values = lgl.interpolation(horizon, i * h + s * h)  # (n, n_points)
        rows.append(np.linalg.solve(basis, values)[1:-1])
    return np.vstack(rows)


class Exchange(SolverSpec):
    """Scenario-exchange minimax solver with a fine-grid certificate."""

    option_hints: ClassVar[dict[str, str]] = {
        "certify_substeps": "exchange certifies on its own grid; set substeps instead",
        "certify_jit": "exchange certifies on its own grid; set jit instead"}

    kind: Literal["exchange"] = "exchange"
    supports_contact: ClassVar[bool] = True
    gap_tol: float = Field(1e-3, gt=0, lt=1, description="Stop when (best response − bound)/|best response| ≤ gap_tol "
                           "(with contacts the reference is contact_gap's).")
    max_rounds: int = Field(12, ge=1, le=100, description="Round cap; reaching it leaves the result not_certified.")
    intervals: int = Field(150, ge=150, le=5000, description="Pieces of the fine grid for scenarios and best responses.")
    substeps: int = Field(2, ge=1, le=20, description="RK4 steps per fine-grid piece.")
    graph: Literal["auto", "sx", "mx"] = Field(
        "auto",
        description="Expression graph of the epigraph NLP and the best response: 'sx' inlines every piece "
        "(fastest for small models), 'mx' maps one piece function over the grid (far smaller graphs for robot "
        "dynamics); 'auto' picks sx below 200k inlined dynamics instructions per scenario on the fine grid.",
    )
    scenario_intervals: int = Field(
        0, ge=0, le=5000,
        description="Pieces of the scenario grid of the epigraph NLP; must divide intervals. 0: the fine grid "
        "(τ then bounds the fine-grid min-max value; a coarser grid is described in docs/solvers.md).",
    )
    scenario_substeps: int = Field(0, ge=0, le=20, description="RK4 steps per scenario piece; 0: substeps.")
    jit: bool = Field(
        False,
        description="Compile the piece functions and their derivatives to C with gcc -O0 (needs graph 'mx'): "
        "faster Hessians for mid-sized models after a compile once per process; for large models the "
        "compile is long and the compiled code need not beat CasADi's SX virtual machine.",
    )
    hessian: Literal["exact", "limited-memory", "pieces"] = Field(
        "exact",
        description="Hessian of the epigraph NLP: exact second derivatives, IPOPT's L-BFGS, or 'pieces': the "
        "same exact Hessian assembled from one SX Hessian per scenario piece mapped over the pieces (for robot "
        "models, whose whole-graph exact Hessian can be too large to build; not stored in the build cache).",
    )
    control_bounds: Literal["stages", "bernstein"] = Field(
        "stages",
        description="How the epigraph NLP bounds the control between the nodes: 'stages' at every stage time "
        "of the fine grid (and of the scenario grid), 'bernstein' through the Bernstein coefficients of each "
        "mesh interval's polynomial (conservative: the polynomial stays within its bounds everywhere; far "
        "fewer rows).",
    )
    best_response: Literal["multiple-shooting", "single-shooting"] = Field(
        "multiple-shooting",
        description="How the rounds' best responses (and the certificate on this grid) maximise: IPOPT over "
        "(w, θ) and the piece-boundary states, or L-BFGS-B over (w, θ) alone with the gradient by reverse mode "
        "through one forward run of the fine grid (no state variables; for short horizons, e.g. a robot on "
        "compliant ground, whose multiple-shooting Jacobians are costly).",
    )
    contact_gap: Literal["bound", "plant"] = Field(
        "plant",
        description="With contacts, what the best response is compared with to stop: 'bound' the epigraph's τ "
        "(its rigid-contact copies; the gap then cannot fall below the rigid/compliant difference of the same "
        "scenario), 'plant' the worst cost of the scenario set itself on the best response's compliant plant "
        "under the same control (the exchange has converged when no adversary is worse than the set's own).",
    )
    epigraph_warm_start: bool = Field(
        False,
        description="Start each later round's epigraph NLP from the previous round's primal and dual solution "
        "(IPOPT's warm_start_init_point with a small initial barrier; the new scenario's rows start with zero "
        "multipliers) instead of from its primal point alone.",
    )
    cold_start: Literal["zero", "nominal"] = Field(
        "zero",
        description="Without a warm start, the first round starts from zero controls ('zero') or from a nominal "
        "solve of the same problem (w = 0, θ nominal; 'nominal': a robot with contacts collapses under zero "
        "torque, so its first round has no useful guess).",
    )
    certify_extra_starts: int = Field(
        3, ge=0, le=50,
        description="The certificate's best response also starts from this many of the latest scenarios "
        "(besides its deterministic and random starts).",
    )

    @field_validator("scenario_intervals")
    @classmethod
    def _divides(cls, v: int, info) -> int:
        fine = info.data.get("intervals", 150)
        if v and fine % v != 0:
            raise ValueError(f"scenario_intervals: must divide intervals ({fine}), got {v}")
        return v

    #: options added after libraries were stored with exchange: left out of the canonical
    #: settings at their defaults, so that those libraries keep their config hashes
    _LATER_OPTIONS: ClassVar[tuple[str, ...]] = ("control_bounds", "best_response", "epigraph_warm_start",
                                                 "contact_gap", "cold_start")

    def canonical(self) -> dict:
        out = super().canonical()
        for name in self._LATER_OPTIONS:
            if out[name] == type(self).model_fields[name].default:
                del out[name]
        return out

    def certificate(self) -> dict:
        # the rounds' best responses and the certificate run on the exchange's own fine grid
        return {**super().certificate(), "substeps": self.substeps, "method": self.best_response}

    def _build(self, problem: RobustProblem) -> "ExchangeSolver":
        return ExchangeSolver(self, problem)


class ExchangeSolver:
    name = "exchange"

    def __init__(self, spec: Exchange, problem: RobustProblem) -> None:
        self.spec = spec
        self.problem = problem
        t_build = time.perf_counter()
        fine = FineGrid(problem.horizon, spec.intervals, spec.substeps)
        self.contact = problem.extras.get("contact")
        # with contacts, the best response and the re-simulation run on a compliant ground
        self.plant = problem if self.contact is None else compliant_problem(problem, self.contact)
        self.graph = spec.graph if spec.graph != "auto" else auto_graph(self.plant, fine)
        if spec.jit and self.graph == "sx":
            raise ValueError("jit: compiled piece functions need graph='mx' (an SX graph inlines every piece)")
        self.jit = bool(spec.jit)
        self.br = best_response_for(self.plant, **{**spec.certificate(), "intervals": spec.intervals,
                                                "graph": self.graph, "jit": self.jit})
        self.grid = self.br.grid
        # Scenario grid of the epigraph NLP: the fine grid itself, or coarse pieces that are
        # unions of ``ratio`` fine pieces.
        mc = spec.scenario_intervals or spec.intervals
        sc_sub = spec.scenario_substeps or spec.substeps
        if mc == spec.intervals and sc_sub == spec.substeps:
            self.sgrid, self.sfms = self.grid, self.br.fms
        else:
            self.sgrid = FineGrid(problem.horizon, mc, sc_sub)
            self.sfms = fine_models(self.plant, self.sgrid, jit=self.jit)
        # the epigraph's piece function of the contact model: forces λ as an input
        self.cphi = None if self.contact is None else piece_function(problem, self.contact, self.sgrid)
        self.ratio = spec.intervals // mc
        lgl = problem.transcription
        self.t = lgl.times(problem.horizon)
        self.L = lgl.interpolation(problem.horizon, self.sgrid.stage_times.ravel())  # (Mc·ns, N)
        self.L_fine = lgl.interpolation(problem.horizon, self.grid.stage_times.ravel())  # (M·ns, N)
        self._outer: dict[int, dict] = {}
        self._warm = None  # a contact warm start's plan on the scenario grid (:meth:`_warm_contact`)
        self._last_run: tuple | None = None  # (key, CompliantRun) of the last :meth:`_compliant` call
        self._nominal = None  # the nominal solver of ``cold_start="nominal"``, built on first use
        self._sym = ca.SX if self.graph == "sx" else ca.MX
        self._timing: dict = {"build_s": 0.0}  # a solve's timings (reset by :meth:`solve`)
        self.build_time_s = time.perf_counter() - t_build

    # -- the epigraph NLP over k scenarios (built once per k, reused) -------------------
    def _outer_nlp(self, k: int, warm: bool = False) -> dict:
        """The epigraph NLP over k scenarios; ``warm``: its IPOPT set to start from given
        multipliers (:data:`WARM_IPOPT`)."""
        if (k, warm) in self._outer:
            return self._outer[(k, warm)]
        same = self._outer.get((k, not warm))
        if same is not None:  # the same NLP, another IPOPT set-up
            built = dict(same, solver=self._epigraph_solver(k, same["nlp"], same["hess"], warm))
            self._outer[(k, warm)] = built
            return built
        t_build = time.perf_counter()
        pr, g_ = self.problem, self.sgrid
        M, N, m = g_.intervals, len(self.t), pr.nu
        # The running cost is carried as shooting states C so that no constraint row
        # touches every piece (a dense row makes the SX derivative set-up much slower).
        X = Layout("x", self._sym)
        u_lo, u_hi = pr.bounds("u")
        U = X.add("U", m, N, u_lo, u_hi)
        tau = X.add("tau", 1, 1)
        P = Layout("p", self._sym)
        x0 = P.add("x0", pr.nominal.nx, 1)
        # Stage controls are variables of their own, tied to the node values linearly:
        # each piece's dynamics then touch only its own columns (a sparse Hessian).
        bern = self.spec.control_bounds == "bernstein"
        # (with Bernstein rows the stage controls lie within the bounds anyway)
        us_lo, us_hi = (-np.inf, np.inf) if bern else (np.tile(u_lo, g_.n_stage)[:, None], np.tile(u_hi, g_.n_stage)[:, None])
        ust = X.add("US", m * g_.n_stage, M, us_lo, us_hi)
        T0 = ca.DM(g_.starts).T
        g, lbg, ubg = [], [], []
        tie = ca.vec(ust) - ca.vec(ca.mtimes(U, ca.DM(self.L).T))
        g.append(tie)
        lbg.append(np.zeros(tie.size1()))
        ubg.append(np.zeros(tie.size1()))
        rows, nrow = [], tie.size1()  # row of each epigraph constraint τ ≥ J, per scenario
        pieces, terminal = [], []  # for the 'pieces' Hessian: each copy's piece rows; the τ ≥ J rows
        if bern:
            B = bernstein_matrix(pr.transcription, pr.horizon)
            if B.shape[0]:
                coef = ca.vec(ca.mtimes(U, ca.DM(B).T))
                g.append(coef)
                lbg.append(np.tile(u_lo, B.shape[0]))
                ubg.append(np.tile(u_hi, B.shape[0]))
                nrow += coef.size1()
        elif g_ is not self.grid:
            # On a coarse scenario grid, also bound u at the fine grid's stage times (linear
            # rows): otherwise the polynomial can leave its bounds between coarse stage times,
            # where the certificate saturates it and its cost departs from the scenario cost.
            fine_u = ca.vec(ca.mtimes(U, ca.DM(self.L_fine).T))
            g.append(fine_u)
            n_f = self.L_fine.shape[0]
            lbg.append(np.tile(u_lo, n_f))
            ubg.append(np.tile(u_hi, n_f))
            nrow += fine_u.size1()
        for s in range(k):
            W = P.add(f"W{s}", pr.nw, M)
            TH = P.add(f"TH{s}", pr.ntheta, M)
            costs = []
            for a, fm in enumerate(self.sfms):
                Z = X.add(f"Z{s}_{a}", fm.model.nx, M, fm.model.x_lb, fm.model.x_ub)
                C = X.add(f"C{s}_{a}", 1, M)
                xa0 = ca.mtimes(ca.DM(fm.model.lift), x0)
                XS = ca.horzcat(xa0, Z[:, :-1])
                if self.contact is not None and a == self.contact.model_index:
                    # this scenario's own contact forces, constant per piece, and their conditions
                    c = self.contact
                    lam_lo = np.tile(np.array([0.0, -np.inf, -np.inf]), c.npoints)
                    LAM = X.add(f"L{s}", c.nlam, M, lam_lo, np.inf)
                    xf, run = self.cphi.map(M)(XS, ust, W, TH, T0, LAM)
                    cg, clb, cub = shooting_rows(c, XS, Z, LAM, ust[:m, :], W, TH, T0, m)
                    crow = nrow
                    g += cg
                    lbg += clb
                    ubg += cub
                    nrow += sum(int(r.numel()) for r in cg)
                else:
                    xf, run = fm.phi.map(M)(XS, ust, W, TH, T0)
                    LAM, crow = None, None
                pieces.append({"a": a, "Z": f"Z{s}_{a}", "Zsym": Z, "L": None if LAM is None else f"L{s}", "XS": XS, "W": W,
                               "TH": TH, "LAM": LAM, "contact_row": crow, "shoot_row": nrow})
                shoot = ca.vertcat(ca.vec(xf - Z), ca.vec(ca.horzcat(self._sym(1, 1), C[:, :-1]) + run - C))
                g.append(shoot)
                lbg.append(np.zeros(shoot.size1()))
                ubg.append(np.zeros(shoot.size1()))
                nrow += shoot.size1()
                costs.append(C[0, -1] + pr.terminal_cost(fm.model, Z[:, -1]))
            bounds = [sum(costs)] if pr.spec.aggregate == "sum" else costs
            mine = []
            for c in bounds:
                terminal.append((nrow, tau - c))
                g.append(tau - c)
                lbg.append(np.zeros(1))
                ubg.append(np.full(1, np.inf))
                mine.append(nrow)
                nrow += 1
            rows.append(mine)
        nlp = {"x": X.vec(), "p": P.vec(), "f": tau, "g": ca.vertcat(*g)}
        hess = None
        if self.spec.hessian == "pieces":
            hess = self._pieces_hessian(X, P, int(nlp["g"].numel()), ust, T0, pieces, terminal)
        solver = self._epigraph_solver(k, nlp, hess, warm)
        built = {"solver": solver, "X": X, "P": P, "nlp": nlp, "lbg": np.concatenate(lbg), "ubg": np.concatenate(ubg), "rows": rows,
                 "hess": hess}
        self._outer[(k, warm)] = built
        self._timing["build_s"] += time.perf_counter() - t_build
        return built

    def _epigraph_solver(self, k: int, nlp: dict, hess: ca.Function | None, warm: bool) -> ca.Function:
        extra = dict(WARM_IPOPT) if warm else {}
        if hess is not None:
            opts = ipopt_options(self.spec, {"ipopt.hessian_approximation": "exact", "hess_lag": hess, **extra})
            return ca.nlpsol(f"exchange{k}", "ipopt", nlp, opts)
        ckey = None if self.contact is None else repr(self.contact)
        key = None if self.jit else build_key(self.problem, self.spec, "exchange", k=k, graph=self.graph, contact=ckey,
                                              **({"warm": True} if warm else {}))
        return cached_nlpsol(f"exchange{k}", "ipopt", nlp,
                             ipopt_options(self.spec, {"ipopt.hessian_approximation": self.spec.hessian, **extra}), key)

    # -- the exact Hessian, one piece at a time ----------------------------------------------
    def _piece_hessian_function(self, a: int) -> tuple[ca.Function, np.ndarray, np.ndarray, list[int]]:
        """Per piece of model a's copy: the lower triangle of ∇²_z ℓ, ℓ = ν_x·x_end + ν_c·cost
        (+ ν_r·the piece's contact rows), z = (x_start, x_end, U_stage, λ). Returns the
        function (its output: the triangle's nonzeros), their (row, col) in z and the rows
        per piece of each contact block of :func:`offline.models.contact.shooting_rows`."""
        cache = self.__dict__.setdefault("_piece_hess", {})
        if a in cache:
            return cache[a]
        pr, g_, m = self.problem, self.sgrid, self.problem.nu
        fm = self.sfms[a]
        nx = fm.model.nx
        contact = self.contact if self.contact is not None and a == self.contact.model_index else None
        nlam = 0 if contact is None else contact.nlam
        xs, xe = ca.SX.sym("xs", nx), ca.SX.sym("xe", nx)
        us, lam = ca.SX.sym("us", m * g_.n_stage), ca.SX.sym("lam", nlam)
        w, th, t0 = ca.SX.sym("w", pr.nw), ca.SX.sym("th", pr.ntheta), ca.SX.sym("t0")
        if contact is None:
            xf, run = fm.phi(xs, us, w, th, t0)
            cg = []
        else:
            xf, run = self.cphi(xs, us, w, th, t0, lam)
            cg, _, _ = shooting_rows(contact, xs, xe, lam, us[:m], w, th, t0, m)
        crows = ca.vertcat(*cg) if cg else ca.SX(0, 1)
        nu_x, nu_c, nu_r = ca.SX.sym("nu_x", nx), ca.SX.sym("nu_c"), ca.SX.sym("nu_r", crows.numel())
        z = ca.vertcat(xs, xe, us, lam)
        ell = ca.dot(nu_x, xf) + nu_c * run + (ca.dot(nu_r, crows) if cg else 0)
        H = ca.tril(ca.hessian(ell, z)[0])
        r, c = H.sparsity().get_triplet()
        fn = ca.Function(f"hess_piece{a}", [xs, xe, us, lam, w, th, t0, nu_x, nu_c, nu_r], [ca.vertcat(*H.nonzeros())])
        cache[a] = (fn, np.asarray(r, int), np.asarray(c, int), [int(b.numel()) for b in cg])
        return cache[a]

    def _pieces_hessian(self, X, P, ng: int, ust, T0, pieces: list[dict], terminal: list) -> ca.Function:
        """hess_lag of the epigraph NLP (upper triangle): per model copy, the piece Hessians of
        :meth:`_piece_hessian_function` mapped over the scenario grid and summed at their
        variables' indices (a piece's start state is the previous piece's end state; the
        first piece's is the parameter x0, which has no entries); the τ ≥ J rows' terminal
        costs differentiated directly. Every other row of the NLP is linear."""
        sym = self._sym
        M, m, ns = self.sgrid.intervals, self.problem.nu, self.sgrid.n_stage
        lam_f, lam_g = sym.sym("lam_f"), sym.sym("lam_g", ng)
        xv = X.vec()
        n = int(xv.numel())

        def index(name):  # global index of each entry of a block, (rows, cols)
            o, r, c = X.blocks[name]
            return o + np.arange(r)[:, None] + r * np.arange(c)[None, :]

        def rows_of(o, per_piece):  # g rows of a block whose piece k holds rows k·per_piece + (0..per_piece)
            return o + np.arange(per_piece)[:, None] + per_piece * np.arange(M)[None, :]

        rr, cc, src, values, ncol = [], [], [], [], 0
        for pc in pieces:
            fn, hr, hc, sizes = self._piece_hessian_function(pc["a"])
            nx = self.sfms[pc["a"]].model.nx
            Zi = index(pc["Z"])
            zi = [np.hstack([np.full((nx, 1), -1), Zi[:, :-1]]), Zi, index("US")]
            if pc["L"] is not None:
                zi.append(index(pc["L"]))
            zi = np.vstack(zi)  # (len z, M); −1: the parameter x0
            o = pc["shoot_row"]
            nu_x = ca.reshape(lam_g[rows_of(o, nx).ravel(order="F").tolist()], nx, M)
            nu_c = ca.reshape(lam_g[rows_of(o + nx * M, 1).ravel(order="F").tolist()], 1, M)
            if sizes:
                offs = pc["contact_row"] + np.cumsum([0] + [sz * M for sz in sizes[:-1]])
                ri = np.vstack([rows_of(off, sz) for off, sz in zip(offs, sizes)])
                nu_r = ca.reshape(lam_g[ri.ravel(order="F").tolist()], ri.shape[0], M)
            else:
                nu_r = sym(0, M)
            LAM = pc["LAM"] if pc["LAM"] is not None else sym(0, M)
            values.append(ca.vec(fn.map(M)(pc["XS"], pc["Zsym"], ust, LAM, pc["W"], pc["TH"], T0, nu_x, nu_c, nu_r)))
            gi, gj = zi[hr, :], zi[hc, :]
            here = ncol + np.arange(len(hr))[:, None] + len(hr) * np.arange(M)[None, :]
            keep = (gi >= 0) & (gj >= 0)
            rr.append(np.minimum(gi, gj)[keep])
            cc.append(np.maximum(gi, gj)[keep])
            src.append(here[keep])
            ncol += len(hr) * M
        rr, cc, src = (np.concatenate(v).astype(np.int64) for v in (rr, cc, src))
        # unique (row, col) in column-major order, the nonzero order of a CasADi sparsity
        uniq, inv = np.unique(cc * n + rr, return_inverse=True)
        sp = ca.Sparsity.triplet(n, n, (uniq % n).tolist(), (uniq // n).tolist())
        T = ca.DM(ca.Sparsity.triplet(len(uniq), ncol, inv.ravel().tolist(), src.tolist()), 1.0)
        H = sym(sp, ca.mtimes(T, ca.vertcat(*values)))
        if terminal:
            ell_t = sum(lam_g[row] * expr for row, expr in terminal)
            H = H + ca.triu(ca.hessian(ell_t, xv)[0])
        return ca.Function("hess_lag_pieces", [xv, P.vec(), lam_f, lam_g], [ca.triu(H)],
                           ["x", "p", "lam_f", "lam_g"], ["hess"])

    # -- scenarios on the two grids ------------------------------------------------------
    def _project(self, sc: Scenario) -> Scenario:
        """Fine-grid scenario → scenario grid: the mean over each coarse piece (the L2
        projection onto piecewise constants; a mean of admissible values is admissible)."""
        if self.ratio == 1:
            return sc
        mc, r = self.sgrid.intervals, self.ratio
        return Scenario(sc.w.reshape(mc, r, -1).mean(axis=1), sc.theta.reshape(mc, r, -1).mean(axis=1))

    def _refine(self, sc: Scenario) -> Scenario:
        """Scenario grid → fine grid (each coarse value repeated on its fine pieces)."""
        if self.ratio == 1:
            return sc
        return Scenario(np.repeat(sc.w, self.ratio, axis=0), np.repeat(sc.theta, self.ratio, axis=0))

    def _nominal_scenario(self) -> Scenario:
        M = self.sgrid.intervals
        w0 = np.clip(np.zeros((M, self.problem.nw)), *self.problem.bounds("w"))
        return Scenario(w0, np.tile(self.problem.theta_nominal, (M, 1)))

    def _scenario_from_nodes(self, sol: Solution) -> Scenario:
        """A warm start's node (w, θ) held piecewise constant on the scenario grid."""
        mid = self.sgrid.starts + self.sgrid.dt / 2
        w = np.clip(interpolate(sol.t, sol.w, mid), *self.problem.bounds("w"))
        th = np.clip(interpolate(sol.t, sol.theta, mid), *self.problem.bounds("theta"))
        return Scenario(w, th)

    def _initial_scenarios(self, warm_start: Solution | None) -> tuple[list[Scenario], list[Scenario]]:
        """The first round's scenarios (the nominal one, and a warm start's own unless it is
        the same: a repeated scenario only repeats its constraint rows) and the best
        response's extra starts (the warm start's scenario, on the fine grid)."""
        scenarios, found = [self._nominal_scenario()], []
        if warm_start is not None and warm_start.success:
            sc = self._scenario_from_nodes(warm_start)
            if not (np.array_equal(sc.w, scenarios[0].w) and np.array_equal(sc.theta, scenarios[0].theta)):
                scenarios.append(sc)
            found.append(self._refine(sc))
        return scenarios, found

    def _warm_contact(self, warm_start: Solution | None, x0) -> tuple[Scenario, np.ndarray, np.ndarray] | None:
        """A contact warm start's own plan on the scenario grid, or None: (its scenario, the
        contact model's states at the piece boundaries (M + 1 × nx, the first x0's), its
        forces at the piece midpoints (nlam × M)). A solution with collocated contact forces
        (``extras["raw"]["LAM"]``, the nominal solver's) has them; others do not."""
        if self.contact is None or warm_start is None or not warm_start.success:
            return None
        lam = warm_start.extras.get("raw", {}).get("LAM")
        if lam is None:
            return None
        a, g_ = self.contact.model_index, self.sgrid
        xs = interpolate(warm_start.t, warm_start.x[a], np.append(g_.starts, self.problem.horizon))
        xs[0] = self.problem.models[a].lift @ x0
        forces = interpolate(warm_start.t, np.asarray(lam).T, g_.starts + g_.dt / 2).T
        return self._scenario_from_nodes(warm_start), xs, forces

    def _stage_controls(self, U: np.ndarray) -> np.ndarray:
        """Scenario-grid stage controls of node values U (m × N), clipped to the bounds."""
        lo, hi = self.problem.bounds("u")
        us = stage_controls(self.t, U.T, self.sgrid, interpolate)
        n = self.sgrid.n_stage
        return np.clip(us, np.tile(lo, n)[:, None], np.tile(hi, n)[:, None])

    def _guess(self, built, U, tau, scenarios, x0, prev: dict | None = None) -> np.ndarray:
        """Initial point: the previous round's solution where it has the block (same U,
        so its scenario states stand), a forward simulation for each new scenario. The
        contact model's copy starts from a contact warm start's own plan for that warm
        start's scenario (:meth:`_warm_contact`), else from the compliant plant's run
        (:meth:`_compliant`): its states and mean forces per piece; its running cost is the
        epigraph's own piece function's along them."""
        vals = dict(prev or {})
        vals.update({"U": U, "tau": np.array([[tau]])})
        ust = vals.setdefault("US", self._stage_controls(U))
        g_ = self.sgrid
        for s, sc in enumerate(scenarios):
            if f"Z{s}_0" in vals:
                continue
            for a, fm in enumerate(self.sfms):
                if self.contact is not None and a == self.contact.model_index:
                    warm = self._warm
                    if warm is not None and np.array_equal(warm[0].w, sc.w) and np.array_equal(warm[0].theta, sc.theta):
                        xs, lam = warm[1], warm[2]  # the warm start's own rigid-contact plan
                    else:
                        run_c = self._compliant(x0, U, sc, g_)
                        xs, lam = run_c.states, run_c.lam.T
                    vals[f"L{s}"] = lam
                    _, run = self.cphi.map(g_.intervals)(xs[:-1].T, ust, sc.w.T, sc.theta.T, g_.starts[None, :], lam)
                else:
                    xa0 = fm.model.lift @ x0
                    xe, run = fm.accum(xa0, ust, sc.w.T, sc.theta.T, g_.starts[None, :])
                    xs = np.vstack([xa0[None, :], xe.full().T])
                vals[f"Z{s}_{a}"] = xs[1:].T
                vals[f"C{s}_{a}"] = np.cumsum(run.full(), axis=1)
        return np.clip(built["X"].pack(vals), built["X"].lb, built["X"].ub)

    def _compliant(self, x0, U, sc: Scenario, grid: FineGrid) -> CompliantRun:
        """The compliant plant under the control of node values U and the scenario (on
        ``grid``'s pieces), integrated implicitly (:func:`offline.models.contact.compliant_run`):
        its loaded contacts are too stiff for an RK4 step sized for the scenario grid. The
        last run is kept: the stiffness check and the first round's guess ask for the same one."""
        key = (np.asarray(x0, float).tobytes(), np.asarray(U, float).tobytes(), np.asarray(sc.w).tobytes(),
               np.asarray(sc.theta).tobytes(), grid.starts.tobytes(), grid.dt)
        if self._last_run is not None and self._last_run[0] == key:
            return self._last_run[1]
        a = self.contact.model_index
        m = self.plant.models[a]
        lo, hi = self.problem.bounds("u")
        u_of_t = lambda tt: np.clip(interpolate(self.t, U.T, np.array([tt])), lo, hi).ravel()  # noqa: E731
        run = compliant_run(self.contact, m, m.lift @ x0, u_of_t, sc.w, sc.theta,
                            np.append(grid.starts, self.problem.horizon))
        self._last_run = (key, run)
        return run

    def _stiffness_check(self, x0, U, sc: Scenario) -> str | None:
        """Why the fine grid cannot integrate the compliant plant, or None: its RK4 step
        must lie within RK4's stability limit for the stiffest mode along the compliant
        run of ``sc`` (else the best response and the certificate integrate an unstable
        recursion)."""
        run = self._compliant(x0, U, sc, self.sgrid)
        h = self.grid.dt / self.grid.substeps
        if not np.all(np.isfinite(run.states)):
            return "contact: the compliant plant's run from x0 is not finite (Radau failed)"
        if h * run.stiffness <= RK4_REAL_LIMIT:
            return None
        need = int(np.ceil(self.grid.dt / run.rk4_step_limit()))
        return (f"contact: the fine grid's RK4 step {h:.3g} s is beyond RK4's stability limit {run.rk4_step_limit():.3g} s "
                f"for the compliant ground's stiffest mode ({run.stiffness:.3g} 1/s along the first scenario); "
                f"substeps must be ≥ {need} with intervals {self.grid.intervals} (or more intervals)")

    def _epigraph(self, built, args) -> tuple[dict, dict]:
        t0, c0 = time.perf_counter(), time.process_time()
        res, stats, _ = run_ipopt(built["solver"], **args)
        tm = self._timing
        tm["epigraph_s"] += time.perf_counter() - t0
        tm["epigraph_cpu_s"] += time.process_time() - c0
        tm["epigraphs"].append({"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                                "iterations": int(stats.get("iter_count", 0)), "status": stats.get("return_status")})
        tm["epigraph_iterations"] += int(stats.get("iter_count", 0))
        for key in ("nlp_hess_l", "nlp_jac_g", "nlp_g", "nlp_f", "nlp_grad_f"):
            tm["epigraph_fun_s"] += float(stats.get(f"t_wall_{key}", 0.0))
        tm["epigraph_ipopt_s"] += float(stats.get("t_wall_total", 0.0))
        return res, stats

    def _best_response(self, x0, U, starts: list[Scenario], full: bool, skip: tuple[str, ...] = ()):
        t0, c0 = time.perf_counter(), time.process_time()
        best = self.br.solve(x0, self.t, U.T, extra_starts=starts, full=full, skip=skip)
        if best is None:
            return None
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        self._timing["best_response_s"] += wall
        self._timing["best_response_cpu_s"] += cpu
        self._timing["best_response_iterations"] += best.iterations
        self._timing["best_responses"].append({"wall_s": wall, "cpu_s": cpu, "cost": best.cost, "full": full,
                                               "iterations": best.iterations, "per_start": best.per_start,
                                               "start_kinds": best.start_kinds})
        return best

    def _nominal_start(self, x0) -> Solution | None:
        """A nominal solve of the problem from x0 (its solver built once), or None if it fails."""
        from offline.solvers.nominal import Nominal

        t0, c0 = time.perf_counter(), time.process_time()
        if self._nominal is None:
            self._nominal = Nominal(certify=False, max_iter=max(self.spec.max_iter, 500)).build(self.problem)
        sol = self._nominal.solve(x0)
        self._timing["nominal_start_s"] = time.perf_counter() - t0
        self._timing["nominal_start_cpu_s"] = time.process_time() - c0
        return sol if sol.success else None

    # -- solve --------------------------------------------------------------------------------
    def solve(self, x0, warm_start: Solution | None = None, sensitivity: bool = False,
              checkpoint: str | Path | None = None) -> Solution:
        """The exchange from x0 (module docstring). ``checkpoint``: a file the state after
        each unfinished round is written to and a solve of the same problem, settings and x0
        resumes from (:mod:`offline.solvers.exchange_checkpoint`); the round cap counts the
        resumed rounds."""
        pr = self.problem
        x0 = pr.check_x0(x0)
        digest = None if checkpoint is None else exchange_checkpoint.key(pr, self.spec, x0)
        t_start = time.perf_counter()
        self._timing = dict.fromkeys(("build_s", "epigraph_s", "epigraph_cpu_s", "epigraph_ipopt_s", "epigraph_fun_s",
                                      "best_response_s", "best_response_cpu_s", "epigraph_iterations",
                                      "best_response_iterations"), 0.0)
        self._timing["best_responses"] = []  # per call: wall and CPU seconds, cost, iterations, starts
        self._timing["epigraphs"] = []  # per round: wall and CPU seconds, iterations, IPOPT's status
        self._timing["rounds"] = []  # per round: τ, each scenario's cost in the epigraph and on the plant, best response
        if (warm_start is None or not warm_start.success) and self.spec.cold_start == "nominal":
            warm_start = self._nominal_start(x0)
        scenarios, found = self._initial_scenarios(warm_start)  # on the scenario grid; found: on the fine grid
        self._warm = self._warm_contact(warm_start, x0)
        if warm_start is not None and warm_start.success:
            U = interpolate(warm_start.t, warm_start.u, self.t).T
        else:
            U = np.zeros((pr.nu, len(self.t)))
        tau = 0.0
        iters, rounds, done = 0, 0, 0
        status, message, best = "failed", "", None
        res = args = built = prev = None
        resumed = None if digest is None else exchange_checkpoint.load(checkpoint, digest)
        if resumed is not None:
            done, iters, U, tau = resumed["rounds"], resumed["iterations"], resumed["U"], resumed["tau"]
            scenarios, found = resumed["scenarios"], resumed["found"]
            log.info("resuming after round %d from %s (%d scenarios)", done, checkpoint, len(scenarios))
        why = None if self.contact is None else self._stiffness_check(x0, U, scenarios[-1])
        for rounds in range(done + 1, self.spec.max_rounds + 1):
            if why is not None:
                message, rounds = why, 0
                break
            warm = self.spec.epigraph_warm_start and res is not None
            built = self._outer_nlp(len(scenarios), warm=warm)
            pvals = {"x0": x0[:, None]}
            for s, sc in enumerate(scenarios):
                pvals[f"W{s}"] = sc.w.T
                pvals[f"TH{s}"] = sc.theta.T
            args = {
                "x0": self._guess(built, U, tau, scenarios, x0, prev), "p": built["P"].pack(pvals),
                "lbx": built["X"].lb, "ubx": built["X"].ub, "lbg": built["lbg"], "ubg": built["ubg"],
            }
            if warm:
                # the previous NLP's variables and rows are a prefix of this one's (scenarios are appended)
                args["lam_x0"] = np.concatenate([res["lam_x"], np.zeros(args["lbx"].size - res["lam_x"].size)])
                args["lam_g0"] = np.concatenate([res["lam_g"], np.zeros(args["lbg"].size - res["lam_g"].size)])
            res, stats = self._epigraph(built, args)
            iters += int(stats.get("iter_count", 0))
            if not succeeded(stats) or not np.all(np.isfinite(res["x"])):
                message = f"epigraph NLP failed in round {rounds}: {stats.get('return_status')}"
                status = "failed"
                break
            v = prev = built["X"].unpack(res["x"])
            U, tau = v["U"], float(v["tau"][0, 0])
            plant = self._plant_costs(x0, U, scenarios) if self.contact is not None else None
            # the reference the best response must not exceed by more than gap_tol
            ref = max(plant) if plant is not None and self.spec.contact_gap == "plant" else tau
            # Screen cheaply from the latest scenario; certify only with the full multi-start.
            best = self._best_response(x0, U, found[-1:], full=False)
            gap = relative_gap(best.cost, ref)
            if gap <= self.spec.gap_tol:
                # the full multi-start, without the starts the screen has just run against this u
                n_extra = self.spec.certify_extra_starts
                rest = self._best_response(x0, U, found[-n_extra:-1] if n_extra > 1 else [], full=True,
                                           skip=("nominal",))
                if rest is not None and rest.cost > best.cost:
                    best = rest
                gap = relative_gap(best.cost, ref)
            self._timing["rounds"].append(self._round_record(v, U, tau, scenarios, best.cost, plant))
            if gap <= self.spec.gap_tol:
                if self.contact is not None:
                    status, message = "not_certified", self._contact_stop_message(gap, best.cost, tau, ref, rounds)
                else:
                    status, message = "certified", f"certified in {rounds} rounds (gap {gap:.2e})"
                if digest is not None:
                    Path(checkpoint).unlink(missing_ok=True)  # converged: nothing left to resume
                break
            found.append(best.scenario)
            scenarios.append(self._project(best.scenario))
            status, message = "not_certified", f"round cap {self.spec.max_rounds} reached (gap {gap:.2e})"
            if digest is not None:
                exchange_checkpoint.save(checkpoint, digest, rounds, iters, U, tau, scenarios, found)
        elapsed = time.perf_counter() - t_start
        if best is None and resumed is not None and not message:
            message = f"round cap {self.spec.max_rounds} reached: the checkpoint is after round {done}"
        if status == "failed" or best is None:
            n = len(self.t)
            return Solution(
                solver=self.name, x0=x0, t=self.t.copy(), x=[np.full((n, m.nx), np.nan) for m in pr.models],
                u=np.full((n, pr.nu), np.nan), w=np.full((n, pr.nw), np.nan), theta=np.full((n, pr.ntheta), np.nan),
                cost=float("nan"), status="failed", iterations=iters, solve_time_s=elapsed, message=message,
            )
        sol = self._solution(x0, U, tau, best, status, message, iters, elapsed)
        sol.extras.update({"rounds": rounds, "best_response_iterations": int(self._timing["best_response_iterations"]),
                           "scenarios": len(scenarios), "integration_mismatch": self._mismatch(x0, U, best.scenario),
                           "timing": dict(self._timing), "graph": self.graph, "jit": self.jit,
                           "scenario_grid": [self.sgrid.intervals, self.sgrid.substeps]})
        if self.contact is not None:
            sol.extras["contact"] = self._contact_report(prev, scenarios, x0)
            last = self._timing["rounds"][-1]
            sol.extras["contact"]["plant_gap"] = relative_gap(last["best_response"], max(last["plant_costs"]))
        if sensitivity:
            sol.sensitivity = self._sensitivity(built, args, res, x0)
        return sol

    def _plant_costs(self, x0, U, scenarios: list[Scenario]) -> list[float]:
        """Each scenario's cost on the best response's plant (the compliant ground) under the
        control of node values U, on the fine grid."""
        ustage = self.br.controls(self.t, U.T)
        return [float(self.br.evaluate(x0, ustage, self._refine(sc))[0]) for sc in scenarios]

    def _contact_stop_message(self, gap: float, best_cost: float, tau: float, ref: float, rounds: int) -> str:
        tail = "not a certificate (τ bounds the rigid-contact min-max, the best response is on compliant ground)"
        if self.spec.contact_gap == "bound":
            return f"contact: gap {gap:.2e} to the compliant-ground best response in {rounds} rounds; {tail}"
        return (f"contact: the compliant-ground best response is within {gap:.2e} of the scenario set's worst on "
                f"that plant ({best_cost:.6g} vs {ref:.6g}) in {rounds} rounds; the rigid-contact bound τ = {tau:.6g} "
                f"is {relative_gap(ref, tau):.2e} below the plant's; {tail}")

    def _round_record(self, v: dict, U, tau: float, scenarios: list[Scenario], best_cost: float,
                      plant: list[float] | None) -> dict:
        """τ, every scenario's cost in the epigraph NLP (the bound τ holds them to) and, with
        contacts, the same scenario's cost on the best response's compliant plant under the
        same control: where the plant's exceeds the epigraph's, the gap to τ cannot close below
        that difference by adding scenarios."""
        pr = self.problem
        epi = []
        for s in range(len(scenarios)):
            costs = [float(v[f"C{s}_{a}"][0, -1]) + float(pr.terminal_cost(fm.model, v[f"Z{s}_{a}"][:, -1]))
                     for a, fm in enumerate(self.sfms)]
            epi.append(float(pr.combine(costs)))
        out = {"tau": tau, "best_response": float(best_cost), "epigraph_costs": epi}
        if plant is not None:
            out["plant_costs"] = plant
        log.info("round %d: τ %.6g, best response %.6g (gap %.2e); scenarios' epigraph costs %s%s",
                 len(self._timing["rounds"]) + 1, tau, best_cost, relative_gap(best_cost, tau),
                 ", ".join(f"{c:.6g}" for c in epi),
                 "" if "plant_costs" not in out else "; on the plant " + ", ".join(f"{c:.6g}" for c in out["plant_costs"]))
        return out

    def _contact_report(self, v: dict, scenarios: list[Scenario], x0) -> dict:
        """Per epigraph scenario: its contact forces (M × 3·npoints, decision units) and the
        worst contact conditions (:func:`offline.models.contact.shooting_conditions`); the
        plant the best response and the defect used."""
        c, a = self.contact, self.contact.model_index
        xa0 = self.problem.models[a].lift @ x0
        out = {"best_response_plant": self.plant.models[a].name, "forces": [], "conditions": []}
        for s in range(len(scenarios)):
            if f"L{s}" not in v:  # a scenario found after the last epigraph solve
                break
            xs = np.vstack([xa0[None, :], v[f"Z{s}_{a}"].T])
            lam = v[f"L{s}"].T
            out["forces"].append(lam)
            out["conditions"].append(shooting_conditions(c, xs, lam))
        return out

    def _mismatch(self, x0, U, fine: Scenario) -> float:
        """|J_scenario-grid − J_fine| for the projected worst scenario under the final u:
        how far τ's discretisation is from the certificate's (0 when the grids agree; None
        with contacts, whose scenario copies carry decided forces that no forward
        simulation reproduces)."""
        if self.sgrid is self.grid:
            return 0.0
        if self.contact is not None:
            return None
        sc = self._project(fine)
        j_coarse = self.problem.combine(
            simulate_cost(self.plant, self.sfms, self.sgrid, x0, self._stage_controls(U), sc.w, sc.theta)[0])
        j_fine = self.br.evaluate(x0, self.br.controls(self.t, U.T), self._refine(sc))[0]
        return float(abs(j_coarse - j_fine))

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
        (:func:`offline.simulate.simulate`); the defect compares it with the fine grid the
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
        for a, m in enumerate(self.plant.models):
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
