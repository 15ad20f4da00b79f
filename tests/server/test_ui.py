"""The /ui pages through TestClient on a synthetic library: content, escaping, errors.

The library is the linear family of server_helpers (4 × 4 grid, two failed points whose
message and the library's name carry HTML), so the numbers on the pages can be checked
against the stored rows and the JSON API.
"""

import json
import math
import re
from html.parser import HTMLParser
from urllib.parse import quote

import numpy as np
import pytest
from fastapi.testclient import TestClient

from library_db import init_db, make_engine
from server_helpers import tensor_grid, write_library

NAME = "syn<b>&'\" #?%"
FAILED = (5, 10)
EVIL = "<script>alert('x')</script>"


class Marks(HTMLParser):
    """Collect the coverage map's circles and every <script> of a page."""

    def __init__(self) -> None:
        super().__init__()
        self.circles: list[dict] = []
        self.scripts: list[dict] = []
        self._in_map = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "svg" and a.get("id") == "coverage-map":
            self._in_map = True
        if tag == "circle" and self._in_map:
            self.circles.append(a)
        if tag == "script":
            self.scripts.append(a)

    def handle_endtag(self, tag):
        if tag == "svg":
            self._in_map = False


def marks(html: str) -> Marks:
    p = Marks()
    p.feed(html)
    return p


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from library_db.engine import writer_session
    from library_db.models import Trajectory
    from server.app import create_app
    from server.settings import Settings
    from sqlalchemy import update

    db = tmp_path_factory.mktemp("ui") / "lib.sqlite"
    engine = init_db(make_engine(db))
    x0 = tensor_grid(2, 4)
    ids, plan, t = write_library(engine, NAME, x0, failed=FAILED)
    write_library(engine, "allfail", tensor_grid(2, 2), failed=(0, 1, 2, 3))
    with writer_session(engine) as s, s.begin():  # a message with markup, and spread gaps
        s.execute(update(Trajectory).where(Trajectory.id == ids[FAILED[0]]).values(message=EVIL))
        for j, tid in enumerate(ids):
            if j not in FAILED:
                s.execute(update(Trajectory).where(Trajectory.id == tid).values(gap=0.01 * j))
    engine.dispose()
    with TestClient(create_app(Settings(db=str(db), reload_interval_s=0))) as c:
        c.db = db
        yield c, ids, x0, plan


def lib_url(c, suffix=""):
    return c.app.url_path_for("library_page", name=quote(NAME, safe="")) + suffix


def test_libraries_page_lists_counts_hash_and_escapes_the_name(setup):
    c, ids, _, _ = setup
    r = c.get("/ui")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    assert "syn&lt;b&gt;&amp;&#39;&#34; #?%" in html and "syn<b>" not in html
    assert f'href="/ui/libraries/{quote(NAME, safe="")}"' in html
    detail = c.get(lib_url(c).replace("/ui", "", 1)).json()
    assert detail["config_hash"][:12] in html
    assert re.search(r'data-status="certified">.*certified 14</span>', html)
    assert re.search(r'data-status="failed">.*failed 2</span>', html)
    assert '<td class="num">16</td>' in html and '<td class="num">14</td>' in html


def test_library_page_has_one_mark_per_stored_point_coloured_by_status(setup):
    c, ids, x0, _ = setup
    html = c.get(lib_url(c)).text
    m = marks(html)
    assert sorted(int(p["data-id"]) for p in m.circles) == sorted(ids)
    by_id = {int(p["data-id"]): p for p in m.circles}
    assert {by_id[ids[j]]["data-status"] for j in FAILED} == {"failed"}
    assert by_id[ids[FAILED[0]]]["fill"] != by_id[ids[0]]["fill"]
    # a mark's place follows its x₀: larger x1 → further right, larger x2 → higher (smaller cy)
    a, b = by_id[ids[0]], by_id[ids[15]]
    assert x0[0].tolist() == [-1.5, -1.5] and x0[15].tolist() == [1.5, 1.5]
    assert float(a["cx"]) < float(b["cx"]) and float(a["cy"]) > float(b["cy"])


def test_library_page_lists_failed_points_with_escaped_messages(setup):
    c, ids, _, _ = setup
    html = c.get(lib_url(c)).text
    assert "Failed points (2)" in html
    assert EVIL not in html and "&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt;" in html
    assert "synthetic failure" in html
    # only the page's own script file, nothing injected
    assert [s.get("src", "") for s in marks(html).scripts] == ["/ui/static/ui.js"]


