"""The lean query path: orjson bytes equal the schema's document, the OpenAPI schema is
unchanged, settings survive the trip to uvicorn worker processes, and several workers serve."""

import json

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from server_helpers import serving, synthetic_index, tensor_grid, write_library

from clients.cli.serve import settings_environment
from library_db import init_db, make_engine
from server.app import create_app
from server.encode import batch_json, query_json
from server.schemas import BatchQueryResponse, QueryResponse
from server.settings import Settings


@pytest.mark.parametrize("method", ["nearest", "idw", "tangent"])
@pytest.mark.parametrize("t", [0.0, 1.3])
def test_orjson_bytes_are_the_same_document_as_the_schema_dump(method, t):
    index, _, _ = synthetic_index(tensor_grid(2, 5), m=2, plan_samples=9 if t else None)
    for state in ([0.11, -0.42], [0.0, 0.0], [7.0, -9.0]):  # between, on and far from stored states
        r = index.query(state, method=method, t=t)
        doc = json.loads(query_json(r))
        assert doc == json.loads(json.dumps(r.to_dict()))  # same numbers to the last digit
        assert QueryResponse.model_validate_json(query_json(r)).model_dump() == QueryResponse.model_validate(r.to_dict()).model_dump()
    results = index.query_many(np.array([[0.1, 0.2], [-1.0, 0.5]]), method=method, t=t)
    assert BatchQueryResponse.model_validate_json(batch_json(results)).model_dump() == {"results": [QueryResponse.model_validate(x.to_dict()).model_dump() for x in results]}


def test_a_strided_array_is_encoded_too():
    index, _, _ = synthetic_index(tensor_grid(2, 3), m=2)
    r = index.query([0.2, 0.1], method="nearest")
    r.plan_u = np.asfortranarray(np.vstack([r.plan_u, r.plan_u]))[::2]  # not C-contiguous
    assert json.loads(query_json(r))["plan"]["u"] == r.plan_u.tolist()


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "lib.sqlite"
    engine = init_db(make_engine(path))
    write_library(engine, "syn", tensor_grid(2, 4))
    engine.dispose()
    return path


