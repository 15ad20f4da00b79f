"""Server speed: in-process index latency, HTTP latency/throughput, online solve vs query.

(a) In-process ``LibraryIndex.query`` latency (p50/p99) for synthetic libraries of
    10², 10⁴ and 10⁵ trajectories in 2-D and 6-D, per method and neighbour backend.
(b) HTTP latency (p50/p99) and throughput against real uvicorn on loopback (started
    through ``clients.cli.serve.serve`` in a subprocess) with 1 and 8 concurrent clients
    (client processes, each with a keep-alive httpx connection).
(c) One online robust solve (Exchange, built once, solved from a fresh state) against
    one library query, measured in the same run: toy2d, and biped3 if registered.

Targets: in-process p50 ≤ 50 µs at 10⁴; HTTP p99 ≤ 3 ms and ≥ 1000 q/s;
library query ≥ 1000× faster than an online robust solve.

    .venv/bin/python benchmarks/bench_server.py            # full run (a few minutes)
    .venv/bin/python benchmarks/bench_server.py --quick    # smaller sample counts

Prints tables and writes JSON (``--out``, default benchmarks/results/bench_server.json).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

N_NODES = 30


def synthetic_index(n: int, d: int, m: int, algorithm: str, seed: int = 0):
    from offline.collocation import LGL
    from server.index import IndexOptions, LibraryIndex, LibraryInfo

    rng = np.random.default_rng(seed)
    t = LGL(nodes=N_NODES).times(3.0)
    info = LibraryInfo(
        name=f"syn{d}d",
        state_names=tuple(f"x{i}" for i in range(d)),
        control_names=tuple(f"u{i}" for i in range(m)),
        horizon=3.0,
        domain_low=(-1.0,) * d,
        domain_high=(1.0,) * d,
    )
    return LibraryIndex.build(
        info=info,
        ids=np.arange(1, n + 1),
        x0=rng.uniform(-1, 1, (n, d)),
        t=t,
        u=rng.standard_normal((n, N_NODES, m)),
        x=rng.standard_normal((n, N_NODES, d)),
        sensitivity=rng.standard_normal((n, N_NODES, m, d)),
        options=IndexOptions(algorithm=algorithm),
    )


def percentiles(samples) -> dict:
    a = np.asarray(samples) * 1e6
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)), "mean_us": float(a.mean())}


# ------------------------------------------------------------------------- (a)
def bench_inprocess(sizes, dims, algorithms, methods, queries: int) -> list[dict]:
    rows = []
    for d, m in dims:
        for n in sizes:
            for algorithm in algorithms:
                t0 = time.perf_counter()
                index = synthetic_index(n, d, m, algorithm)
                build_s = time.perf_counter() - t0
                states = np.random.default_rng(1).uniform(-1, 1, (queries, d))
                for method in methods:
                    for s in states[:50]:  # warm caches
                        index.query(s, method=method)
                    lat = []
                    for s in states:
                        t0 = time.perf_counter()
                        index.query(s, method=method)
                        lat.append(time.perf_counter() - t0)
                    rows.append({"n": n, "dim": d, "controls": m, "algorithm": algorithm, "method": method, "k": index.default_k(method), "build_s": build_s, **percentiles(lat)})
                del index
    return rows


# ------------------------------------------------------------------------- (b)
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_http_library(path: Path, n_side: int) -> None:
    """A 2-D toy-shaped library (n_side² trajectories, 30 nodes, sensitivities) in SQLite."""
    from offline.collocation import LGL
    from library_db import init_db, make_engine
    from library_db.engine import writer_session
    from library_db.write import add_trajectories, ensure_library

    engine = init_db(make_engine(path))
    rng = np.random.default_rng(0)
    t = LGL(nodes=N_NODES).times(3.0)
    g = np.linspace(-1.5, 1.5, n_side)
    x0 = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    with writer_session(engine) as s, s.begin():
        ensure_library(s, "bench", system="synthetic", solver="none", config={"problem": {"nodes": N_NODES, "intervals": 1, "u_lb": [-0.5], "u_ub": [0.5]}}, horizon=3.0, state_names=["x1", "x2"], control_names=["u"], disturbance_names=["w"], theta_names=["theta"], domain_low=[-1.5, -1.5], domain_high=[1.5, 1.5])
    rows = [
        dict(grid_index=i, x0=p, status="optimal", t=t, x=[rng.standard_normal((N_NODES, 2))], u=0.1 * rng.standard_normal((N_NODES, 1)), w=np.zeros((N_NODES, 1)), theta=np.zeros((N_NODES, 1)), sensitivity=0.1 * rng.standard_normal((N_NODES, 1, 2)), cost=1.0)
        for i, p in enumerate(x0)
    ]
    for start in range(0, len(rows), 2000):
        add_trajectories(engine, "bench", rows[start : start + 2000])
    engine.dispose()


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc): load-independent cost per request."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _client_worker(base: str, route: str, payloads: list, barrier, out) -> None:
    import httpx

    lat = []
    with httpx.Client(base_url=base, timeout=10) as c:
        for p in payloads[:20]:
            c.post(route, json=p)
        barrier.wait()
        t_start = time.perf_counter()
        for p in payloads:
            t0 = time.perf_counter()
            r = c.post(route, json=p)
            lat.append(time.perf_counter() - t0)
            if r.status_code != 200:
                raise RuntimeError(f"HTTP {r.status_code}: {r.text[:200]}")
        out.put((lat, t_start, time.perf_counter()))


def bench_http(n_side: int, clients_list, requests_per_client: int, methods) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "bench.sqlite"
        write_http_library(db, n_side)
        port = free_port()
        cmd = [sys.executable, "-c", "import typer; from clients.cli.serve import serve; typer.run(serve)", "--db", str(db), "--port", str(port), "--log-level", "warning", "--reload-interval", "0"]
        proc = subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        base = f"http://127.0.0.1:{port}"
        try:
            import httpx

            deadline = time.monotonic() + 120
            while True:
                try:
                    if httpx.get(base + "/health", timeout=1).status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("server did not start")
                time.sleep(0.2)
            ctx = mp.get_context("spawn")
            rng = np.random.default_rng(2)
            for method in methods:
                for clients in clients_list:
                    payloads = [[{"state": s.tolist(), "method": method} for s in rng.uniform(-1.5, 1.5, (requests_per_client, 2))] for _ in range(clients)]
                    barrier, out = ctx.Barrier(clients), ctx.Queue()
                    procs = [ctx.Process(target=_client_worker, args=(base, "/libraries/bench/query", payloads[i], barrier, out)) for i in range(clients)]
                    cpu0 = cpu_seconds(proc.pid)
                    for p in procs:
                        p.start()
                    results = [out.get(timeout=600) for _ in procs]
                    cpu1 = cpu_seconds(proc.pid)
                    for p in procs:
                        p.join()
                    lat = [x for r in results for x in r[0]]
                    wall = max(r[2] for r in results) - min(r[1] for r in results)
                    # includes the 20 warm-up requests per client
                    cpu_us = 1e6 * (cpu1 - cpu0) / (len(lat) + 20 * clients)
                    rows.append({"trajectories": n_side * n_side, "method": method, "clients": clients, "requests": len(lat), "throughput_qps": len(lat) / wall, "server_cpu_us_per_req": cpu_us, **percentiles(lat)})
        finally:
            proc.terminate()
            proc.wait(timeout=20)
    return rows


# ------------------------------------------------------------------------- (c)
def bench_online_vs_library(systems, solves: int, inprocess_rows, http_rows) -> list[dict]:
    from offline.solvers import make_solver
    from offline.systems import get_system

    rows = []
    q_in = next((r for r in inprocess_rows if r["n"] == 10_000 and r["dim"] == 2 and r["method"] == "tangent" and r["algorithm"] == "kd_tree"), None)
    q_http = next((r for r in http_rows if r["clients"] == 1 and r["method"] == "tangent"), None)
    for name in systems:
        try:
            system = get_system(name)
        except ValueError as exc:
            rows.append({"system": name, "error": str(exc)})
            continue
        problem = system.problem("single")
        t0 = time.perf_counter()
        built = make_solver("exchange").build(problem)
        build_s = time.perf_counter() - t0
        rng = np.random.default_rng(3)
        lo, hi = problem.domain_low, problem.domain_high
        times, statuses, messages = [], [], []
        for _ in range(solves):
            x0 = lo + (hi - lo) * (0.25 + 0.5 * rng.random(lo.size))  # inner half of the domain
            t0 = time.perf_counter()
            sol = built.solve(x0)
            times.append(time.perf_counter() - t0)
            statuses.append(sol.status)
            messages.append(sol.message[:120])
        ok = [t for t, st in zip(times, statuses) if st != "failed"]
        # a failed solve's time says nothing about what a usable online answer costs
        solve_s = float(np.median(ok)) if ok else float("nan")
        row = {"system": name, "solver": "exchange", "build_s": build_s, "solve_median_s": solve_s, "all_solve_times_s": times, "solves": solves, "statuses": statuses, "messages": messages}
        if not ok:
            rows.append(row)
            continue
        if q_in:
            row["inprocess_query_p50_us"] = q_in["p50_us"]
            row["ratio_vs_inprocess"] = solve_s / (q_in["p50_us"] * 1e-6)
        if q_http:
            row["http_query_p50_us"] = q_http["p50_us"]
            row["ratio_vs_http"] = solve_s / (q_http["p50_us"] * 1e-6)
        rows.append(row)
    return rows


# ------------------------------------------------------------------------- output
def table(rows, cols, title) -> str:
    lines = [title, "  ".join(f"{c:>14}" for c in cols)]
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c, "")
            cells.append(f"{v:>14.1f}" if isinstance(v, float) else f"{str(v):>14}")
        lines.append("  ".join(cells))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (CI smoke run)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_server.json"))
    ap.add_argument("--skip-http", action="store_true")
    ap.add_argument("--skip-solve", action="store_true")
    ap.add_argument("--solves", type=int, default=2, help="online Exchange solves per system (each takes seconds to minutes)")
    ap.add_argument("--systems", default="toy2d,biped3", help="systems for (c), comma separated")
    args = ap.parse_args()
    queries = 1000 if args.quick else 5000
    sizes = [100, 10_000] if args.quick else [100, 10_000, 100_000]
    algorithms = ["kd_tree", "ckdtree"]
    methods = ["nearest", "idw", "tangent"]

    print(f"# bench_server on {platform.node()} ({os.cpu_count()} CPUs), load average {os.getloadavg()[0]:.2f}")
    print("# latencies are wall-clock: on a machine shared with other jobs they include scheduling delays")
    inproc = bench_inprocess(sizes, [(2, 1), (6, 2)], algorithms, methods, queries)
    print(table(inproc, ["n", "dim", "algorithm", "method", "k", "p50_us", "p99_us", "build_s"], "\n(a) in-process LibraryIndex.query latency [µs]"))
    http = [] if args.skip_http else bench_http(100, [1, 8], 300 if args.quick else 2000, ["nearest", "tangent"])
    if http:
        print(table(http, ["trajectories", "method", "clients", "requests", "p50_us", "p99_us", "throughput_qps", "server_cpu_us_per_req"], "\n(b) HTTP /query against uvicorn on 127.0.0.1 (latency at the client) [µs, queries/s]"))
    online = [] if args.skip_solve else bench_online_vs_library(args.systems.split(","), args.solves, inproc, http)
    if online:
        print("\n(c) one online Exchange solve vs one library query")
        for r in online:
            if "error" in r:
                print(f"  {r['system']}: not measured ({r['error']})")
                continue
            if not np.isfinite(r["solve_median_s"]):
                print(f"  {r['system']}: no successful solve (times {[round(t, 1) for t in r['all_solve_times_s']]} s, statuses {r['statuses']}, {r['messages']}); no ratio")
                continue
            print(
                f"  {r['system']}: solve median {r['solve_median_s'] * 1e3:.1f} ms (build {r['build_s']:.1f} s, statuses {r['statuses']}); "
                f"in-process query p50 {r.get('inprocess_query_p50_us', float('nan')):.1f} µs → ratio {r.get('ratio_vs_inprocess', float('nan')):.0f}×; "
                f"HTTP query p50 {r.get('http_query_p50_us', float('nan')):.0f} µs → ratio {r.get('ratio_vs_http', float('nan')):.0f}×"
            )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"host": platform.node(), "cpus": os.cpu_count(), "inprocess": inproc, "http": http, "online_vs_library": online}, indent=2))
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}; wrote {out}")


if __name__ == "__main__":
    main()