def test_library_page_axes_colour_and_histograms(setup):
    c, ids, _, _ = setup
    swapped = marks(c.get(lib_url(c, "?ax=1&ay=0")).text).circles
    normal = {tuple(json.loads(p["data-state"])): p for p in marks(c.get(lib_url(c)).text).circles}
    assert len(swapped) == len(normal) == 16
    for p in swapped:  # swapped axes put x₀ = (a, b) where the normal map puts (b, a)
        a, b = json.loads(p["data-state"])
        assert (p["cx"], p["cy"]) == (normal[(b, a)]["cx"], normal[(b, a)]["cy"])
    gap_page = c.get(lib_url(c, "?colour=gap")).text
    fills = {p["data-id"]: p["fill"] for p in marks(gap_page).circles}
    assert fills[str(ids[FAILED[0]])] == "#7f7f7f"  # a failed point has no gap
    assert fills[str(ids[1])] != fills[str(ids[15])]  # gaps 0.01 and 0.15 differ in colour
    assert gap_page.count('class="bar"') >= 2 and "Certified gap" in gap_page
    r = c.get(lib_url(c, "?colour=rainbow"))
    assert r.status_code == 422 and r.json()["detail"].startswith("colour:")
    r = c.get(lib_url(c, "?ax=2"))
    assert r.status_code == 422 and r.json()["detail"].startswith("ax:")


def test_trajectory_page_shows_claim_and_four_charts(setup):
    c, ids, x0, plan = setup
    tid = ids[3]
    html = c.get(lib_url(c, f"/trajectories/{tid}")).text
    api = c.get(lib_url(c, f"/trajectories/{tid}").replace("/ui", "", 1)).json()
    assert f'<td class="num" id="cost">{api["cost"]:.4g}</td>' in html
    assert f'<td class="num" id="worst">{api["worst_case_cost"]:.4g}</td>' in html
    assert f'<td class="num" id="gap">{api["gap"]:.4g}</td>' in html
    assert html.count('class="series"') == 2 + 1 + 1 + 1  # x1, x2, u, w, theta
    for title in ("state x", "control u", "disturbance w", "parameter θ"):
        assert title in html
    failed = c.get(lib_url(c, f"/trajectories/{ids[FAILED[0]]}")).text
    assert "This solve stored no trajectory." in failed and EVIL not in failed
    r = c.get(lib_url(c, "/trajectories/999999"))
    assert r.status_code == 404 and r.json()["detail"].startswith("id:")


def _served_u(html: str) -> list[float]:
    return [float(v) for v in re.findall(r'data-u="([^"]+)"', html)]


@pytest.mark.parametrize("method", ["nearest", "idw", "tangent"])
def test_query_page_serves_the_json_api_answer(setup, method):
    c, ids, _, plan = setup
    state = [0.3, -0.4]
    html = c.get(lib_url(c, "/query"), params={"state": state, "method": method}).text
    api = c.post(lib_url(c, "/query").replace("/ui", "", 1), json={"state": state, "method": method}).json()
    assert _served_u(html) == api["u"]
    shown = re.findall(r'<tr><td><a href="[^"]*/trajectories/(\d+)">', html.split('id="neighbours"')[1])
    assert [int(i) for i in shown] == [n["id"] for n in api["neighbors"]]
    weights = [float(w) for w in re.findall(r'data-weight="([^"]+)"', html)]
    assert weights == pytest.approx([n["weight"] for n in api["neighbors"]], abs=0, rel=1e-15)
    assert 'data-in-domain="true"' in html
    assert len(re.findall(r'class="point neighbour"', html)) == len(api["neighbors"])
    if method == "tangent":  # the linear family: tangent is exact
        assert np.allclose(api["u"], plan(np.array(state))[0][0], atol=1e-10)


def test_query_page_outside_the_domain_and_bad_input(setup):
    c, _, _, _ = setup
    html = c.get(lib_url(c, "/query"), params={"state": [5.0, 0.0]}).text
    assert 'data-in-domain="false"' in html and "outside the domain" in html
    r = c.get(lib_url(c, "/query"), params={"state": [0.0]})
    assert r.status_code == 422 and "state: expected 2 values (x1, x2), got 1" in r.text
    r = c.get(lib_url(c, "/query"), params={"state": [0.0, 0.0], "k": "two"})
    assert r.status_code == 422 and "k: expected an integer, got &#39;two&#39;" in r.text
    r = c.get(lib_url(c, "/query"), params={"state": [0.0, 0.0], "method": "<i>"})
    assert r.status_code == 422 and "method: unknown value &#39;&lt;i&gt;&#39;" in r.text and "<i>" not in r.text
    empty = c.get(lib_url(c, "/query")).text  # no state yet: the form at the domain centre, no result
    assert 'id="result"' not in empty and 'value="0.0"' in empty


