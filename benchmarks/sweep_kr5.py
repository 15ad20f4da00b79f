"""kr5 in closed loop: the Fig. 6.11 sweeps and the S1–S3 table (thesis §6.3).

    .venv/bin/python benchmarks/sweep_kr5.py sweep [--kinds delay,mass,assumed_gravity,true_gravity]
        [--controllers osc,nominal-rhc] [--runs 20] [--rhc-runs 1] [--values-<kind> a,b,c]
        [--duration 6.283] [--json out.json] [--png out.png] [--resume] [--db lib.sqlite --library NAME]
    .venv/bin/python benchmarks/sweep_kr5.py table [--controllers osc,nominal-rhc,mm-filter-nominal-rhc]
        [--duration 15] [--rhc-duration 15] [--out docs/results] [--json out.json] [--db lib.sqlite --library NAME]
    .venv/bin/python benchmarks/sweep_kr5.py plot --json a.json [--json b.json:CONTROLLER=LABEL ...] --png out.png

``sweep`` prints one row per (sweep, value, controller) — mean/std of the end-effector SSE
over the completed runs, the success rate — and writes JSON and a Fig. 6.11-like PNG after
every point. It runs run i of every point before run i + 1 of any; ``--resume`` keeps what
``--json`` already holds (same settings) and adds the missing runs.
``table`` runs kr5-s1..s3 with each controller (osc for both ``--rhc-duration`` and
``--duration``), prints success/SSE/RMS/max error and per-step controller time, and writes
the end-effector path plots ``kr5-sN_ee.png`` (every run of the scenario in one figure).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from clients.sim.sweeps import (  # noqa: E402
    DEFAULT_VALUES, SWEEP_KINDS, SweepSettings, format_sweep_table, merge_points, plot_sweeps, run_point,
)
from offline.solution import json_safe  # noqa: E402


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v]
    except ValueError:
        raise SystemExit(f"error: expected comma-separated numbers, got {text!r}") from None


def cmd_sweep(a) -> None:
    kinds = [k for k in a.kinds.split(",") if k]
    for k in kinds:
        if k not in SWEEP_KINDS:
            raise SystemExit(f"error: --kinds: unknown sweep {k!r}; known: {', '.join(SWEEP_KINDS)}")
    ctrls = [c for c in a.controllers.split(",") if c]
    settings = SweepSettings(runs=a.runs, duration=a.duration, seed=a.seed, track_r_scale=a.track_r_scale)
    n_for = {c: a.runs if c == "osc" else min(a.runs, a.rhc_runs) for c in ctrls}
    points = []
    for k in kinds:
        values = _floats(getattr(a, f"values_{k}")) if getattr(a, f"values_{k}") else DEFAULT_VALUES[k]
        cs = [c for c in ctrls if not (c == "mm-filter-nominal-rhc" and k in ("assumed_gravity", "true_gravity"))]
        points += [(k, c, v) for c in cs for v in values]
    results = _resumed(a, settings) if a.resume else []
    cache: dict = {}
    with contextlib.ExitStack() as stack:
        if any(c.startswith("library-rhc") for c in ctrls):
            cache["_ctx"] = _library_context(a, stack)
            cache["_libraries"] = _library_names(a)
        _sweep_points(a, settings, points, n_for, results, cache)


def _library_context(a, stack):
    """A run context with the library server of ``--db`` (a subprocess on a loopback port) and ``--library``."""
    from clients.client import LibraryClient
    from clients.sim.context import Context
    from clients.sim.serverproc import ServerProcess
    from clients.sim.sweeps import library_gravity

    if not (a.db and a.library):
        raise SystemExit("error: --controllers library-rhc/library-rhc-track need --db and --library")
    log = Path(a.json or "build/sweep_kr5").with_suffix(".server.log")
    srv = stack.enter_context(ServerProcess(a.db, log=log, settings={
        "reload_interval_s": 0, "serve_uncertified": bool(getattr(a, "serve_uncertified", False))}))
    client = stack.enter_context(LibraryClient(srv.url))
    for name in _library_names(a):
        info = client.library(name)
        print(f"library {name!r}: {info.n_trajectories} served trajectories, assumes "
              f"{library_gravity(info.config):g} g, server {srv.url}", flush=True)
    return Context(client=client, library=_library_names(a)[0])


def _library_names(a) -> list[str]:
    return [n for n in a.library.split(",") if n]


def _sweep_points(a, settings, points, n_for, results, cache) -> None:
    t0 = time.perf_counter()
    # run i of every point before run i + 1 of any: a sweep cut short keeps batches of equal size
    for n in range(1, max(n_for.values(), default=0) + 1):
        for k, c, v in points:
            i = next((j for j, r in enumerate(results) if (r["kind"], r["value"], r["controller"]) == (k, v, c)), None)
            have = 0 if i is None else results[i]["runs"]
            if n > n_for[c] or have >= n:
                continue
            r = run_point(k, v, c, settings, runs=list(range(have, n)), cache=cache)
            if i is None:
                results.append(r)
            else:
                results[i] = r = merge_points(results[i], r, settings.duration)
            print(f"  {k:16s} {v:7.3g} {c:22s} runs={r['runs']:2d} ok={r['success_rate']:.2f} "
                  f"SSE={r['sse_mean']:.4g}±{r['sse_std']:.2g} ({r['wall_s']:.0f} s)", flush=True)
            _write(a, settings, results, time.perf_counter() - t0)  # keep partial results
    print(format_sweep_table(results))
    print(f"total wall time {time.perf_counter() - t0:.0f} s")


def _resumed(a, settings) -> list[dict]:
    """The points of an earlier run of the same sweep settings in ``--json`` (none if it does not exist)."""
    if not a.json or not Path(a.json).exists():
        return []
    prev = json.loads(Path(a.json).read_text())
    mine = json.loads(json.dumps(json_safe(settings.__dict__)))
    diff = sorted(k for k in mine if k != "runs" and prev["settings"].get(k) != mine[k])
    if diff:
        raise SystemExit(f"error: --resume: {a.json} was run with other settings ({', '.join(diff)})")
    return prev["results"]


def _write(a, settings, results, wall) -> None:
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(json_safe({"settings": settings.__dict__, "rhc_runs": a.rhc_runs,
                                                      "wall_s": wall, "results": results}), indent=1))
    if a.png:
        plot_sweeps(results, a.png)


def cmd_table(a) -> None:
    from clients.sim.context import Context

    ctrls = [c for c in a.controllers.split(",") if c]
    with contextlib.ExitStack() as stack:
        # library-rhc / library-rhc-track: served by a loopback server of --db (as in the sweeps)
        ctx = _library_context(a, stack) if any(c.startswith("library-rhc") for c in ctrls) else Context()
        _table_runs(a, ctrls, ctx)


def _table_runs(a, ctrls, ctx) -> None:
    from clients.sim.catalog import get_scenario
    from clients.sim.kr5_runs import run_kr5
    from clients.sim.kr5_tracking import plot_ee_path

    out = Path(a.out)
    rows, recs_all = [], {}
    for name in ("kr5-s1", "kr5-s2", "kr5-s3"):
        recs = []
        # osc also runs for the RHCs' shorter time, so every controller has a row on equal terms
        jobs = [(c, d) for c in ctrls for d in ((a.rhc_duration, a.duration) if c == "osc" else (a.rhc_duration,))]
        for c, dur in dict.fromkeys(jobs):
            sc = get_scenario(name).with_(duration=dur)
            rec = run_kr5(sc, c, ctx)
            m, s = rec.metrics, rec.controller_stats
            row = {"scenario": sc.key, "controller": c, "library": ctx.library if c.startswith("library-rhc") else None,
                   "duration": dur, "success": m["success"], "reason": m["reason"],
                   "sse": m["sse"], "rms_error": m["rms_error"], "max_error": m["max_error"],
                   "p50_ms": m["step_time_p50_ms"], "p99_ms": m["step_time_p99_ms"], "replans": s.get("replans", 0),
                   "solve_failures": s.get("failures", 0), "solve_time_mean_s": s.get("solve_time_mean_s"),
                   "iterations_mean": s.get("iterations_mean"), "statuses": s.get("statuses", {}),
                   "max_abs_q": np.nanmax(np.abs(np.asarray(rec.x, float)[:, :6]), axis=0).tolist(),
                   "out_of_domain": s.get("out_of_domain", 0), **_replan_ms(rec, sc), "wall_s": rec.wall_time_s}
            print(f"  {sc.key} {c:22s} {dur:5.1f} s  {'ok  ' if m['success'] else 'FAIL'} SSE={m['sse']:.4g} "
                  f"rms={m['rms_error']:.3g} m max={m['max_error']:.3g} m max|q5|={row['max_abs_q'][4]:.3f} "
                  f"statuses={row['statuses']} replan p50/p99 {row['replan_p50_ms']:.3g}/{row['replan_p99_ms']:.3g} ms "
                  f"out-of-domain {row['out_of_domain']} ({m['reason']}) wall={rec.wall_time_s:.0f} s",
                  flush=True)
            rows.append(row)
            recs.append(rec)
        recs_all[name] = recs
        plot_ee_path(recs, out / f"{name}_ee.png", f"{name} ({get_scenario(name).description})")
        if a.json:
            Path(a.json).parent.mkdir(parents=True, exist_ok=True)
            Path(a.json).write_text(json.dumps(json_safe({"rows": rows}), indent=1))
    head = ("scenario", "controller", "T s", "success", "SSE m²", "RMS m", "max m", "p50 ms", "p99 ms", "mean solve s")
    body = [(r["scenario"], r["controller"], f"{r['duration']:g}", "yes" if r["success"] else "NO", f"{r['sse']:.4g}",
             f"{r['rms_error']:.3g}", f"{r['max_error']:.3g}", f"{r['p50_ms']:.3g}", f"{r['p99_ms']:.3g}",
             "-" if r["solve_time_mean_s"] is None else f"{r['solve_time_mean_s']:.2f}") for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    for cells in [head, ["-" * w for w in widths], *body]:
        print("  ".join(c.ljust(w) for c, w in zip(cells, widths)))


def _replan_ms(rec, sc) -> dict:
    """p50/p99 of the controller's wall time at the replan instants (every replan period), in ms."""
    every = max(1, int(round(sc.replan_period / sc.control_period)))
    rt = np.asarray(rec.step_time_s, float)[::every] * 1e3
    return {"replan_p50_ms": float(np.percentile(rt, 50)), "replan_p99_ms": float(np.percentile(rt, 99))}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("sweep", help="Fig. 6.11 sweeps")
    s.add_argument("--kinds", default=",".join(SWEEP_KINDS))
    s.add_argument("--controllers", default="osc")
    s.add_argument("--runs", type=int, default=20, help="runs per point (thesis: 20)")
    s.add_argument("--rhc-runs", type=int, default=1, help="runs per point for the online RHC controllers")
    s.add_argument("--duration", type=float, default=SweepSettings().duration)
    s.add_argument("--seed", type=int, default=0)
    for k in SWEEP_KINDS:
        s.add_argument(f"--values-{k.replace('_', '-')}", dest=f"values_{k}", default="")
    s.add_argument("--json", default="")
    s.add_argument("--png", default="")
    s.add_argument("--serve-uncertified", action="store_true",
                   help="library-rhc: also serve the library's not_certified plans (default: certified ones only)")
    s.add_argument("--track-r-scale", type=float, default=None,
                   help="library-rhc-track: R multiplier of its LQR gain (default: the scenario's)")
    s.add_argument("--resume", action="store_true", help="keep the points and runs already in --json, run the rest")
    s.add_argument("--db", default="", help="library-rhc: the library database the sweep serves")
    s.add_argument("--library", default="", help="library-rhc: the library's name; several, comma-separated, "
                   "for the assumed-gravity sweep (each point plays the one solved for its gravity, "
                   "problem.options.gravity_scale; the other sweeps the 1 g one)")
    t = sub.add_parser("table", help="kr5-s1..s3 with each controller")
    t.add_argument("--controllers", default="osc,nominal-rhc,mm-filter-nominal-rhc")
    t.add_argument("--duration", type=float, default=15.0, help="run length for osc (thesis: 15 s) [s]")
    # scenarios v2: a 15 s nominal-rhc run takes about 30 s, a two-model one about 90 s (2 cores, load 2-3)
    t.add_argument("--rhc-duration", type=float, default=15.0, help="run length for the online RHCs [s]")
    t.add_argument("--out", default="docs/results")
    t.add_argument("--json", default="")
    t.add_argument("--db", default="", help="library-rhc: the library database the table serves")
    t.add_argument("--library", default="", help="library-rhc: the library's name")
    p = sub.add_parser("plot", help="one Fig. 6.11 figure from several sweep JSON files")
    p.add_argument("--json", action="append", required=True, metavar="FILE[:CONTROLLER=LABEL]",
                   help="a sweep JSON; with :CONTROLLER=LABEL only that controller's points, named LABEL")
    p.add_argument("--png", required=True)
    a = ap.parse_args(argv)
    {"sweep": cmd_sweep, "table": cmd_table, "plot": cmd_plot}[a.cmd](a)


def cmd_plot(a) -> None:
    results = []
    for spec in a.json:
        path, _, pick = spec.partition(":")
        if not Path(path).exists():
            raise SystemExit(f"error: --json: no such file {path!r}")
        rows = json.loads(Path(path).read_text())["results"]
        if pick:
            name, eq, label = pick.partition("=")
            if not eq or not label:
                raise SystemExit(f"error: --json: expected FILE:CONTROLLER=LABEL, got {spec!r}")
            rows = [{**r, "controller": label} for r in rows if r["controller"] == name]
            if not rows:
                raise SystemExit(f"error: --json: {path} has no points of controller {name!r}")
        results += rows
    plot_sweeps(results, a.png)
    print(f"wrote {a.png} ({len(results)} points)")


if __name__ == "__main__":
    main()
