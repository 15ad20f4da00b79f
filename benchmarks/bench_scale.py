"""Server at scale: 10⁴ and 10⁵ trajectories, start-up, reload, memory, query latency, HTTP.

The libraries served here are SYNTHETIC: toy2d-shaped rows (the real toy2d library's
node times, names, domain and config, 30 LGL nodes, sensitivities) written with
``library_db``'s own writer, keyed on a tensor grid, with made-up smooth plans. They
measure serving cost only and are never a library to control with. How long a real
build would take is extrapolated from a small real ``nominal`` toy2d precompute with
2 workers measured in the same run (``--real-grid``).

Measured per size:

* build (write) time of the synthetic library, database size;
* server start-up: process start to the first ``/health`` 200 (imports, schema check,
  load, index build), and in process the load / index split;
* reload: one new trajectory committed, then ``Registry.refresh`` (the full rebuild);
* resident memory (VmRSS, and PSS summed over worker processes);
* in-process ``LibraryIndex.query`` p50/p99 per method;
* HTTP ``POST /libraries/{name}/query`` p50/p99, throughput and server/client CPU per
  request with 1 and 8 client processes, for several server variants side by side:
  ``base`` (the code at ``--base-ref``, before this work), ``orjson`` (the code at
  ``--orjson-ref``: orjson answers, no response re-validation, FastAPI routing),
  ``h11`` (this code on pure-Python HTTP and the asyncio loop), ``lean`` (this code:
  the ASGI fast path, httptools + uvloop) and ``lean-w2`` (the same, 2 uvicorn workers).

The load generator is bounded in count and in time and talks to 127.0.0.1 only: each
client is a process with one keep-alive raw socket and pre-encoded requests, so its own
cost per request is small; on 2 cores it still competes with the server, and its CPU
is reported.

    .venv/bin/python benchmarks/bench_scale.py                      # 10⁴ and 10⁵ (≈ 20 min)
    .venv/bin/python benchmarks/bench_scale.py --sizes 10000 --quick

Prints tables and writes JSON (``--out``, default benchmarks/results/bench_scale.json).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import resource
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LIB = "toy2d_synthetic"
HOST = "127.0.0.1"  # the load generator never targets anything else


# ------------------------------------------------------------------ libraries
def real_build(db: Path, grid: str, workers: int) -> dict:
    """A real toy2d nominal precompute (with sensitivities); its rate sizes a real 10⁵ build."""
    from offline.precompute import PrecomputeSettings, run_precompute
    from offline.solvers import make_solver
    from offline.systems import get_system

    spec = get_system("toy2d").default_spec("single")
    t0 = time.perf_counter()
    rep = run_precompute(spec, make_solver("nominal"), PrecomputeSettings(name="toy2d_real", db=str(db), grid=grid, workers=workers, sensitivity=True), progress=False)
    wall = time.perf_counter() - t0
    from library_db import make_engine
    from library_db.read import load_library

    eng = make_engine(db)
    n = load_library(eng, "toy2d_real").n_trajectories
    eng.dispose()
    return {"grid": grid, "workers": workers, "wall_s": wall, "solved": n, "rate_per_s": n / wall, "summary": rep.summary(),
            "real_1e4_h": 1e4 / (n / wall) / 3600, "real_1e5_h": 1e5 / (n / wall) / 3600}


def synthetic_rows(x0: np.ndarray, t: np.ndarray, start: int) -> list[dict]:
    """Valid-format rows for the keys ``x0`` (q, 2): x(t) = x₀ e^(−t), u = −0.3 x clipped, ∂u/∂x₀ to match."""
    decay = np.exp(-(t - t[0]))[:, None]
    rows = []
    for j, p in enumerate(x0):
        x = p[None, :] * decay
        raw = -0.3 * (x[:, :1] + x[:, 1:])
        u = np.clip(raw, -0.5, 0.5)
        sens = np.where(np.abs(raw) < 0.5, -0.3, 0.0)[:, :, None] * decay[:, :, None] * np.ones((1, 1, 2))
        rows.append(dict(grid_index=start + j, x0=p, status="optimal", t=t, x=[x], u=u, w=np.zeros_like(u), theta=np.zeros_like(u),
                         sensitivity=sens, cost=float(p @ p), message="synthetic (bench_scale): not a solve"))
    return rows


def write_synthetic(db: Path, n: int, like: Path | None) -> dict:
    """Write a toy2d-shaped synthetic library of ``n`` rows (keys on a near-square tensor grid)."""
    from tqdm import tqdm

    from library_db import init_db, make_engine
    from library_db.engine import writer_session
    from library_db.write import add_trajectories, ensure_library
    from offline.collocation import LGL

    meta = dict(system="synthetic", solver="none", horizon=3.0, state_names=["x1", "x2"], control_names=["u"], disturbance_names=["w"],
                theta_names=["theta"], domain_low=[-1.5, -1.5], domain_high=[1.5, 1.5],
                config={"problem": {"nodes": 30, "intervals": 1, "u_lb": [-0.5], "u_ub": [0.5]}, "synthetic": True})
    t = LGL(nodes=30).times(3.0)
    if like is not None and like.exists():  # the real library's metadata, so the index is shaped exactly like toy2d's
        from library_db.read import load_library

        eng = make_engine(like)
        real = load_library(eng, "toy2d_real")
        eng.dispose()
        meta.update(horizon=real.horizon, state_names=list(real.state_names), control_names=list(real.control_names),
                    disturbance_names=list(real.disturbance_names), theta_names=list(real.theta_names),
                    domain_low=real.domain_low.tolist(), domain_high=real.domain_high.tolist(), config={**real.config, "synthetic": True})
        t = real.t
    a = int(round(np.sqrt(n)))
    while n % a:
        a -= 1
    lo, hi = np.asarray(meta["domain_low"]), np.asarray(meta["domain_high"])
    g1, g2 = np.linspace(lo[0], hi[0], a), np.linspace(lo[1], hi[1], n // a)
    x0 = np.stack(np.meshgrid(g1, g2, indexing="ij"), -1).reshape(-1, 2)
    t0 = time.perf_counter()
    engine = init_db(make_engine(db))
    with writer_session(engine) as s, s.begin():
        ensure_library(s, LIB, **meta)
    batch = 5000
    for start in tqdm(range(0, n, batch), desc=f"write {n} synthetic rows", unit="batch", leave=False):
        add_trajectories(engine, LIB, synthetic_rows(x0[start : start + batch], t, start))
    engine.dispose()
    return {"n": n, "grid": [a, n // a], "write_s": time.perf_counter() - t0, "db_mb": db.stat().st_size / 2**20}


# ------------------------------------------------------------------ in process
def pct(samples_s) -> dict:
    a = np.asarray(samples_s) * 1e6
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)), "mean_us": float(a.mean())}


def inprocess(db: Path, queries: int) -> dict:
    """Load/index split, reload after one new row, and query latency, all in this process."""
    from library_db import make_engine
    from library_db.read import load_library
    from library_db.write import add_trajectories
    from server.index import LibraryIndex
    from server.registry import Registry
    from server.settings import Settings

    opts = Settings(db=str(db)).index_options()
    eng = make_engine(db)
    t0 = time.perf_counter()
    data = load_library(eng, LIB)
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    index = LibraryIndex.from_library(data, opts)
    index_s = time.perf_counter() - t0
    nbytes = sum(a.nbytes for a in (index.x0, index.u, index.x, index.sensitivity, index._s_x0))
    del data
    rng = np.random.default_rng(1)
    lo, hi = np.asarray(index.info.domain_low), np.asarray(index.info.domain_high)
    states = lo + (hi - lo) * rng.random((queries, lo.size))
    lat = {}
    for method in ("nearest", "idw", "tangent"):
        for s in states[:200]:
            index.query(s, method=method)
        samples = []
        for s in states:
            t1 = time.perf_counter()
            index.query(s, method=method)
            samples.append(time.perf_counter() - t1)
        lat[method] = pct(samples)
    reg = Registry(eng, options=opts)
    reg.refresh()
    extra = index.n_trajectories + 10**7
    from offline.collocation import LGL  # noqa: F401  (keeps the import cost out of the timing below)

    add_trajectories(eng, LIB, synthetic_rows(np.array([[0.01, 0.02]]), np.asarray(index.t), extra))
    t0 = time.perf_counter()
    changed = reg.refresh()
    reload_s = time.perf_counter() - t0
    eng.dispose()
    return {"load_s": load_s, "index_s": index_s, "index_array_mb": nbytes / 2**20, "reload_s": reload_s, "reload_changed": changed,
            "n_after_reload": reg.get(LIB).n_trajectories, "query": lat}


# ------------------------------------------------------------------ server processes
def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def proc_tree(pid: int) -> list[int]:
    """``pid`` and its descendants (uvicorn workers are children of the supervisor)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for tid in os.listdir(f"/proc/{p}/task"):
                todo += [int(c) for c in Path(f"/proc/{p}/task/{tid}/children").read_text().split()]
        except OSError:
            pass
    return out


