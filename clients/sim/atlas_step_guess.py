"""A stepping initial guess for atlas15's contact NLP (thesis §6.4 and §7: the stepping
strategy needs an initial guess in its own homotopy class).

From the quiet stand, the swing (left) foot stays flat and follows

    p(t) = p₀ + (L·s(τ), 0, H·sin(πτ)),  s(τ) = (1 − cos πτ)/2,  τ = (t − t_lift)/(t_land − t_lift) ∈ [0, 1]

(on the ground before t_lift and after t_land, L ahead of where it started), with the
left-leg joints from damped least-squares inverse kinematics and every other joint at
the stand; q̇ and q̈ by differentiating q on a fine grid, τ the inverse dynamics
with the foot in the air (the stance foot carries the weight), contact forces λ = 0 and
the gap slacks the corner heights. The result is a :class:`~offline.solution.Solution`
on the problem's node times from x₀ = the stand (a warm start shifts it onto the pushed
state with a fading offset, :func:`offline.solvers.base.warm_guess`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from offline.solution import Solution

LEFT_LEG = ("l_leg_hpz", "l_leg_hpx", "l_leg_hpy", "l_leg_kny", "l_leg_aky", "l_leg_akx")


@dataclass(frozen=True)
class StepShape:
    length: float = 0.2  # L, m forward
    height: float = 0.05  # H, m of sole lift at mid-swing
    t_lift: float = 0.05  # s
    t_land: float = 0.35  # s

    def check(self, horizon: float) -> None:
        from offline.problem import SpecError

        if not 0.0 <= self.t_lift < self.t_land <= horizon:
            raise SpecError(f"step guess: need 0 ≤ t_lift < t_land ≤ horizon = {horizon} s, got t_lift = "
                            f"{self.t_lift}, t_land = {self.t_land}")
        if self.height <= 0.0:
            raise SpecError(f"step guess: height must be > 0 m, got {self.height}")

    def offset(self, t: float) -> np.ndarray:
        """The swing sole's displacement p(t) − p₀ (m)."""
        tau = np.clip((t - self.t_lift) / (self.t_land - self.t_lift), 0.0, 1.0)
        return np.array([self.length * (1 - np.cos(np.pi * tau)) / 2, 0.0, self.height * np.sin(np.pi * tau)])


def swing_ik(q0: np.ndarray, target, iters: int = 200, damp: float = 1e-8, tol: float = 1e-10) -> np.ndarray:
    """Left-leg joints placing the left foot's joint frame at ``target`` (pinocchio.SE3),
    the other joints as in q0; damped least squares on the frame's 6-D error."""
    import pinocchio as pin

    from offline.systems import atlas15

    model = atlas15.dynamics().model
    data = model.createData()
    jid = model.getJointId("l_leg_akx")
    cols = [atlas15.JOINTS.index(j) for j in LEFT_LEG]
    q = np.array(q0, float)
    for _ in range(iters):
        pin.forwardKinematics(model, data, q)
        iMd = data.oMi[jid].actInv(target)
        err = pin.log6(iMd).vector
        if np.linalg.norm(err) < tol:
            return q
        J = -pin.Jlog6(iMd.inverse()) @ pin.computeJointJacobian(model, data, q, jid)[:, cols]
        v = -J.T @ np.linalg.solve(J @ J.T + damp * np.eye(6), err)
        q[cols] += v
    raise RuntimeError(f"swing_ik: no convergence in {iters} iterations (error {np.linalg.norm(err):.2e})")


def step_guess(problem, shape: StepShape) -> Solution:
    """The stepping guess on ``problem``'s node times (see the module docstring)."""
    import pinocchio as pin

    from offline.systems import atlas15

    T = problem.horizon
    shape.check(T)
    t = problem.transcription.times(T)
    n = atlas15.N
    model = atlas15.dynamics().model
    data = model.createData()
    q_stand = atlas15.stand_state()[:n]
    pin.forwardKinematics(model, data, q_stand)
    start = pin.SE3(data.oMi[model.getJointId("l_leg_akx")])
    # q on a fine grid (for smooth derivatives), then sampled at the nodes
    tf = np.linspace(0.0, T, 401)
    qf, q = [], q_stand
    for tk in tf:
        q = swing_ik(q, pin.SE3(start.rotation, start.translation + shape.offset(tk)))
        qf.append(q)
    qf = np.array(qf)
    vf = np.gradient(qf, tf, axis=0)
    af = np.gradient(vf, tf, axis=0)
    at = lambda f: np.array([np.interp(t, tf, f[:, j]) for j in range(n)]).T  # noqa: E731
    V, A = at(vf), at(af)
    Q = np.array([swing_ik(qk, pin.SE3(start.rotation, start.translation + shape.offset(tk)))
                  for tk, qk in zip(t, at(qf))])  # exact at the nodes
    U = np.array([pin.rnea(model, data, qk, vk, ak) for qk, vk, ak in zip(Q, V, A)])
    lo, hi = problem.bounds("u")
    U = np.clip(U, lo, hi)
    contact = problem.extras["contact"]
    gap = np.array([np.asarray(contact.phi(qk)).ravel() for qk in Q]).T
    X = np.hstack([Q, V])
    k = len(t)
    return Solution(solver="nominal", x0=np.concatenate([q_stand, np.zeros(n)]), t=t, x=[X], u=U,
                    w=np.zeros((k, problem.nw)), theta=np.tile(problem.theta_nominal, (k, 1)), cost=np.nan,
                    u_bounds=(lo, hi),
                    extras={"raw": {"LAM": np.zeros((contact.nlam, k)), "GAP": np.maximum(gap, 0.0)}})
