"""kr5: how much of ``library-rhc-track``'s closed loop is the served plan and how much the
gain around it. Each library of ``--libraries`` is played as u = u(s) + K(x − x̄(s)) with K the
LQR of the scenarios' robust problem at R × each of ``--r-scales`` (``inf``: K = 0, the plan
open loop), in each scenario of ``--scenarios`` and at the delay sweep's 20 ms point
(``--delay-runs`` runs of one revolution), each controller built by the registry. Prints one row per (case, R scale) with each
library's SSE and success and the largest per-run relative SSE difference between the first
two libraries; writes JSON.

    .venv/bin/python benchmarks/ablate_kr5_track_gain.py --db build/kr5.sqlite \\
        --libraries kr5-robust,kr5-mm --r-scales 10,100,1000,inf --json build/kr5_track_gain.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _controller(scenario, ctx, library: str, r_scale: float):
    """The registry's ``library-rhc-track`` on ``library`` at R × ``r_scale`` (``inf``: the
    registry's ``library-rhc``, the plan open loop, which is K = 0)."""
    from dataclasses import replace

    from clients.sim.runner import build_controller

    ctx = replace(ctx, library=library)
    if math.isinf(r_scale):
        return build_controller("library-rhc", scenario, ctx)
    cs = scenario.controllers.model_copy(update={"library_track_r_scale": r_scale})
    return build_controller("library-rhc-track", scenario.with_(controllers=cs.model_dump()), ctx)


def _cases(a):
    """(label, scenario, true-system builder args) of every run."""
    from clients.sim.catalog import get_scenario
    from clients.sim.sweeps import SweepSettings, point_scenario

    out = [(name, get_scenario(name).with_(duration=a.duration)) for name in a.scenarios.split(",") if name]
    settings = SweepSettings(runs=a.delay_runs)
    out += [(f"delay 20 ms, run {i}", point_scenario("delay", 0.02, i, settings)) for i in range(a.delay_runs)]
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--db", required=True)
    ap.add_argument("--libraries", default="kr5-robust,kr5-mm")
    ap.add_argument("--r-scales", default="10,100,1000,inf")
    ap.add_argument("--scenarios", default="kr5-s1,kr5-s3")
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--delay-runs", type=int, default=3)
    ap.add_argument("--json", default="")
    a = ap.parse_args(argv)

    from clients.client import LibraryClient
    from clients.sim.context import Context
    from clients.sim.kr5_runs import run_kr5
    from clients.sim.serverproc import ServerProcess

    libs = [n for n in a.libraries.split(",") if n]
    scales = [float(s) for s in a.r_scales.split(",") if s]
    rows = []
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        srv = stack.enter_context(ServerProcess(a.db, settings={"reload_interval_s": 0}))
        client = stack.enter_context(LibraryClient(srv.url))
        ctx = Context(client=client, library=libs[0])
        for label, sc in _cases(a):
            for r in scales:
                row = {"case": label, "r_scale": r, "libraries": {}}
                for lib in libs:
                    rec = run_kr5(sc, _controller(sc, ctx, lib, r), ctx)
                    m = rec.metrics
                    row["libraries"][lib] = {"success": m["success"], "reason": m["reason"], "sse": m["sse"],
                                             "rms_error": m["rms_error"], "t_end": m["t_end"]}
                rows.append(row)
                cells = "  ".join(f"{lib}: {'ok' if v['success'] else 'FAIL'} SSE={v['sse']:.4g}"
                                  for lib, v in row["libraries"].items())
                print(f"  {label:22s} R×{r:<6g} {cells}", flush=True)
    head = ["case", "R scale", *(f"{lib} SSE (ok)" for lib in libs), "SSE difference"]
    body = []
    for row in rows:
        v = [row["libraries"][lib] for lib in libs]
        diff = "-"
        if len(v) > 1 and v[0]["success"] and v[1]["success"]:
            diff = f"{100 * (v[1]['sse'] - v[0]['sse']) / v[0]['sse']:+.2f} %"
        body.append([row["case"], f"{row['r_scale']:g}",
                     *(f"{x['sse']:.4g} ({'ok' if x['success'] else 'fail at ' + format(x['t_end'], '.2f') + ' s'})"
                       for x in v), diff])
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    for cells in [head, ["-" * w for w in widths], *body]:
        print("  ".join(c.ljust(w) for c, w in zip(cells, widths)))
    print(f"total wall time {time.perf_counter() - t0:.0f} s")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"libraries": libs, "rows": rows}, indent=1, default=float))


if __name__ == "__main__":
    main()
