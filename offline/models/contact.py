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
    #: compliant ground of :meth:`compliant_lambda` (per point: N/m, N·s/m, m/s of the friction regularisation)
    ground_stiffness: float = 2.0e6
    ground_damping: float = 4.0e3
    slip_velocity: float = 0.01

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



# ------------------------------------------------------------- shooting and compliant ground
def _softplus(z, width: float):
    """width·log(1 + exp(z/width)), overflow-free (a smooth max(z, 0))."""
    y = z / width
    return width * (ca.fmax(y, 0) + ca.log1p(ca.exp(-ca.fabs(y))))


def compliant_lambda(contact: ContactModel) -> ca.Function:
    """``lam(x) -> λ`` (decision units, 3·npoints): a compliant ground instead of the rigid
    complementarity — per point a smooth spring–damper normal force
    f_n = σ(−φ)·s(k·s(−φ) − σ(−φ)·c·φ̇) (s a smooth max(·, 0), σ a smooth step over 10 μm)
    and regularised Coulomb friction
    f_t = −μ f_n ṗ_t / √(|ṗ_t|² + v_ε²), with k, c, v_ε the model's ``ground_*`` and
    ``slip_velocity``. Used where the forces must follow from the state (a plant, a best
    response) rather than be chosen by an optimiser."""
    n, nc = contact.nq, contact.npoints
    x = ca.SX.sym("x", 2 * n)
    q, dq = x[:n], x[n:]
    phi = contact.phi(q)
    dphi = ca.mtimes(ca.jacobian(phi, q), dq)
    vt = contact.slip(q, dq)  # x of every point, then y
    k, c, ve = contact.ground_stiffness, contact.ground_damping, contact.slip_velocity
    pen = _softplus(-phi, 1e-5)
    weight = 0.5 * (1 + ca.tanh(-phi / 1e-5))  # damping acts only in contact
    fn = weight * _softplus(k * pen - c * dphi * weight, 1.0)
    vx, vy = vt[:nc], vt[nc:]
    speed = ca.sqrt(vx**2 + vy**2 + ve**2)
    ftx, fty = -contact.mu * fn * vx / speed, -contact.mu * fn * vy / speed
    lam = ca.vec(ca.horzcat(fn, ftx, fty).T) / contact.force_scale  # (λn, λtx, λty) per point
    return ca.Function("compliant_lambda", [x], [lam], ["x"], ["lam"])


#: RK4's stability limit on the negative real axis: |h·λ| ≤ 2.785 for a real mode λ < 0
RK4_REAL_LIMIT = 2.785


@dataclass
class CompliantRun:
    """:func:`compliant_run`'s result: ``states`` (M + 1, nx) at the piece boundaries,
    ``lam`` (M, 3·npoints) the mean compliant forces per piece (decision units) and
    ``stiffness`` the largest spectral radius of ∂f/∂x seen along the run (1/s; at the
    boundaries and the force samples)."""

    states: np.ndarray
    lam: np.ndarray
    stiffness: float

    def rk4_step_limit(self) -> float:
        """The longest RK4 step that is stable for the stiffest mode seen (s)."""
        return RK4_REAL_LIMIT / self.stiffness


