"""Nominal receding-horizon control of atlas15 on the harness's compliant plant (thesis §6.4).

Every ``replan_period`` the nominal solver solves the ``contact`` variant (rigid ground at
the swing sole, stance support rows, w = 0, θ nominal) over a short horizon from the
measured state, made consistent with the rigid contact first (:func:`rigid_state`: the
sole's corners put on the ground, their velocity removed), warm started from the previous
plan. Between replans the controller plays the plan's control plus, with ``feedback``, the
double-support LQR gain on the deviation from the plan's states,
u = u_plan(s) − K (P(q − q_plan(s)), P(q̇ − q̇_plan(s))) (:class:`clients.sim.atlas_push.BalanceLQR`'s
K and projection P), clipped to the torque limits. Before the first plan it plays the LQR.

The plan's terminal cost (``terminal`` > 0) is the problem's ``terminal`` option: that many
times the LQR value function of the plan's own cost at the stand
(:func:`offline.systems.atlas15.terminal_weight`). Without it a short plan lets the chain's
unstable modes grow towards its end, which a replan every horizon then plays.
"""

from __future__ import annotations

import numpy as np

from clients.sim.atlas_plant import plant
from clients.sim.atlas_push import BalanceLQR
from clients.sim.controllers import Controller, plan_values


def rigid_state(x: np.ndarray) -> np.ndarray:
    """x with the swing sole's corners on the ground (Gauss–Newton on their heights, least
    norm in q) and their velocities removed by a plastic impact at the corners
    (:meth:`~clients.sim.atlas_plant.Atlas15Plant.hold_corners`), which keeps the body's
    momentum where a least-norm change in q̇ would not."""
    p = plant()
    n = p.n
    x = np.asarray(x, float).copy()
    for _ in range(4):
        pos, _ = p.corners(x[:n], np.zeros(n))
        J = p.contact_jacobian(x[:n], loaded_only=False)[2::3]
        x[:n] -= np.linalg.pinv(J) @ pos[:, 2]
    x[n:] = p.hold_corners(x[:n], x[n:], loaded_only=False)
    return x


class AtlasNominalRHC(Controller):
    """Nominal RHC on the ``contact`` variant (module docstring)."""

    name = "atlas-nominal-rhc"

    def __init__(self, horizon: float = 0.1, nodes: int = 6, intervals: int = 1, replan_period: float = 0.1,
                 torque_weight: float = 1e-6, max_iter: int = 150, feedback: bool = True, terminal: float = 1.0):
        super().__init__()
        from clients.threads import default_blas_threads
        from offline.solvers import make_solver
        from offline.systems import atlas15

        default_blas_threads()
        self.lqr = BalanceLQR()
        options = {**atlas15.DEFAULT_OPTIONS, "terminal": terminal} if terminal > 0 else None
        self.problem = atlas15.SYSTEM.problem("contact", horizon=horizon, nodes=nodes, intervals=intervals,
                                              R=[torque_weight] * atlas15.N, options=options)
        self.built = make_solver("nominal", certify=False, max_iter=max_iter).build(self.problem)
        self.replan_period = replan_period
        self.feedback = feedback
        self.n = atlas15.N

    def reset(self, t0, x0):
        super().reset(t0, x0)
        self._plan = None
        self._last = None
        self._t_plan = -np.inf
        self._t_next = -np.inf

    def control(self, t, x):
        x = np.asarray(x, float)
        if t >= self._t_next - 1e-9:
            sol = self.built.solve(rigid_state(x), warm_start=self._last)
            self.stats.replans += 1
            self.stats.solve_times.append(sol.solve_time_s)
            self.stats.iterations.append(sol.iterations)
            self.stats.statuses[sol.status] = self.stats.statuses.get(sol.status, 0) + 1
            if sol.success:
                self._plan = (np.asarray(sol.t, float), np.asarray(sol.u, float), np.asarray(sol.x[0], float))
                self._last = sol
                self._t_plan = t
            else:
                self.stats.failures += 1
            self._t_next = t + self.replan_period
        if self._plan is None:
            return self.lqr.control(t, x)
        tn, un, xn = self._plan
        s = t - self._t_plan
        u = plan_values(tn, un, [s])[0]
        if self.feedback:
            n, lq = self.n, self.lqr
            xp = plan_values(tn, xn, [s])[0]
            z = np.concatenate([lq.Pz @ (x[:n] - xp[:n]), lq.Pz @ (x[n:] - xp[n:])])
            u = u - lq.K @ z
        return np.clip(u, self.lqr.u_lo, self.lqr.u_hi)


class AtlasNominalRHCSole(AtlasNominalRHC):
    """:class:`AtlasNominalRHC` with its played torque projected onto what the stance foot can
    transmit (:func:`clients.sim.atlas_push.sole_projection`, the margin of
    :class:`clients.sim.atlas_push.BalanceLQRSole`), then clipped to the torque limits."""

    name = "atlas-nominal-rhc-sole"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.p = plant()

    def control(self, t, x):
        from clients.sim.atlas_push import BalanceLQRSole, sole_limited

        return sole_limited(self.p, x, super().control(t, x), self.lqr.u_lo, self.lqr.u_hi, BalanceLQRSole.margin)


def register(registry) -> None:
    """The ``atlas-nominal-rhc`` and ``atlas-nominal-rhc-sole`` controllers (replanning on the
    scenario's ``replan_period``)."""
    registry.add_controller("atlas-nominal-rhc", lambda sc, ctx: AtlasNominalRHC(replan_period=sc.replan_period))
    registry.add_controller("atlas-nominal-rhc-sole",
                            lambda sc, ctx: AtlasNominalRHCSole(replan_period=sc.replan_period))
