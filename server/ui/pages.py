"""HTML pages under ``/ui``: libraries, one library, one trajectory, a live query.

Every page is rendered on the server from the same objects the JSON routes use: the
database engine (``app.state.engine``) for stored points and trajectories, and the
registry's in-memory index (``app.state.registry``) for queries, so a query page shows
exactly what ``POST /libraries/{name}/query`` answers. Charts are SVG drawn here
(:mod:`server.ui.charts`); Jinja's autoescaping escapes every name and message. The
one script (``static/ui.js``) only turns a click on a map into a state and navigates.

The pages send no requests to the JSON API, so there is no token header to forward: an
API-token dependency goes on this router as on the JSON routes (a browser, which cannot
set headers when it navigates, would present the token as a cookie).
"""

from __future__ import annotations

import math
from urllib.parse import quote
from pathlib import Path
from typing import Annotated

import numpy as np
from fastapi import APIRouter, HTTPException, Path as PathParam, Query, Request
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.templating import Jinja2Templates

from server.schemas import MAX_ID
from server.ui import charts

HERE = Path(__file__).parent
STATIC = {"ui.css": "text/css", "ui.js": "text/javascript"}
COLOUR_BY = ("status", "gap")
METHODS = ("nearest", "idw", "tangent")

templates = Jinja2Templates(directory=str(HERE / "templates"))
templates.env.filters["num"] = charts.fmt
templates.env.filters["q"] = lambda name: quote(name, safe="")  # a library name as one path segment
router = APIRouter(prefix="/ui", include_in_schema=False)


def _engine(request: Request):
    return request.app.state.engine


def _registry(request: Request):
    return request.app.state.registry


def _served(request: Request, name: str):
    """The registry entry of ``name``, or 404 naming the known libraries."""
    registry = _registry(request)
    entry = registry.get(name)
    if entry is None:
        known = ", ".join(sorted(registry.snapshot.entries)) or "(none)"
        raise HTTPException(404, detail=f"name: unknown library {name!r}; known: {known}")
    return entry


def _stored(request: Request, name: str):
    """The registry entry of ``name`` or None (stored but not indexed, e.g. every point failed);
    404 when the server is told not to serve ``name``. The database lookup 404s unknown names."""
    registry = _registry(request)
    if "\x00" in name:  # no database stores such a name, and PostgreSQL refuses it as a parameter
        raise HTTPException(404, detail=f"name: unknown library {name!r}")
    if registry.names is not None and name not in registry.names:
        raise HTTPException(404, detail=f"name: library {name!r} is not served; served: {', '.join(sorted(registry.names))}")
    return registry.get(name)


def _page(request: Request, template: str, status_code: int = 200, **context) -> HTMLResponse:
    return templates.TemplateResponse(request, template, context, status_code=status_code)


def _axis(value: int | None, default: int, d: int, field: str) -> int:
    if value is None:
        return min(default, d - 1)
    if not 0 <= value < d:
        raise HTTPException(422, detail=f"{field}: state axis must be in [0, {d - 1}], got {value}")
    return value


def _coverage_map(points, ax: int, ay: int, *, colour: str, href=None, highlight=None) -> dict:
    """Scatter of the stored x₀ projected on state axes (ax, ay), one mark per stored point."""
    names = points.state_names
    gaps = points.gap[np.isfinite(points.gap)]
    glo, ghi = (float(gaps.min()), float(gaps.max())) if gaps.size else (0.0, 0.0)
    highlight = highlight or {}
    marks = []
    for i, tid in enumerate(points.ids.tolist()):
        st, g = points.status[i], float(points.gap[i])
        if colour == "gap":
            c = charts.ramp(0.5 if ghi <= glo else (g - glo) / (ghi - glo)) if math.isfinite(g) else charts.OTHER_COLOUR
        else:
            c = charts.STATUS_COLOURS.get(st, charts.OTHER_COLOUR)
        x0 = ", ".join(charts.fmt(v) for v in points.x0[i])
        marks.append(
            {
                "id": tid,
                "status": st,
                "colour": c,
                "href": href(tid) if href else None,
                "state": [float(v) for v in points.x0[i]],
                "title": f"#{tid} {st} x0=({x0}) gap={charts.fmt(g)}",
                "ring": highlight.get(tid),
            }
        )
    x = points.x0[:, ax] if points.n_points else np.zeros(0)
    y = points.x0[:, ay] if points.n_points else np.zeros(0)
    chart = charts.scatter(
        x,
        y,
        x_range=(float(points.domain_low[ax]), float(points.domain_high[ax])),
        y_range=(float(points.domain_low[ay]), float(points.domain_high[ay])),
        x_label=names[ax],
        y_label=names[ay],
        marks=marks,
    )
    chart["ax"], chart["ay"] = ax, ay
    frame = chart["frame"]
    lo, hi = points.domain_low, points.domain_high
    chart["domain"] = {
        "x": min(frame.px(lo[ax]), frame.px(hi[ax])),
        "y": min(frame.py(lo[ay]), frame.py(hi[ay])),
        "w": abs(frame.px(hi[ax]) - frame.px(lo[ax])),
        "h": abs(frame.py(hi[ay]) - frame.py(lo[ay])),
    }
    if colour == "gap":
        chart["legend"] = [{"colour": charts.ramp(f), "label": charts.fmt(glo + f * (ghi - glo))} for f in (0.0, 0.5, 1.0)] if gaps.size else []
        chart["legend"].append({"colour": charts.OTHER_COLOUR, "label": "no gap"})
    else:
        present = sorted(set(points.status))
        chart["legend"] = [{"colour": charts.STATUS_COLOURS.get(s, charts.OTHER_COLOUR), "label": s} for s in present]
    return chart


