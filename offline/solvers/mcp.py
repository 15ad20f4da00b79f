"""The thesis's robust formulation (§4.3, eq. 4.23–4.41; relaxation eq. 6.38–6.39).

The inner maximisation over (w, θ) is replaced by its discrete first-order conditions:
with the inner Lagrangian

    ℒ = J(X, U, W, Θ) + Σ_α ⟨Λ_α, Ẋ_α − f_α⟩ + ⟨ν_α, X_α(0) − x0_α⟩
        + ⟨μ⁻, W − w_lb⟩ + ⟨μ⁺, w_ub − W⟩   (same for a free Θ),

the outer problem minimises J subject to the collocated dynamics, ∇_X ℒ = 0 (costate
equations), ∇_W ℒ = 0 (and ∇_Θ ℒ = 0), μ± ≥ 0 and the relaxed complementarity
μ⁻·(W − w_lb) ≤ ε, μ⁺·(w_ub − W) ≤ ε.

First-order conditions are necessary, not sufficient: the outer minimisation is free to
pick the inner problem's minima and saddle points, and it does. Four things keep the
result a maximum, or say that it is not one:

* **γ above the open-loop gain** (``gain_check``): with u fixed, the inner problem is
  concave in w near the plan only if γ exceeds the L2 gain from w to the cost's output
  (:mod:`offline.gain`). A cold solve computes that gain along its nominal guess and, at
  or above γ, reports ``failed`` without iterating: on kr5 (γ = 0.05, gain 5.8 on a 0.5 s
  horizon) the conditions had claimed −0.62 after 300 iterations, below the cost of w = 0.

* **A square transcription** (:meth:`MCPSolver._defects`). Collocating every LGL node and
  fixing x(0) over-determines the states; the disturbance then has to satisfy nx extra
  conditions, w = 0 is infeasible in the inner problem, and the outer problem had found
  bang-bang w cancelled by u (biped3) and claimed costs below zero (toy2d).
* **θ at the vertices of its box** (``theta_mode="vertices"``, the default). θ has no
  penalty in the cost and enters the dynamics non-affinely (biped3: the torso mass), so
  the inner problem is not concave in θ and its stationary points include minima — on
  biped3 the outer problem chose a light torso that its own control balanced. With w
  entering affinely and −γ²‖w‖² in the cost, the Hamiltonian is concave in w (eq. 4.22's
  arg max is the stationary point), so here each constant θ vertex (and θ nominal) gets
  its own w adversary, defined by first-order conditions in w only, and the claimed
  cost is the largest of them (an epigraph, like ``aggregate = "max"``). Time-varying
  θ(t), which the certificate searches, can do more; ``gap`` reports it.
  ``theta_mode="nodes"`` keeps the thesis's free Θ at the nodes.
* **A smooth control** (``control_modes``, default N // 2 + 1 Legendre modes per
  interval): with every mode free, the biped's control used node-to-node patterns that
  the collocation cannot resolve, so its discrete game had nothing to do with the robot
  (re-simulation defect 1.1 rad at N = 30).
* **A saddle-point check after the solve** (:meth:`MCPSolver._saddle_check`): the
  claimed cost must not lie below that of the calm adversary (w = 0, θ nominal, which
  is admissible) in the solver's own discretisation, and the inner problem's reduced
  Hessian in its free adversary variables must be negative semidefinite. A solve that
  fails either check is reported ``failed`` with the reason, its certificate kept.

**θ(t) rounds** (``theta_rounds``): the vertices leave out θ that changes in time, and
on biped3 one switch of the torso mass from −10 to +10 kg after 0.1 s raised the MCP
control's worst case from 0.36 (θ constant) to 1.9 (nominal control: 2.03). After the
solve, the certificate's worst θ(t) joins the scenarios as a fixed signal with its own
w adversary and the game is solved again, until the gap is below ``gap_tol``. The signals
are piecewise constant on the problem's ``theta_pieces``, which must divide the mesh, so
the collocation sees every step at an interval boundary. Each round starts from the one
before: the old scenarios from their own values, the new one from the certificate's best
response (its w and states) with the costates and multipliers of its group's costliest
scenario. On biped3's two-model problem the second round had stopped at 500 iterations
when the new scenario started from the reported scenario's states and zero costates.

With ``aggregate = "max"`` every model gets its own adversary (max_w max_α J_α =
max_α max_w J_α); with ``sum`` one adversary acts on the concatenated models (thesis
eq. 5.36).
"""

