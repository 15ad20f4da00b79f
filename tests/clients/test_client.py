"""LibraryClient against the live server (every method, error mapping, retries)."""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, HTTPServer

import numpy as np
import pytest

from clients.client import (
    Health, LibraryClient, LibraryConnectionError, LibraryInfo, LibraryRequestError, QueryResult, Trajectory,
)
from clients.sim.serverproc import free_port
NOMINAL_LIB = "toy2d-nominal-test"  # built by the nominal_library_db fixture (conftest.py)


@pytest.fixture()
def client(nominal_server):
    with LibraryClient(nominal_server.url) as c:
        yield c


def test_health_and_listing(client):
    h = client.health()
    assert isinstance(h, Health) and h.status == "ok" and h.libraries == 1
    libs = client.libraries()
    assert [lib.name for lib in libs] == [NOMINAL_LIB]
    lib = libs[0]
    assert (lib.system, lib.solver, lib.state_dim, lib.control_dim, lib.horizon) == ("toy2d", "nominal", 2, 1, 3.0)
    assert 1 <= lib.n_trajectories <= 9


def test_library_detail(client):
    info = client.library(NOMINAL_LIB)
    assert isinstance(info, LibraryInfo)
    assert info.state_names == ["x1", "x2"] and info.control_names == ["u"]
    assert info.domain.low == [-1.5, -1.5] and info.domain.high == [1.5, 1.5]
    assert info.config["problem"]["nodes"] == 8


def test_query_nearest_returns_the_stored_trajectory(client):
    q = client.query(NOMINAL_LIB, [0.05, -0.02], k=1, method="nearest")
    assert isinstance(q, QueryResult)
    assert len(q.neighbors) == 1 and q.neighbors[0].weight == pytest.approx(1.0)
    traj = client.trajectory(NOMINAL_LIB, q.neighbors[0].id)
    assert isinstance(traj, Trajectory)
    np.testing.assert_allclose(traj.x0, [0.0, 0.0], atol=1e-12)  # grid centre is the nearest point
    t, u, x = q.plan.arrays()
    assert u.shape == (len(t), 1) and x.shape == (len(t), 2) and t[0] == 0.0
    np.testing.assert_allclose(u, np.asarray(traj.u), atol=1e-12)
    np.testing.assert_allclose(q.u_array, u[0], atol=1e-12)


def test_query_blend_weights(client):
    q = client.query(NOMINAL_LIB, [0.4, 0.3], k=3, method="idw")
    assert len(q.neighbors) == 3
    assert sum(n.weight for n in q.neighbors) == pytest.approx(1.0)
    assert [n.distance for n in q.neighbors] == sorted(n.distance for n in q.neighbors)
    assert q.in_domain


def test_batch_equals_single_queries(client):
    states = [[0.1, 0.2], [-0.7, 0.4], [1.0, -1.0]]
    batch = client.query_batch(NOMINAL_LIB, states)
    assert len(batch) == 3
    for s, b in zip(states, batch):
        single = client.query(NOMINAL_LIB, s)
        np.testing.assert_allclose(b.u, single.u, atol=1e-12)


def test_trajectory_samples(client):
    q = client.query(NOMINAL_LIB, [0.0, 0.0], k=1, method="nearest")
    full = client.trajectory(NOMINAL_LIB, q.neighbors[0].id)
    assert len(full.t) == 8  # stored LGL nodes
    s = client.trajectory(NOMINAL_LIB, q.neighbors[0].id, samples=11)
    np.testing.assert_allclose(s.t, np.linspace(0.0, 3.0, 11), atol=1e-12)
    assert len(s.u) == 11 and len(s.x) == 11