def test_unknown_library_and_static_files(setup):
    c, _, _, _ = setup
    r = c.get("/ui/libraries/nope")
    assert r.status_code == 404 and r.json()["detail"].startswith("library: unknown library 'nope'")
    r = c.get("/ui/libraries/nope/query")
    assert r.status_code == 404 and r.json()["detail"].startswith("name: unknown library 'nope'")
    js = c.get("/ui/static/ui.js")
    assert js.status_code == 200 and "javascript" in js.headers["content-type"] and "pickFromMap" in js.text
    assert c.get("/ui/static/ui.css").headers["content-type"].startswith("text/css")
    assert c.get("/ui/static/app.py").status_code == 404


def test_a_library_with_no_usable_point_still_shows_its_failures(setup):
    c, _, _, _ = setup
    html = c.get("/ui").text
    row = html.split('data-name="allfail"')[1].split("</tr>")[0]
    assert '<td class="num">4</td>\n<td class="num">0</td>' in row and "failed 4" in row  # 4 points, 0 indexed
    page = c.get("/ui/libraries/allfail")
    assert page.status_code == 200 and "Failed points (4)" in page.text and "4 points, 0 indexed" in page.text
    assert len(marks(page.text).circles) == 4 and 'id="query-link"' not in page.text and "data-pick-url" not in page.text
    r = c.get("/ui/libraries/allfail/query")
    assert r.status_code == 404 and "no usable trajectories" in r.json()["detail"]


def test_only_the_served_libraries_are_shown(setup):
    from server.app import create_app
    from server.settings import Settings

    c, _, _, _ = setup
    with TestClient(create_app(Settings(db=str(c.db), reload_interval_s=0, libraries=["allfail"]))) as only:
        html = only.get("/ui").text
        assert 'data-name="allfail"' in html and "syn&lt;b" not in html
        r = only.get(lib_url(only))
        assert r.status_code == 404 and r.json()["detail"] == f"name: library {NAME!r} is not served; served: allfail"
        assert only.get(lib_url(only, "/trajectories/1")).status_code == 404


def test_overview_and_points_queries_match_the_stored_rows(setup, tmp_path):
    from library_db import NotFound, load_library
    from library_db.ui_queries import library_overview, library_overviews, library_points

    engine = init_db(make_engine(tmp_path / "q.sqlite"))
    ids, _, _ = write_library(engine, "q", tensor_grid(2, 3), failed=(4,))
    o = library_overview(engine, "q")
    assert o.status_counts == {"certified": 8, "failed": 1} and o.n_points == 9 and o.n_usable == 8
    assert o.disturbance_names == ("w",) and o.theta_names == ("theta",)
    assert [x.name for x in library_overviews(engine)] == ["q"]
    p = library_points(engine, "q")
    data = load_library(engine, "q")
    assert p.ids.tolist() == ids and p.status[4] == "failed" and p.message[4] == "synthetic failure"
    keep = [i for i in range(9) if i != 4]
    assert np.array_equal(p.x0[keep], data.x0) and math.isnan(p.worst_case_cost[0])
    with pytest.raises(NotFound, match="library: unknown library 'z'; known: q"):
        library_points(engine, "z")
    with pytest.raises(NotFound, match="library: unknown library 'z'"):
        library_overview(engine, "z")
    engine.dispose()


def test_chart_geometry():
    from server.ui import charts

    assert charts.nice_ticks(-1.5, 1.5) == [-1.0, 0.0, 1.0] and charts.nice_ticks(-1.5, 1.5, n=8) == [-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5]
    assert charts.nice_ticks(0.0, 0.0073) == [0.0, 0.002, 0.004, 0.006]
    assert charts.ramp(0.0) == "#440154" and charts.ramp(1.0) == "#fde725" and charts.ramp(2.0) == "#fde725"
    h = charts.histogram([0.0, 1.0, 1.0, 2.0, float("nan")], x_label="v", bins=2)
    assert h["n"] == 4 and [b["title"].split(": ")[1] for b in h["bars"]] == ["1", "3"]
    assert h["bars"][1]["h"] == pytest.approx(3 * h["bars"][0]["h"], abs=0.02)  # pixels, rounded to 0.01
    assert charts.histogram([float("nan")], x_label="v") is None
    s = charts.scatter([0.0, 1.0], [0.0, 1.0], x_range=(0, 1), y_range=(0, 1), x_label="a", y_label="b", marks=[{}, {}])
    (p, q), box = s["points"], s["box"]
    assert box["x"] < p["cx"] < q["cx"] < box["x"] + box["w"]  # edge points sit inside the padded box
    assert box["y"] < q["cy"] < p["cy"] < box["y"] + box["h"]
