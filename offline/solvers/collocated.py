"""The collocated solvers' common base: the control and the states at the LGL nodes of the
mesh (thesis §4.3, eq. 4.29–4.32), one NLP per built solver, solved by IPOPT."""

from __future__ import annotations

import re

import casadi as ca
import numpy as np
from pydantic import Field

from offline.buildcache import build_key, cached_nlpsol
from offline.certify import certify
from offline.problem import RobustProblem
from offline.solution import Solution
from offline.solvers.base import (
    Collocation, KKTSensitivity, Layout, ipopt_options, legendre_high_modes, resimulate_defect, run_ipopt,
    succeeded, warm_guess,
)
from offline.solvers.protocol import SolverSpec


class CollocatedSpec(SolverSpec):
    """Settings of the solvers that collocate the control on the LGL nodes."""

    certify_substeps: int = Field(
        2, ge=1, le=20,
        description="RK4 steps per piece of the certificate's fine grid: fewer make the certificate cheaper "
        "and its integration of the worst case coarser.",
    )
    certify_jit: bool = Field(
        False,
        description="Compile the certificate's fine-grid piece functions to C (gcc): slower to build, faster "
        "per evaluation. With the 'pieces' graph (the robots') the libraries go to the build cache, so a later "
        "process loads them; with 'mx' the compile is once per process.",
    )
    bound_checks: int = Field(
        0, ge=0, le=16,
        description="Points inside every gap between nodes where the control polynomial is bounded too "
        "(0: at the nodes only, as in thesis §4.4; overshoot is then saturated when applied).",
    )

    def certificate(self) -> dict:
        return {**super().certificate(), "substeps": self.certify_substeps, "jit": self.certify_jit}


class CollocatedSolver:
    """Common driver: subclasses define the NLP in ``_define``; this class solves it."""

    name = "base"

    def __init__(self, spec: CollocatedSpec, problem: RobustProblem) -> None:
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
        key = build_key(problem, spec, f"{type(self).__module__}.{type(self).__qualname__}",
                        signals=getattr(self, "signals", 0))
        self.solver = cached_nlpsol(self.name, "ipopt", self.nlp, ipopt_options(spec, self._ipopt_extra()), key)
        self._sens: KKTSensitivity | None = None

    def _define(self):
        """The NLP: (objective, constraint blocks, their lower and upper bounds)."""
        raise NotImplementedError

    def _ipopt_extra(self) -> dict:
        return {"expand": True}

    # Pieces shared by the subclasses -------------------------------------------------
    def _controls(self) -> ca.MX:
        """Node controls, bounded at the nodes (thesis §4.4) and, with ``bound_checks`` = k,
        at k evenly spaced points inside every gap between nodes (linear constraints).

        The LGL polynomial can overshoot between nodes; the applied control is saturated
        (:meth:`Solution.at`) and the certificate integrates that saturated control, so a
        bang-bang control re-simulates closer to its collocated states with checks. They
        are off by default: dense checks slow IPOPT's linear algebra, and weakly active
        checks spoil the KKT sensitivities.
        """
        lo, hi = self.problem.bounds("u")
        U = self.x.add("U", self.problem.nu, self.col.n, lo, hi)
        k = self.spec.bound_checks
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
              with_certificate: bool | None = None, bounds: dict | None = None) -> Solution:
        """``with_certificate``: run the certificate (None: as ``spec.certify`` says).
        ``bounds``: {block name: (lb, ub)}, arrays of the block's shape replacing its
        bounds for this solve (e.g. ``LAM`` held at 0 on some nodes: a fixed contact mode)."""
        x0 = self.problem.check_x0(x0)
        lbx, ubx = self.x.lb, self.x.ub
        for name, (lo, hi) in (bounds or {}).items():
            if name not in self.x.blocks:
                raise KeyError(f"bounds: no decision block {name!r}; blocks: {', '.join(self.x.blocks)}")
            o, r, c = self.x.blocks[name]
            lbx[o : o + r * c] = np.broadcast_to(np.asarray(lo, float), (r, c)).ravel(order="F")
            ubx[o : o + r * c] = np.broadcast_to(np.asarray(hi, float), (r, c)).ravel(order="F")
        return self._run(x0, self._guess(warm_start, x0), lbx, ubx, sensitivity, with_certificate)

    def _run(self, x0: np.ndarray, guess: dict, lbx: np.ndarray, ubx: np.ndarray, sensitivity: bool,
             with_certificate: bool | None) -> Solution:
        """One IPOPT solve from ``guess`` within (lbx, ubx), then the defect and the certificate."""
        args = {"x0": np.clip(self.x.pack(guess), lbx, ubx), "p": x0, "lbx": lbx, "ubx": ubx,
                "lbg": self.lbg, "ubg": self.ubg}
        res, stats, dt = run_ipopt(self.solver, **args)
        ok = succeeded(stats) and np.all(np.isfinite(res["x"]))
        sol = self._solution(x0, res, stats, dt, ok)
        if ok and sensitivity:
            if self._sens is None:
                self._sens = KKTSensitivity(self.nlp)
            jac = self._sens(res["x"], x0, res["lam_g"], res["lam_x"], self.lbg, self.ubg, lbx, ubx)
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
