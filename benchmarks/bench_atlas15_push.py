"""Largest forward torso push each atlas15 balance controller survives (thesis §6.4, closed loop).

Scenario ``atlas15-push`` (clients/sim/scenarios/atlas15-push.json) with the push impulse P
(N·s, forward) and time t_p replaced, run for t_p + 2 s. Per controller and push time:
a grid of P (``--step`` apart) until the run fails, then bisection between the last
survived and the first failed P down to ``--tol``. Two verdicts per run, both from
:func:`clients.sim.atlas_push.push_metrics`: *strict* — the scenario's success (stance foot
supportable at every sample, besides the bounds on pitch, CoM drop, sole slide, final CoM
speed); *posture* — the same without the stance support row (what the weld would allow).
The search follows the strict verdict, then continues for the posture verdict.

    PYTHONPATH=. nice -n 5 .venv/bin/python benchmarks/bench_atlas15_push.py --controllers atlas-pd atlas-lqr

The library controllers (``atlas-library-rhc``, ``-sole``) play a library of ``--db``
(``--library NAME``), served by the real server on a loopback port for the whole sweep;
``--serve-uncertified`` serves its not_certified plans too (every robust plan with contacts
is: its best response runs on the compliant ground, its bound on the rigid one).

Prints a table and writes benchmarks/results/atlas15_push.json. ``--figure PNG --from JSON…``
instead reruns, per controller, its largest survived push of the first push time (both
verdicts) and plots torso pitch and CoM over time.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).with_name("results")


#: the context the runs share (a library client when --db and --library are given)
CONTEXT: dict = {}


#: the true torso mass offset (kg) of the plant, constant (--theta)
THETA: list[float] = [0.0]


def run_push(controller: str, P: float, t_p: float, max_step: float | None = None):
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from clients.sim.runner import run

    sc = get_scenario("atlas15-push")
    changes = {"pushes": [{"t": t_p, "impulse": [P, 0.0, 0.0], "link": "torso"}], "duration": round(t_p + 2.0, 6)}
    if max_step is not None:
        changes["max_step"] = max_step
    if THETA[0]:
        changes["theta"] = {"kind": "constant", "value": [THETA[0]]}
    return run(sc.with_(**changes), controller, Context(**CONTEXT))


def quiet_stand(controller: str, duration: float) -> dict:
    """One run of ``controller`` without a push: how far the stand creeps."""
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from clients.sim.runner import run

    changes = {"pushes": [], "duration": duration}
    if THETA[0]:
        changes["theta"] = {"kind": "constant", "value": [THETA[0]]}
    m = run(get_scenario("atlas15-push").with_(**changes), controller, Context(**CONTEXT)).metrics
    return {"duration_s": duration, "success": bool(m["success"]), "reason": m["reason"],
            **{k: m[k] for k in ("com_shift_m", "final_com_speed_mps", "torso_pitch_excursion_rad") if k in m}}


def verdicts(m: dict) -> tuple[bool, bool]:
    from clients.sim.atlas_push import SUCCESS

    posture = (m["reason"] == "ok" or m["reason"].startswith("stance foot unsupported")) and all(
        np.isfinite(m[k]) for k in ("torso_pitch_excursion_rad", "com_drop_m", "foot_slide_m"))
    posture = posture and m["final_com_speed_mps"] <= SUCCESS["final_com_speed_mps"] and \
        m["torso_pitch_excursion_rad"] <= SUCCESS["torso_pitch_rad"] and m["com_drop_m"] <= SUCCESS["com_drop_m"] \
        and m["foot_slide_m"] <= SUCCESS["foot_slide_m"]
    return bool(m["success"]), bool(posture)


def search(controller: str, t_p: float, step: float, tol: float, p_max: float, log) -> dict:
    runs: dict[float, dict] = {}

    def at(P: float) -> dict:
        P = round(P, 4)
        if P not in runs:
            t0 = time.perf_counter()
            rec = run_push(controller, P, t_p)
            m = rec.metrics
            s, p = verdicts(m)
            runs[P] = {"P": P, "strict": s, "posture": p, "reason": m["reason"], "wall_s": time.perf_counter() - t0,
                       **{k: m[k] for k in ("torso_pitch_excursion_rad", "com_drop_m", "com_shift_m", "foot_slide_m",
                                            "stance_margin_min_n", "final_com_speed_mps", "com_velocity_change_mps")
                          if k in m}}
            log(f"    {controller} t_p={t_p:.3f} P={P:g}: strict={'ok' if s else 'FAIL'} posture={'ok' if p else 'FAIL'} "
                f"({m['reason']}) {runs[P]['wall_s']:.1f} s")
        return runs[P]

    out = {}
    for key in ("strict", "posture"):
        lo = max([P for P, r in runs.items() if r[key]] + [0.0])
        hi = min([P for P, r in runs.items() if not r[key] and P > lo] + [np.inf])
        P = lo + step
        while not np.isfinite(hi) and P <= p_max + 1e-9:
            if at(P)[key]:
                lo = P
            else:
                hi = P
            P += step
        while np.isfinite(hi) and hi - lo > tol:
            mid = 0.5 * (lo + hi)
            if at(mid)[key]:
                lo = mid
            else:
                hi = mid
        best = runs.get(round(lo, 4))
        out[key] = {"largest_survived": lo, "first_failed": None if not np.isfinite(hi) else hi,
                    "failed_reason": runs[round(hi, 4)]["reason"] if np.isfinite(hi) else None,
                    "com_velocity_change_mps": (best or {}).get("com_velocity_change_mps")}
    return {"controller": controller, "t_p": t_p, **out, "runs": sorted(runs.values(), key=lambda r: r["P"])}


def figure(paths: list[Path], png: Path) -> None:
    from clients.sim.atlas_push import plot_push

    recs = []
    for path in paths:
        data = json.loads(Path(path).read_text())
        first = min(data["times"])
        for r in data["results"]:
            if r["t_p"] != first:
                continue
            for key in ("strict", "posture"):
                P = r[key]["largest_survived"]
                rec = run_push(r["controller"], P, r["t_p"])
                rec.label = f"{r['controller']}, {P:g} N·s ({key}: {'ok' if verdicts(rec.metrics)[key == 'posture'] else 'FAIL'})"
                recs.append(rec)
    plot_push(recs, png, "atlas15: largest survived forward push per controller")
    print(f"wrote {png}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--controllers", nargs="+", default=["atlas-pd", "atlas-lqr"])
    ap.add_argument("--times", type=int, default=3, help="push times, drawn uniformly in [0.2, 0.6] s (seeded)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--at", type=float, nargs="*", default=None, help="explicit push times [s] instead of --times")
    ap.add_argument("--step", type=float, default=10.0, help="grid step of P [N·s]")
    ap.add_argument("--tol", type=float, default=1.25, help="bisection tolerance on P [N·s]")
    ap.add_argument("--p-max", type=float, default=200.0)
    ap.add_argument("--out", type=Path, default=RESULTS / "atlas15_push.json")
    ap.add_argument("--figure", type=Path, default=None, help="write this PNG from --from results instead of sweeping")
    ap.add_argument("--from", dest="sources", type=Path, nargs="*", default=[])
    ap.add_argument("--db", type=Path, default=None, help="library database served to the library controllers")
    ap.add_argument("--library", default=None, help="library name in --db")
    ap.add_argument("--theta", type=float, default=0.0,
                    help="true torso mass offset of the plant, kg (constant; the controllers assume 0)")
    ap.add_argument("--serve-uncertified", action="store_true", help="the server also serves not_certified plans")
    ap.add_argument("--quiet", type=float, default=3.0,
                    help="also run each controller this long without a push (s; 0: not) and report its creep")
    args = ap.parse_args(argv)
    THETA[0] = args.theta
    if (args.db is None) != (args.library is None):
        ap.error("--db and --library: give both or neither")
    if args.db is not None:
        from clients.client import LibraryClient
        from clients.sim.serverproc import ServerProcess

        settings = {"serve_uncertified": True} if args.serve_uncertified else {}
        with ServerProcess(args.db, settings=settings) as srv, LibraryClient(srv.url) as client:
            CONTEXT.update(client=client, library=args.library)
            sweep(args)
        return
    sweep(args)


def sweep(args) -> None:
    if args.figure is not None:
        figure(args.sources, args.figure)
        return
    times = sorted(np.round(np.random.default_rng(args.seed).uniform(0.2, 0.6, args.times), 3).tolist())
    if args.at:
        times = sorted(args.at)
    t0 = time.perf_counter()
    results, quiet = [], {}
    for c in args.controllers:
        if args.quiet > 0:
            quiet[c] = quiet_stand(c, args.quiet)
        for t_p in times:
            results.append(search(c, t_p, args.step, args.tol, args.p_max, lambda s: print(s, flush=True)))
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps({"times": times, "theta_kg": args.theta, "library": args.library, "results": results, "quiet": quiet,
                                            "load": os.getloadavg()}, indent=1))
    print()
    print("| controller | t_p s | largest P N·s (strict) | ΔvCoM m/s | first failed, why | largest P N·s (posture) | ΔvCoM m/s |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        s, p = r["strict"], r["posture"]
        dv = lambda d: f"{d['com_velocity_change_mps'][0]:.3f}" if d["com_velocity_change_mps"] else "—"  # noqa: E731
        print(f"| {r['controller']} | {r['t_p']:.3f} | {s['largest_survived']:g} | {dv(s)} | {s['first_failed']} "
              f"({s['failed_reason']}) | {p['largest_survived']:g} | {dv(p)} |")
    if quiet:
        print(f"\nWithout a push, {args.quiet:g} s:\n")
        print("| controller | CoM shift m | final CoM speed m/s | torso pitch rad | verdict |")
        print("|---|---|---|---|---|")
        for c, q in quiet.items():
            print(f"| {c} | {q['com_shift_m']:.4f} | {q['final_com_speed_mps']:.4f} | {q['torso_pitch_excursion_rad']:.4f} "
                  f"| {q['reason']} |")
    print(f"\nwall {time.perf_counter() - t0:.0f} s, load {os.getloadavg()}; JSON: {args.out}")


if __name__ == "__main__":
    main()
