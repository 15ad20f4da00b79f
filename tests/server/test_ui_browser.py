"""The /ui pages in a real browser: headless Chromium (Debian's package) driven by
Playwright, against real uvicorn on loopback, on a toy2d 3 × 3 library built by the
real precompute (exchange solver, so points carry certificates).

Checks: every page loads without a console error or failed request, the coverage map has
one mark per stored point, clicking a mark opens that trajectory, a typed query and a
query picked by clicking the map show the same u as the JSON API. A screenshot of every
page goes to ``$RTLIB_UI_SCREENSHOTS`` (default: a pytest temporary directory).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import httpx
import pytest
from server_helpers import serving

pytestmark = pytest.mark.slow

CHROMIUM = "/usr/bin/chromium"
NAME = "toy2d-ui"
CHROME_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _need_browser():
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM} (install Debian's package: apt-get install -y chromium; `make venv` does)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("playwright is not installed (pip install -e '.[dev]')")


def _build(db: str) -> None:
    from offline.precompute import PrecomputeSettings, run_precompute
    from offline.solvers import make_solver
    from offline.systems import get_system

    spec = get_system("toy2d").spec("single", nodes=6)
    solver = make_solver("exchange", max_rounds=3, substeps=1, gap_tol=1e-2)
    report = run_precompute(spec, solver, PrecomputeSettings(name=NAME, db=db, grid="tensor:3", workers=1, sensitivity=True), progress=False)
    assert report.done == 9, report.summary()


@pytest.fixture(scope="module")
def shots(tmp_path_factory) -> Path:
    out = os.environ.get("RTLIB_UI_SCREENSHOTS")
    path = Path(out) if out else tmp_path_factory.mktemp("ui-screenshots")
    path.mkdir(parents=True, exist_ok=True)
    return path


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    _need_browser()
    db = tmp_path_factory.mktemp("ui-browser") / "toy2d.sqlite"
    _build(str(db))
    with serving(db, args=("--log-level", "warning")) as base:
        yield base, db


@pytest.fixture(scope="module")
def browser(server, tmp_path_factory):
    from playwright.sync_api import sync_playwright

    profile = tmp_path_factory.mktemp("chromium-profile")
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, headless=True, args=CHROME_ARGS, viewport={"width": 1280, "height": 900}
        )
        yield ctx
        ctx.close()
    shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def page(browser):
    """A fresh tab that records console errors, uncaught exceptions and failed requests."""
    pg = browser.new_page()
    problems: list[str] = []
    pg.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type in ("error", "warning") else None)
    pg.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    pg.on("requestfailed", lambda r: problems.append(f"request failed: {r.url} {r.failure}"))
    pg.on("response", lambda r: problems.append(f"HTTP {r.status}: {r.url}") if r.status >= 400 else None)
    pg.problems = problems
    yield pg
    pg.close()


def _api(server, path: str, body=None):
    base, _ = server
    r = httpx.post(base + path, json=body, timeout=10) if body is not None else httpx.get(base + path, timeout=10)
    r.raise_for_status()
    return r.json()


def test_libraries_page(server, page, shots):
    base, _ = server
    page.goto(base + "/ui")
    row = page.locator(f'#libraries tr[data-name="{NAME}"]')
    assert row.count() == 1
    detail = _api(server, f"/libraries/{NAME}")
    assert detail["config_hash"][:12] in row.inner_text() and "toy2d" in row.inner_text()
    page.screenshot(path=str(shots / "libraries.png"), full_page=True)
    assert page.problems == []


def test_library_map_has_one_mark_per_point_and_a_click_opens_its_trajectory(server, page, shots):
    base, db = server
    from library_db import make_engine
    from library_db.ui_queries import library_points

    engine = make_engine(db)
    points = library_points(engine, NAME)
    engine.dispose()
    page.goto(f"{base}/ui/libraries/{NAME}")
    marks = page.locator("#coverage-map circle.point")
    assert marks.count() == points.n_points == 9
    assert sorted(int(m.get_attribute("data-id")) for m in marks.all()) == sorted(points.ids.tolist())
    page.screenshot(path=str(shots / "library.png"), full_page=True)
    target = marks.nth(4)
    tid = int(target.get_attribute("data-id"))
    with page.expect_navigation():
        target.click()
    assert page.url.endswith(f"/ui/libraries/{NAME}/trajectories/{tid}")
    assert page.locator("h1").inner_text() == f"Trajectory {tid}"
    api = _api(server, f"/libraries/{NAME}/trajectories/{tid}")
    assert page.locator("#worst").inner_text() == f"{api['worst_case_cost']:.4g}"
    assert page.locator("svg.lines").count() >= 2  # x and u at least; w and θ when the library has them
    page.screenshot(path=str(shots / "trajectory.png"), full_page=True)
    assert page.problems == []


def test_changing_the_map_axes_and_colour_redraws_it(server, page, shots):
    base, _ = server
    page.goto(f"{base}/ui/libraries/{NAME}")
    by_status = page.locator("#coverage-map circle.point").evaluate_all("els => els.map(e => e.getAttribute('fill'))")
    with page.expect_navigation():
        page.select_option("select[name=colour]", "gap")
    assert "colour=gap" in page.url
    by_gap = page.locator("#coverage-map circle.point").evaluate_all("els => els.map(e => e.getAttribute('fill'))")
    assert len(set(by_status)) == 1 and len(set(by_gap)) > 1  # all certified, gaps differ
    page.screenshot(path=str(shots / "library-gap.png"), full_page=True)
    with page.expect_navigation():
        page.select_option("select[name=ax]", "1")
    assert "ax=1" in page.url and page.locator("#coverage-map").get_attribute("data-ax") == "1"
    assert page.locator("#coverage-map circle.point").count() == 9
    assert page.problems == []


def _served_u(page) -> list[float]:
    return [float(v) for v in page.locator("#served-u td[data-u]").evaluate_all("els => els.map(e => e.dataset.u)")]


def test_typed_query_shows_the_json_api_u(server, page, shots):
    base, _ = server
    page.goto(f"{base}/ui/libraries/{NAME}/query")
    inputs = page.locator("#query-form input[name=state]")
    inputs.nth(0).fill("0.37")
    inputs.nth(1).fill("-0.81")
    page.select_option("select[name=method]", "idw")
    with page.expect_navigation():
        page.click("#query-form button[type=submit]")
    api = _api(server, f"/libraries/{NAME}/query", {"state": [0.37, -0.81], "method": "idw"})
    assert _served_u(page) == api["u"]
    ids = [int(t) for t in page.locator("#neighbours tbody tr td:first-child").all_inner_texts()]
    assert ids == [n["id"] for n in api["neighbors"]]
    assert json.loads(page.locator("#in-domain").get_attribute("data-in-domain")) is api["in_domain"]
    assert page.locator("#coverage-map circle.neighbour").count() == len(api["neighbors"])
    page.screenshot(path=str(shots / "query.png"), full_page=True)
    assert page.problems == []


def test_query_picked_on_the_map(server, page):
    base, _ = server
    page.goto(f"{base}/ui/libraries/{NAME}")
    m = json.loads(page.locator("#coverage-map").get_attribute("data-map"))
    box = page.locator("#coverage-map rect.plot").bounding_box()  # the plot area: data-map's px0…px1, py1…py0
    want = (-0.75, 0.6)  # between stored points
    fx = (want[0] - m["xlo"]) / (m["xhi"] - m["xlo"])
    fy = (want[1] - m["ylo"]) / (m["yhi"] - m["ylo"])
    with page.expect_navigation():
        page.mouse.click(box["x"] + fx * box["width"], box["y"] + (1 - fy) * box["height"])
    assert "/query?" in page.url
    state = [float(v) for v in page.locator("#query-form input[name=state]").evaluate_all("els => els.map(e => e.value)")]
    pixel = (m["xhi"] - m["xlo"]) / box["width"]  # one pixel in data units
    assert abs(state[0] - want[0]) < 2 * pixel and abs(state[1] - want[1]) < 2 * pixel
    api = _api(server, f"/libraries/{NAME}/query", {"state": state})
    assert _served_u(page) == api["u"]
    # on the query page a click on a stored mark queries exactly that x₀: its own plan, weight 1
    mark = page.locator("#coverage-map circle.point").first
    x0, tid = json.loads(mark.get_attribute("data-state")), mark.get_attribute("data-id")
    with page.expect_navigation():
        mark.click()
    assert page.locator("#neighbours tbody tr").first.locator("td").first.inner_text() == tid
    assert _served_u(page) == _api(server, f"/libraries/{NAME}/query", {"state": x0})["u"]
    assert page.problems == []