def _points(request: Request, name: str):
    from library_db import NotFound
    from library_db.ui_queries import library_points

    try:
        return library_points(_engine(request), name)
    except NotFound as exc:
        raise HTTPException(404, detail=str(exc)) from None


# ---------------------------------------------------------------- routes
@router.get("", response_class=HTMLResponse)
def libraries_page(request: Request):
    from library_db.ui_queries import library_overviews

    registry = _registry(request)
    served = registry.snapshot.entries
    rows = [
        {"o": o, "entry": served.get(o.name), "error": registry.errors.get(o.name)}
        for o in library_overviews(_engine(request))
        if registry.names is None or o.name in registry.names
    ]
    return _page(request, "libraries.html", rows=rows, status_colours=charts.STATUS_COLOURS)


@router.get("/static/{filename}")
def static_file(filename: str):
    if filename not in STATIC:
        raise HTTPException(404, detail=f"filename: no static file {filename!r}; known: {', '.join(STATIC)}")
    return FileResponse(HERE / "static" / filename, media_type=STATIC[filename])


@router.get("/libraries/{name}", response_class=HTMLResponse)
def library_page(
    request: Request,
    name: str,
    ax: Annotated[int | None, Query(description="State index on the map's horizontal axis.")] = None,
    ay: Annotated[int | None, Query(description="State index on the map's vertical axis.")] = None,
    colour: Annotated[str, Query(description="Colour the map by 'status' or 'gap'.")] = "status",
):
    from library_db.ui_queries import library_overview

    entry = _stored(request, name)
    points = _points(request, name)
    overview = library_overview(_engine(request), name)
    d = len(points.state_names)
    ax, ay = _axis(ax, 0, d, "ax"), _axis(ay, 1, d, "ay")
    if colour not in COLOUR_BY:
        raise HTTPException(422, detail=f"colour: unknown value {colour!r}; possible values: {', '.join(COLOUR_BY)}")
    base = request.url_for("library_page", name=quote(name, safe="")).path
    cmap = _coverage_map(points, ax, ay, colour=colour, href=lambda tid: f"{base}/trajectories/{tid}")
    failed = [
        {"id": tid, "x0": points.x0[i], "message": points.message[i]}
        for i, tid in enumerate(points.ids.tolist())
        if points.status[i] == "failed"
    ]
    return _page(
        request,
        "library.html",
        o=overview,
        entry=entry,
        points=points,
        cmap=cmap,
        colour=colour,
        colour_by=COLOUR_BY,
        center=[(a + b) / 2 for a, b in zip(points.domain_low.tolist(), points.domain_high.tolist())],
        hist_worst=charts.histogram(points.worst_case_cost, x_label="worst-case cost"),
        hist_gap=charts.histogram(points.gap, x_label="certified gap"),
        failed=failed,
    )


