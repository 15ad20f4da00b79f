"""Nominal solver: w = 0, θ = nominal — the non-robust baseline (thesis §6.2, "nominal RHC")."""

from __future__ import annotations

import re
from typing import Literal

from pydantic import Field

import casadi as ca
import numpy as np

from offline.certify import certify
from offline.problem import RobustProblem, SpecError
from offline.solution import Solution
from offline.solvers.base import (
    Collocation, KKTSensitivity, Layout, SolverSpec, ipopt_options, legendre_high_modes, resimulate_defect,
    run_ipopt, square_control_modes, square_rows, succeeded, warm_guess,
)


class CollocatedSpec(SolverSpec):
    """Settings of the solvers that collocate the control on the LGL nodes."""

    bound_checks: int = Field(
        0, ge=0, le=16,
        description="Points inside every gap between nodes where the control polynomial is bounded too "
        "(0: at the nodes only, as in thesis §4.4; overshoot is then saturated when applied).",
    )


class Nominal(CollocatedSpec):
    """Optimal control of every model with w = 0 and θ at its nominal value."""

    kind: Literal["nominal"] = "nominal"
    transcription: Literal["full", "square"] = Field(
        "full",
        description="'full': collocate all N nodes of every interval and fix x(0) (thesis §4.3 as written; one "
        "condition per state and interval more than the state polynomial has, which the control absorbs). "
        "'square': leave out each interval's first collocation row, so the states are determined by the "
        "control (as in the mcp solver); the control is then limited to control_modes Legendre modes.",
    )
    control_modes: int = Field(
        0, ge=0, le=200,
        description="Legendre modes of the control per interval (polynomial degree + 1). 0: N // 2 + 1 with "
        "the square transcription, all N with the full one. The square transcription keeps at most N − 1 (the "
        "first node's control is not collocated and follows the others). Fewer modes than nodes keep the control "
        "resolvable by the collocation: on biped3's two-model problem from (0.05, 0, 0, 0.3, 0, 0), one interval "
        "of 15 nodes with 8 modes re-simulated 0.3 rad off; two intervals of 15 nodes with 5 modes, 2e-5.",
    )

    def canonical(self) -> dict:
        # The two transcription fields are left out at their defaults, so library configs
        # (config_hash) written before they existed keep their hash.
        d = super().canonical()
        if d.get("transcription") == "full" and d.get("control_modes") == 0:
            d.pop("transcription")
            d.pop("control_modes")
        return d

    def build(self, problem: RobustProblem) -> "NominalSolver":
        return NominalSolver(self, problem)