def cpu_seconds(pids) -> float:
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            pass
    return total


def memory_mb(pids) -> dict:
    rss = pss = 0
    for pid in pids:
        try:
            for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
                key, *rest = line.split()
                if key == "Rss:":
                    rss += int(rest[0])
                elif key == "Pss:":
                    pss += int(rest[0])
        except OSError:
            pass
    return {"rss_mb": rss / 1024, "pss_mb": pss / 1024, "processes": len(pids)}


def schema_for_old_code(db: Path, copy: Path, revision: str = "0002") -> Path:
    """A copy of ``db`` migrated down to the schema the old code reads (the lean-path
    refs predate the state-scale column)."""
    from library_db.engine import make_engine
    from library_db.migrate import downgrade

    shutil.copyfile(db, copy)
    engine = make_engine(f"sqlite:///{copy}")
    try:
        downgrade(engine, revision)
    finally:
        engine.dispose()
    return copy


def start_server(variant: dict, db: Path, port: int) -> tuple[subprocess.Popen, float, float]:
    """Start ``rtlib serve`` (the code at ``variant['root']``); returns (process, seconds to the first
    /health 200, seconds until its processes went idle)."""
    env = {**os.environ, "PYTHONPATH": str(variant["root"]), "RTLIB_RELOAD_INTERVAL_S": "0"}
    cmd = [sys.executable, "-c", "import typer; from clients.cli.serve import serve; typer.run(serve)", "--db", str(db), "--port", str(port), "--log-level", "warning", *variant.get("args", [])]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=variant["root"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    while True:
        try:
            with socket.create_connection((HOST, port), timeout=1) as s:
                s.sendall(b"GET /health HTTP/1.1\r\nHost: bench\r\n\r\n")
                if s.recv(64).startswith(b"HTTP/1.1 200"):
                    break
        except OSError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"server {variant['name']} did not start: {proc.stderr.read().decode()[-2000:]}")
        time.sleep(0.05)
    started = time.perf_counter() - t0
    # with several workers /health is answered by the first one up: wait until the whole
    # process tree goes idle (every worker has loaded and indexed the library)
    last, quiet_since = cpu_seconds(proc_tree(proc.pid)), time.perf_counter()
    while time.perf_counter() - quiet_since < 1.0 and time.monotonic() < deadline:
        time.sleep(0.1)
        now = cpu_seconds(proc_tree(proc.pid))
        if now > last + 0.02:
            last, quiet_since = now, time.perf_counter()
    idle = quiet_since - t0
    return proc, started, idle


