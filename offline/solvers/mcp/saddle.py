"""Is an MCP answer a saddle point of its discrete game? (second-order check after a solve)

First-order conditions are necessary, not sufficient; this check tells a maximum of the
inner problem from the minima and saddles the outer minimisation is free to pick.

* calm: the cost of w = 0, θ nominal against the same U in the same transcription; a
  maximum over (w, θ) cannot lie below it;
* curvature: per scenario, the Hessian of the inner Lagrangian reduced to the adversary
  variables strictly inside their bounds (states eliminated through the square dynamics)
  must be negative semidefinite at a local maximum.
"""

from __future__ import annotations

import weakref

import casadi as ca
import numpy as np

from offline.buildcache import build_key, cached_function


class SaddleCheck:
    """The check for one built MCP NLP (``solver``: a
    :class:`~offline.solvers.mcp.transcription.SquareGame`); CasADi functions built once."""

    def __init__(self, solver) -> None:
        self.solver = weakref.proxy(solver)  # the solver holds this check
        self.tol = solver.spec.saddle_tol
        key = lambda role: build_key(solver.problem, solver.spec, role, signals=solver.signals,  # noqa: E731
                                     graph=solver.graph)
        self._curvature_fn = cached_function(key("mcp.saddle.curvature"), self._build_curvature)
        self._calm_fn = cached_function(key("mcp.saddle.calm"), self._build_calm)

    def _block_index(self, names) -> np.ndarray:
        blocks = self.solver.x.blocks
        return np.concatenate([np.arange(o, o + r * c) for o, r, c in (blocks[nm] for nm in names)])

    def _build_curvature(self) -> ca.Function:
        """Per scenario: the inner Lagrangian's Hessian and the dynamics' Jacobian in the
        scenario's own variables (dense copies of the full Hessian are far too costly)."""
        s = self.solver
        xs = ca.SX.sym("x", s.x.size)
        p = ca.SX.sym("p", s.problem.nominal.nx)
        outs = []
        for sc in s.scenarios:
            lag = ca.Function("lag", [s.x.vec(), s.x0], [sc.lag, sc.dyn]).expand()
            lg, dyn = lag(xs, p)
            idx = self._block_index(sc.z_blocks).tolist()
            z = xs[idx]
            grad = ca.gradient(lg, xs)[idx]
            outs += [ca.jacobian(grad, z), ca.jacobian(dyn, z)]
        return ca.Function("saddle_check", [xs, p], outs)

    def _build_calm(self) -> ca.Function:
        """Cost of the calm adversary (w = 0, θ nominal) in the same transcription, the
        states solved from the square system by Newton's method, and the residual."""
        s = self.solver
        pr, col = s.problem, s.col
        U = ca.MX.sym("U", pr.nu, col.n)
        x0 = ca.MX.sym("x0", pr.nominal.nx)
        n1 = col.n - 1
        W = ca.DM.zeros(pr.nw, n1)
        TH = ca.DM(np.tile(pr.theta_nominal[:, None], (1, n1)))
        Xs = [ca.MX.sym(f"X{a}", m.nx, col.n) for a, m in enumerate(pr.models)]
        res = ca.vertcat(*[ca.vertcat(ca.vec(s._defects(m, Xs[a], U, W, TH)), s._initial(a, Xs[a]))
                           for a, m in enumerate(pr.models)])
        res = ca.substitute(res, s.x0, x0)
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
        return ca.Function("calm_cost", [zs, pp], [ca.vertcat(*costs), ca.norm_inf(resid)])

    def __call__(self, xopt, x0, claimed: float, U: np.ndarray) -> dict:
        """``{"ok", "reasons", "calm_cost", "max_curvature"}`` for the NLP point ``xopt``
        (claimed cost ``claimed``, node controls ``U`` (m × N)) from ``x0``."""
        s, tol = self.solver, self.tol
        xopt = np.asarray(xopt, float).ravel()
        reasons, curv = [], []
        mats = [np.asarray(ca.DM(m)) for m in self._curvature_fn(xopt, x0)]
        v = s.x.unpack(xopt)
        lb, ub = s.x.lb, s.x.ub
        for k, sc in enumerate(s.scenarios):
            H, A = mats[2 * k], mats[2 * k + 1]
            nxz = sum(s.problem.models[a].nx * s.col.n for a in sc.group)
            free = []
            for nm in sc.free_blocks:
                o, r, c = s.x.blocks[nm]
                val, lo, hi = xopt[o:o + r * c], lb[o:o + r * c], ub[o:o + r * c]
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
                             next(v[f"X{a}s{j}"] for j, sc in enumerate(s.scenarios) if a in sc.group).ravel(order="F")
                             for a in range(len(s.problem.models))])
        costs, resid = self._calm_fn(zc, np.concatenate([U.ravel(order="F"), x0]))
        calm = s.problem.combine(np.asarray(costs).ravel().tolist())
        resid = float(resid)
        if not np.isfinite(calm) or resid > 1e-8:
            reasons.append(f"the calm adversary's states did not solve (residual {resid:.2g})")
        elif claimed < calm - tol * max(1.0, abs(calm)):
            reasons.append(f"claimed cost {claimed:.6g} is below {calm:.6g}, the cost of the admissible calm "
                           "adversary (w = 0, θ nominal) in the same discretisation")
        return {"ok": not reasons, "reasons": reasons, "calm_cost": float(calm), "max_curvature": curv}
