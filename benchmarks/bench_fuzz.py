"""Fuzz the HTTP API of a real server from its own OpenAPI schema (schemathesis).

Starts ``rtlib serve`` (real uvicorn, 127.0.0.1 only, an API token set) on a small real
toy2d library (precompute, 3×3 grid) plus a synthetic library with a failed point and
one whose every point failed, then sends schemathesis cases (positive and negative,
part of them library-aware: see tests/server/fuzz_api.py) in rounds until ``--requests``
requests are sent or ``--max-seconds`` pass. Pass: 0 responses with status 5xx (counted
by the fuzzer and, independently, by the server's own /metrics), every response
conforming to the schema, and ``GET /health`` ok afterwards.

    .venv/bin/python benchmarks/bench_fuzz.py                      # 10⁴ requests
    .venv/bin/python benchmarks/bench_fuzz.py --requests 500       # a quick look

Prints the status table and writes JSON (``--out``, default benchmarks/results/bench_fuzz.json).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "server"))

TOKEN = "bench-fuzz-token-0123456789abcdef"
HEADERS = {"Authorization": f"Bearer {TOKEN}"}


def build_libraries(path: Path):
    from fuzz_api import Library
    from library_db import make_engine, trajectory_ids
    from offline.precompute import PrecomputeSettings, run_precompute
    from offline.solvers import make_solver
    from offline.systems import get_system
    from server_helpers import tensor_grid, write_library

    t0 = time.perf_counter()
    spec = get_system("toy2d").spec("single", nodes=10)
    report = run_precompute(spec, make_solver("nominal", certify=False), PrecomputeSettings(name="toy", db=str(path), grid="tensor:3", workers=1), progress=False)
    engine = make_engine(path)
    write_library(engine, "syn", tensor_grid(2, 3), failed=(2,))
    write_library(engine, "allfail", tensor_grid(2, 2), failed=(0, 1, 2, 3))
    libs = [Library(name, 2, trajectory_ids(engine, name)) for name in ("toy", "syn", "allfail")]
    engine.dispose()
    print(f"libraries built in {time.perf_counter() - t0:.1f} s (toy2d: {report.done} solved, {report.failed} failed)")
    return libs


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(db: Path, port: int, log):
    import httpx

    cmd = [sys.executable, "-c", "import typer; from clients.cli.serve import serve; typer.run(serve)", "--db", str(db), "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RTLIB_API_TOKEN": TOKEN}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        try:
            if httpx.get(base + "/health", timeout=0.5).status_code == 200:
                return proc, base
        except httpx.TransportError:
            pass
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError("server did not start")


def server_5xx(base: str) -> tuple[int, int]:
    """(5xx, all) requests as counted by the server's own Prometheus counter."""
    import httpx

    from prometheus_client.parser import text_string_to_metric_families

    text = httpx.get(base + "/metrics", headers=HEADERS, timeout=5).text
    total = bad = 0
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == "rtlib_http_requests_total":
                total += int(sample.value)
                bad += int(sample.value) if sample.labels["status"].startswith("5") else 0
    return bad, total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=10_000, help="Stop after this many fuzzed requests.")
    ap.add_argument("--max-seconds", type=float, default=900.0, help="Stop starting new rounds after this many seconds.")
    ap.add_argument("--examples", type=int, default=100, help="Cases per operation and mode in one round.")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_fuzz.json"))
    args = ap.parse_args()

    import requests
    import schemathesis
    from fuzz_api import FuzzReport, fuzz, table

    with tempfile.TemporaryDirectory(prefix="rtlib-fuzz-") as tmp:
        db = Path(tmp) / "lib.sqlite"
        libs = build_libraries(db)
        with open(Path(tmp) / "server.log", "wb") as log:
            proc, base = start_server(db, free_port(), log)
            try:
                schema = schemathesis.openapi.from_url(base + "/openapi.json", headers=HEADERS)
                total = FuzzReport()
                session = requests.Session()
                start = time.monotonic()
                rounds = 0
                while total.requests < args.requests and time.monotonic() - start < args.max_seconds:
                    left = args.max_seconds - (time.monotonic() - start)
                    r = fuzz(schema, libs, examples=args.examples, call_kwargs={"base_url": base, "session": session, "headers": HEADERS}, deadline_s=left, derandomize=False)
                    rounds += 1
                    total.requests += r.requests
                    total.statuses.update(r.statuses)
                    total.failures += r.failures
                    print(f"round {rounds}: {r.requests} requests in {r.seconds:.1f} s (total {total.requests})", flush=True)
                total.seconds = time.monotonic() - start
                health = requests.get(base + "/health", timeout=5)
                bad, counted = server_5xx(base)
                alive = proc.poll() is None
            finally:
                proc.terminate()
                proc.wait(timeout=10)
        server_log = (Path(tmp) / "server.log").read_text(errors="replace")

    print(table(total))
    print(f"server's own count: {counted} requests, {bad} with status 5xx; /health after: {health.status_code} {health.text}; process alive: {alive}")
    for line in total.failures[:20]:
        print("FAILURE", line)
    if "Traceback" in server_log:
        print("server log has a traceback:\n" + server_log[-3000:])
    result = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "command": " ".join(["benchmarks/bench_fuzz.py", *sys.argv[1:]]),
        "requests": total.requests,
        "seconds": round(total.seconds, 1),
        "rounds": rounds,
        "client_5xx": total.server_errors,
        "server_5xx": bad,
        "server_counted_requests": counted,
        "failed_checks": len(total.failures),
        "health_after": health.json() if health.status_code == 200 else health.status_code,
        "statuses": [{"operation": k[0], "mode": k[1], "status": str(k[2]), "count": v} for k, v in sorted(total.statuses.items(), key=str)],
        "failures": total.failures[:50],
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")
    ok = total.server_errors == 0 and bad == 0 and not total.failures and health.status_code == 200 and alive and total.requests >= args.requests
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