# ------------------------------------------------------------------ load generator
def _request(path: str, body: bytes) -> bytes:
    return (f"POST {path} HTTP/1.1\r\nHost: {HOST}\r\nContent-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n").encode() + body


def _read_response(sock: socket.socket, buf: bytearray) -> tuple[int, bytes]:
    """One HTTP/1.1 response with Content-Length from a keep-alive socket."""
    while True:
        end = buf.find(b"\r\n\r\n")
        if end >= 0:
            break
        chunk = sock.recv(65536)
        if not chunk:
            raise ConnectionError("server closed the connection")
        buf += chunk
    head = bytes(buf[:end]).decode("latin-1")
    status = int(head.split(" ", 2)[1])
    length = 0
    for line in head.split("\r\n")[1:]:
        k, _, v = line.partition(":")
        if k.lower() == "content-length":
            length = int(v)
    total = end + 4 + length
    while len(buf) < total:
        chunk = sock.recv(65536)
        if not chunk:
            raise ConnectionError("server closed the connection")
        buf += chunk
    body = bytes(buf[end + 4 : total])
    del buf[:total]
    return status, body


def _client(port: int, path: str, bodies: list[bytes], max_s: float, barrier, out) -> None:
    reqs = [_request(path, b) for b in bodies]
    barrier.wait()  # every client process is up: connect now (uvicorn drops connections idle for 5 s)
    sock = socket.create_connection((HOST, port))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    buf = bytearray()
    for r in reqs[:50]:  # warm-up, not timed
        sock.sendall(r)
        status, body = _read_response(sock, buf)
        if status != 200:
            raise RuntimeError(f"HTTP {status}: {body[:200]!r}")
    barrier.wait()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    lat, t_start = [], time.perf_counter()
    stop = t_start + max_s
    for r in reqs[50:]:
        t0 = time.perf_counter()
        sock.sendall(r)
        status, body = _read_response(sock, buf)
        t1 = time.perf_counter()
        if status != 200:
            raise RuntimeError(f"HTTP {status}: {body[:200]!r}")
        lat.append(t1 - t0)
        if t1 > stop:
            break
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    sock.close()
    out.put((lat, t_start, time.perf_counter(), (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)))