from __future__ import annotations

import itertools
import re
import time
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np
from pydantic import Field

from offline.certify import best_response_for
from offline.problem import RobustProblem, SpecError
from offline.solution import Solution, relative_gap
from offline.solvers.base import node0_extrapolation, square_control_modes, square_rows
from offline.solvers.nominal import CollocatedSolver, CollocatedSpec


class MCP(CollocatedSpec):
    """First-order (complementarity) robust solver of thesis §4.3."""

    kind: Literal["mcp"] = "mcp"
    eps: float = Field(1e-6, gt=0, le=1, description="Complementarity relaxation ε in Gᵢ·Hᵢ ≤ ε (thesis eq. 6.39).")
    theta_mode: Literal["vertices", "nodes"] = Field(
        "vertices",
        description="'vertices': θ constant at each vertex of its box and at its nominal value, one w adversary "
        "per value (the inner problem is then concave in its variables when γ exceeds the gain); 'nodes': θ free "
        "at every node with first-order conditions only (thesis §4.3 as written; its stationary points can be minima).",
    )
    control_modes: int = Field(
        0, ge=0, le=200,
        description="Legendre modes of the control per interval (polynomial degree + 1); 0: N // 2 + 1. "
        "With all N − 1 modes the square transcription allows, the biped's robust control used node-to-node "
        "patterns that the collocation does not resolve (re-simulation defect 1.1 at N = 30; 7e-5 with 16 modes).",
    )
    theta_rounds: int = Field(
        0, ge=0, le=10,
        description="Rounds of θ(t) exchange after the solve: the certificate's worst time-varying θ(t) (best "
        "response on the fine grid, sampled at the nodes) joins the scenarios as a fixed signal with its own w "
        "adversary and the game is solved again, until gap ≤ gap_tol (status certified) or this many signals "
        "were added (not_certified). 0: none, the thesis's formulation. Needs certify=True.",
    )
    gap_tol: float = Field(1e-2, gt=0, lt=1, description="Gap that ends the θ(t) rounds (``theta_rounds``).")
    gain_check: bool = Field(
        True,
        description="Before a cold solve, compare γ with the open-loop L2 gain from w to the cost's output along "
        "the nominal plan (offline.gain); at or above it the inner maximisation is not concave, its first-order "
        "conditions admit minima, and the solve is reported failed without running IPOPT. False: solve anyway.",
    )
    saddle_tol: float = Field(
        1e-6, gt=0, lt=1,
        description="Relative tolerance of the saddle-point check: claimed ≥ calm-adversary cost − tol·max(1, |cost|) "
        "and reduced inner Hessian eigenvalues ≤ tol·max(1, max |eigenvalue|).",
    )

    def canonical(self) -> dict:
        # Fields added after MCP libraries existed are left out at their defaults, so those
        # libraries' configs (config_hash) keep their text; gap_tol only acts with rounds.
        d = super().canonical()
        if not d.get("theta_rounds"):
            d.pop("theta_rounds", None)
            d.pop("gap_tol", None)
        if d.get("gain_check") is True:
            d.pop("gain_check")
        return d

    def build(self, problem: RobustProblem) -> "MCPSolver":
        pieces, intervals = problem.spec.theta_pieces, problem.spec.intervals
        if self.theta_rounds and problem.ntheta:
            if not self.certify:
                raise SpecError("theta_rounds: the θ(t) rounds come from the certificate; set certify=True "
                                "or theta_rounds=0")
            if not pieces or intervals % pieces:
                raise SpecError(
                    f"theta_rounds: the certificate's θ(t) steps must fall on mesh-interval boundaries, so the "
                    f"problem's intervals ({intervals}) must be a multiple of its theta_pieces "
                    f"({pieces}{' = one value per fine-grid piece' if not pieces else ''}); "
                    "e.g. theta_pieces=5 with intervals=10")
        return MCPSolver(self, problem)


