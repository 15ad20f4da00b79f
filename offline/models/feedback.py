"""Feedback min–max: a robust problem whose plan is a feedforward v(t) around a fixed
linear feedback, turned into an ordinary robust problem (closed-loop prediction).

The open-loop game plays one control signal u(t) against every (w, θ), so its plan must
counter the worst future θ by acting early. Here the played control is

    u = v + K (x − x̄),

with K a fixed gain (by default the LQR gain of the linearisation at the equilibrium) and
x̄ the plan's nominal state trajectory. :func:`with_feedback` builds the problem on the
augmented state z = (x, x̄):

    ẋ = f(x, v + K(x − x̄), w, θ, t)      (the true model, with the adversary's w and θ)
    x̄̇ = f(x̄, v, 0, θ_nominal, t)         (the nominal model under the feedforward alone)

from z(0) = (x0, x0), with the decision variable v in the place of u. The cost is the
original one on the played control, ½∫(‖h(x)‖²_Q + ‖v + K(x − x̄)‖²_R − γ²‖w‖²)dt +
½x(T)ᵀPx(T) (:meth:`FeedbackProblem.stage_cost`). Input bounds: the problem's box bounds
the feedforward v; the feedback part K(x − x̄) is bounded only through the state bounds,
which hold for x and x̄ alike, and the actuator saturates the sum. With w = 0 and θ
nominal, x = x̄ and u = v, so the nominal solution of the transformed problem is the
original's. Solvers and the certificate consume the result unchanged.

Multi-model problems (nominal model 0 with n states, augmented models i with nᵢ states,
lift Lᵢ a selection of the nominal states): one x̄, the nominal model under v, and in
every model the played control of that model's own plant states Cᵢxᵢ, Cᵢ = Lᵢᵀ (added
filter or delay states are internal to the model):

    ẋᵢ = fᵢ(xᵢ, v + K(Cᵢxᵢ − x̄), w, θ, t),   x̄̇ = f₀(x̄, v, 0, θ_nominal, t)

on zᵢ = (xᵢ, x̄) from zᵢ(0) = (Lᵢx0, x0), each model's cost ½∫(‖hᵢ(xᵢ)‖²_Q +
‖v + K(Cᵢxᵢ − x̄)‖²_R − γ²‖w‖²)dt + ½xᵢ(T)ᵀPᵢxᵢ(T), combined by the problem's aggregate.
Each model carries its own copy of x̄ (the transcription keeps models apart); the copies
obey the same equation from the same start, so they are one trajectory. Model 0 is
transformed exactly as a single-model problem's.

:func:`with_tracking` is the other way to put a gain under a fixed plan: the reference is
the plan's own state trajectory x_ref(t), passed with v as the control (no x̄ state), and
the played control u = sat(v + K(x − x_ref)) is what a library controller applies. Where
the plant is not the plan's model (a compliant ground under a rigid-contact plan) and
unstable without feedback, x̄ integrated under v drifts off with x and the feedback follows
it; x_ref does not move.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import casadi as ca
import numpy as np
from scipy.linalg import solve_continuous_are

from offline.models.robot import RobotModel
from offline.problem import Model, RobustProblem, SpecError


def linearise(problem: RobustProblem, x=None, u=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the nominal model at x (default 0), u (default 0), w = 0, θ nominal; C = ∂h/∂x."""
    m = problem.nominal
    xs, us, ws = ca.SX.sym("x", m.nx), ca.SX.sym("u", problem.nu), ca.SX.sym("w", problem.nw)
    xd = m.f(xs, us, ws, problem.theta_nominal, 0.0)
    jac = ca.Function("linearise", [xs, us, ws], [ca.jacobian(xd, xs), ca.jacobian(xd, us), ca.jacobian(m.h(xs), xs)])
    x = np.zeros(m.nx) if x is None else np.asarray(x, float)
    u = np.zeros(problem.nu) if u is None else np.asarray(u, float)
    A, B, C = (np.asarray(v, float) for v in jac(x, u, np.zeros(problem.nw)))
    return A, B, C