def load(port: int, server_pids, clients: int, requests: int, max_s: float, lo, hi, method: str, seed: int) -> dict:
    ctx = mp.get_context("spawn")
    rng = np.random.default_rng(seed)
    bodies = [[json.dumps({"state": s.tolist(), "method": method}).encode() for s in lo + (hi - lo) * rng.random((requests + 50, lo.size))] for _ in range(clients)]
    barrier, out = ctx.Barrier(clients + 1), ctx.Queue()
    procs = [ctx.Process(target=_client, args=(port, f"/libraries/{LIB}/query", bodies[i], max_s, barrier, out)) for i in range(clients)]
    for p in procs:
        p.start()
    barrier.wait(timeout=120)
    barrier.wait(timeout=120)
    cpu0 = cpu_seconds(server_pids)
    results = [out.get(timeout=max_s + 120) for _ in procs]
    cpu1 = cpu_seconds(server_pids)
    for p in procs:
        p.join(timeout=30)
    lat = [x for r in results for x in r[0]]
    wall = max(r[2] for r in results) - min(r[1] for r in results)
    client_cpu = sum(r[3] for r in results)
    return {"clients": clients, "method": method, "requests": len(lat), "wall_s": wall, "throughput_qps": len(lat) / wall,
            "server_cpu_us_per_req": 1e6 * (cpu1 - cpu0) / len(lat), "client_cpu_us_per_req": 1e6 * client_cpu / len(lat),
            "server_cpu_share": (cpu1 - cpu0) / wall, "client_cpu_share": client_cpu / wall, **pct(lat)}


