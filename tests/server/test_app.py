"""Every route through FastAPI's TestClient on a real temporary SQLite and PostgreSQL library."""

import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from library_db import init_db, make_engine
from library_db.trajectory import interpolate
from server.app import create_app
from server.settings import Settings
from server_helpers import HORIZON, add_rows, linear_family, tensor_grid, write_library

GRID = tensor_grid(2, 4)  # 16 states, spacing 1.0


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request, tmp_path):
    path = tmp_path / "lib.sqlite" if request.param == "sqlite" else request.getfixturevalue("pg_url")
    engine = init_db(make_engine(path))
    ids, plan, t = write_library(engine, "syn", GRID, failed=(5,))
    yield path, engine, ids, plan, t
    engine.dispose()


def _client(path, **settings):
    return TestClient(create_app(Settings(db=str(path), reload_interval_s=settings.pop("reload_interval_s", 0), **settings)))


def test_health_and_listing(db):
    path, _, ids, _, _ = db
    with _client(path) as c:
        assert c.get("/health").json() == {"status": "ok", "libraries": 1}
        lst = c.get("/libraries").json()
        assert lst == [
            {"name": "syn", "system": "synthetic", "solver": "none", "state_dim": 2, "control_dim": 1, "n_trajectories": 15, "horizon": HORIZON}
        ]
        d = c.get("/libraries/syn").json()
        assert d["state_names"] == ["x1", "x2"] and d["control_names"] == ["u"]
        assert d["domain"] == {"low": [-1.5, -1.5], "high": [1.5, 1.5]}
        assert d["config"]["problem"]["nodes"] == 7
        assert d["n_failed"] == 1 and d["has_sensitivity"] and d["default_method"] == "tangent"


def test_query_at_stored_state_returns_its_u_exactly(db):
    path, engine, ids, plan, t = db
    with _client(path) as c:
        for row in (0, 6, 15):
            stored = c.get(f"/libraries/syn/trajectories/{ids[row]}").json()
            for method in ("nearest", "idw", "tangent"):
                r = c.post("/libraries/syn/query", json={"state": GRID[row].tolist(), "method": method})
                assert r.status_code == 200, r.text
                body = r.json()
                assert body["neighbors"][0]["id"] == ids[row]
                assert body["plan"]["u"] == stored["u"]  # exact through JSON
                assert body["u"] == stored["u"][0]
                assert body["in_domain"] is True
                assert body["plan"]["t"] == pytest.approx(t.tolist())


def test_query_response_shape_and_tangent_exactness(db):
    path, _, _, plan, t = db
    q = [0.2, -0.7]
    with _client(path) as c:
        body = c.post("/libraries/syn/query", json={"state": q, "k": 4, "method": "tangent", "t": 1.5}).json()
    u_true, x_true = plan(np.array(q))
    assert len(body["neighbors"]) == 4
    assert sum(n["weight"] for n in body["neighbors"]) == pytest.approx(1.0)
    assert np.allclose(body["plan"]["u"], u_true, atol=1e-10)
    assert np.allclose(body["u"], interpolate(t, u_true, [1.5])[0], atol=1e-10)
    assert np.asarray(body["plan"]["x"]).shape == (len(t), 2)


def test_batch_matches_single_queries(db):
    path, *_ = db
    states = np.random.default_rng(0).uniform(-1.5, 1.5, (12, 2)).tolist()
    with _client(path) as c:
        batch = c.post("/libraries/syn/query/batch", json={"states": states, "method": "idw", "k": 3}).json()["results"]
        singles = [c.post("/libraries/syn/query", json={"state": s, "method": "idw", "k": 3}).json() for s in states]
        assert c.post("/libraries/syn/query/batch", json={"states": []}).json() == {"results": []}
    assert len(batch) == 12
    for b, s in zip(batch, singles):
        assert b["neighbors"] == s["neighbors"]
        assert np.allclose(b["plan"]["u"], s["plan"]["u"], atol=1e-13)


def test_out_of_domain_flag(db):
    path, *_ = db
    with _client(path) as c:
        body = c.post("/libraries/syn/query", json={"state": [2.5, 0.0]}).json()
        assert body["in_domain"] is False and len(body["plan"]["u"]) == 7
        assert c.post("/libraries/syn/query", json={"state": [0.0, 0.0]}).json()["in_domain"] is True


