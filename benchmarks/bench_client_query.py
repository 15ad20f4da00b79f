"""Where the time of one library query goes on the client side.

Serves a library with a real uvicorn server on 127.0.0.1 and times single queries,
interleaved round by round so that every path sees the same machine load:

* ``http.client`` — the standard library's persistent connection, bytes only (the floor);
* ``httpx + json`` — httpx, decoded with the standard json module;
* ``httpx + orjson`` — httpx, decoded with orjson;
* ``LibraryClient.query`` — rtlib's client, decoded and validated into a ``QueryResult``,
  with the plan's arrays built (what library RHC pays per replan).

Prints a table (p50 / p90 / p99 in ms, and each path's p50 against the floor's) and writes
JSON. Usage::

    python benchmarks/bench_client_query.py --db build/biped3.sqlite --library biped3-fb-wide
"""

from __future__ import annotations

import argparse
import http.client
import json
import time
from pathlib import Path

import httpx
import numpy as np
import orjson

from clients.client import LibraryClient
from clients.sim.serverproc import ServerProcess


def _pct(a) -> dict:
    a = np.asarray(a) * 1e3
    return {"p50": float(np.percentile(a, 50)), "p90": float(np.percentile(a, 90)), "p99": float(np.percentile(a, 99))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--db", required=True)
    ap.add_argument("--library", required=True)
    ap.add_argument("--queries", type=int, default=500, help="queries per path")
    ap.add_argument("--spread", type=float, default=0.05, help="std of the random states around the domain's centre")
    ap.add_argument("--out", default="benchmarks/results/client_query.json")
    args = ap.parse_args()

    with ServerProcess(args.db, settings={"reload_interval_s": 0}) as srv:
        url = srv.url
        client = LibraryClient(url)
        info = client.library(args.library)
        centre = (np.asarray(info.domain.low, float) + np.asarray(info.domain.high, float)) / 2
        if info.config.get("problem", {}).get("feedback"):  # stored lifted (x, x̄), queried by the plant state x
            centre = centre[: centre.size // 2]
        host, port = url.removeprefix("http://").split(":")
        conn = http.client.HTTPConnection(host, int(port))
        hx = httpx.Client(base_url=url)
        route = f"/libraries/{args.library}/query"
        headers = {"content-type": "application/json"}
        rng = np.random.default_rng(0)

        def raw():
            conn.request("POST", route, orjson.dumps({"state": state.tolist()}), headers)
            return conn.getresponse().read()

        paths = {
            "http.client": raw,
            "httpx + json": lambda: json.loads(hx.post(route, content=orjson.dumps({"state": state.tolist()}),
                                                      headers=headers).content),
            "httpx + orjson": lambda: orjson.loads(hx.post(route, content=orjson.dumps({"state": state.tolist()}),
                                                          headers=headers).content),
            "LibraryClient.query": lambda: client.query(args.library, state).plan.arrays(),
        }
        times = {name: [] for name in paths}
        state = centre
        size = len(raw())
        for _ in range(args.queries):
            state = centre + rng.normal(0.0, args.spread, centre.size)
            for name, call in paths.items():
                t0 = time.perf_counter()
                call()
                times[name].append(time.perf_counter() - t0)
        conn.close()
        hx.close()
        client.close()

    rows = {name: _pct(t) for name, t in times.items()}
    floor = rows["http.client"]["p50"]
    print(f"library {args.library!r}: {args.queries} queries per path, answer {size} bytes")
    print(f"{'path':<22} {'p50 ms':>8} {'p90 ms':>8} {'p99 ms':>8} {'p50 / floor':>12}")
    for name, r in rows.items():
        print(f"{name:<22} {r['p50']:8.2f} {r['p90']:8.2f} {r['p99']:8.2f} {r['p50'] / floor:12.2f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"library": args.library, "queries": args.queries, "bytes": size, "paths": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
