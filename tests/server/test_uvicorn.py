"""End to end: `serve` (the CLI function) runs real uvicorn on a free loopback port; httpx talks to it."""


import httpx
import numpy as np
import pytest
from server_helpers import serving, tensor_grid, write_library

from library_db import init_db, make_engine


@pytest.fixture
def server(tmp_path):
    db = tmp_path / "lib.sqlite"
    engine = init_db(make_engine(db))
    ids, plan, _ = write_library(engine, "syn", tensor_grid(2, 4))
    engine.dispose()
    with serving(db, args=("--log-level", "warning")) as base:
        yield base, ids, plan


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