class CollocatedSolver:
    """Common driver: subclasses define the NLP in ``_define``; this class solves it."""

    name = "base"

    def __init__(self, spec: SolverSpec, problem: RobustProblem) -> None:
        self.spec = spec
        self.problem = problem
        self.col = Collocation(problem)
        self.x = Layout("x")
        self.x0 = ca.MX.sym("x0", problem.nominal.nx)
        self._checks = None
        f, g, lbg, ubg = self._define()
        if self._checks is not None:
            g.append(self._checks[0])
            lbg.append(self._checks[1])
            ubg.append(self._checks[2])
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        self.nlp = {"x": self.x.vec(), "p": self.x0, "f": f, "g": ca.vertcat(*g)}
        self.solver = ca.nlpsol(self.name, "ipopt", self.nlp, ipopt_options(spec, self._ipopt_extra()))
        self._sens: KKTSensitivity | None = None

    def _ipopt_extra(self) -> dict:
        return {"expand": True}

    # Pieces shared by the subclasses -------------------------------------------------
    def _controls(self) -> ca.MX:
        """Node controls, bounded at the nodes (thesis §4.4) and, with ``bound_checks`` = k,
        at k evenly spaced points inside every gap between nodes (linear constraints).

        The LGL polynomial can overshoot between nodes; the applied control is saturated
        (:meth:`Solution.at`) and the certificate integrates that saturated control, so a
        bang-bang control re-simulates closer to its collocated states with checks. They
        are off by default: at N = 50 dense checks made IPOPT's linear algebra several
        times slower, and weakly active checks spoil the KKT sensitivities.
        """
        lo, hi = self.problem.bounds("u")
        U = self.x.add("U", self.problem.nu, self.col.n, lo, hi)
        k = getattr(self.spec, "bound_checks", 0)
        if k and (np.any(np.isfinite(lo)) or np.any(np.isfinite(hi))):
            t = self.col.t
            frac = np.arange(1, k + 1) / (k + 1)
            tc = (t[:-1, None] + np.diff(t)[:, None] * frac[None, :]).ravel()
            lmat = self.problem.transcription.interpolation(self.problem.horizon, tc)
            self._checks = (ca.vec(ca.mtimes(U, ca.DM(lmat).T)), np.tile(lo, len(tc)), np.tile(hi, len(tc)))
        return U

    def _limit_modes(self, U, modes: int, g: list, lbg: list, ubg: list) -> None:
        """Rows that keep the control U to ``modes`` Legendre modes per interval (linear)."""
        P = legendre_high_modes(self.problem.transcription, modes)
        if P.shape[0]:
            c = ca.vec(ca.mtimes(U, ca.DM(P).T))
            g.append(c)
            lbg.append(np.zeros(c.size1()))
            ubg.append(np.zeros(c.size1()))

    def _model_states(self, a: int, suffix: str = "") -> ca.MX:
        m = self.problem.models[a]
        return self.x.add(f"X{a}{suffix}", m.nx, self.col.n, m.x_lb, m.x_ub)

    def _initial(self, a: int, X: ca.MX) -> ca.MX:
        return X[:, 0] - ca.mtimes(ca.DM(self.problem.models[a].lift), self.x0)

    def _aggregate(self, costs: list[ca.MX], g: list, lbg: list, ubg: list) -> ca.MX:
        """Sum, or an epigraph variable τ ≥ J_α for ``max``."""
        if self.problem.spec.aggregate == "sum" or len(costs) == 1:
            return sum(costs)
        tau = self.x.add("tau", 1, 1)
        for c in costs:
            g.append(tau - c)
            lbg.append(np.zeros(1))
            ubg.append(np.full(1, np.inf))
        return tau

    # Solve ---------------------------------------------------------------------------
    def solve(self, x0, warm_start: Solution | None = None, sensitivity: bool = False,
              with_certificate: bool | None = None) -> Solution:
        """``with_certificate``: run the certificate (None: as ``spec.certify`` says)."""
        x0 = self.problem.check_x0(x0)
        guess = self._guess(warm_start, x0)
        args = {"x0": self.x.pack(guess), "p": x0, "lbx": self.x.lb, "ubx": self.x.ub, "lbg": self.lbg, "ubg": self.ubg}
        args["x0"] = np.clip(args["x0"], self.x.lb, self.x.ub)
        res, stats, dt = run_ipopt(self.solver, **args)
        ok = succeeded(stats) and np.all(np.isfinite(res["x"]))
        sol = self._solution(x0, res, stats, dt, ok)
        if ok and sensitivity:
            if self._sens is None:
                self._sens = KKTSensitivity(self.nlp)
            jac = self._sens(res["x"], x0, res["lam_g"], res["lam_x"], self.lbg, self.ubg)
            o, r, c = self.x.blocks["U"]
            sol.sensitivity = jac[o : o + r * c].reshape(c, r, -1)  # column-major (m × N) → (N, m, n)
        if ok:
            sol.defect = resimulate_defect(self.problem, sol)
            if self.spec.certify if with_certificate is None else with_certificate:
                certify(self.problem, sol, **self.spec.certificate())
        return sol

    def _guess(self, warm: Solution | None, x0: np.ndarray) -> dict:
        g = warm_guess(self.problem, warm, self.col.t, x0)
        if warm is not None and warm.solver == self.name:
            # Multipliers and other solver-specific blocks carry over when shapes agree.
            for k, val in warm.extras.get("raw", {}).items():
                if k in self.x.blocks and val.shape == self.x.blocks[k][1:] and k not in g:
                    g[k] = val
        if "tau" in self.x.blocks and warm is not None:
            g["tau"] = np.array([[warm.cost]])
        return g

    def _solution(self, x0, res, stats, dt, ok: bool) -> Solution:
        return self._solution_from(self.x.unpack(res["x"]), x0, res, stats, dt, ok)

    def _solution_from(self, v: dict, x0, res, stats, dt, ok: bool) -> Solution:
        pr = self.problem
        n = self.col.n
        W = v.get("W", np.zeros((pr.nw, n)))
        TH = v.get("TH", np.tile(pr.theta_nominal[:, None], (1, n)))
        return Solution(
            solver=self.name,
            x0=x0,
            t=self.col.t.copy(),
            x=[v[f"X{a}"].T.copy() for a in range(len(pr.models))],
            u=v["U"].T.copy(),
            w=W.T.copy(),
            theta=TH.T.copy(),
            cost=float(res["f"][0]),
            status="optimal" if ok else "failed",
            iterations=int(stats.get("iter_count", 0)),
            solve_time_s=dt,
            message=str(stats.get("return_status", "")),
            u_bounds=pr.bounds("u"),
            # every block but the ones a warm start rebuilds from the fields above (U, X0, X1, …)
            extras={"raw": {k: val for k, val in v.items() if k != "U" and not re.fullmatch(r"X\d+", k)}},
        )


class NominalSolver(CollocatedSolver):
    name = "nominal"

    def __init__(self, spec: SolverSpec, problem: RobustProblem) -> None:
        tr = getattr(spec, "transcription", "full")
        if (tr != "full" or getattr(spec, "control_modes", 0)) and type(self)._define is not NominalSolver._define:
            raise SpecError(f"transcription: {type(self).__name__} builds its own NLP with the full transcription "
                            f"and no control_modes limit; got transcription={tr!r}, "
                            f"control_modes={getattr(spec, 'control_modes', 0)}")
        super().__init__(spec, problem)

    def _control_modes(self) -> int:
        """Legendre modes the control keeps per interval (N: no limit)."""
        N = self.problem.transcription.nodes
        modes = getattr(self.spec, "control_modes", 0)
        if getattr(self.spec, "transcription", "full") == "square":
            return square_control_modes(N, modes)
        return max(2, min(modes, N)) if modes else N

    def _define(self):
        pr, col = self.problem, self.col
        U = self._controls()
        W = ca.DM.zeros(pr.nw, col.n)
        TH = ca.DM(np.tile(pr.theta_nominal[:, None], (1, col.n)))
        g, lbg, ubg, costs = [], [], [], []
        keep = square_rows(pr.transcription) if getattr(self.spec, "transcription", "full") == "square" else None
        # In the square transcription the first node's control enters no defect row; the
        # top-mode row fixes it to the extrapolation of the others, and lower modes smooth
        # the control (see ``control_modes``).
        self._limit_modes(U, self._control_modes(), g, lbg, ubg)
        for a, m in enumerate(pr.models):
            X = self._model_states(a)
            d = ca.vertcat(ca.vec(col.defects(m, X, U, W, TH, keep=keep)), self._initial(a, X))
            g.append(d)
            lbg.append(np.zeros(d.size1()))
            ubg.append(np.zeros(d.size1()))
            costs.append(col.cost(m, X, U, W))
        return self._aggregate(costs, g, lbg, ubg), g, lbg, ubg