def test_errors_carry_the_servers_detail(client):
    with pytest.raises(LibraryRequestError) as e:
        client.library("no-such-lib")
    assert e.value.status_code == 404 and "no-such-lib" in str(e.value.detail)
    with pytest.raises(LibraryRequestError) as e:
        client.query("no-such-lib", [0.0, 0.0])
    assert e.value.status_code == 404
    with pytest.raises(LibraryRequestError) as e:
        client.trajectory(NOMINAL_LIB, 987654)
    assert e.value.status_code == 404
    with pytest.raises(LibraryRequestError) as e:
        client.query(NOMINAL_LIB, [0.0, 0.0, 0.0])
    assert e.value.status_code == 422 and "state" in str(e.value.detail)
    with pytest.raises(LibraryRequestError) as e:
        client.query(NOMINAL_LIB, [0.0, 0.0], k=0)
    assert e.value.status_code == 422 and "k" in str(e.value.detail)
    with pytest.raises(LibraryRequestError) as e:
        client.query(NOMINAL_LIB, [0.0, 0.0], k=1000)
    assert e.value.status_code == 422 and "k" in str(e.value.detail)
    with pytest.raises(LibraryRequestError) as e:
        client.query_batch(NOMINAL_LIB, [[0.0, 0.0], [1.0]])
    assert e.value.status_code == 422


def test_non_finite_states_are_refused_before_sending(client):
    before = client.attempts
    with pytest.raises(ValueError, match="state"):
        client.query(NOMINAL_LIB, [np.nan, 0.0])
    with pytest.raises(ValueError, match=r"states\[1\]"):
        client.query_batch(NOMINAL_LIB, [[0.0, 0.0], [np.inf, 0.0]])
    assert client.attempts == before


def test_connection_errors_are_retried_then_raised():
    port = free_port()  # nothing listens here
    c = LibraryClient(f"http://127.0.0.1:{port}", timeout=1.0, retries=2, backoff=0.05)
    t0 = time.monotonic()
    with pytest.raises(LibraryConnectionError, match="after 3 attempts"):
        c.health()
    assert c.attempts == 3
    assert time.monotonic() - t0 >= 0.05 + 0.1  # slept the two backoffs


class _Fixed(BaseHTTPRequestHandler):
    """Answers every GET with 200, ``body`` and ``content_type``."""

    body, content_type = b"", "application/json"

    def do_GET(self):  # noqa: N802 - http.server API
        self.send_response(200)
        self.send_header("Content-Type", self.content_type)
        self.send_header("Content-Length", str(len(self.body)))
        self.end_headers()
        self.wfile.write(self.body)

    def log_message(self, *args):
        pass


class _Health(_Fixed):
    body = json.dumps({"status": "ok", "libraries": 0}).encode()


def test_retry_succeeds_when_the_server_comes_up_late():
    """A server that starts listening after the first attempts is reached by a retry."""
    port = free_port()
    httpd = {}

    def late_start():
        time.sleep(0.3)
        httpd["s"] = HTTPServer(("127.0.0.1", port), _Health)
        httpd["s"].serve_forever()

    th = threading.Thread(target=late_start, daemon=True)
    th.start()
    try:
        c = LibraryClient(f"http://127.0.0.1:{port}", timeout=1.0, retries=8, backoff=0.05)
        assert c.health().status == "ok"
        assert c.attempts > 1
    finally:
        while "s" not in httpd:
            time.sleep(0.05)
        httpd["s"].shutdown()


def test_client_argument_checks():
    with pytest.raises(ValueError, match="retries"):
        LibraryClient("http://127.0.0.1:1", retries=-1)
    with pytest.raises(ValueError, match="timeout"):
        LibraryClient("http://127.0.0.1:1", timeout=0)


class _NotJson(_Fixed):
    body, content_type = b"<html>a proxy's page</html>", "text/html"


def test_an_answer_that_is_not_json_is_a_request_error():
    """A 200 whose body is not JSON (e.g. a proxy's page) is refused with the URL, not a decoder traceback."""
    httpd = HTTPServer(("127.0.0.1", free_port()), _NotJson)
    th = threading.Thread(target=httpd.serve_forever, daemon=True)
    th.start()
    try:
        with LibraryClient(f"http://127.0.0.1:{httpd.server_port}", retries=0) as c:
            with pytest.raises(LibraryRequestError, match="not JSON") as info:
                c.libraries()
        assert info.value.status_code == 200 and "/libraries" in str(info.value)
    finally:
        httpd.shutdown()