@dataclass
class _Scenario:
    """One inner maximisation: a group of models, its adversary W and its θ (fixed or free)."""

    group: list[int]
    theta: np.ndarray | None  # constant θ, or None when Θ is a free variable (theta_mode="nodes")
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


class MCPSolver(CollocatedSolver):
    name = "mcp"

    _nominal = None
    _cold: tuple | None = None  # (x0, nominal solution) of the last cold start
    _check_fn = None
    _calm_fn = None
    _signal_hint: dict | None = None  # see _guess_missing_scenarios

    def __init__(self, spec: MCP, problem: RobustProblem, signals: int = 0) -> None:
        self._signals = signals  # θ(t) signal scenarios per model group (theta_rounds)
        self._siblings: dict[int, MCPSolver] = {}
        super().__init__(spec, problem)

    # Transcription ---------------------------------------------------------------------
    def _setup_nodes(self) -> None:
        """Collocated rows and the node-0 extrapolation (see :meth:`_defects`): the
        disturbance and control values at the one node that is not collocated come from
        the polynomial through the others, so every trajectory stays one smooth polynomial."""
        lgl = self.problem.transcription
        self.keep = square_rows(lgl)
        self.extrap = node0_extrapolation(lgl)

    def _full(self, V):
        """Node values on all nodes from values on nodes 1 … n − 1 (CasADi or numpy)."""
        N = self.problem.transcription.nodes
        if isinstance(V, np.ndarray):
            return np.hstack([V[:, : N - 1] @ self.extrap[:, None], V])
        return ca.horzcat(ca.mtimes(V[:, : N - 1], ca.DM(self.extrap)), V)

    def _defects(self, m, X, U, Wc, THc):
        """ẋ − f at every node but the first of each interval (one row per unknown node).

        Collocating all N LGL nodes of an interval and also fixing its first value gives
        N + 1 conditions per state on a polynomial with N coefficients (D has rank N − 1):
        each state's interpolated ẋ must lose its top Legendre mode. In a nominal solve the
        control absorbs those nx extra conditions; in the inner problem (u fixed) the
        disturbance has to, so w = 0 is not even feasible there and the first-order
        conditions describe another game. Dropping the first row of every interval leaves
        a square system: X is a function of (U, W, Θ), and the inner problem is a genuine
        maximisation over the box of (W, Θ).
        """
        return self.col.defects(m, X, U, self._full(Wc), self._full(THc), keep=self.keep)

    def _groups(self) -> list[list[int]]:
        n = len(self.problem.models)
        return [[a] for a in range(n)] if self.problem.spec.aggregate == "max" else [list(range(n))]

    def _scenarios(self) -> list[_Scenario]:
        """Constant-θ scenarios of every group, then the θ(t) signals, signal by signal.

        Signals come last so that a sibling with one more signal keeps every earlier
        scenario's index, and with it the names of its blocks: a warm start from the
        previous round then hands each scenario its own values.
        """
        pr = self.problem
        out, signal_groups = [], []
        for group in self._groups():
            uses_theta = any(pr.models[a].uses_theta for a in group)
            if not uses_theta:
                out.append(_Scenario(group, pr.theta_nominal, "theta=nominal"))
            elif self.spec.theta_mode == "nodes":
                out.append(_Scenario(group, None, "theta free"))
            else:
                for th in theta_vertices(pr):
                    out.append(_Scenario(group, th, f"theta={np.round(th, 6).tolist()}"))
            if uses_theta:
                signal_groups.append(group)
        for j in range(self._signals):
            out += [_Scenario(group, None, f"theta(t) #{j + 1}", signal_no=j) for group in signal_groups]
        return out

    def _bounded(self, name: str, var, lo: np.ndarray, hi: np.ndarray, g, lbg, ubg):
        """Multipliers and relaxed complementarity for a box-bounded adversary variable.

        Returns the term to add to the inner Lagrangian.
        """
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
                J = J + col.cost(m, X, U, self._full(W))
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

    # Guess and result ------------------------------------------------------------------
    def _guess(self, warm, x0):
        if warm is None:
            # Cold start from the nominal optimum (w = 0, θ nominal, multipliers 0): from a
            # constant guess IPOPT failed at N = 50 on toy2d; from here it converges.
            nominal = self._cold_nominal(x0)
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
        self._guess_missing_scenarios(g, raw, warm)
        for k, sc in enumerate(self.scenarios):
            g.setdefault(f"W{k}", g["W"][:, 1:])
            if sc.theta is None:
                g.setdefault(f"TH{k}", g["TH"][:, 1:])  # a signal's block is then clipped to its value
        if "tau" in self.x.blocks and warm is not None:
            g["tau"] = np.array([[max(warm.cost, warm.worst_case_cost if np.isfinite(warm.worst_case_cost) else warm.cost)]])
        return g

    def _guess_missing_scenarios(self, g: dict, raw: dict, warm) -> None:
        """Guesses for scenarios the warm solve did not have (a new θ(t) signal).

        The adversary and states come from ``self._signal_hint`` when it describes the
        scenario's signal: the certificate's best response, which is the inner problem's
        maximiser against the warm control. Multipliers and costates are copied from the
        warm solve's costliest scenario of the same model group. Left at zero they start
        far from their solution: on biped3's two-model problem the round then stopped at
        500 iterations, with or without the best-response guess.
        """
        costs = list(warm.extras.get("scenario_costs", {}).values()) if raw else []
        hint = self._signal_hint or {}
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

    def _cold_nominal(self, x0) -> Solution:
        """The nominal solve from x0 (the cold-start guess and the gain check share it)."""
        if self._cold is not None and np.array_equal(self._cold[0], x0):
            return self._cold[1]
        if self._nominal is None:
            from offline.solvers.nominal import Nominal

            self._nominal = Nominal(certify=False, max_iter=self.spec.max_iter, tol=self.spec.tol).build(self.problem)
        sol = self._nominal.solve(x0)
        self._cold = (np.array(x0, float), sol)
        return sol

    def _gain_refusal(self, x0) -> Solution | None:
        """A failed Solution when γ does not exceed the open-loop gain along the nominal plan."""
        from offline.gain import open_loop_gain

        start = time.perf_counter()
        nominal = self._cold_nominal(x0)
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

    def _solution(self, x0, res, stats, dt, ok):
        v = self.x.unpack(res["x"])
        costs = [float(c) for c in self.scenario_cost.call([res["x"], x0])]
        pr, n = self.problem, self.col.n
        # Report the costliest scenario (under "sum", its group holds every model).
        k = int(np.argmax(costs))
        sc = self.scenarios[k]
        v["W"] = self._full(v[f"W{k}"])
        v["TH"] = self._full(v[f"TH{k}"]) if f"TH{k}" in v else np.tile(sc.theta[:, None], (1, n))
        for a in range(len(pr.models)):
            # Models outside the reported group: their own costliest scenario's states.
            kk = k if a in sc.group else max((j for j, s in enumerate(self.scenarios) if a in s.group), key=lambda j: costs[j])
            v[f"X{a}"] = v[f"X{a}s{kk}"]
        sol = self._solution_from(v, x0, res, stats, dt, ok)
        sol.extras["scenario_costs"] = {s.tag + (f" models={s.group}" if len(self.scenarios) > 1 else ""): c
                                        for s, c in zip(self.scenarios, costs)}
        sol.extras["x_opt"] = np.asarray(res["x"], float).copy()  # the whole NLP point, for checks
        if ok:
            sol.extras["saddle_check"] = self._saddle_check(res["x"], x0, sol.cost, v["U"])
        return sol

    def solve(self, x0, warm_start: Solution | None = None, sensitivity: bool = False) -> Solution:
        if self.spec.theta_rounds and self.spec.certify:
            return self._solve_rounds(x0, warm_start, sensitivity)
        return self._solve_once(x0, warm_start, sensitivity)

    def _ipopt_extra(self) -> dict:
        # METIS ordering: IPOPT took 1.3–2.0 s against 2.9–3.3 s with QAMD on the biped3
        # MCP NLP (10 × 7 mesh, alternating A/B runs on a quiet machine); toy2d the same.
        # MUMPS without its own scaling and IPOPT's adaptive barrier update: on that NLP,
        # from the benchmark's three states, 0.74 s against 1.24 s median (10–16 iterations
        # against 22–26), same optima; toy2d's MCP variants the same to 5 digits.
        return {**super()._ipopt_extra(), "ipopt.mumps_pivot_order": 5, "ipopt.mumps_scaling": 0,
                "ipopt.mu_strategy": "adaptive"}

    # θ(t) rounds -----------------------------------------------------------------------
    def _sibling(self, k: int) -> "MCPSolver":
        """The solver of this problem with k θ(t) signal scenarios.

        Only the last one built is kept: a round moves on to k + 1 and does not come back,
        and the next initial state of a chain starts where the last one ended (its signals
        are handed over). Keeping them all had cost kr5's 5 × 8 mesh its process: each
        expanded NLP holds gigabytes (9.6 GB peak to build the one with 3 signals), and
        the three siblings together ran the 24 GB machine out of memory.
        """
        if k == self._signals:
            return self
        if k not in self._siblings:
            self._siblings.clear()
            sib = MCPSolver(self.spec, self.problem, signals=k)
            sib._nominal = self._nominal
            sib._cold = self._cold
            self._siblings[k] = sib
        return self._siblings[k]

    def _fix_signals(self, values: list[np.ndarray]) -> None:
        """Hold each signal scenario's Θ block at its node values (lbx = ubx)."""
        names = list(self.x.blocks)
        for k, sc in enumerate(self.scenarios):
            if sc.signal:
                i = names.index(f"TH{k}")
                self.x.lbs[i] = self.x.ubs[i] = np.asarray(values[sc.signal_no], float).ravel(order="F")

    def _solve_rounds(self, x0, warm: Solution | None, sensitivity: bool) -> Solution:
        """Solve, certify, add the certificate's θ(t) as a signal scenario, repeat (``theta_rounds``).

        The first-order conditions handle w (concave in w for γ above the gain) and the
        exchange handles θ(t), for which they are not sufficient. A warm start from an MCP
        solution of the same transcription also hands over its signals (a neighbouring
        initial state or the previous receding-horizon plan usually meets the same θ(t)).
        """
        x0 = self.problem.check_x0(x0)
        start = time.perf_counter()
        cap = self.spec.theta_rounds
        br = best_response_for(self.problem, **self.spec.certificate())
        # Θ lives on nodes 1 … n − 1 (node 0 is extrapolated); a node on a piece boundary is
        # collocated as the end of the interval before it, so it takes that side's value.
        node_t = np.maximum(self.col.t[1:] - 1e-9 * self.problem.horizon, 0.0)
        shape = (self.problem.ntheta, self.col.n - 1)
        seeds = [] if warm is None else warm.extras.get("theta_signals", [])
        signals = [np.asarray(v, float) for v in seeds if np.shape(v) == shape][-cap:]
        seen: list = []  # worst scenarios so far: extra starts of the next best response
        rounds = []
        hint = None  # the last best response, as a guess for its signal's scenario
        for r in range(cap + 1):
            solver = None  # let the last round's sibling go before the next one is built
            solver = self._sibling(len(signals))
            solver._fix_signals(signals)
            solver._signal_hint = hint
            t_round = time.perf_counter()
            try:
                sol = solver._solve_once(x0, warm, sensitivity, with_certificate=False)  # certified below
            finally:
                solver._signal_hint = None
            t_round = time.perf_counter() - t_round
            if not sol.success:
                break
            best = br.solve(x0, sol.t, sol.u, extra_starts=seen[-3:])
            sol.worst_case_cost, sol.gap = best.cost, relative_gap(best.cost, sol.cost)
            rounds.append({"signals": len(signals), "claimed": sol.cost, "worst_case": best.cost, "gap": sol.gap,
                           "iterations": sol.iterations, "ipopt_s": sol.solve_time_s, "solve_s": t_round,
                           "certify_s": best.solve_time_s})
            if sol.gap <= self.spec.gap_tol:
                sol.status = "certified"
                break
            new = best.scenario.theta[br.grid.piece_of(node_t)].T  # (q × n − 1)
            repeated = any(np.allclose(new, s_) for s_ in signals)
            if repeated or r == cap:
                why = "the best response repeated a θ(t) signal" if repeated else f"theta_rounds = {cap} used up"
                sol.status = "not_certified"
                sol.message = f"{why}, gap {sol.gap:.3g} > gap_tol {self.spec.gap_tol:g} ({sol.message})"
                break
            signals = (signals + [new])[-cap:]
            seen.append(best.scenario)
            warm = sol
            hint = self._best_response_hint(br, best, len(signals) - 1, node_t)
        sol.extras["theta_signals"] = signals
        sol.extras["theta_rounds"] = rounds
        sol.extras["certify_time_s"] = sum(rd["certify_s"] for rd in rounds)
        sol.solve_time_s = time.perf_counter() - start
        sol.iterations = sum(rd["iterations"] for rd in rounds) or sol.iterations
        return sol

    def _best_response_hint(self, br, best, signal: int, node_t: np.ndarray) -> dict:
        """A best response on the certificate's grid as node values of the MCP transcription."""
        grid_t = np.append(br.grid.starts, self.problem.horizon)
        states = {a: np.array([np.interp(self.col.t, grid_t, xs[:, i]) for i in range(xs.shape[1])])
                  for a, xs in enumerate(best.states)}
        return {"signal": signal, "w": best.scenario.w[br.grid.piece_of(node_t)].T, "states": states}

    def _solve_once(self, x0, warm_start: Solution | None = None, sensitivity: bool = False,
                    with_certificate: bool | None = None) -> Solution:
        if warm_start is None and self.spec.gain_check:
            refused = self._gain_refusal(self.problem.check_x0(x0))
            if refused is not None:
                return refused
        sol = super().solve(x0, warm_start=warm_start, sensitivity=sensitivity, with_certificate=with_certificate)
        chk = sol.extras.get("saddle_check")
        if sol.success and chk is not None and not chk["ok"]:
            # Certified numbers stay: they say how far from a saddle point the answer is.
            sol.status = "failed"
            sol.message = f"not a saddle point ({sol.message}): " + "; ".join(chk["reasons"])
        return sol

    # Saddle-point check ----------------------------------------------------------------
    def _block_index(self, names) -> np.ndarray:
        idx = []
        for nm in names:
            o, r, c = self.x.blocks[nm]
            idx.append(np.arange(o, o + r * c))
        return np.concatenate(idx)

    def _build_checks(self) -> None:
        """CasADi functions for the reduced inner Hessian of every scenario and the calm cost."""
        xs = ca.SX.sym("x", self.x.size)
        p = ca.SX.sym("p", self.problem.nominal.nx)
        outs = []
        for sc in self.scenarios:
            lag = ca.Function("lag", [self.x.vec(), self.x0], [sc.lag, sc.dyn]).expand()
            lg, dyn = lag(xs, p)
            # derivatives in the scenario's own variables only (dense copies of the full
            # Hessian took seconds per check on a robot)
            idx = self._block_index(sc.z_blocks).tolist()
            z = xs[idx]
            grad = ca.gradient(lg, xs)[idx]
            outs += [ca.jacobian(grad, z), ca.jacobian(dyn, z)]
        self._check_fn = ca.Function("saddle_check", [xs, p], outs)
        # Calm adversary in the same transcription: w = 0, θ nominal, X from the square system.
        pr, col = self.problem, self.col
        U = ca.MX.sym("U", pr.nu, col.n)
        x0 = ca.MX.sym("x0", pr.nominal.nx)
        n1 = col.n - 1
        W = ca.DM.zeros(pr.nw, n1)
        TH = ca.DM(np.tile(pr.theta_nominal[:, None], (1, n1)))
        Xs = [ca.MX.sym(f"X{a}", m.nx, col.n) for a, m in enumerate(pr.models)]
        res = ca.vertcat(*[ca.vertcat(ca.vec(self._defects(m, Xs[a], U, W, TH)), self._initial(a, Xs[a]))
                           for a, m in enumerate(pr.models)])
        res = ca.substitute(res, self.x0, x0)
        z = ca.vertcat(*[ca.vec(X) for X in Xs])
        rf = ca.rootfinder("calm", "newton", ca.Function("r", [z, ca.vertcat(ca.vec(U), x0)], [res]).expand(),
                           {"error_on_fail": False, "abstol": 1e-12, "max_iter": 50})
        zs = ca.MX.sym("z", z.size1())
        pp = ca.MX.sym("pp", pr.nu * col.n + pr.nominal.nx)
        zsol = rf(zs, pp)
        Xn = ca.vertsplit(zsol, [0] + list(np.cumsum([m.nx * col.n for m in pr.models])))
        costs = [col.cost(m, ca.reshape(Xn[a], m.nx, col.n), ca.reshape(pp[: pr.nu * col.n], pr.nu, col.n),
                          ca.DM.zeros(pr.nw, col.n)) for a, m in enumerate(pr.models)]
        resid = ca.Function("r", [z, ca.vertcat(ca.vec(U), x0)], [res])(zsol, pp)
        self._calm_fn = ca.Function("calm_cost", [zs, pp], [ca.vertcat(*costs), ca.norm_inf(resid)])

    def _saddle_check(self, xopt, x0, claimed: float, U: np.ndarray) -> dict:
        """Is the answer a saddle point of the discrete game? (see the module docstring)

        * calm: the cost of w = 0, θ nominal against the same U in the same
          transcription; a maximum over (w, θ) cannot lie below it;
        * curvature: per scenario, the Hessian of the inner Lagrangian reduced to the
          adversary variables strictly inside their bounds (states eliminated through
          the square dynamics) must be negative semidefinite at a local maximum.
        """
        if self._check_fn is None:
            self._build_checks()
        tol = self.spec.saddle_tol
        xopt = np.asarray(xopt, float).ravel()
        reasons, curv = [], []
        mats = [np.asarray(ca.DM(m)) for m in self._check_fn(xopt, x0)]
        v = self.x.unpack(xopt)
        for k, sc in enumerate(self.scenarios):
            H, A = mats[2 * k], mats[2 * k + 1]
            nxz = sum(self.problem.models[a].nx * self.col.n for a in sc.group)
            free = []
            for nm in sc.free_blocks:
                o, r, c = self.x.blocks[nm]
                val, lo, hi = xopt[o:o + r * c], self.x.lb[o:o + r * c], self.x.ub[o:o + r * c]
                span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
                free.append((val - lo > 1e-6 * span) & (hi - val > 1e-6 * span))
            free = np.concatenate(free)
            if not free.any():
                curv.append(-np.inf)
                continue
            Ax, Aw = A[:, :nxz], A[:, nxz:][:, free]
            Z = np.vstack([-np.linalg.solve(Ax, Aw), np.eye(Aw.shape[1])])
            sel = np.concatenate([np.arange(nxz), nxz + np.flatnonzero(free)])
            Hr = Z.T @ H[sel][:, sel] @ Z
            eig = np.linalg.eigvalsh(0.5 * (Hr + Hr.T))
            curv.append(float(eig.max()))
            if eig.max() > tol * max(1.0, float(np.abs(eig).max())):
                reasons.append(f"scenario {sc.tag}: the inner problem curves upwards (reduced Hessian eigenvalue "
                               f"{eig.max():.3g} > 0 in the free adversary variables), a saddle or minimum, not a maximum")
        zc = np.concatenate([v[f"X{a}s0"].ravel(order="F") if f"X{a}s0" in v else
                             next(v[f"X{a}s{j}"] for j, s in enumerate(self.scenarios) if a in s.group).ravel(order="F")
                             for a in range(len(self.problem.models))])
        costs, resid = self._calm_fn(zc, np.concatenate([U.ravel(order="F"), x0]))
        calm = self.problem.combine(np.asarray(costs).ravel().tolist())
        resid = float(resid)
        if not np.isfinite(calm) or resid > 1e-8:
            reasons.append(f"the calm adversary's states did not solve (residual {resid:.2g})")
        elif claimed < calm - tol * max(1.0, abs(calm)):
            reasons.append(f"claimed cost {claimed:.6g} is below {calm:.6g}, the cost of the admissible calm "
                           "adversary (w = 0, θ nominal) in the same discretisation")
        return {"ok": not reasons, "reasons": reasons, "calm_cost": float(calm), "max_curvature": curv}
