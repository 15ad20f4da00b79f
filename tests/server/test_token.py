"""The API token: required off loopback, checked on every route but /health, accepted
from the /ui login cookie, sent by the Python client, and never written to logs or metrics."""


import httpx
import pytest
import typer
from fastapi.testclient import TestClient
from pydantic import ValidationError
from server_helpers import serving, tensor_grid, write_library
from typer.testing import CliRunner

from library_db import init_db, make_engine
from server.app import create_app
from server.auth import AUTH_MISSING, AUTH_WRONG, COOKIE
from server.settings import Settings

TOKEN = "s3cret-Token-0123456789abcdef"
BEARER = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    path = tmp_path_factory.mktemp("token") / "lib.sqlite"
    engine = init_db(make_engine(path))
    ids, _, _ = write_library(engine, "syn", tensor_grid(2, 3))
    engine.dispose()
    return path, ids


@pytest.fixture
def client(db):
    with TestClient(create_app(Settings(db=str(db[0]), reload_interval_s=0, api_token=TOKEN))) as c:
        yield c


# ------------------------------------------------------------------ settings and the CLI
@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.7", "example.org"])
def test_a_non_loopback_host_needs_a_token_or_insecure(host):
    with pytest.raises(ValidationError, match="api_token: host .* is not a loopback address.*--insecure"):
        Settings(host=host)
    assert Settings(host=host, insecure=True).api_token is None
    assert Settings(host=host, api_token=TOKEN).api_token.get_secret_value() == TOKEN


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.53", "localhost", "::1"])
def test_loopback_needs_no_token(host):
    assert Settings(host=host).api_token is None


def test_a_short_token_is_refused_and_a_token_is_hidden_in_repr():
    with pytest.raises(ValidationError, match="api_token"):
        Settings(api_token="short")
    assert TOKEN not in repr(Settings(api_token=TOKEN)) and TOKEN not in str(Settings(api_token=TOKEN).model_dump())


def _cli(monkeypatch, db, *args, env=None):
    import uvicorn

    from clients.cli.serve import serve

    calls = []
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: calls.append((app, kw)))  # nothing is bound
    app = typer.Typer()
    app.command()(serve)
    result = CliRunner().invoke(app, ["--db", str(db), *args], env=env or {})
    return result, calls


def test_serve_refuses_a_public_host_without_token(monkeypatch, db):
    result, calls = _cli(monkeypatch, db[0], "--host", "0.0.0.0")
    assert result.exit_code != 0 and not calls
    assert "API token is required" in result.output and "--insecure" in result.output
    result, calls = _cli(monkeypatch, db[0], "--host", "0.0.0.0", "--token", "tooshort-secret")
    assert result.exit_code != 0 and not calls and "tooshort-secret" not in result.output


def test_serve_binds_a_public_host_with_a_token_or_insecure(monkeypatch, db):
    result, calls = _cli(monkeypatch, db[0], "--host", "0.0.0.0", "--insecure")
    assert result.exit_code == 0, result.output
    assert calls[0][1]["host"] == "0.0.0.0" and calls[0][0].state.settings.api_token is None
    result, calls = _cli(monkeypatch, db[0], "--host", "0.0.0.0", env={"RTLIB_API_TOKEN": TOKEN})
    assert result.exit_code == 0, result.output
    assert calls[0][0].state.settings.api_token.get_secret_value() == TOKEN
    result, calls = _cli(monkeypatch, db[0], "--token", TOKEN)  # loopback: optional, but checked when given
    assert result.exit_code == 0 and calls[0][0].state.settings.api_token.get_secret_value() == TOKEN


