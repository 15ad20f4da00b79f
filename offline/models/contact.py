"""Point contacts with flat ground for collocated transcriptions (thesis §6.4, eq. 6.31–6.39).

A :class:`ContactModel` is part of a problem (``RobustProblem.extras["contact"]``): the
solver that supports it adds, at every node k of the mesh, the contact forces
λ_k = (λn, λtx, λty) per point and a gap slack α_k as decision variables, and

* dynamics M q̈ + C q̇ + G = B τ + Jᵀλ (eq. 6.31), J = ∂p/∂q of the contact points
  (the normal rows are ∂φ/∂q, eq. 6.32);
* non-penetration α = φ(q) ≥ 0 (eq. 6.34; the slack α of eq. 6.39);
* λn ≥ 0 and the relaxed complementarity α_i λn_i ≤ ε, point-wise (Posa's relaxation,
  eq. 6.37–6.39 with G = φ, H = λn, whose own slack β is λn itself);
* friction inside the pyramid |λtx|, |λty| ≤ μ λn (linear);
* no slip under load: |λn_i · ṗt_i| ≤ ε for the tangential point velocities ṗt, so a
  loaded foot cannot slide (the same relaxation as the gap);
* optionally (:class:`StanceSupport`) a fixed base that is a foot standing on the ground:
  the ground wrench on it keeps F_z ≥ 0, the friction pyramid and its centre of pressure
  inside the sole, at every collocation row.

Forces are decision variables in units of ``force_scale`` (N), so that ε weighs gap
(m) and velocity (m/s) against comparable numbers. The ground is the plane z = 0 with
normal +z; points are given on bodies of a :class:`~offline.dynamics.RigidBodyDynamics`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from offline.dynamics import RigidBodyDynamics
from offline.problem import SpecError


@dataclass(frozen=True)
class ContactPoint:
    """A point fixed on a body (URDF link or joint name), in that body's joint frame."""

    name: str
    body: str
    point: tuple[float, float, float]