def test_query_routes_keep_their_response_schema(db):
    with TestClient(create_app(Settings(db=str(db), reload_interval_s=0))) as c:
        r = c.post("/libraries/syn/query", json={"state": [0.3, -0.2]})
        assert r.status_code == 200 and r.headers["content-type"] == "application/json"
        QueryResponse.model_validate_json(r.content)
        b = c.post("/libraries/syn/query/batch", json={"states": [[0.3, -0.2]] * 70})  # > BATCH_INLINE: the thread-pool path
        assert len(BatchQueryResponse.model_validate_json(b.content).results) == 70
        assert c.post("/libraries/syn/query/batch", json={"states": []}).json() == {"results": []}
        paths = c.get("/openapi.json").json()["paths"]
    ok = paths["/libraries/{name}/query"]["post"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert ok == {"$ref": "#/components/schemas/QueryResponse"}
    ok = paths["/libraries/{name}/query/batch"]["post"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert ok == {"$ref": "#/components/schemas/BatchQueryResponse"}


def test_settings_survive_the_environment(monkeypatch):
    s = Settings(db="lib.db", libraries=["a", "b"], api_token="0123456789abcdef", host="0.0.0.0", idw_k=3, plan_samples=11)
    for key in list(__import__("os").environ):
        if key.startswith("RTLIB_"):
            monkeypatch.delenv(key)
    for k, v in settings_environment(s).items():
        monkeypatch.setenv(k, v)
    back = Settings()
    assert back.model_dump() == s.model_dump()
    assert back.api_token.get_secret_value() == "0123456789abcdef"


def test_two_uvicorn_workers_serve_with_the_token_guard(db):
    token = "0123456789abcdef-token"
    with serving(db, args=("--log-level", "warning", "--workers", "2", "--reload-interval", "0"), env={"RTLIB_API_TOKEN": token}) as base:
        with httpx.Client(base_url=base, timeout=10) as c:
            assert c.post("/libraries/syn/query", json={"state": [0.1, 0.2]}).status_code == 401
            auth = {"Authorization": f"Bearer {token}"}
            for _ in range(20):  # new connections, spread over the workers
                with httpx.Client(base_url=base, timeout=10, headers=auth) as fresh:
                    r = fresh.post("/libraries/syn/query", json={"state": [0.1, 0.2]})
                    assert r.status_code == 200
                    QueryResponse.model_validate_json(r.content)
            r = c.post("/libraries/syn/query", json={"state": [0.1]}, headers=auth)
            assert r.status_code == 422 and r.json()["detail"].startswith("state:")


def test_bad_server_flags_name_the_option(db):
    import subprocess
    import sys

    for flag, value in (("--http", "fast"), ("--loop", "tokio")):
        p = subprocess.run(
            [sys.executable, "-c", "import typer; from clients.cli.serve import serve; typer.run(serve)", "--db", str(db), flag, value],
            capture_output=True, text=True, timeout=60,
        )
        assert p.returncode != 0 and f"{flag[2:]}: unknown value {value!r}" in p.stderr


class _Downstream:
    """Stands in for the FastAPI app behind the fast path; records what reaches it."""

    def __init__(self):
        self.bodies = []

    async def __call__(self, scope, receive, send):
        body, more = b"", True
        while more:
            m = await receive()
            body += m.get("body", b"")
            more = m.get("more_body", False)
        self.bodies.append(body)
        await send({"type": "http.response.start", "status": 299, "headers": []})
        await send({"type": "http.response.body", "body": b""})


def _call(app, path, body, content_type=b"application/json", chunks=1):
    import asyncio

    step = max(1, len(body) // chunks)
    parts = [body[i : i + step] for i in range(0, len(body), step)] or [b""]
    messages = [{"type": "http.request", "body": p, "more_body": i < len(parts) - 1} for i, p in enumerate(parts)]
    sent = []

    async def receive():
        return messages.pop(0)

    async def send(m):
        sent.append(m)

    scope = {"type": "http", "method": "POST", "path": path, "root_path": "", "headers": [(b"content-type", content_type)]}
    asyncio.run(app(scope, receive, send))
    return sent[0]["status"], b"".join(m.get("body", b"") for m in sent[1:])


def test_the_fast_path_answers_valid_queries_and_passes_the_rest_on_intact():
    from types import SimpleNamespace

    from server.fastpath import FastQuery
    from server.middleware import Metrics
    from server.options import LibraryInfo
    from server.registry import Entry

    index, _, _ = synthetic_index(tensor_grid(2, 4))
    entry = Entry(info=index.info, index=index, n_trajectories=index.n_trajectories, token=(1, 1))
    state = SimpleNamespace(registry=SimpleNamespace(get={"syn": entry, "empty": Entry(LibraryInfo(name="empty"), None, 0, (1, 0))}.get))
    down = _Downstream()
    app = FastQuery(down, state, Metrics())
    body = json.dumps({"state": [0.2, -0.3], "k": 3, "method": "idw"}).encode()
    status, out = _call(app, "/libraries/syn/query", body, chunks=3)
    assert status == 200 and not down.bodies
    assert json.loads(out) == json.loads(json.dumps(index.query([0.2, -0.3], k=3, method="idw").to_dict()))
    passed_on = [
        ("/libraries/syn/query", b'{"state": [0.2, -0.3], "extra": 1}', b"application/json"),  # schema error: FastAPI's 422
        ("/libraries/syn/query", b'{"state": [NaN, 0.0]}', b"application/json"),  # not strict JSON
        ("/libraries/syn/query", b'{"state": [0.2]}', b"application/json"),  # the index refuses: its 422
        ("/libraries/syn/query", b'{"state": [0.2, 0.1], "k": 100000000000000000000000}', b"application/json"),
        ("/libraries/nope/query", body, b"application/json"),  # unknown library: the route's 404
        ("/libraries/empty/query", body, b"application/json"),  # no index
        ("/libraries/syn/query", body, b"text/plain"),
        ("/libraries/syn/query/batch", body, b"application/json"),
    ]
    for path, raw, ctype in passed_on:
        status, _ = _call(app, path, raw, ctype, chunks=2)
        assert status == 299 and down.bodies[-1] == raw, (path, raw)