def compliant_run(contact: ContactModel, model, x0, u_of_t: Callable, w: np.ndarray, theta: np.ndarray,
                  breaks: np.ndarray, samples: int = 8, tol: float = 1e-7) -> CompliantRun:
    """The compliant plant ``model`` (:func:`compliant_model`) from ``x0`` over the pieces
    [breaks[k], breaks[k+1]] under the control ``u_of_t(t) -> (nu,)`` and piecewise-constant
    ``w[k]``, ``theta[k]``, by Radau IIA (implicit, adaptive, CasADi's Jacobian).

    Loaded compliant contacts are stiff (the spring, damper and regularised friction on a
    light body give modes far faster than the motion), so an explicit step sized for the
    motion is unstable on them; an implicit method is not. ``lam`` is the mean over
    ``samples`` points per piece of :func:`compliant_lambda` along the run, ``stiffness``
    says which explicit step would have been stable (:meth:`CompliantRun.rk4_step_limit`).
    Non-finite states (a failed integration) are returned as NaN from the failing piece on."""
    from scipy.integrate import solve_ivp

    nx, f = model.nx, model.f
    x, u, w_, th, t = (ca.SX.sym(nm, f.size1_in(i)) for i, nm in enumerate(("x", "u", "w", "theta", "t")))
    xdot = f(x, u, w_, th, t)
    F = ca.Function("f_rhs", [x, u, w_, th, t], [xdot])
    Jf = ca.Function("f_jac", [x, u, w_, th, t], [ca.jacobian(xdot, x)])
    lam_f = compliant_lambda(contact)
    breaks = np.asarray(breaks, float)
    M = len(breaks) - 1
    states = np.full((M + 1, nx), np.nan)
    states[0] = np.asarray(x0, float).ravel()
    lam = np.full((M, contact.nlam), np.nan)
    rho = 0.0
    for k in range(M):
        a, b = breaks[k], breaks[k + 1]
        wk, tk = np.asarray(w[k], float), np.asarray(theta[k], float)
        args = lambda tt: (np.asarray(u_of_t(tt), float).ravel(), wk, tk, tt)  # noqa: E731
        r = solve_ivp(lambda tt, xx: np.asarray(F(xx, *args(tt))).ravel(), (a, b), states[k], method="Radau",
                      jac=lambda tt, xx: np.asarray(Jf(xx, *args(tt))), rtol=tol, atol=tol, dense_output=True)
        if not r.success or not np.all(np.isfinite(r.y[:, -1])):
            break
        states[k + 1] = r.y[:, -1]
        ts = a + (np.arange(samples) + 0.5) / samples * (b - a)
        xs = r.sol(ts)
        lam[k] = np.asarray(lam_f.map(samples)(xs)).mean(axis=1)
        for tt, xx in zip(np.append(ts, [a, b]), np.column_stack([xs, states[k], states[k + 1]]).T):
            rho = max(rho, float(np.max(np.abs(np.linalg.eigvals(np.asarray(Jf(xx, *args(tt))))))))
    return CompliantRun(states=states, lam=lam, stiffness=rho)


def compliant_model(contact: ContactModel, model):
    """The contact model's ``model`` with its contacts replaced by the compliant ground of
    :func:`compliant_lambda`: ``f(x, u, w, θ, t) = contact.f(x, u, w, θ, t, lam(x))``.
    The stance support (if any) is not part of it: a fixed base carries any wrench."""
    import dataclasses

    lam = compliant_lambda(contact)
    f = model.f
    x, u, w, th, t = (ca.SX.sym(nm, f.size1_in(i)) for i, nm in enumerate(("x", "u", "w", "theta", "t")))
    fc = ca.Function("f_compliant", [x, u, w, th, t], [contact.f(x, u, w, th, t, lam(x))],
                     ["x", "u", "w", "theta", "t"], ["xdot"])
    changes = {"f": fc, "name": f"{model.name}:compliant"}
    if hasattr(model, "numeric"):  # the rigid Pinocchio twin does not describe this plant
        changes["numeric"] = None
    return dataclasses.replace(model, **changes)


def compliant_problem(problem, contact: ContactModel | None = None):
    """A copy of ``problem`` whose contact model is the compliant plant
    (:func:`compliant_model`) and which carries no ``extras["contact"]``: the problem a
    best response or a certificate can integrate without contact forces as decisions."""
    import dataclasses

    contact = contact or problem.extras["contact"]
    a = contact.model_index
    models = tuple(compliant_model(contact, m) if i == a else m for i, m in enumerate(problem.models))
    extras = {k: v for k, v in problem.extras.items() if k != "contact" and not k.startswith("_")}
    extras["compliant_of"] = contact.name
    return dataclasses.replace(problem, models=models, extras=extras)


