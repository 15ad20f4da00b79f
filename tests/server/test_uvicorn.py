"""End to end: `serve` (the CLI function) runs real uvicorn on a free loopback port; httpx talks to it."""

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from library_db import init_db, make_engine
from server_helpers import tensor_grid, write_library

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def server(tmp_path):
    db = tmp_path / "lib.sqlite"
    engine = init_db(make_engine(db))
    ids, plan, _ = write_library(engine, "syn", tensor_grid(2, 4))
    engine.dispose()
    port = free_port()
    cmd = [sys.executable, "-c", "import typer; from clients.cli.serve import serve; typer.run(serve)", "--db", str(db), "--port", str(port), "--log-level", "warning"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 90
    while True:
        try:
            if httpx.get(base + "/health", timeout=0.5).status_code == 200:
                break
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail("server did not start:\n" + proc.stdout.read().decode())
        time.sleep(0.1)
    yield base, ids, plan
    proc.terminate()
    proc.wait(timeout=10)


def test_real_uvicorn_on_loopback(server):
    base, ids, plan = server
    with httpx.Client(base_url=base, timeout=5) as c:
        assert c.get("/health").json() == {"status": "ok", "libraries": 1}
        assert c.get("/libraries").json()[0]["n_trajectories"] == 16
        q = [0.3, -0.4]
        body = c.post("/libraries/syn/query", json={"state": q, "method": "tangent"}).json()
        assert np.allclose(body["plan"]["u"], plan(np.array(q))[0], atol=1e-10)
        batch = c.post("/libraries/syn/query/batch", json={"states": [q, [0.0, 0.0]]}).json()["results"]
        assert len(batch) == 2 and batch[0]["u"] == pytest.approx(body["u"])
        assert c.get(f"/libraries/syn/trajectories/{ids[3]}", params={"samples": 4}).json()["id"] == ids[3]
        r = c.post("/libraries/syn/query", json={"state": [0.0]})
        assert r.status_code == 422 and r.json()["detail"].startswith("state:")
        r = c.post("/libraries/syn/query", content=b'{"state": [' + b"0.0, " * 1_000_000 + b"0.0]}", headers={"content-type": "application/json"})
        assert r.status_code == 413
        assert c.get("/libraries/nope").status_code == 404
        metrics = c.get("/metrics").text
        assert 'route="/libraries/{name}/query",status="413"' in metrics
        assert 'route="/libraries/{name}/query/batch",status="200"' in metrics