def test_trajectory_route(db):
    path, _, ids, plan, t = db
    with _client(path) as c:
        tr = c.get(f"/libraries/syn/trajectories/{ids[1]}").json()
        u, x = plan(GRID[1])
        assert tr["id"] == ids[1] and tr["status"] == "certified" and tr["x0"] == GRID[1].tolist()
        assert np.allclose(tr["u"], u) and np.allclose(tr["x"], x) and tr["t"] == pytest.approx(t.tolist())
        assert tr["cost"] == 2.0 and tr["gap"] == 0.0
        first = c.get(f"/libraries/syn/trajectories/{ids[0]}").json()
        assert first["worst_case_cost"] is None  # NaN in the solver → null in JSON
        s = c.get(f"/libraries/syn/trajectories/{ids[1]}", params={"samples": 5}).json()
        assert s["t"] == pytest.approx(np.linspace(0, HORIZON, 5).tolist())
        assert np.allclose(s["u"], interpolate(t, u, np.linspace(0, HORIZON, 5)), atol=1e-12)
        failed = c.get(f"/libraries/syn/trajectories/{ids[5]}").json()
        assert failed["status"] == "failed" and failed["u"] is None and failed["cost"] is None


def _detail(r, status):
    assert r.status_code == status, r.text
    detail = r.json()["detail"]
    assert isinstance(detail, str)
    return detail


@pytest.mark.parametrize(
    "body, field",
    [
        ({"state": [0.0]}, "state: expected 2 values"),
        ({"state": [0.0, 0.0, 1.0]}, "state: expected 2 values"),
        ({"state": "abc"}, "state: Input should be a valid list"),
        ({"state": ["0.1", 0.0]}, "state[0]: Input should be a valid number"),
        ({"state": [True, 0.0]}, "state[0]: Input should be a valid number"),
        ({"state": [0.0, 0.0], "k": 0}, "k: Input should be greater than or equal to 1"),
        ({"state": [0.0, 0.0], "k": 16}, r"k: must be an integer in [1, 15]"),
        ({"state": [0.0, 0.0], "k": 1.5}, "k: Input should be a valid integer"),
        ({"state": [0.0, 0.0], "t": 9.0}, "t: must be in [0, 3]"),
        ({"state": [0.0, 0.0], "method": "cubic"}, "method: Input should be 'nearest', 'idw' or 'tangent'"),
        ({"state": [0.0, 0.0], "bogus": 1}, "bogus: Extra inputs are not permitted"),
        ({}, "state: Field required"),
    ],
)
def test_bad_query_input_is_422_naming_the_field(db, body, field):
    path, *_ = db
    with _client(path) as c:
        detail = _detail(c.post("/libraries/syn/query", json=body), 422)
    assert detail.startswith(field) or field in detail, detail


@pytest.mark.parametrize("raw, field", [('{"state": [NaN, 0.0]}', "state[0]: Input should be a finite number"), ('{"state": [0.0, Infinity]}', "state[1]"), ('{"state": [1e999, 0]}', "state[0]"), ("{not json", "body")])
def test_nan_inf_and_broken_json_are_422(db, raw, field):
    path, *_ = db
    with _client(path) as c:
        detail = _detail(c.post("/libraries/syn/query", content=raw, headers={"content-type": "application/json"}), 422)
    assert detail.startswith(field), detail


def test_not_found_and_limits(db):
    path, _, ids, _, _ = db
    with _client(path, max_batch=8, max_body_bytes=2048) as c:
        assert _detail(c.post("/libraries/nope/query", json={"state": [0, 0]}), 404).startswith("name: unknown library 'nope'; known: syn")
        assert _detail(c.get("/libraries/nope"), 404).startswith("name: unknown library")
        assert _detail(c.get("/libraries/nope/trajectories/1"), 404).startswith("name:")
        assert _detail(c.get("/libraries/syn/trajectories/999999"), 404) == "id: library 'syn' has no trajectory 999999"
        assert _detail(c.get("/libraries/syn/trajectories/abc"), 422).startswith("id: Input should be a valid integer")
        assert _detail(c.get(f"/libraries/syn/trajectories/{ids[0]}", params={"samples": 1}), 422).startswith("samples:")
        big = {"states": [[0.0, 0.0]] * 9}
        assert _detail(c.post("/libraries/syn/query/batch", json=big), 422) == "states: at most 8 states per batch, got 9"
        mixed = {"states": [[0.0, 0.0], [0.0]]}
        assert _detail(c.post("/libraries/syn/query/batch", json=mixed), 422).startswith("states[1]: expected 2 values")
        nan = '{"states": [[0.0, 0.0], [0.0, NaN]]}'
        assert _detail(c.post("/libraries/syn/query/batch", content=nan, headers={"content-type": "application/json"}), 422).startswith("states[1][1]")
        huge = '{"state": [' + ", ".join(["0.0"] * 1000) + "]}"
        assert _detail(c.post("/libraries/syn/query", content=huge, headers={"content-type": "application/json"}), 413).startswith("body:")

        def chunks():  # no Content-Length: the limit still applies while streaming
            yield b'{"state": ['
            for _ in range(500):
                yield b"0.0, "
            yield b"0.0]}"

        assert _detail(c.post("/libraries/syn/query", content=chunks(), headers={"content-type": "application/json"}), 413).startswith("body:")
        assert c.post("/libraries/syn/query", json={"state": [0.0, 0.0]}).status_code == 200


