"""A trajectory library of atlas15 push recovery: its points and the controller that plays it
(thesis §6.4 with the library of §6.5).

Points (:func:`push_states`): the quiet stand and the states ``delays`` after forward torso
pushes of the impulses ``impulses`` under ``atlas-lqr-sole``, each made consistent with the
rigid contact of the ``contact`` problem (:func:`clients.sim.atlas_rhc.rigid_state`), written
as a ``points:FILE.npy`` grid by :func:`main`. The library itself is an ordinary precompute
of those points (``configs/library-atlas15-*.toml``).

Controller (:class:`AtlasLibraryRHC`, ``atlas-library-rhc``): every ``replan_period``
(default 10 ms: a query, not a solve) the plan served for the rigid-consistent measured
state, tracked by the double-support LQR,

    u = clip(u_plan(s) − K (P(q − q_plan(s)), P(q̇ − q̇_plan(s))), u_lb, u_ub),

K and the M-orthogonal projection P of :class:`clients.sim.atlas_push.BalanceLQR`;
``atlas-library-rhc-sole`` projects that torque onto what the stance foot transmits as
``atlas-lqr-sole`` does.

    python -m clients.sim.atlas_library --impulses 10 20 30 37.5 --delays 0.002 0.05 0.1 --out build/atlas15-points.npy

``--grow FROM --db DB --library NAME`` instead records the states of runs of a library
controller (``--controller``, the library served from DB) and writes FROM's points with them
appended: the next round of points where that controller goes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from clients.sim.controllers import TrackingLibraryRHC

#: the push time of the recorded runs (s): the first push time of the push table
PUSH_TIME = 0.216


def push_states(impulses, delays, t_push: float = PUSH_TIME, controller: str = "atlas-lqr-sole", ctx=None,
                stand: bool = True) -> np.ndarray:
    """(stand + len(impulses)·len(delays)) × 30 rigid-consistent states: with ``stand`` the
    quiet stand, then per impulse P (N·s, forward on the torso at ``t_push``) the plant states
    ``delays`` (s) after the push of a closed-loop run under ``controller`` (in the context
    ``ctx``: a library controller's client and library)."""
    from clients.sim.atlas_rhc import rigid_state
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from clients.sim.runner import run
    from offline.systems import atlas15

    delays = np.asarray(delays, float)
    if np.any(delays <= 0):
        raise ValueError(f"delays: must be > 0 s after the push, got {delays.tolist()}")
    sc = get_scenario("atlas15-push")
    states = [rigid_state(atlas15.stand_state())] if stand else []
    for P in impulses:
        changes = {"pushes": [{"t": t_push, "impulse": [float(P), 0.0, 0.0], "link": "torso"}],
                   "duration": round(t_push + float(delays.max()) + 0.01, 6)}
        rec = run(sc.with_(**changes), controller, ctx or Context())
        t = np.asarray(rec.t, float)
        for d in delays:
            i = int(np.argmin(np.abs(t - (t_push + d))))
            states.append(rigid_state(np.asarray(rec.x[i], float)))
    return np.vstack(states)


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
        from clients.sim.atlas_push import BalanceLQRSole, sole_projection

        u = super().control(t, x)
        return np.clip(sole_projection(self.p, x, u, BalanceLQRSole.margin), self.balance.u_lo, self.balance.u_hi)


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


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--impulses", nargs="+", type=float, default=[10.0, 20.0, 30.0, 37.5], help="N·s")
    ap.add_argument("--delays", nargs="+", type=float, default=[0.002, 0.05, 0.1], help="s after the push")
    ap.add_argument("--t-push", type=float, default=PUSH_TIME)
    ap.add_argument("--controller", default="atlas-lqr-sole", help="whose runs the states come from")
    ap.add_argument("--grow", type=Path, default=None, help=".npy points to append the new states to (no stand)")
    ap.add_argument("--db", type=Path, default=None, help="library database of a library controller")
    ap.add_argument("--library", default=None, help="library name in --db")
    ap.add_argument("--serve-uncertified", action="store_true", help="serve the library's not_certified plans too")
    ap.add_argument("--out", type=Path, required=True, help=".npy file of the points")
    args = ap.parse_args(argv)
    if (args.db is None) != (args.library is None):
        ap.error("--db and --library: give both or neither")
    if args.db is None:
        pts = push_states(args.impulses, args.delays, args.t_push, args.controller, stand=args.grow is None)
    else:
        from clients.client import LibraryClient
        from clients.sim.context import Context
        from clients.sim.serverproc import ServerProcess

        settings = {"serve_uncertified": True} if args.serve_uncertified else {}
        with ServerProcess(args.db, settings=settings) as srv, LibraryClient(srv.url) as client:
            pts = push_states(args.impulses, args.delays, args.t_push, args.controller,
                              Context(client=client, library=args.library), stand=args.grow is None)
    if args.grow is not None:
        pts = np.vstack([np.load(args.grow), pts])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.save(args.out, pts)
    print(f"wrote {len(pts)} points to {args.out}")


if __name__ == "__main__":
    main()
