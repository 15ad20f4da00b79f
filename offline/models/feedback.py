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
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import casadi as ca
import numpy as np
from scipy.linalg import solve_continuous_are

from offline.models.robot import RobotModel
from offline.problem import Model, RobustProblem, SpecError


def linearise(problem: RobustProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the nominal model at x = 0, u = 0, w = 0, θ nominal; C = ∂h/∂x."""
    m = problem.nominal
    x, u, w = ca.SX.sym("x", m.nx), ca.SX.sym("u", problem.nu), ca.SX.sym("w", problem.nw)
    xd = m.f(x, u, w, problem.theta_nominal, 0.0)
    jac = ca.Function("linearise", [x, u, w], [ca.jacobian(xd, x), ca.jacobian(xd, u), ca.jacobian(m.h(x), x)])
    A, B, C = (np.asarray(v, float) for v in jac(np.zeros(m.nx), np.zeros(problem.nu), np.zeros(problem.nw)))
    return A, B, C


def lqr_gain(problem: RobustProblem, r_scale: float = 1.0) -> np.ndarray:
    """K (nu × nx) of the infinite-horizon LQR on :func:`linearise`, in the sign of
    u = v + K(x − x̄): K = −R⁻¹BᵀP with Q_x = CᵀQC and R = ``r_scale`` · R (a larger
    ``r_scale``: a softer gain). Raises unless A + BK is stable."""
    if not r_scale > 0:
        raise SpecError(f"r_scale: must be > 0, got {r_scale}")
    A, B, C = linearise(problem)
    R = r_scale * problem.R
    P = solve_continuous_are(A, B, C.T @ problem.Q @ C, R)
    K = -np.linalg.solve(R, B.T @ P)
    eig = np.linalg.eigvals(A + B @ K)
    if not np.all(eig.real < 0):
        raise SpecError(f"problem: the LQR gain does not stabilise the linearisation (eigenvalues {eig})")
    return K


@dataclass(frozen=True)
class FeedbackProblem(RobustProblem):
    """A problem made by :func:`with_feedback`: state z = (x, x̄), control v, played
    control u = v + K(x − x̄). ``plant`` is the original problem."""

    K: np.ndarray = field(default=None, compare=False)
    plant: RobustProblem = field(default=None, compare=False, repr=False)

    @property
    def n_plant(self) -> int:
        return self.plant.nominal.nx

    def played(self, z, v):
        """u = v + K(x − x̄) for an augmented state z (CasADi or numeric)."""
        n = self.n_plant
        if isinstance(z, np.ndarray) and isinstance(v, np.ndarray):
            return v + self.K @ (z[:n] - z[n:2 * n])
        return v + ca.mtimes(ca.DM(self.K), z[:n] - z[n:2 * n])

    def stage_cost(self, model: Model, x, u, w):
        """½(‖h(x)‖²_Q + ‖v + K(x − x̄)‖²_R − γ²‖w‖²): the original cost of the played control."""
        return super().stage_cost(model, x, self.played(x, u), w)

    def lift_state(self, x) -> np.ndarray:
        """The augmented initial state (x, x) of a plant state x."""
        x = np.asarray(x, float).ravel()
        if x.size != self.n_plant:
            raise SpecError(f"x: expected {self.n_plant} plant states, got {x.size}")
        return np.concatenate([x, x])

    def nominal_states(self, z: np.ndarray) -> np.ndarray:
        """x̄ of augmented states z (..., 2n)."""
        n = self.n_plant
        return np.asarray(z, float)[..., n:2 * n]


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


def with_feedback(problem: RobustProblem, K: np.ndarray | None = None, r_scale: float = 1.0) -> FeedbackProblem:
    """The feedback min–max problem of ``problem`` (see the module docstring).

    ``K`` (nu × nx): the fixed gain; None: :func:`lqr_gain` with ``r_scale``. A
    single-model problem only (the nominal model's x̄ has no counterpart in augmented
    models with other state sizes).
    """
    if isinstance(problem, FeedbackProblem):
        raise SpecError("problem: already a feedback problem")
    if len(problem.models) != 1:
        raise SpecError(f"problem: with_feedback takes a single-model problem, got {len(problem.models)} models "
                        f"({', '.join(m.name for m in problem.models)})")
    m = problem.nominal
    K = lqr_gain(problem, r_scale) if K is None else np.asarray(K, float)
    if K.shape != (problem.nu, m.nx):
        raise SpecError(f"K: expected shape {(problem.nu, m.nx)} (controls × states), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise SpecError("K: values must be finite")
    base = {f.name: getattr(problem, f.name) for f in fields(RobustProblem)}
    base.update(
        models=(_feedback_model(m, K, problem.theta_nominal, problem.nw),),
        domain_low=np.concatenate([problem.domain_low, problem.domain_low]),
        domain_high=np.concatenate([problem.domain_high, problem.domain_high]),
        # memos of the original (build fingerprints, Jacobians) must not carry over
        extras={k: v for k, v in problem.extras.items() if not k.startswith("_")},
    )
    return FeedbackProblem(**base, K=K, plant=problem)
