"""Points of an atlas15 push-recovery library (``configs/library-atlas15-*.toml``): the quiet
stand and the states some time after forward torso pushes in closed-loop runs, each made
consistent with the rigid contact of the ``contact`` problem
(:func:`clients.sim.atlas_rhc.rigid_state`), written as a ``points:FILE.npy`` grid.

    python -m clients.sim.atlas_points --impulses 10 20 30 37.5 --delays 0.002 0.05 0.1 --out build/atlas15-points.npy

``--grow FROM --db DB --library NAME`` instead records the states of runs of a library
controller (``--controller``, the library served from DB) and writes FROM's points with them
appended: the next round of points where that controller goes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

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
