"""The HTTP API fuzzed from its own OpenAPI schema (schemathesis), and one regression test
per server error the fuzzing found.

The fuzzed library set is a real toy2d library (precompute, 3×3 grid), a synthetic one
with a failed point and one whose every point failed (stored, never indexed).
"""

import numpy as np
import pytest
from fastapi.testclient import TestClient

from library_db import init_db, make_engine
from server.app import create_app
from server.settings import Settings
from server_helpers import tensor_grid, write_library

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    from offline.precompute import PrecomputeSettings, run_precompute
    from offline.solvers import make_solver
    from offline.systems import get_system

    path = tmp_path_factory.mktemp("fuzz") / "lib.sqlite"
    spec = get_system("toy2d").spec("single", nodes=10)
    report = run_precompute(spec, make_solver("nominal", certify=False), PrecomputeSettings(name="toy", db=str(path), grid="tensor:3", workers=1), progress=False)
    assert report.failed == 0
    engine = make_engine(path)
    write_library(engine, "syn", tensor_grid(2, 3), failed=(2,))
    write_library(engine, "allfail", tensor_grid(2, 2), failed=(0, 1, 2, 3))
    engine.dispose()
    return path


def libraries(path):
    from fuzz_api import Library
    from library_db import trajectory_ids

    engine = make_engine(path)
    libs = [Library(name, 2, trajectory_ids(engine, name)) for name in ("toy", "syn", "allfail")]
    engine.dispose()
    return libs


def test_fuzz_finds_no_server_error_and_every_response_conforms(db):
    import schemathesis
    from fuzz_api import fuzz, table

    app = create_app(Settings(db=str(db), reload_interval_s=0))
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    report = fuzz(schema, libraries(db), examples=45)
    print(table(report))
    assert report.requests >= 250
    assert report.server_errors == 0 and report.failures == [], "\n".join(report.failures[:10])
    with TestClient(app) as c:
        assert c.get("/health").json() == {"status": "ok", "libraries": 3}
    # the library-aware cases reach the index: some queries are answered
    answered = sum(n for (label, _, status), n in report.statuses.items() if "query" in label and status == 200)
    assert answered >= 10


# ------------------------------------------------------------------ regressions (each was a 5xx or a null control)
@pytest.fixture(scope="module", params=["ckdtree", "kd_tree", "brute"])
def client(request, db):
    with TestClient(create_app(Settings(db=str(db), reload_interval_s=0, algorithm=request.param, idw_power=4.0)), raise_server_exceptions=False) as c:
        yield c


@pytest.mark.parametrize("method", ["nearest", "idw", "tangent"])
def test_a_state_too_large_for_a_finite_distance_is_a_422_naming_it(client, method):
    # ckdtree answered "no neighbour" (index n: IndexError, 500); the others NaN weights, i.e. null controls
    for body, field in (({"state": [3.3e15, 1.5e265], "method": method}, "state:"), ({"states": [[0.0, 0.0], [1e300, 1.0]], "method": method}, "states[1]:")):
        route = "/libraries/toy/query" + ("/batch" if "states" in body else "")
        r = client.post(route, json=body)
        assert r.status_code == 422, r.text
        assert r.json()["detail"].startswith(field) and "within ±" in r.json()["detail"]
    r = client.get("/ui/libraries/toy/query", params={"state": [1e300, 1.0], "method": method})  # the page shows the error
    assert r.status_code == 422 and "state: values must be within ±" in r.text


def test_idw_weights_far_outside_the_domain_do_not_underflow(client):
    # d^(−p) underflowed to 0 for d ~ 1e99 and p = 4: 0/0 weights, null controls in a 200
    r = client.post("/libraries/toy/query", json={"state": [1e99, 0.5], "method": "idw", "k": 3})
    assert r.status_code == 200, r.text
    body = r.json()
    w = [n["weight"] for n in body["neighbors"]]
    assert all(isinstance(v, float) for v in w) and sum(w) == pytest.approx(1.0)
    assert all(np.isfinite(body["u"])) and body["in_domain"] is False


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_a_trajectory_id_beyond_the_id_column_is_a_422(backend, request, tmp_path):
    # the id reached the database: SQLite overflowed above 2⁶³, PostgreSQL above 2³¹ (500)
    path = tmp_path / "lib.sqlite" if backend == "sqlite" else request.getfixturevalue("pg_url")
    engine = init_db(make_engine(path))
    write_library(engine, "syn", tensor_grid(2, 2))
    engine.dispose()
    with TestClient(create_app(Settings(db=str(path), reload_interval_s=0)), raise_server_exceptions=False) as c:
        for tid in (2**31, 2**63, -(2**63) - 1):
            for url in (f"/libraries/syn/trajectories/{tid}", f"/ui/libraries/syn/trajectories/{tid}"):
                r = c.get(url)
                assert r.status_code == 422 and r.json()["detail"].startswith("id:"), (url, r.text)
        assert c.get("/libraries/syn/trajectories/2147483647").status_code == 404
        assert c.get("/ui/libraries/%00").status_code == 404  # PostgreSQL refused the NUL byte (500)


def test_a_body_that_does_not_decode_is_a_documented_400(client):
    r = client.post("/libraries/toy/query", content=b"\x80abc", headers={"content-type": "application/json"})
    assert r.status_code == 400 and r.json() == {"detail": "body: not valid JSON text (the bytes do not decode)"}
    responses = client.app.openapi()["paths"]["/libraries/{name}/query"]["post"]["responses"]
    assert "400" in responses