# ------------------------------------------------------------------ the JSON routes
def test_every_route_but_health_needs_the_token(client, db):
    _, ids = db
    gets = ["/libraries", "/libraries/syn", f"/libraries/syn/trajectories/{ids[0]}", "/metrics", "/openapi.json", "/docs", "/no/such/path"]
    posts = [("/libraries/syn/query", {"state": [0.1, 0.2]}), ("/libraries/syn/query/batch", {"states": [[0.1, 0.2]]})]
    assert client.get("/health").status_code == 200
    for headers, detail in ((None, AUTH_MISSING), ({"Authorization": f"Bearer {TOKEN[:-1]}"}, AUTH_WRONG), ({"Authorization": TOKEN}, AUTH_WRONG)):
        for url in gets:
            r = client.get(url, headers=headers)
            assert r.status_code == 401 and r.json() == {"detail": detail}, url
            assert r.headers["www-authenticate"] == "Bearer"
        for url, body in posts:
            r = client.post(url, json=body, headers=headers)
            assert r.status_code == 401 and r.json() == {"detail": detail}, url
    for url in gets[:-1]:
        assert client.get(url, headers=BEARER).status_code == 200, url
    assert client.get("/no/such/path", headers=BEARER).status_code == 404
    for url, body in posts:
        assert client.post(url, json=body, headers=BEARER).status_code == 200, url


def test_the_schema_declares_the_bearer_token(client):
    schema = client.get("/openapi.json", headers=BEARER).json()
    assert schema["components"]["securitySchemes"] == {"bearer": {"type": "http", "scheme": "bearer"}}
    assert schema["paths"]["/health"]["get"]["security"] == []
    assert schema["paths"]["/libraries/{name}/query"]["post"]["security"] == [{"bearer": []}]
    assert "401" in schema["paths"]["/libraries/{name}/query"]["post"]["responses"]


def test_without_a_token_setting_nothing_is_checked(db):
    with TestClient(create_app(Settings(db=str(db[0]), reload_interval_s=0))) as c:
        assert c.get("/libraries").status_code == 200
        assert "securitySchemes" not in c.get("/openapi.json").json().get("components", {})


def test_fuzzed_requests_without_the_token_are_all_refused(db):
    import schemathesis
    from fuzz_api import fuzz

    app = create_app(Settings(db=str(db[0]), reload_interval_s=0, api_token=TOKEN))
    report = fuzz(schema := schemathesis.openapi.from_asgi("/openapi.json", app, headers=BEARER), [], examples=5)
    assert schema is not None and report.server_errors == 0 and report.failures == [], report.failures[:5]
    refused = {label for (label, _, status), _n in report.statuses.items() if status == 401}
    assert refused == {label for (label, _, _s) in report.statuses if label != "GET /health"}
    assert all(status == 200 for (label, _, status) in report.statuses if label == "GET /health")


