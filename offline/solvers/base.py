"""Numerical pieces the solvers share: variable layout, LGL collocation of each model, the
square transcription's rows, IPOPT calls, warm starts, KKT sensitivities and the
re-simulation defect."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from library_db.trajectory import interpolate, interpolation_matrix
from offline.collocation import LGL
from offline.problem import Model, RobustProblem
from offline.simulate import simulate
from offline.solution import Solution
from offline.solvers.protocol import SolverSpec


class Layout:
    """Named blocks of a decision (or parameter) vector, each a (rows × cols) matrix."""

    def __init__(self, kind: str = "x", sym=ca.MX) -> None:
        self.kind = kind  # "x" (decisions) or "p" (parameters), for reading a dump
        self.sym = sym
        self.blocks: dict[str, tuple[int, int, int]] = {}
        self.syms: list[ca.MX] = []
        self.lbs: list[np.ndarray] = []
        self.ubs: list[np.ndarray] = []
        self.size = 0

    def add(self, name: str, rows: int, cols: int, lb=-np.inf, ub=np.inf):
        sym = self.sym.sym(name, rows, cols)
        self.blocks[name] = (self.size, rows, cols)
        self.size += rows * cols
        self.syms.append(sym)
        self.lbs.append(np.broadcast_to(np.asarray(lb, float).reshape(-1, 1) if np.ndim(lb) else lb, (rows, cols)).ravel(order="F"))
        self.ubs.append(np.broadcast_to(np.asarray(ub, float).reshape(-1, 1) if np.ndim(ub) else ub, (rows, cols)).ravel(order="F"))
        return sym

    def vec(self) -> ca.MX:
        return ca.vertcat(*[ca.vec(s) for s in self.syms])

    @property
    def lb(self) -> np.ndarray:
        return np.concatenate(self.lbs) if self.lbs else np.zeros(0)

    @property
    def ub(self) -> np.ndarray:
        return np.concatenate(self.ubs) if self.ubs else np.zeros(0)

    def unpack(self, v) -> dict[str, np.ndarray]:
        v = np.asarray(v, dtype=float).ravel()
        return {n: v[o : o + r * c].reshape((r, c), order="F") for n, (o, r, c) in self.blocks.items()}

    def pack(self, values: dict[str, np.ndarray], default: float = 0.0) -> np.ndarray:
        out = np.full(self.size, default, dtype=float)
        for n, (o, r, c) in self.blocks.items():
            if n in values:
                out[o : o + r * c] = np.broadcast_to(np.asarray(values[n], float), (r, c)).ravel(order="F")
        return out


@dataclass
class Collocation:
    """LGL collocation matrices of a problem (thesis §4.3, eq. 4.29–4.32)."""

    problem: RobustProblem
    t: np.ndarray = field(init=False)
    q: np.ndarray = field(init=False)
    D: np.ndarray = field(init=False)
    rows: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        lgl, T = self.problem.transcription, self.problem.horizon
        self.t = lgl.times(T)
        self.q = lgl.quadrature(T)
        self.D = lgl.derivative(T)
        self.rows = lgl.collocation_rows()

    @property
    def n(self) -> int:
        return len(self.t)

    def defects(self, model: Model, X, U, W, TH, keep: np.ndarray | None = None) -> ca.MX:
        """ẋ − f at every collocation row, for X (nx × N), U (m × N), W (p × N), TH (q × N).

        ``keep``: indices of the rows of :meth:`LGL.derivative` to collocate (None: all);
        :func:`square_rows` gives those of the square transcription.
        """
        if keep is None:
            r, D = self.rows, self.D
        else:
            r, D = self.rows[keep], self.D[keep]
        F = model.f.map(len(r))(X[:, r], U[:, r], W[:, r], TH[:, r], ca.DM(self.t[r]).T)
        return ca.mtimes(X, ca.DM(D).T) - F

    def cost(self, model: Model, X, U, W) -> ca.MX:
        """Quadrature of the running cost plus the terminal cost."""
        pr = self.problem
        xs, us, ws = ca.MX.sym("x", model.nx), ca.MX.sym("u", pr.nu), ca.MX.sym("w", pr.nw)
        ell = ca.Function("ell", [xs, us, ws], [pr.stage_cost(model, xs, us, ws)]).map(self.n)
        return ca.mtimes(ell(X, U, W), ca.DM(self.q)) + pr.terminal_cost(model, X[:, -1])


def square_rows(lgl: LGL) -> np.ndarray:
    """Rows of :meth:`LGL.derivative` that the square transcription collocates: every row
    but the first of each interval.

    On one interval, N collocated nodes plus the fixed x(0) are N + 1 conditions per state
    on a polynomial with N coefficients, and the differentiation matrix has rank N − 1, so
    one condition per state and interval is too many: the control has to absorb them
    (full transcription), or they make an NLP with few controls overconstrained. Without
    the first row of each interval every state has exactly as many conditions as unknown
    node values. The kept rows collocate the nodes 1 … n − 1 of the mesh once each, in
    order (a shared end node is collocated by the interval it ends).
    """
    n = lgl.nodes
    return np.array([r for r in range(lgl.intervals * n) if r % n != 0], dtype=int)


def node0_extrapolation(lgl: LGL) -> np.ndarray:
    """Weights e with v(τ₀) = e @ v(τ₁ … τ_{N−1}): the value at an interval's first node of
    the degree N − 2 polynomial through its other nodes (top Legendre mode zero)."""
    tau = np.array(lgl.tau, dtype=float)
    return interpolation_matrix(tau[1:].copy(), np.array([tau[0]]))[0]


def legendre_high_modes(lgl: LGL, keep: int) -> np.ndarray:
    """Rows P with P @ v = the Legendre coefficients of degree ≥ ``keep`` of the node values v
    (over the whole mesh, n_points columns), interval by interval.

    ``P @ v = 0`` keeps v a polynomial of degree < ``keep`` on every interval. ``keep`` ≥ N
    gives no rows; with ``keep`` = N − 1 the only row per interval is the top mode, which
    on the first interval is the same condition as :func:`node0_extrapolation`.
    """
    n, k_int = lgl.nodes, lgl.intervals
    keep = int(max(1, keep))
    if keep >= n:
        return np.zeros((0, lgl.n_points))
    V = np.polynomial.legendre.legvander(np.array(lgl.tau, float), n - 1)
    top = np.linalg.inv(V)[keep:]
    h = n - keep
    out = np.zeros((k_int * h, lgl.n_points))
    for k in range(k_int):
        out[k * h:(k + 1) * h, k * (n - 1):k * (n - 1) + n] = top
    return out


def square_control_modes(nodes: int, requested: int = 0) -> int:
    """Legendre modes per interval of the control in the square transcription: ``requested``
    (0: N // 2 + 1), at least 2 and at most N − 1 (the first node's control is not
    collocated and follows the others)."""
    return max(2, min(requested or nodes // 2 + 1, nodes - 1))


def ipopt_options(spec: SolverSpec, extra: dict | None = None) -> dict:
    opts = {
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.sb": "yes",
        "ipopt.max_iter": spec.max_iter,
        "ipopt.tol": spec.tol,
        "ipopt.acceptable_tol": max(spec.tol * 100, 1e-6),
        "ipopt.acceptable_iter": 5,
        # QAMD ordering: cheaper than MUMPS's default on the dense LGL blocks.
        "ipopt.mumps_pivot_order": 6,
        # IPOPT relaxes every bound by 1e-8·max(1, |bound|) while it iterates; the returned
        # point is put back inside the bounds the user gave.
        "ipopt.honor_original_bounds": "yes",
    }
    opts.update(extra or {})
    opts.update({f"ipopt.{k}": v for k, v in spec.ipopt.items()})
    return opts


def run_ipopt(solver: ca.Function, **kw) -> tuple[dict, dict, float]:
    t0 = time.perf_counter()
    res = solver(**kw)
    dt = time.perf_counter() - t0
    return {k: np.asarray(v).ravel() for k, v in res.items()}, solver.stats(), dt


def succeeded(stats: dict) -> bool:
    return bool(stats.get("success")) or stats.get("return_status") in ("Solve_Succeeded", "Solved_To_Acceptable_Level")


class KKTSensitivity:
    """First-order sensitivity d x*/d p of an NLP solution from its KKT system.

    At a solution with multipliers (λ_g, λ_x), the constraints with lbg = ubg are held
    active, and so are the inequalities with |λ_g| > ``active_tol`` whose value lies within
    max(``bound_tol``·max(1, |bound|), 1e-4·|λ_g|) of that bound; variables with lbx = ubx are held fixed,
    and so are those with |λ_x| > ``active_tol`` (when lbx, ubx are given: and on that
    bound). Then [H Aᵀ; A 0] [dx; dλ] = −[∂²L/∂x∂p; ∂g_A/∂p] (Fiacco's theorem). An
    interior point leaves barrier multipliers μ/slack on inactive rows, large when a row is
    scaled small (a relaxed complementarity μ·s ≤ ε): the primal test keeps them out.
    The system is solved by a sparse LU (a −δI-shifted one, or a dense least-squares solve,
    when it is singular); ``last_path`` names the one used. Tests check it against finite
    differences of re-solves.
    """

    def __init__(self, nlp: dict, active_tol: float = 1e-7, bound_tol: float = 1e-7) -> None:
        x, p, f, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
        lam = type(x).sym("lam", g.size1())  # SX or MX, as the NLP was built
        lag = f + ca.dot(lam, g)
        grad = ca.gradient(lag, x)
        self.fn = ca.Function(
            "kkt_sens", [x, p, lam],
            [ca.jacobian(grad, x), ca.jacobian(g, x), ca.jacobian(grad, p), ca.jacobian(g, p), g],
        )
        self.active_tol, self.bound_tol = active_tol, bound_tol
        self.last_path: str | None = None

    def active_set(self, g, lam_g, lam_x, lbg, ubg, x=None, lbx=None, ubx=None) -> tuple[np.ndarray, np.ndarray]:
        """(indices of the constraints held active, indices of the free variables)."""
        act_g = np.flatnonzero(self._held(g, lam_g, lbg, ubg))
        if lbx is None or ubx is None:
            return act_g, np.flatnonzero(np.abs(np.asarray(lam_x, float).ravel()) <= self.active_tol)
        return act_g, np.flatnonzero(~self._held(x, lam_x, lbx, ubx))

    def _held(self, v, lam, lo, hi) -> np.ndarray:
        """lo = hi, or |λ| > active_tol with v within max(bound_tol·max(1, |b|), 1e-4·|λ|) of
        a bound b."""
        v, lam = np.asarray(v, float).ravel(), np.asarray(lam, float).ravel()
        lo, hi = (np.broadcast_to(np.asarray(b, float).ravel(), v.shape) for b in (lo, hi))
        big = np.abs(lam)
        with np.errstate(invalid="ignore"):
            # within bound_tol·max(1, |b|) of b, or nearer than 1e-4·|λ| (λ·slack = μ_barrier,
            # so a true active row has λ ≫ slack even when its terms are large)
            near = lambda b: np.isfinite(b) & (np.abs(v - b) <= np.maximum(  # noqa: E731
                self.bound_tol * np.maximum(1.0, np.abs(b)), 1e-4 * big))
            return (lo == hi) | ((big > self.active_tol) & (near(lo) | near(hi)))

    def __call__(self, x, p, lam_g, lam_x, lbg, ubg, lbx=None, ubx=None) -> np.ndarray:
        import scipy.sparse as sp

        H, A, Bp, Gp, gv = self.fn(x, p, lam_g)
        H, A, Bp, Gp = (sp.csc_matrix(ca.DM(m).sparse()) for m in (H, A, Bp, Gp))
        act_g, free = self.active_set(np.asarray(gv).ravel(), lam_g, lam_x, lbg, ubg, x, lbx, ubx)
        sol, self.last_path = solve_kkt(H[free][:, free], A[act_g][:, free], Bp[free], Gp[act_g])
        out = np.zeros((len(x), Bp.shape[1]))
        out[free] = sol[: free.size]
        return out


def solve_kkt(H, A, Bp, Gp, refine: int = 20) -> tuple[np.ndarray, str]:
    """[dx; dλ] solving [H Aᵀ; A 0] [dx; dλ] = −[Bp; Gp] (sparse inputs), and the path:
    "lu"; "lu-shifted" (−δ·I on the multipliers' block, δ = 1e-12·max|K|, then up to
    ``refine`` steps of iterative refinement against the unshifted system while each halves
    the residual — the proximal iteration, which converges on a consistent singular system
    such as dependent active rows); each kept only if it solves the unshifted system to
    1e-8·(1 + ‖rhs‖); else "lstsq" (dense least squares)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    nf, na = H.shape[0], A.shape[0]
    kkt = sp.bmat([[H, A.T], [A, None]], format="csc") if na else sp.csc_matrix(H)
    rhs = -(sp.vstack([Bp, Gp]) if na else sp.csc_matrix(Bp)).toarray()
    tol = 1e-8 * (1.0 + np.linalg.norm(rhs))
    delta = 1e-12 * max(1.0, float(abs(kkt).max()) if kkt.nnz else 1.0)
    solved = lambda c: bool(np.all(np.isfinite(c)) and np.linalg.norm(kkt @ c - rhs) <= tol)  # noqa: E731
    for path, shift in (("lu", 0.0), ("lu-shifted", delta)):
        k = kkt if not shift else kkt - sp.block_diag([sp.csc_matrix((nf, nf)), shift * sp.identity(na)], format="csc")
        try:
            lu = splu(k)
        except RuntimeError:
            continue
        cand = lu.solve(rhs)
        res = np.linalg.norm(kkt @ cand - rhs)
        for _ in range(refine if shift else 0):  # refinement against the unshifted system, while it gains
            nxt = cand + lu.solve(rhs - kkt @ cand)
            r_nxt = np.linalg.norm(kkt @ nxt - rhs)
            if not np.isfinite(r_nxt) or r_nxt >= 0.5 * res:
                break
            cand, res = nxt, r_nxt
        if solved(cand):
            return cand, path
    return np.linalg.lstsq(kkt.toarray(), rhs, rcond=None)[0], "lstsq"


def warm_guess(problem: RobustProblem, warm: Solution | None, t: np.ndarray, x0: np.ndarray) -> dict[str, np.ndarray]:
    """Initial guess on the node times ``t``: a given solution interpolated (coarse-to-fine,
    thesis §6.5), shifted to the new x0 with a linearly decaying offset; else x ≡ x0."""
    n = len(t)
    g: dict[str, np.ndarray] = {}
    fade = (1.0 - t / t[-1])[None, :]
    if warm is None:
        for a, m in enumerate(problem.models):
            g[f"X{a}"] = np.tile((m.lift @ x0)[:, None], (1, n))
        g["U"] = np.zeros((problem.nu, n))
        g["W"] = np.zeros((problem.nw, n))
        g["TH"] = np.tile(problem.theta_nominal[:, None], (1, n))
        return g
    g["U"] = interpolate(warm.t, warm.u, t).T
    g["W"] = interpolate(warm.t, warm.w, t).T
    g["TH"] = interpolate(warm.t, warm.theta, t).T
    for a, m in enumerate(problem.models):
        xa = interpolate(warm.t, warm.x[a], t).T if a < len(warm.x) else np.tile((m.lift @ x0)[:, None], (1, n))
        g[f"X{a}"] = xa + (m.lift @ (x0 - warm.x0))[:, None] * fade
    return g


def resimulate_defect(problem: RobustProblem, sol: Solution) -> float:
    """Max over models and nodes of |x_collocated − x_resimulated| under the solution's
    own (u, w, θ) interpolants (u clipped to its bounds), by :func:`offline.simulate.simulate`."""
    u_lo, u_hi = problem.bounds("u")
    sig_u = lambda tt: np.clip(interpolate(sol.t, sol.u, tt), u_lo, u_hi)  # noqa: E731
    sig_w = lambda tt: interpolate(sol.t, sol.w, tt)  # noqa: E731
    sig_th = lambda tt: interpolate(sol.t, sol.theta, tt)  # noqa: E731
    worst = 0.0
    for a, m in enumerate(problem.models):
        xs = simulate(m, m.lift @ sol.x0, problem.horizon, sig_u, sig_w, sig_th, sol.t)
        if not np.all(np.isfinite(xs)):
            return float("inf")
        worst = max(worst, float(np.max(np.abs(xs - sol.x[a]))))
    return worst
