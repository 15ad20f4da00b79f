"""atlas15 push recovery from a trajectory library (thesis §6.4 with the library of §6.5): the
controller that plays it. Its points: :mod:`clients.sim.atlas_points`; the library itself is
an ordinary precompute of them (``configs/library-atlas15-*.toml``).

:class:`AtlasLibraryRHC` (``atlas-library-rhc``): every ``replan_period`` (default 10 ms: a
query, not a solve) the plan served for the rigid-consistent measured state, tracked by the
double-support LQR,

    u = clip(u_plan(s) − K (P(q − q_plan(s)), P(q̇ − q̇_plan(s))), u_lb, u_ub),

K and the M-orthogonal projection P of :class:`clients.sim.atlas_push.BalanceLQR`;
``atlas-library-rhc-sole`` projects that torque onto what the stance foot transmits as
``atlas-lqr-sole`` does.
"""

from __future__ import annotations

import numpy as np

from clients.sim.controllers import TrackingLibraryRHC


class AtlasLibraryRHC(TrackingLibraryRHC):
    """Library RHC on an atlas15 ``contact`` library, tracked by the double-support LQR
    (module docstring); queries are made rigid-consistent as the library's points are."""

    def __init__(self, client, library: str, replan_period: float = 0.01, k: int | None = 1,
                 method: str | None = "nearest", name: str = "atlas-library-rhc"):
        from clients.sim.atlas_push import BalanceLQR

        self.balance = BalanceLQR()
        lq = self.balance
        T = np.block([[lq.Pz, np.zeros_like(lq.Pz)], [np.zeros_like(lq.Pz), lq.Pz]])
        super().__init__(client, library, -lq.K @ T, (lq.u_lo, lq.u_hi), replan_period, k=k, method=method,
                         name=name, control_period=0.001)

    def _query(self, x):
        from clients.sim.atlas_rhc import rigid_state

        return super()._query(rigid_state(x))


class AtlasLibraryRHCSole(AtlasLibraryRHC):
    """:class:`AtlasLibraryRHC` with its torque projected onto what the stance foot transmits
    (:func:`clients.sim.atlas_push.sole_projection`, margin of
    :class:`clients.sim.atlas_push.BalanceLQRSole`), then clipped."""

    def __init__(self, client, library: str, **kw):
        from clients.sim.atlas_plant import plant

        kw.setdefault("name", "atlas-library-rhc-sole")
        super().__init__(client, library, **kw)
        self.p = plant()

    def control(self, t, x):
        from clients.sim.atlas_push import BalanceLQRSole, sole_limited

        lq = self.balance
        return sole_limited(self.p, x, super().control(t, x), lq.u_lo, lq.u_hi, BalanceLQRSole.margin)


def register(registry) -> None:
    """``atlas-library-rhc`` and ``atlas-library-rhc-sole`` (they need a library server: the
    context's client and library)."""

    def factory(name, cls):
        def build(sc, ctx):
            if ctx.client is None or ctx.library is None:
                raise ValueError(f"controller: {name!r} plays a library; give --server URL and --library NAME")
            return cls(ctx.client, ctx.library)

        return build

    registry.add_controller("atlas-library-rhc", factory("atlas-library-rhc", AtlasLibraryRHC))
    registry.add_controller("atlas-library-rhc-sole", factory("atlas-library-rhc-sole", AtlasLibraryRHCSole))