def piece_function(problem, contact: ContactModel, grid) -> ca.Function:
    """Φ(x, U_stage, w, θ, t0, λ) -> (x_end, running cost) over one piece of a
    :class:`~offline.finegrid.FineGrid`, the contact forces λ constant on the piece (RK4
    as :func:`offline.finegrid.interval_function`, with ``contact.f``)."""
    from offline.simulate import rk4_step

    model = problem.models[contact.model_index]
    nx, m, p, q = model.nx, problem.nu, problem.nw, problem.ntheta
    x, us, w, th, t0 = (ca.MX.sym("x", nx), ca.MX.sym("U", m * grid.n_stage), ca.MX.sym("w", p),
                        ca.MX.sym("theta", q), ca.MX.sym("t0"))
    lam = ca.MX.sym("lam", contact.nlam)
    xs, uu, ws, ths, ts, ls = (ca.SX.sym("x", nx), ca.SX.sym("u", m), ca.SX.sym("w", p), ca.SX.sym("th", q),
                               ca.SX.sym("t"), ca.SX.sym("lam", contact.nlam))
    rhs = ca.Function("rhs", [xs, uu, ws, ths, ts, ls],
                      [contact.f(xs, uu, ws, ths, ts, ls), problem.stage_cost(model, xs, uu, ws)])
    h = grid.dt / grid.substeps
    xk, ck = x, 0
    for j in range(grid.substeps):
        def stage_rhs(xx, tt, stage, j=j):
            col = 2 * j + stage
            return tuple(rhs(xx, us[col * m:(col + 1) * m], w, th, tt, lam))

        xk, dc = rk4_step(stage_rhs, xk, t0 + j * h, h)
        ck = ck + dc
    return ca.Function("phi_contact", [x, us, w, th, t0, lam], [xk, ck],
                       ["x", "U", "w", "theta", "t0", "lam"], ["xf", "cost"]).expand()


def shooting_rows(contact: ContactModel, XS, XE, LAM, US0, W, TH, T0, nu: int):
    """Contact constraints of a shooting grid whose piece k starts at XS[:, k], ends at
    XE[:, k] and carries forces LAM[:, k]: φ(XE) ≥ 0; at both ends of every piece
    φ·λn ≤ ε and |λn ṗt| ≤ ε; the friction pyramid; with a stance support its rows at the
    piece starts (acceleration from ``contact.f`` under the first stage control US0).
    Returns ``(g, lbg, ubg)`` lists as :meth:`ContactModel.collocate`."""
    nq, nc, M = contact.nq, contact.npoints, XS.shape[1]
    eps = contact.relax
    ln = LAM[0::3, :]
    lt = ca.vertcat(LAM[1::3, :], LAM[2::3, :])
    mu_ln = ca.vertcat(ln, ln) * contact.mu
    phi_map, slip_map = contact.phi.map(M), contact.slip.map(M)
    phi_s, phi_e = phi_map(XS[:nq, :]), phi_map(XE[:nq, :])
    slip_s, slip_e = slip_map(XS[:nq, :], XS[nq:2 * nq, :]), slip_map(XE[:nq, :], XE[nq:2 * nq, :])
    m = M * nc
    g = [ca.vec(phi_e), ca.vec(phi_s * ln), ca.vec(phi_e * ln), ca.vec(mu_ln - lt), ca.vec(mu_ln + lt),
         ca.vec(ca.vertcat(ln, ln) * slip_s), ca.vec(ca.vertcat(ln, ln) * slip_e)]
    lbg = [np.zeros(m), np.full(2 * m, -np.inf), np.zeros(4 * m), np.full(4 * m, -eps)]
    ubg = [np.full(m, np.inf), np.full(2 * m, eps), np.full(4 * m, np.inf), np.full(4 * m, eps)]
    if contact.stance is not None:
        F = contact.f.map(M)(XS, US0, W, TH, T0, LAM)
        Wg = contact.ground_wrench.map(M)(XS[:nq, :], XS[nq:2 * nq, :], F[nq:2 * nq, :], LAM, TH)
        rows = contact.stance.rows(Wg / contact.force_scale)
        g.append(ca.vec(rows))
        lbg.append(np.zeros(rows.numel()))
        ubg.append(np.full(rows.numel(), np.inf))
    return g, lbg, ubg


def shooting_conditions(contact: ContactModel, xs: np.ndarray, lam: np.ndarray) -> dict[str, float]:
    """:meth:`ContactModel.conditions` on a shooting grid: states xs (M + 1, nx) at the piece
    boundaries, forces lam (M, 3·npoints) per piece, each piece checked at both its ends."""
    a = contact.conditions(xs[:-1], lam)
    b = contact.conditions(xs[1:], lam)
    return {k: (min(a[k], b[k]) if k.startswith("min") else max(a[k], b[k])) for k in a}