def bench_variant(variant: dict, db: Path, n: int, requests: int, max_s: float, methods) -> dict:
    port = free_port()
    proc, started, idle = start_server(variant, db, port)
    try:
        pids = proc_tree(proc.pid)
        mem = memory_mb(pids)
        lo, hi = np.array([-1.5, -1.5]), np.array([1.5, 1.5])
        runs = []
        for method in methods:
            for clients in (1, 8):
                runs.append(load(port, pids, clients, requests if clients == 1 else requests // 2, max_s, lo, hi, method, seed=clients))
        mem_after = memory_mb(proc_tree(proc.pid))
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return {"variant": variant["name"], "n": n, "startup_s": started, "startup_idle_s": idle, "memory": mem, "memory_after": mem_after, "runs": runs}


# ------------------------------------------------------------------ output
def table(rows, cols, title) -> str:
    lines = [title, "  ".join(f"{c:>13}" for c in cols)]
    for r in rows:
        lines.append("  ".join(f"{r.get(c, ''):>13.1f}" if isinstance(r.get(c), float) else f"{str(r.get(c, '')):>13}" for c in cols))
    return "\n".join(lines)


def base_tree(ref: str, dest: Path) -> Path:
    """The repository at ``ref`` (``git archive``), to serve the old code side by side."""
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10000,100000", help="library sizes, comma separated")
    ap.add_argument("--quick", action="store_true", help="fewer requests and queries")
    ap.add_argument("--real-grid", default="tensor:10", help="grid of the real toy2d build that measures the solve rate ('' skips it)")
    ap.add_argument("--base-ref", default="5df9b29", help="git ref of the code before the lean hot path ('' skips the base variant)")
    ap.add_argument("--orjson-ref", default="5aad1e9", help="git ref of the code with orjson answers but without the ASGI fast path ('' skips it)")
    ap.add_argument("--variants", default="base,orjson,h11,lean,lean-w2", help="server variants, comma separated")
    ap.add_argument("--methods", default="tangent", help="query methods over HTTP")
    ap.add_argument("--max-seconds", type=float, default=20.0, help="time bound of each client's timed loop")
    ap.add_argument("--workdir", default=None, help="keep the databases here (default: a temporary directory)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_scale.json"))
    args = ap.parse_args()
    requests = 1000 if args.quick else 3000
    queries = 2000 if args.quick else 10000
    sizes = [int(s) for s in args.sizes.split(",") if s]
    print(f"# bench_scale on {platform.node()} ({os.cpu_count()} CPUs), load average {os.getloadavg()[0]:.2f}", flush=True)
    print("# SYNTHETIC libraries (toy2d-shaped rows, not solves): they measure serving cost only", flush=True)
    tmp = tempfile.TemporaryDirectory() if args.workdir is None else None
    work = Path(args.workdir or tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    result: dict = {"host": platform.node(), "cpus": os.cpu_count(), "load_start": os.getloadavg(), "sizes": sizes}

    real_db = work / "real.sqlite"
    if args.real_grid:
        if real_db.exists():
            real_db.unlink()
        result["real_build"] = real_build(real_db, args.real_grid, workers=2)
        rb = result["real_build"]
        print(f"\nreal toy2d nominal build ({rb['grid']}, 2 workers): {rb['solved']} solved in {rb['wall_s']:.1f} s = {rb['rate_per_s']:.2f}/s "
              f"→ a real 10⁴ library ≈ {rb['real_1e4_h']:.1f} h, 10⁵ ≈ {rb['real_1e5_h']:.1f} h", flush=True)

    variants = {
        "h11": {"name": "h11", "root": ROOT, "args": ["--http", "h11", "--loop", "asyncio"]},
        "lean": {"name": "lean", "root": ROOT, "args": []},
        "lean-w2": {"name": "lean-w2", "root": ROOT, "args": ["--workers", "2"], "workers": 2},
    }
    for name, ref in (("base", args.base_ref), ("orjson", args.orjson_ref)):
        if ref:
            variants[name] = {"name": name, "root": base_tree(ref, work / name), "args": []}
    chosen = [v for v in args.variants.split(",") if v in variants]

    result["libraries"], result["inprocess"], result["http"] = [], [], []
    for n in sizes:
        db = work / f"syn{n}.sqlite"
        if db.exists():
            db.unlink()
        lib = write_synthetic(db, n, real_db if real_db.exists() else None)
        result["libraries"].append(lib)
        print(f"\n== {n} synthetic trajectories: written in {lib['write_s']:.1f} s, {lib['db_mb']:.0f} MB", flush=True)
        ip = inprocess(db, queries)
        result["inprocess"].append({"n": n, **ip})
        print(f"in process: load {ip['load_s']:.2f} s, index {ip['index_s']:.2f} s ({ip['index_array_mb']:.0f} MB of arrays), "
              f"reload after one new row {ip['reload_s']:.2f} s", flush=True)
        print(table([{"method": m, **v} for m, v in ip["query"].items()], ["method", "p50_us", "p99_us", "mean_us"], "LibraryIndex.query [µs]"), flush=True)
        # the in-process reload wrote one row more; serve the library as the variants see it
        rows = []
        for name in chosen:
            served = db if variants[name]["root"] == ROOT else schema_for_old_code(db, work / f"syn{n}-{name}.sqlite")
            r = bench_variant(variants[name], served, n, requests, args.max_seconds, args.methods.split(","))
            if served != db:
                served.unlink()
            result["http"].append(r)
            for run in r["runs"]:
                rows.append({"variant": name, "startup_s": r["startup_s"], "rss_mb": r["memory"]["rss_mb"], "pss_mb": r["memory"]["pss_mb"], **run,
                             "srv_cpu_us": run["server_cpu_us_per_req"], "cli_cpu_us": run["client_cpu_us_per_req"], "qps": run["throughput_qps"]})
            print(f"  {name}: /health after {r['startup_s']:.1f} s, idle after {r['startup_idle_s']:.1f} s, RSS {r['memory']['rss_mb']:.0f} MB (PSS {r['memory']['pss_mb']:.0f} MB, {r['memory']['processes']} processes)", flush=True)
        print(table(rows, ["variant", "clients", "requests", "p50_us", "p99_us", "qps", "srv_cpu_us", "cli_cpu_us"],
                    f"HTTP POST /query, {n} trajectories, 127.0.0.1 [µs, queries/s, CPU µs per request]"), flush=True)
        db.unlink()
    result["load_end"] = os.getloadavg()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2, default=str))
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}; wrote {out}")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