# ------------------------------------------------------------------ the /ui pages
def test_ui_login_sets_an_httponly_cookie_and_the_pages_work(client, db):
    _, ids = db
    r = client.get("/ui/libraries/syn?colour=gap")
    assert r.status_code == 401 and '<form method="post" action="/ui/login">' in r.text
    assert 'name="next" value="/ui/libraries/syn?colour=gap"' in r.text
    r = client.post("/ui/login", data={"token": "wrong-token-0123456789", "next": "/ui"}, follow_redirects=False)
    assert r.status_code == 401 and "Wrong token." in r.text and COOKIE not in r.headers.get("set-cookie", "")
    r = client.post("/ui/login", data={"token": TOKEN, "next": "/ui/libraries/syn?colour=gap"}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/ui/libraries/syn?colour=gap"
    cookie = r.headers["set-cookie"]
    assert cookie.startswith(f"{COOKIE}=") and "HttpOnly" in cookie and "SameSite=Strict" in cookie and "Path=/ui" in cookie
    assert TOKEN not in cookie
    for url in ("/ui", "/ui/libraries/syn", f"/ui/libraries/syn/trajectories/{ids[0]}", "/ui/libraries/syn/query?state=0.1&state=0.2", "/ui/static/ui.css"):
        assert client.get(url).status_code == 200, url
    # the cookie is for the pages only: the JSON API still wants the header
    assert client.get("/libraries").status_code == 401
    client.cookies.clear()
    assert client.get("/ui", cookies={COOKIE: "0" * 64}).status_code == 401
    # a page refused before routing is counted under its template (an included router has no path of its own)
    assert 'route="/ui/libraries/{name}",status="401"' in client.get("/metrics", headers=BEARER).text


def test_ui_login_redirects_only_under_ui(client):
    for target in ("//evil.example/ui", "https://evil.example/ui", "/uix:y", "/elsewhere"):
        r = client.post("/ui/login", data={"token": TOKEN, "next": target}, follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/ui", target


# ------------------------------------------------------------------ the client
def test_client_sends_the_token(client, monkeypatch):
    from clients.client import LibraryClient, LibraryRequestError

    with LibraryClient("http://testserver", transport=client._transport, token=TOKEN) as lc:
        assert lc.libraries()[0].name == "syn"
    monkeypatch.delenv("RTLIB_API_TOKEN", raising=False)
    with LibraryClient("http://testserver", transport=client._transport) as lc:
        assert lc.health().status == "ok"
        with pytest.raises(LibraryRequestError) as err:
            lc.libraries()
        assert err.value.status_code == 401 and err.value.detail == AUTH_MISSING
    monkeypatch.setenv("RTLIB_API_TOKEN", TOKEN)
    with LibraryClient("http://testserver", transport=client._transport) as lc:
        assert lc.query("syn", [0.1, 0.2]).u


# ------------------------------------------------------------------ logs and metrics
def test_the_token_never_reaches_logs_or_metrics(db, tmp_path):
    path, ids = db
    log = tmp_path / "server.log"
    with open(log, "wb") as out, serving(path, args=("--log-level", "debug"), env={"RTLIB_API_TOKEN": TOKEN}, out=out) as base:
        with httpx.Client(base_url=base, timeout=5) as c:
            assert c.get("/libraries").status_code == 401
            assert c.get("/libraries", headers={"Authorization": "Bearer wrong-but-long-enough-123"}).status_code == 401
            assert c.get("/libraries", headers=BEARER).status_code == 200
            assert c.post("/libraries/syn/query", json={"state": [0.1, 0.2]}, headers=BEARER).status_code == 200
            assert c.get(f"/libraries/syn/trajectories/{ids[0]}", headers=BEARER).status_code == 200
            assert c.post("/ui/login", data={"token": TOKEN, "next": "/ui"}, follow_redirects=True).status_code == 200
            assert c.post("/ui/login", data={"token": TOKEN + "x", "next": "/ui"}).status_code == 401
            metrics = c.get("/metrics", headers=BEARER).text
    text = log.read_text()
    assert 'GET /libraries HTTP/1.1" 401' in text and "POST /ui/login" in text  # the access log was captured
    assert 'route="/libraries",status="401"' in metrics
    assert TOKEN not in text and TOKEN not in metrics


@pytest.mark.slow
def test_a_browser_signs_in_and_browses_the_pages(db, tmp_path):
    """Headless Chromium against real uvicorn with a token: the login form, then the pages
    (scripts and styles included) on the HttpOnly cookie, which page scripts cannot read."""
    from test_ui_browser import CHROME_ARGS, CHROMIUM, _need_browser

    _need_browser()
    from playwright.sync_api import sync_playwright

    path, ids = db
    with serving(path, args=("--log-level", "warning"), env={"RTLIB_API_TOKEN": TOKEN}) as base:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROME_ARGS)
            page = browser.new_page()
            failed = []
            page.on("response", lambda r: failed.append(f"{r.status} {r.url}") if r.status >= 400 else None)
            page.on("pageerror", lambda e: failed.append(f"page error: {e}"))
            assert page.goto(f"{base}/ui/libraries/syn").status == 401
            page.fill("input[name=token]", TOKEN)
            with page.expect_navigation():
                page.click("button[type=submit]")
            assert page.url == f"{base}/ui/libraries/syn"
            assert page.locator("#coverage-map circle.point").count() == len(ids)
            with page.expect_navigation():
                page.locator("#coverage-map circle.point").nth(0).click()
            assert "/trajectories/" in page.url and page.locator("h1").inner_text().startswith("Trajectory")
            assert page.evaluate("document.cookie") == ""  # HttpOnly
            assert failed == [f"401 {base}/ui/libraries/syn"], failed  # only the first, unauthenticated visit
            browser.close()