@dataclass(frozen=True)
class StanceSupport:
    """A flat base foot on the ground plane z = 0 (world origin on the ground): the sole
    rectangle [x_min, x_max] × [y_min, y_max] (world, m), friction μ, and the foot's own
    mass and world COM, which the ground carries too."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    mu: float
    foot_mass: float
    foot_com: tuple[float, float, float]

    def rows(self, W):
        """Constraint rows ≥ 0 on a ground wrench W = (F, N about the origin), 9 per column:
        F_z ≥ 0, the friction pyramid, the centre of pressure (−N_y/F_z, N_x/F_z) in the sole."""
        F, N = W[:3, :], W[3:, :]
        fz = F[2, :]
        return ca.vertcat(fz, self.mu * fz - F[0, :], self.mu * fz + F[0, :], self.mu * fz - F[1, :],
                          self.mu * fz + F[1, :], -N[1, :] - self.x_min * fz, self.x_max * fz + N[1, :],
                          N[0, :] - self.y_min * fz, self.y_max * fz - N[0, :])


@dataclass(frozen=True)
class ContactModel:
    """Ground contacts of model ``model_index`` of a problem (see the module docstring).

    ``f(x, u, w, theta, t, lam) -> xdot`` is the model's right-hand side with the contact
    forces; ``numeric`` the same from Pinocchio; ``phi(q)`` the gaps, ``slip(q, dq)`` the
    tangential velocities (x, y per point), ``force(lam)`` the world forces (3 per point, N).
    With ``stance``, the base is a foot standing on the ground and ``ground_wrench(q, dq,
    ddq, lam)`` the wrench (F, N about the world origin, N and N·m) the ground exerts on it;
    :meth:`collocate` then keeps that wrench supportable (:meth:`StanceSupport.rows`).
    """

    name: str
    points: tuple[ContactPoint, ...]
    mu: float
    relax: float
    force_scale: float
    nq: int
    f: ca.Function
    phi: ca.Function
    slip: ca.Function
    numeric: Callable = field(compare=False)
    model_index: int = 0
    stance: StanceSupport | None = None
    ground_wrench: ca.Function | None = None

    @property
    def npoints(self) -> int:
        return len(self.points)

    @property
    def nlam(self) -> int:
        return 3 * len(self.points)

    def world_forces(self, lam) -> np.ndarray:
        """(npoints, 3) world forces in N from decision values λ (3·npoints,)."""
        lam = np.asarray(lam, float).reshape(-1, 3)
        return self.force_scale * lam[:, [1, 2, 0]]

    # ---------------------------------------------------------------- transcription
    def collocate(self, layout, col, X, U, W, TH, keep=None):
        """Collocation defects with contact forces, and the contact constraints.

        Adds the blocks ``LAM`` (3·npoints × N: λn, λtx, λty per point) and ``GAP``
        (npoints × N, the slack α) to ``layout``; returns ``(defects, g, lbg, ubg)`` with
        g the list of constraint blocks of the module docstring at every node.
        """
        n, nc, nq = col.n, self.npoints, self.nq
        lo = np.tile(np.array([0.0, -np.inf, -np.inf]), nc)
        LAM = layout.add("LAM", self.nlam, n, lo, np.inf)
        GAP = layout.add("GAP", nc, n, 0.0, np.inf)
        r, D = (col.rows, col.D) if keep is None else (col.rows[keep], col.D[keep])
        F = self.f.map(len(r))(X[:, r], U[:, r], W[:, r], TH[:, r], ca.DM(col.t[r]).T, LAM[:, r])
        defects = ca.mtimes(X, ca.DM(D).T) - F
        ln = LAM[0::3, :]
        lt = ca.vertcat(LAM[1::3, :], LAM[2::3, :])
        phi = self.phi.map(n)(X[:nq, :])
        slip = self.slip.map(n)(X[:nq, :], X[nq:2 * nq, :])  # rows: x of every point, then y
        mu_ln = ca.vertcat(ln, ln) * self.mu
        g = [ca.vec(GAP - phi), ca.vec(GAP * ln), ca.vec(mu_ln - lt), ca.vec(mu_ln + lt),
             ca.vec(ca.vertcat(ln, ln) * slip)]
        m = n * nc
        lbg = [np.zeros(m), np.full(m, -np.inf), np.zeros(4 * m), np.full(2 * m, -self.relax)]
        ubg = [np.zeros(m), np.full(m, self.relax), np.full(4 * m, np.inf), np.full(2 * m, self.relax)]
        if self.stance is not None:
            Wg = self.ground_wrench.map(len(r))(X[:nq, r], X[nq:2 * nq, r], F[nq:2 * nq, :], LAM[:, r], TH[:, r])
            rows = self.stance.rows(Wg / self.force_scale)
            g.append(ca.vec(rows))
            lbg.append(np.zeros(rows.numel()))
            ubg.append(np.full(rows.numel(), np.inf))
        if 0 not in set(np.asarray(r).tolist()):
            # The first node enters no defect row: its forces follow the others' polynomial
            # (as the square transcription's first control does), else they are free and
            # the interpolated forces at t = 0 need not drive the collocated states.
            nodes = col.problem.transcription.nodes
            e = _extrapolation(col.t[:nodes])
            g.append(LAM[:, 0] - ca.mtimes(LAM[:, 1:nodes], ca.DM(e)))
            lbg.append(np.zeros(self.nlam))
            ubg.append(np.zeros(self.nlam))
        return defects, g, lbg, ubg

    # ------------------------------------------------------------------ checks
    def conditions(self, x: np.ndarray, lam: np.ndarray) -> dict[str, float]:
        """Worst contact conditions over nodes: x (N × nx), λ (N × 3·npoints) decision values.

        ``min_gap`` (m, ≥ 0 wanted), ``min_normal`` (≥ 0), ``max_gap_force`` (max φ·λn, ≤ ε),
        ``max_friction_excess`` (max |λt| − μλn, ≤ 0), ``max_slip_force`` (max |λn ṗt|, ≤ ε).
        """
        x, lam = np.atleast_2d(x), np.atleast_2d(lam)
        nq = self.nq
        phi = np.array([np.asarray(self.phi(xk[:nq])).ravel() for xk in x])
        slip = np.array([np.asarray(self.slip(xk[:nq], xk[nq:2 * nq])).ravel() for xk in x])
        ln, ltx, lty = lam[:, 0::3], lam[:, 1::3], lam[:, 2::3]
        return {
            "min_gap": float(phi.min()),
            "min_normal": float(ln.min()),
            "max_gap_force": float((phi * ln).max()),
            "max_friction_excess": float(max((np.abs(ltx) - self.mu * ln).max(), (np.abs(lty) - self.mu * ln).max())),
            "max_slip_force": float(np.abs(np.hstack([ln, ln]) * slip).max()),
        }

    def stance_conditions(self, x: np.ndarray, acc: np.ndarray, lam: np.ndarray, theta: np.ndarray) -> float:
        """Most negative :meth:`StanceSupport.rows` entry over nodes (N; ≥ 0 wanted);
        x, q̈, λ and θ one row per node."""
        n = self.nq
        W = np.column_stack([np.asarray(self.ground_wrench(xk[:n], xk[n:2 * n], ak, lk, tk)).ravel()
                             for xk, ak, lk, tk in zip(np.atleast_2d(x), np.atleast_2d(acc), np.atleast_2d(lam),
                                                       np.atleast_2d(theta))])
        return float(np.min(np.asarray(ca.DM(self.stance.rows(ca.DM(W))))))


def _extrapolation(t: np.ndarray) -> np.ndarray:
    """Weights e with v(t₀) = e @ v(t₁ … t_{N−1}) for the polynomial through t₁ … t_{N−1}."""
    rest = t[1:]
    e = np.ones(len(rest))
    for j, tj in enumerate(rest):
        for m_, tm in enumerate(rest):
            if m_ != j:
                e[j] *= (t[0] - tm) / (tj - tm)
    return e


def point_functions(dyn: RigidBodyDynamics, points: Sequence[ContactPoint], coords: np.ndarray | None = None):
    """``pos(q) -> (3, npoints)`` world positions and ``jac(q) -> (3·npoints, n)``, stacked per point.

    q are the model's coordinates, ``q_joint = coords @ q`` (identity by default).
    """
    n = dyn.nv
    T = ca.DM(np.eye(n) if coords is None else np.asarray(coords, float))
    q = ca.SX.sym("q", n)
    placements = dyn.joint_placements(ca.mtimes(T, q))
    cols = []
    for p in points:
        k = dyn.body_index(p.body)
        R, o = placements[k]
        cols.append(o + ca.mtimes(R, ca.DM(p.point)))
    P = ca.horzcat(*cols)
    J = ca.jacobian(ca.vec(P), q)
    return (ca.Function("contact_pos", [q], [P], ["q"], ["p"]), ca.Function("contact_jac", [q], [J], ["q"], ["J"]))


def contact_model(name: str, dyn: RigidBodyDynamics, points: Sequence[ContactPoint], rhs: Callable,
                  numeric_rhs: Callable, sizes: tuple[int, int, int], *, mu: float, relax: float,
                  force_scale: float, model_index: int = 0, stance: StanceSupport | None = None,
                  params: Callable | None = None) -> ContactModel:
    """Build a :class:`ContactModel` on a model with coordinates q = the joint positions.

    ``rhs(x, u, w, theta, t, tau_ext)`` builds the model's ẋ (CasADi) with extra joint
    torques ``tau_ext``; ``numeric_rhs`` is the same on numpy arrays (Pinocchio); ``sizes``
    = (nu, nw, ntheta). The numeric twin maps λ through the same point Jacobian as the
    symbolic one (checked against Pinocchio's frame Jacobians in the tests). ``params(theta)``
    gives the inertial-parameter values of θ (:meth:`RigidBodyDynamics.resolve`) for the
    stance ground wrench.
    """
    if not points:
        raise SpecError("points: a contact model needs at least one contact point")
    if mu <= 0 or relax < 0 or force_scale <= 0:
        raise SpecError(f"mu/relax/force_scale: need mu > 0, relax ≥ 0, force_scale > 0; got {mu}, {relax}, {force_scale}")
    n = dyn.nv
    nc = len(points)
    pos, jac = point_functions(dyn, points)
    q, dq = ca.SX.sym("q", n), ca.SX.sym("dq", n)
    P, J = pos(q), jac(q)
    phi = ca.Function("phi", [q], [ca.vec(P[2, :])], ["q"], ["phi"])
    V = ca.reshape(ca.mtimes(J, dq), 3, nc)
    slip = ca.Function("slip", [q, dq], [ca.vertcat(ca.vec(V[0, :]), ca.vec(V[1, :]))], ["q", "dq"], ["vt"])

    # decision order per point (λn, λtx, λty) → world (x, y, z)
    perm = np.zeros((3 * nc, 3 * nc))
    for i in range(nc):
        perm[3 * i + 0, 3 * i + 1] = perm[3 * i + 1, 3 * i + 2] = perm[3 * i + 2, 3 * i + 0] = 1.0
    fwd = _symbolic_rhs(rhs, sizes, n, jac, perm, force_scale)
    numeric = _NumericContact(numeric_rhs, jac, perm, force_scale, n)
    gw = None
    if stance is not None:
        a_, lam, th = ca.SX.sym("ddq", n), ca.SX.sym("lam", 3 * nc), ca.SX.sym("theta", sizes[2])
        Fw = force_scale * ca.reshape(ca.mtimes(ca.DM(perm), lam), 3, nc)  # world forces, one column per point
        Wc = ca.vertcat(ca.sum2(Fw), ca.sum2(ca.horzcat(*[ca.cross(P[:, i], Fw[:, i]) for i in range(nc)])))
        fc = ca.DM(stance.foot_com)
        weight = ca.DM([0.0, 0.0, stance.foot_mass * float(-dyn.gravity0[2])])
        Wf = ca.vertcat(weight, ca.cross(fc, weight))
        vals = params(th) if params is not None else None
        gw = ca.Function("ground_wrench", [q, dq, a_, lam, th], [root_wrench(dyn, q, dq, a_, vals) - Wc + Wf],
                         ["q", "dq", "ddq", "lam", "theta"], ["W"])
    return ContactModel(name=name, points=tuple(points), mu=float(mu), relax=float(relax), force_scale=float(force_scale),
                        nq=n, f=fwd, phi=phi, slip=slip, numeric=numeric, model_index=model_index, stance=stance,
                        ground_wrench=gw)


def root_wrench(dyn: RigidBodyDynamics, q, v, a, values=None):
    """World wrench the fixed base exerts on the chain (:meth:`RigidBodyDynamics.base_wrench`)."""
    return dyn.base_wrench(q, v, a, values)


def _symbolic_rhs(rhs: Callable, sizes, n: int, jac: ca.Function, perm: np.ndarray, scale: float) -> ca.Function:
    nu, nw, nth = sizes
    x, u, w, th, t = (ca.SX.sym(s, k) for s, k in (("x", 2 * n), ("u", nu), ("w", nw), ("theta", nth), ("t", 1)))
    lam = ca.SX.sym("lam", perm.shape[0])
    tau_ext = ca.mtimes(jac(x[:n]).T, scale * ca.mtimes(ca.DM(perm), lam))
    return ca.Function("f_contact", [x, u, w, th, t, lam], [rhs(x, u, w, th, t, tau_ext)],
                       ["x", "u", "w", "theta", "t", "lam"], ["xdot"])


class _NumericContact:
    """ẋ with contact forces from the system's Pinocchio right-hand side."""

    def __init__(self, numeric_rhs: Callable, jac: ca.Function, perm: np.ndarray, scale: float, n: int) -> None:
        self.rhs, self.jac, self.perm, self.scale, self.n = numeric_rhs, jac, perm, scale, n

    def __call__(self, x, u, w, theta, t, lam) -> np.ndarray:
        x = np.asarray(x, float).ravel()
        J = np.asarray(self.jac(x[: self.n]))
        tau = J.T @ (self.scale * self.perm @ np.asarray(lam, float).ravel())
        return self.rhs(x, u, w, theta, t, tau)


def resimulate(problem, sol, rtol: float = 1e-10) -> tuple[np.ndarray, np.ndarray, float]:
    """Integrate the contact model's Pinocchio twin under the solution's (u, w, θ, λ)
    interpolants (DOP853); ``(t, x, defect)`` as :func:`offline.simulate.resimulate_pin`."""
    from scipy.integrate import solve_ivp

    from library_db.trajectory import interpolate
    from offline.simulate import solution_signals

    contact: ContactModel = problem.extras["contact"]
    a = contact.model_index
    k = problem.spec.intervals
    lam = sol.extras.get("raw", {}).get("LAM")
    if lam is None:
        raise SpecError("solution: no contact forces (LAM) in the solution's extras; solve the contact problem first")
    sig_u, sig_w, sig_th = solution_signals(problem, sol, intervals=k)

    def rhs(tt, xx):
        lam_t = interpolate(sol.t, lam.T, np.array([tt]), intervals=k).ravel()
        return contact.numeric(xx, sig_u(tt).ravel(), sig_w(tt).ravel(), sig_th(tt).ravel(), tt, lam_t)

    x0 = problem.models[a].lift @ np.asarray(sol.x0, float)
    r = solve_ivp(rhs, (sol.t[0], sol.t[-1]), x0, t_eval=sol.t, rtol=rtol, atol=rtol, method="DOP853")
    if not r.success:
        return sol.t, np.full((len(sol.t), len(x0)), np.nan), float("inf")
    x = r.y.T
    return sol.t, x, float(np.max(np.abs(x - sol.x[a])))