def holding_control(problem: RobustProblem, x) -> np.ndarray:
    """The control u that makes the nominal model's ẋ at x (w = 0, θ nominal) smallest in
    least squares: ẋ = f(x, 0) + B u solved for ẋ = 0 (exact for input-affine models; for a
    robot at rest, the torque that holds it)."""
    m = problem.nominal
    xs, us = ca.SX.sym("x", m.nx), ca.SX.sym("u", problem.nu)
    xd = m.f(xs, us, np.zeros(problem.nw), problem.theta_nominal, 0.0)
    F = ca.Function("f_B", [xs, us], [xd, ca.jacobian(xd, us)])
    f0, B = (np.asarray(v, float) for v in F(np.asarray(x, float), np.zeros(problem.nu)))
    return np.linalg.lstsq(B, -f0.ravel(), rcond=None)[0]


def clock_states(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Indices of the states with no dynamics of their own: zero rows of A and B and a zero
    column of A (a clock τ̇ = 1 that only the output reads). No gain can move them, and
    weighted through the output they leave the Riccati equation without a stabilising
    solution."""
    return np.flatnonzero(~A.any(axis=1) & ~B.any(axis=1) & ~A.any(axis=0))


def lqr_gain(problem: RobustProblem, r_scale: float = 1.0, x=None) -> np.ndarray:
    """K (nu × nx) of the infinite-horizon LQR on :func:`linearise`, in the sign of
    u = v + K(x − x̄): K = −R⁻¹BᵀP with Q_x = CᵀQC and R = ``r_scale`` · R (a larger
    ``r_scale``: a softer gain). Linearised at x = 0, u = 0, or with ``x`` at that state
    under :func:`holding_control`. The states :func:`clock_states` finds are left out of the
    Riccati equation and K is zero on them. Raises unless A + BK is stable on the other states."""
    if not r_scale > 0:
        raise SpecError(f"r_scale: must be > 0, got {r_scale}")
    u = None if x is None else holding_control(problem, x)
    A, B, C = linearise(problem, x, u)
    keep = np.setdiff1d(np.arange(A.shape[0]), clock_states(A, B))
    A, B, C = A[np.ix_(keep, keep)], B[keep], C[:, keep]
    R = r_scale * problem.R
    P = solve_continuous_are(A, B, C.T @ problem.Q @ C, R)
    K = np.zeros((problem.nu, problem.nominal.nx))
    K[:, keep] = -np.linalg.solve(R, B.T @ P)
    eig = np.linalg.eigvals(A + B @ K[:, keep])
    if not np.all(eig.real < 0):
        raise SpecError(f"problem: the LQR gain does not stabilise the linearisation (eigenvalues {eig})")
    return K


@dataclass(frozen=True)
class FeedbackProblem(RobustProblem):
    """A problem made by :func:`with_feedback`: state z = (x, x̄), control v, played
    control u = v + K(x − x̄). ``plant`` is the original problem; ``plant_parts``, for a
    multi-model problem, maps each augmented model's name to Cᵢ (n × nᵢ), the selection
    of its plant states (the nominal model's is the identity)."""

    K: np.ndarray = field(default=None, compare=False)
    plant: RobustProblem = field(default=None, compare=False, repr=False)
    plant_parts: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def n_plant(self) -> int:
        return self.plant.nominal.nx

    def _part(self, model: Model | None) -> np.ndarray | None:
        """Cᵢ of ``model`` (an augmented model of this problem), None for the nominal model."""
        if model is None or model.name == self.nominal.name:
            return None
        if model.name not in self.plant_parts:
            raise SpecError(f"model: {model.name!r} is not a model of this feedback problem "
                            f"({', '.join(m.name for m in self.models)})")
        return self.plant_parts[model.name]

    def played(self, z, v, model: Model | None = None):
        """u = v + K(Cᵢxᵢ − x̄) for model ``model``'s augmented state z = (xᵢ, x̄) (CasADi
        or numeric); None: the nominal model, u = v + K(x − x̄)."""
        n = self.n_plant
        C = self._part(model)
        if C is None:
            if isinstance(z, np.ndarray) and isinstance(v, np.ndarray):
                return v + self.K @ (z[:n] - z[n:2 * n])
            return v + ca.mtimes(ca.DM(self.K), z[:n] - z[n:2 * n])
        ni = C.shape[1]
        if isinstance(z, np.ndarray) and isinstance(v, np.ndarray):
            return v + self.K @ (C @ z[:ni] - z[ni:ni + n])
        return v + ca.mtimes(ca.DM(self.K), ca.mtimes(ca.DM(C), z[:ni]) - z[ni:ni + n])

    def stage_cost(self, model: Model, x, u, w):
        """½(‖h(x)‖²_Q + ‖v + K(x − x̄)‖²_R − γ²‖w‖²): the original cost of the played control."""
        return super().stage_cost(model, x, self.played(x, u, model), w)

    def lift_state(self, x) -> np.ndarray:
        """The augmented initial state (x, x) of a plant state x."""
        x = np.asarray(x, float).ravel()
        if x.size != self.n_plant:
            raise SpecError(f"x: expected {self.n_plant} plant states, got {x.size}")
        return np.concatenate([x, x])

    def played_state(self, x, plan_z0) -> np.ndarray:
        """The augmented initial state (x, x̄₀) at which a stored plan is played from plant
        state x: x̄₀ the plan's own nominal start, the second half of its z(0) ``plan_z0``
        (2n values). A plan solved from x has x̄₀ = x (:meth:`lift_state`); a neighbour's
        plan served at x has x̄₀ = that neighbour's x₀, and u = v + K(x − x̄) then pulls the
        plant onto the neighbour's nominal path, as the library controller plays it."""
        x = np.asarray(x, float).ravel()
        z0 = np.asarray(plan_z0, float).ravel()
        n = self.n_plant
        if x.size != n:
            raise SpecError(f"x: expected {n} plant states, got {x.size}")
        if z0.size != 2 * n:
            raise SpecError(f"plan_z0: expected {2 * n} values (x, x̄) of a stored plan's first node, got {z0.size}")
        return np.concatenate([x, z0[n:]])

    def nominal_states(self, z: np.ndarray, model: Model | None = None) -> np.ndarray:
        """x̄ of augmented states z (..., nᵢ + n) of ``model`` (None: the nominal model)."""
        n = self.n_plant
        C = self._part(model)
        ni = n if C is None else C.shape[1]
        return np.asarray(z, float)[..., ni:ni + n]


def _feedback_model(model: Model, K: np.ndarray, theta_nominal: np.ndarray, nw: int) -> Model:
    n = model.nx
    nu, nq = int(model.f.size1_in(1)), int(model.f.size1_in(3))
    z, v = ca.SX.sym("z", 2 * n), ca.SX.sym("v", nu)
    w, th, t = ca.SX.sym("w", nw), ca.SX.sym("theta", nq), ca.SX.sym("t")
    x, xb = z[:n], z[n:]
    u = v + ca.mtimes(ca.DM(K), x - xb)
    zdot = ca.vertcat(model.f(x, u, w, th, t), model.f(xb, v, ca.DM.zeros(nw), ca.DM(theta_nominal), t))
    f = ca.Function("f", [z, v, w, th, t], [zdot], ["x", "u", "w", "theta", "t"], ["xdot"])
    zh = ca.SX.sym("x", 2 * n)
    h = ca.Function("h", [zh], [model.h(zh[:n])], ["x"], ["z"])
    P = np.zeros((2 * n, 2 * n))
    P[:n, :n] = model.P
    common = dict(
        name=f"{model.name}+feedback", f=f, h=h,
        state_names=model.state_names + tuple(f"{s}_bar" for s in model.state_names),
        x_lb=np.concatenate([model.x_lb, model.x_lb]), x_ub=np.concatenate([model.x_ub, model.x_ub]),
        P=P, lift=np.eye(2 * n), uses_theta=model.uses_theta,
    )
    inner = getattr(model, "numeric", None)
    if not (isinstance(model, RobotModel) and inner is not None):
        return Model(**common)

    def numeric(zz, vv, ww, tt, t_=0.0):
        zz, vv = np.asarray(zz, float).ravel(), np.asarray(vv, float).ravel()
        xx, xbb = zz[:n], zz[n:]
        return np.concatenate([inner(xx, vv + K @ (xx - xbb), ww, tt, t_),
                               inner(xbb, vv, np.zeros(nw), theta_nominal, t_)])

    return RobotModel(**common, robot=None, numeric=numeric)


def plant_part(model: Model, nominal: Model) -> np.ndarray:
    """Cᵢ = Lᵢᵀ (n × nᵢ): the plant states of an augmented model, which must be a copy of
    the nominal states selected by its lift Lᵢ (0/1 entries, LᵢᵀLᵢ = I)."""
    L = np.asarray(model.lift, float)
    n = nominal.nx
    if L.shape != (model.nx, n) or not np.all((L == 0) | (L == 1)) or not np.array_equal(L.T @ L, np.eye(n)):
        raise SpecError(f"models: the lift of {model.name!r} must select the {n} nominal states among its "
                        f"{model.nx} (0/1 entries, each nominal state once) for feedback on its plant states")
    return L.T.copy()


def _feedback_copy(model: Model, nominal: Model, C: np.ndarray, K: np.ndarray, theta_nominal: np.ndarray,
                   nw: int) -> Model:
    """Augmented model i on zᵢ = (xᵢ, x̄) (module docstring)."""
    ni, n = model.nx, nominal.nx
    nu, nq = int(model.f.size1_in(1)), int(model.f.size1_in(3))
    z, v = ca.SX.sym("z", ni + n), ca.SX.sym("v", nu)
    w, th, t = ca.SX.sym("w", nw), ca.SX.sym("theta", nq), ca.SX.sym("t")
    x, xb = z[:ni], z[ni:]
    u = v + ca.mtimes(ca.DM(K), ca.mtimes(ca.DM(C), x) - xb)
    zdot = ca.vertcat(model.f(x, u, w, th, t), nominal.f(xb, v, ca.DM.zeros(nw), ca.DM(theta_nominal), t))
    f = ca.Function("f", [z, v, w, th, t], [zdot], ["x", "u", "w", "theta", "t"], ["xdot"])
    zh = ca.SX.sym("x", ni + n)
    h = ca.Function("h", [zh], [model.h(zh[:ni])], ["x"], ["z"])
    P = np.zeros((ni + n, ni + n))
    P[:ni, :ni] = model.P
    lift = np.zeros((ni + n, 2 * n))
    lift[:ni, :n] = model.lift
    lift[ni:, n:] = np.eye(n)
    common = dict(
        name=f"{model.name}+feedback", f=f, h=h,
        state_names=model.state_names + tuple(f"{s}_bar" for s in nominal.state_names),
        x_lb=np.concatenate([model.x_lb, nominal.x_lb]), x_ub=np.concatenate([model.x_ub, nominal.x_ub]),
        P=P, lift=lift, uses_theta=model.uses_theta,
    )
    inner, inner0 = getattr(model, "numeric", None), getattr(nominal, "numeric", None)
    if not (isinstance(model, RobotModel) and isinstance(nominal, RobotModel) and inner is not None
            and inner0 is not None):
        return Model(**common)

    def numeric(zz, vv, ww, tt, t_=0.0):
        zz, vv = np.asarray(zz, float).ravel(), np.asarray(vv, float).ravel()
        xx, xbb = zz[:ni], zz[ni:]
        return np.concatenate([inner(xx, vv + K @ (C @ xx - xbb), ww, tt, t_),
                               inner0(xbb, vv, np.zeros(nw), theta_nominal, t_)])

    return RobotModel(**common, robot=None, numeric=numeric)


def with_feedback(problem: RobustProblem, K: np.ndarray | None = None, r_scale: float = 1.0) -> FeedbackProblem:
    """The feedback min–max problem of ``problem`` (see the module docstring).

    ``K`` (nu × nx): the fixed gain; None: :func:`lqr_gain` with ``r_scale``. A
    multi-model problem's augmented models must hold the nominal states as a selection
    (:func:`plant_part`); each gets the played control of its own plant states.
    """
    if isinstance(problem, FeedbackProblem):
        raise SpecError("problem: already a feedback problem")
    m = problem.nominal
    K = lqr_gain(problem, r_scale) if K is None else np.asarray(K, float)
    if K.shape != (problem.nu, m.nx):
        raise SpecError(f"K: expected shape {(problem.nu, m.nx)} (controls × states), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise SpecError("K: values must be finite")
    parts = {a.name: plant_part(a, m) for a in problem.models[1:]}
    augmented = tuple(_feedback_copy(a, m, parts[a.name], K, problem.theta_nominal, problem.nw)
                      for a in problem.models[1:])
    base = {f.name: getattr(problem, f.name) for f in fields(RobustProblem)}
    base.update(
        models=(_feedback_model(m, K, problem.theta_nominal, problem.nw), *augmented),
        domain_low=np.concatenate([problem.domain_low, problem.domain_low]),
        domain_high=np.concatenate([problem.domain_high, problem.domain_high]),
        # memos of the original (build fingerprints, Jacobians) must not carry over
        extras={k: v for k, v in problem.extras.items() if not k.startswith("_")},
    )
    return FeedbackProblem(**base, K=K, plant=problem,
                           plant_parts={f"{a.name}+feedback": parts[a.name] for a in problem.models[1:]})


def _tracked_control(plant: RobustProblem, K: np.ndarray, x, c):
    """sat(v + K(x − x_ref)) at ``plant``'s control bounds, c = (v, x_ref) (CasADi)."""
    nu, (lo, hi) = plant.nu, plant.bounds("u")
    u = c[:nu] + ca.mtimes(ca.DM(K), x - c[nu:])
    return ca.fmin(ca.fmax(u, ca.DM(lo)), ca.DM(hi))


@dataclass(frozen=True)
class TrackingProblem(RobustProblem):
    """A problem made by :func:`with_tracking`: control c = (v, x_ref), played control
    u = sat(v + K(x − x_ref)), the plant's own state x. ``plant`` is the original problem."""

    K: np.ndarray = field(default=None, compare=False)
    plant: RobustProblem = field(default=None, compare=False, repr=False)

    def played(self, x, c):
        """u = sat(v + K(x − x_ref)) for the tracking control c = (v, x_ref) (CasADi)."""
        return _tracked_control(self.plant, self.K, x, c)

    def stage_cost(self, model: Model, x, u, w):
        """The original stage cost of the played control."""
        return super().stage_cost(model, x, self.played(x, u), w)

    def bounds(self, which):
        """"u": v in the plant's control box, x_ref in its state box; "w", "theta" as the plant's."""
        if which != "u":
            return self.plant.bounds(which)
        lo, hi = self.plant.bounds("u")
        m = self.plant.nominal
        return np.concatenate([lo, m.x_lb]), np.concatenate([hi, m.x_ub])

    def tracking_nodes(self, u_nodes, x_nodes) -> np.ndarray:
        """Node values of c = (v, x_ref) for a plan's controls and states on its nodes."""
        u, x = np.asarray(u_nodes, float), np.asarray(x_nodes, float)
        if u.shape[0] != x.shape[0] or u.shape[1] != self.plant.nu or x.shape[1] != self.plant.nominal.nx:
            raise SpecError(f"plan: expected u ({x.shape[0]}, {self.plant.nu}) and x (·, {self.plant.nominal.nx}) "
                            f"on the same nodes, got {u.shape} and {x.shape}")
        return np.hstack([u, x])


def with_tracking(problem: RobustProblem, K: np.ndarray) -> TrackingProblem:
    """The problem of a plan played through a tracking controller about its own states:
    u = sat(v(t) + K(x − x_ref(t))), with the plan's (v, x_ref) passed as the control
    (:meth:`TrackingProblem.tracking_nodes`), saturated at the control bounds as the
    actuator does. Its best response (:class:`offline.certify.BestResponse` on the tracking
    nodes) is the plan's worst case under the controller a library plays; unlike :func:`with_feedback`, whose x̄ re-integrates the
    nominal model under v, the reference cannot drift from the plan where the model
    differs from the plan's own (rigid against compliant contact). Single-model problems."""
    if isinstance(problem, (FeedbackProblem, TrackingProblem)):
        raise SpecError("problem: already a feedback or tracking problem")
    if len(problem.models) != 1:
        raise SpecError(f"problem: tracking needs a single-model problem, got {len(problem.models)} models")
    m = problem.nominal
    K = np.asarray(K, float)
    if K.shape != (problem.nu, m.nx):
        raise SpecError(f"K: expected shape {(problem.nu, m.nx)} (controls × states), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise SpecError("K: values must be finite")
    nu, n, nw = problem.nu, m.nx, problem.nw
    nq = int(m.f.size1_in(3))
    x, c = ca.SX.sym("x", n), ca.SX.sym("c", nu + n)
    w, th, t = ca.SX.sym("w", nw), ca.SX.sym("theta", nq), ca.SX.sym("t")
    u = _tracked_control(problem, K, x, c)
    f = ca.Function("f", [x, c, w, th, t], [m.f(x, u, w, th, t)], ["x", "u", "w", "theta", "t"], ["xdot"])
    model = Model(name=f"{m.name}+tracking", f=f, h=m.h, state_names=m.state_names, x_lb=m.x_lb, x_ub=m.x_ub,
                  P=m.P, lift=m.lift, uses_theta=m.uses_theta, x_ref=m.x_ref)
    base = {f_.name: getattr(problem, f_.name) for f_ in fields(RobustProblem)}
    base.update(models=(model,), control_names=problem.control_names + tuple(f"{s}_ref" for s in m.state_names),
                extras={k: v for k, v in problem.extras.items() if not k.startswith("_")})
    return TrackingProblem(**base, K=K, plant=problem)