@router.get("/libraries/{name}/trajectories/{id}", response_class=HTMLResponse)
def trajectory_page(request: Request, name: str, id: Annotated[int, PathParam(ge=1, le=MAX_ID)]):
    from library_db import NotFound, get_trajectory
    from library_db.ui_queries import library_overview

    _stored(request, name)
    try:
        rec = get_trajectory(_engine(request), name, id)
    except NotFound as exc:
        raise HTTPException(404, detail=str(exc)) from None
    o = library_overview(_engine(request), name)

    def chart(values, names, label):
        if values is None or rec.t is None:
            return None
        values = np.asarray(values, dtype=float).reshape(len(rec.t), -1)
        labels = [names[j] if j < len(names) else f"{label}[{j}]" for j in range(values.shape[1])]
        return charts.line_chart(rec.t, [(labels[j], values[:, j]) for j in range(values.shape[1])], y_label=label)

    plots = [
        ("state x (nominal model)", chart(rec.x[0] if rec.x else None, o.state_names, "x")),
        ("control u", chart(rec.u, o.control_names, "u")),
        ("disturbance w", chart(rec.w, o.disturbance_names, "w")),
        ("parameter θ", chart(rec.theta, o.theta_names, "θ")),
    ]
    return _page(request, "trajectory.html", o=o, rec=rec, plots=[(title, c) for title, c in plots if c is not None])


@router.get("/libraries/{name}/query", response_class=HTMLResponse)
def query_page(
    request: Request,
    name: str,
    state: Annotated[list[float] | None, Query(description="Query state, one value per state (repeat the parameter).")] = None,
    method: Annotated[str | None, Query(description="nearest, idw or tangent; empty: the server's default.")] = None,
    k: Annotated[str | None, Query(description="Neighbours to blend; empty: the method's default.")] = None,
    t: Annotated[str | None, Query(description="Time into the plan; empty: 0.")] = None,
    ax: Annotated[int | None, Query()] = None,
    ay: Annotated[int | None, Query()] = None,
):
    from server.index import QueryError

    entry = _served(request, name)
    index = entry.index
    if index is None:
        raise HTTPException(404, detail=f"name: library {name!r} has no usable trajectories yet ({entry.info.n_failed} failed)")
    points = _points(request, name)
    d = index.state_dim
    ax, ay = _axis(ax, 0, d, "ax"), _axis(ay, 1, d, "ay")
    method = method or None
    center = [(a + b) / 2 for a, b in zip(entry.info.domain_low, entry.info.domain_high)]
    result, error, form_state = None, None, list(state) if state else center
    if state is not None:
        try:
            kk = _optional_number(k, int, "k")
            tt = _optional_number(t, float, "t")
            result = index.query(np.asarray(state, dtype=float), k=kk, t=tt, method=method)
        except QueryError as exc:
            error = str(exc)
    highlight = {} if result is None else dict(zip(result.ids.tolist(), result.weight.tolist()))
    cmap = _coverage_map(points, ax, ay, colour="status", highlight=highlight)
    frame = cmap["frame"]
    context = dict(o=entry.info, index=index, cmap=cmap, form_state=form_state, method=method, k=k or "", t=t or "", methods=METHODS, error=error)
    if result is not None:
        s = np.asarray(state, dtype=float)
        pos = {tid: p for p, tid in enumerate(points.ids.tolist())}
        neighbours = [
            {"id": tid, "distance": dist, "weight": w, "x0": points.x0[pos[tid]].tolist() if tid in pos else []}
            for tid, dist, w in zip(result.ids.tolist(), result.distance.tolist(), result.weight.tolist())
        ]
        cmap["query"] = {"cx": frame.px(s[ax]), "cy": frame.py(s[ay])}
        cmap["links"] = [
            {"x": frame.px(n["x0"][ax]), "y": frame.py(n["x0"][ay]), "w": round(1 + 4 * n["weight"], 2)} for n in neighbours if n["x0"]
        ]
        plan_u = charts.line_chart(result.plan_t, [(c, result.plan_u[:, j]) for j, c in enumerate(entry.info.control_names)], y_label="u")
        plan_x = charts.line_chart(result.plan_t, [(c, result.plan_x[:, j]) for j, c in enumerate(entry.info.state_names)], y_label="x")
        context.update(result=result, neighbours=neighbours, plan_u=plan_u, plan_x=plan_x)
    return _page(request, "query.html", status_code=422 if error else 200, **context)


def _optional_number(text: str | None, kind, field: str):
    """An empty form field is 'not given'; anything else must parse as ``kind``."""
    if text is None or text.strip() == "":
        return None
    try:
        return kind(text)
    except ValueError:
        from server.index import QueryError

        raise QueryError(field, f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None


__all__ = ["router", "templates"]