def test_tangent_without_sensitivity_is_422(tmp_path):
    engine = init_db(make_engine(tmp_path / "lib.sqlite"))
    write_library(engine, "nosens", GRID, sensitivity=False)
    with _client(tmp_path / "lib.sqlite") as c:
        assert c.get("/libraries/nosens").json()["default_method"] == "idw"
        assert _detail(c.post("/libraries/nosens/query", json={"state": [0, 0], "method": "tangent"}), 422).startswith("method: 'tangent' needs")
        assert c.post("/libraries/nosens/query", json={"state": [0, 0]}).status_code == 200
    engine.dispose()


def test_metrics_count_routes(db):
    path, *_ = db
    with _client(path) as c:
        for _ in range(3):
            c.post("/libraries/syn/query", json={"state": [0.0, 0.0]})
        c.post("/libraries/syn/query", json={"state": [0.0]})
        c.get("/no/such/path")
        text = c.get("/metrics").text
    assert 'rtlib_http_requests_total{method="POST",route="/libraries/{name}/query",status="200"} 3.0' in text
    assert 'rtlib_http_requests_total{method="POST",route="/libraries/{name}/query",status="422"} 1.0' in text
    assert 'rtlib_http_requests_total{method="GET",route="<unmatched>",status="404"} 1.0' in text
    assert 'rtlib_http_request_duration_seconds_bucket{le="0.001",method="POST",route="/libraries/{name}/query"}' in text
    assert 'rtlib_queries_total{in_domain="true",library="syn",method="tangent"} 3.0' in text
    assert 'rtlib_library_trajectories{library="syn"} 15.0' in text


def test_hot_reload_picks_up_new_trajectories_and_libraries(db):
    path, engine, ids, plan, t = db
    _, K, _ = linear_family(2, 1, 7, 0)
    new_state = np.array([[0.25, 0.25]])  # not on the grid
    with _client(path, reload_interval_s=0.05) as c:
        before = c.post("/libraries/syn/query", json={"state": new_state[0].tolist(), "method": "nearest"}).json()
        assert before["neighbors"][0]["distance"] > 0
        (new_id,) = add_rows(engine, "syn", new_state, t, K, plan, start=100)
        write_library(engine, "second", GRID[:4])
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            after = c.post("/libraries/syn/query", json={"state": new_state[0].tolist(), "method": "nearest"}).json()
            if after["neighbors"][0]["id"] == new_id and c.get("/health").json()["libraries"] == 2:
                break
            time.sleep(0.05)
        assert after["neighbors"][0]["id"] == new_id
        assert after["neighbors"][0]["distance"] == 0.0
        assert c.get("/libraries/syn").json()["n_trajectories"] == 16
        assert c.get("/health").json()["libraries"] == 2
        reloads = [l for l in c.get("/metrics").text.splitlines() if l.startswith("rtlib_index_reloads_total ")]
        assert float(reloads[0].split()[1]) >= 2  # the start-up load plus at least one hot swap


def test_empty_library_is_listed_but_not_queryable(tmp_path):
    engine = init_db(make_engine(tmp_path / "lib.sqlite"))
    write_library(engine, "allfailed", GRID[:2], failed=(0, 1))
    with _client(tmp_path / "lib.sqlite") as c:
        assert c.get("/libraries").json()[0]["n_trajectories"] == 0
        assert _detail(c.post("/libraries/allfailed/query", json={"state": [0, 0]}), 404).startswith("name: library 'allfailed' has no usable trajectories yet")
    engine.dispose()


def test_large_batch_runs_off_the_event_loop_and_agrees(db):
    path, *_ = db
    states = np.random.default_rng(5).uniform(-1.5, 1.5, (300, 2))
    with _client(path) as c:
        big = c.post("/libraries/syn/query/batch", json={"states": states.tolist(), "method": "tangent"}).json()["results"]
        small = c.post("/libraries/syn/query/batch", json={"states": states[:10].tolist(), "method": "tangent"}).json()["results"]
    assert len(big) == 300
    assert [b["u"] for b in big[:10]] == [s["u"] for s in small]


def test_a_database_without_the_schema_fails_at_start_with_a_clear_message(tmp_path):
    import sqlite3

    sqlite3.connect(tmp_path / "empty.sqlite").close()
    with pytest.raises(RuntimeError, match="holds no rtlib library schema"):
        with _client(tmp_path / "empty.sqlite"):
            pass
