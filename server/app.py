"""FastAPI application: the HTTP contract of the library server.

``create_app(settings)`` wires the pieces: a :class:`server.registry.Registry` loaded
once at start-up and refreshed by a background task (hot reload), pydantic request
and response models on every route, Prometheus metrics, a body-size limit, an optional
API token (:mod:`server.auth`), and error handlers that turn every kind of bad input
into 400/404/413/422 with a ``detail`` string that starts with the offending field
(never a 500).

Query routes are ``async def`` on purpose: an index query is a little numpy, cheaper
than the hop to the thread pool a plain ``def`` route costs. The
trajectory route reads the database and is a plain ``def``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from typing import Annotated

import numpy as np
from fastapi import Depends, FastAPI, HTTPException, Path, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response

from library_db.engine import make_engine
from library_db.migrate import current_revision, head_revision, init_db
from library_db.read import NotFound, get_trajectory
from library_db.trajectory import interpolate
from server.auth import TokenMiddleware
from server.encode import batch_json, query_json
from server.fastpath import FastQuery
from server.index import LibraryIndex, QueryError
from server.middleware import BodyLimitMiddleware, Metrics, MetricsMiddleware
from server.registry import Entry, Registry
from server.schemas import (
    BatchQueryRequest,
    BatchQueryResponse,
    Domain,
    ErrorResponse,
    Health,
    LibraryDetail,
    LibrarySummary,
    MAX_ID,
    QueryRequest,
    QueryResponse,
    TrajectoryResponse,
)
from server.settings import Settings
from server.ui import router as ui_router

log = logging.getLogger("rtlib.server")

BATCH_INLINE = 64  # batches up to this size are answered on the event loop, larger ones in a thread

ERRORS = {401: {"model": ErrorResponse}, 404: {"model": ErrorResponse}, 413: {"model": ErrorResponse}, 422: {"model": ErrorResponse}}
BODY_ERRORS = {400: {"model": ErrorResponse}, **ERRORS}  # 400: a body that is not text (FastAPI cannot decode it)


# ---------------------------------------------------------------- dependencies
# ``async def`` although they never await: FastAPI runs plain-``def`` dependencies in the
# thread pool, one hop each, which costs more than the query itself.
async def get_registry(request: Request) -> Registry:
    return request.app.state.registry


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


RegistryDep = Annotated[Registry, Depends(get_registry)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def _lookup(request: Request, name: str) -> Entry:
    registry: Registry = request.app.state.registry
    entry = registry.get(name)
    if entry is None:
        known = ", ".join(sorted(registry.snapshot.entries)) or "(none)"
        raise HTTPException(404, detail=f"name: unknown library {name!r}; known: {known}")
    return entry


# one level each (not entry → registry → request): every level of FastAPI's dependency
# resolution adds to each request's cost
async def get_entry(name: Annotated[str, Path(description="Library name.")], request: Request) -> Entry:
    return _lookup(request, name)


EntryDep = Annotated[Entry, Depends(get_entry)]


async def get_index(name: Annotated[str, Path(description="Library name.")], request: Request) -> LibraryIndex:
    entry = _lookup(request, name)
    if entry.index is None:
        if entry.n_unserved:
            raise HTTPException(404, detail=f"name: library {entry.info.name!r} has no served trajectories: its "
                                f"{entry.n_unserved} usable ones are not_certified, which this server does not serve "
                                "(rtlib serve --serve-uncertified, or RTLIB_SERVE_UNCERTIFIED=1)")
        raise HTTPException(
            404, detail=f"name: library {entry.info.name!r} has no usable trajectories yet ({entry.info.n_failed} failed)"
        )
    return entry.index


IndexDep = Annotated[LibraryIndex, Depends(get_index)]


# ---------------------------------------------------------------- helpers
def _loc(loc) -> str:
    """('body', 'states', 3, 1) → 'states[3][1]'; the 'body'/'query'/'path' prefix is dropped."""
    parts = [p for p in loc if p not in ("body", "query", "path")] or ["body"]
    out = str(parts[0])
    for p in parts[1:]:
        out += f"[{p}]" if isinstance(p, int) else f".{p}"
    return out


def _summary(entry: Entry) -> dict:
    info = entry.info
    return {
        "name": info.name,
        "system": info.system,
        "solver": info.solver,
        "state_dim": len(info.state_names),
        "control_dim": len(info.control_names),
        "n_trajectories": entry.n_trajectories,
        "horizon": info.horizon,
    }


def _finite_or_none(v) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def _rows(a) -> list | None:
    return None if a is None else np.asarray(a, dtype=float).tolist()


# ---------------------------------------------------------------- app
def create_app(settings: Settings | None = None, *, engine=None) -> FastAPI:
    """Build the app for ``settings`` (the database is read at start-up, not here).

    At start-up a database of an older schema revision is upgraded (Alembic); one with
    no rtlib schema at all is refused.
    """
    settings = settings or Settings()
    metrics = Metrics()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        own_engine = engine is None
        eng = make_engine(settings.db) if own_engine else engine
        revision = await asyncio.to_thread(current_revision, eng)
        if revision is None:
            raise RuntimeError(f"db: {settings.db!r} holds no rtlib library schema (build a library with `rtlib precompute` first)")
        if revision != head_revision():  # a database of an older schema is upgraded, as every writer does
            await asyncio.to_thread(init_db, eng)
            log.info("upgraded the library schema of %s from %s to %s", settings.db, revision, head_revision())
        registry = Registry(eng, options=settings.index_options(), names=settings.libraries,
                            serve_uncertified=settings.serve_uncertified)
        await asyncio.to_thread(_refresh, registry, metrics)
        app.state.registry = registry
        app.state.engine = eng
        task = asyncio.create_task(_watch(registry, metrics, settings.reload_interval_s)) if settings.reload_interval_s > 0 else None
        try:
            yield
        finally:
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            if own_engine:
                eng.dispose()

    app = FastAPI(
        title="rtlib",
        summary="Robust trajectory libraries for receding-horizon control: nearest-trajectory lookup and interpolation.",
        version="0.1.0",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.metrics = metrics

    # ------------------------------------------------------------ error handlers
    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        errors = [{"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")} for e in exc.errors()]
        # a JSON syntax error's loc ends in the character position, not a field
        detail = "; ".join(f"{'body' if e['type'] == 'json_invalid' else _loc(e['loc'])}: {e['msg']}" for e in errors)
        return JSONResponse(status_code=422, content={"detail": detail, "errors": errors})

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException):
        detail = exc.detail
        if exc.status_code == 400 and detail == "There was an error parsing the body":  # FastAPI's words for undecodable bytes
            detail = "body: not valid JSON text (the bytes do not decode)"
        return JSONResponse(status_code=exc.status_code, content={"detail": detail}, headers=getattr(exc, "headers", None))

    @app.exception_handler(QueryError)
    async def _query_error(request: Request, exc: QueryError):
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    # ------------------------------------------------------------ routes
    @app.get("/health", response_model=Health)
    async def health(registry: RegistryDep):
        return {"status": "ok", "libraries": len(registry.snapshot.entries)}

    @app.get("/libraries", response_model=list[LibrarySummary], responses={401: {"model": ErrorResponse}})
    async def libraries(registry: RegistryDep):
        snap = registry.snapshot
        return [_summary(snap.entries[n]) for n in sorted(snap.entries)]

    @app.get("/libraries/{name}", response_model=LibraryDetail, responses=ERRORS)
    async def library(entry: EntryDep):
        info, index = entry.info, entry.index
        return {
            **_summary(entry),
            "state_names": list(info.state_names),
            "control_names": list(info.control_names),
            "domain": Domain(low=list(info.domain_low), high=list(info.domain_high)),
            "config": info.config,
            "variant": info.variant,
            "config_hash": info.config_hash,
            "revision": info.revision,
            "n_failed": info.n_failed,
            "has_sensitivity": bool(index is not None and index.has_sensitivity),
            "default_method": index.default_method if index is not None else "",
            "coverage_radius": index.coverage_radius if index is not None and math.isfinite(index.coverage_radius) else None,
        }

    # the query routes return ready JSON bytes (server.encode): response_model documents the
    # answer in the OpenAPI schema, FastAPI does not re-validate or re-encode it
    @app.post("/libraries/{name}/query", response_model=QueryResponse, responses=BODY_ERRORS)
    async def query(body: QueryRequest, index: IndexDep):
        result = index.query(body.state, k=body.k, t=body.t, method=body.method)
        metrics.queries.labels(index.info.name, result.method, "true" if result.in_domain else "false").inc()
        return Response(query_json(result), media_type="application/json")

    @app.post("/libraries/{name}/query/batch", response_model=BatchQueryResponse, responses=BODY_ERRORS)
    async def query_batch(body: BatchQueryRequest, index: IndexDep):
        n = len(body.states)
        if n > settings.max_batch:
            raise HTTPException(422, detail=f"states: at most {settings.max_batch} states per batch, got {n}")
        if n == 0:
            return Response(batch_json([]), media_type="application/json")
        lengths = {len(s) for s in body.states}
        if len(lengths) != 1:
            bad = next(i for i, s in enumerate(body.states) if len(s) != index.state_dim)
            raise HTTPException(
                422, detail=f"states[{bad}]: expected {index.state_dim} values ({', '.join(index.info.state_names[: index.state_dim])}), got {len(body.states[bad])}"
            )
        states = np.asarray(body.states, dtype=float)
        if n > BATCH_INLINE:  # a big batch would stall every other request on the event loop
            results = await run_in_threadpool(index.query_many, states, k=body.k, t=body.t, method=body.method, field="states")
        else:
            results = index.query_many(states, k=body.k, t=body.t, method=body.method, field="states")
        inside = sum(r.in_domain for r in results)
        method = results[0].method
        metrics.queries.labels(index.info.name, method, "true").inc(inside)
        metrics.queries.labels(index.info.name, method, "false").inc(n - inside)
        if n > BATCH_INLINE:
            return Response(await run_in_threadpool(batch_json, results), media_type="application/json")
        return Response(batch_json(results), media_type="application/json")

    @app.get("/libraries/{name}/trajectories/{id}", response_model=TrajectoryResponse, responses=ERRORS)
    def trajectory(
        entry: EntryDep,
        request: Request,
        settings: SettingsDep,
        id: Annotated[int, Path(ge=1, le=MAX_ID, description="Trajectory id.")],
        samples: Annotated[int | None, Query(ge=2, description="Evaluate on this many uniform times with the trajectory's interpolant.")] = None,
    ):
        if samples is not None and samples > settings.max_samples:
            raise HTTPException(422, detail=f"samples: at most {settings.max_samples}, got {samples}")
        try:
            rec = get_trajectory(request.app.state.engine, entry.info.name, id)
        except NotFound as exc:
            raise HTTPException(404, detail=str(exc)) from None
        t, u, w, theta = rec.t, rec.u, rec.w, rec.theta
        x = rec.x[0] if rec.x else None
        if samples is not None and t is not None:
            intervals = entry.info.intervals
            tt = np.linspace(t[0], t[-1], samples)
            u, w, theta, x = (None if a is None else interpolate(t, a, tt, intervals=intervals) for a in (u, w, theta, x))
            t = tt
        return {
            "id": rec.id,
            "x0": np.asarray(rec.x0, dtype=float).tolist(),
            "status": rec.status,
            "cost": _finite_or_none(rec.cost),
            "worst_case_cost": _finite_or_none(rec.worst_case_cost),
            "gap": _finite_or_none(rec.gap),
            "t": None if t is None else np.asarray(t, dtype=float).tolist(),
            "u": _rows(u),
            "w": _rows(w),
            "theta": _rows(theta),
            "x": _rows(x),
        }

    @app.get("/metrics", response_class=Response, responses={401: {"model": ErrorResponse}})
    async def prometheus_metrics(registry: RegistryDep):
        snap = registry.snapshot
        metrics.libraries.set(len(snap.entries))
        for name, entry in snap.entries.items():
            metrics.trajectories.labels(name).set(entry.n_trajectories)
        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    if settings.api_token is not None:
        _declare_bearer(app)
    app.include_router(ui_router)
    # the last added is outermost: metrics see the 401s and 413s too; a refused token never reads the body;
    # the fast path of the query route is innermost, behind all three
    query_route = next(r for r in app.routes if getattr(r, "path", None) == "/libraries/{name}/query")
    app.add_middleware(FastQuery, state=app.state, metrics=metrics, route=query_route)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    if settings.api_token is not None:
        app.add_middleware(TokenMiddleware, token=settings.api_token.get_secret_value())
    app.add_middleware(MetricsMiddleware, metrics=metrics, routes=lambda: app.routes)
    return app


def app_from_env() -> FastAPI:
    """``create_app`` with settings from ``RTLIB_*`` variables (uvicorn's factory for several workers)."""
    return create_app(Settings())


def _declare_bearer(app: FastAPI) -> None:
    """Say in the OpenAPI schema that every operation but /health needs the bearer token."""
    build = app.openapi

    def openapi():
        if app.openapi_schema is None:
            schema = build()
            schema.setdefault("components", {})["securitySchemes"] = {"bearer": {"type": "http", "scheme": "bearer"}}
            for path, ops in schema["paths"].items():
                for op in ops.values():
                    op["security"] = [] if path == "/health" else [{"bearer": []}]
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi


def _refresh(registry: Registry, metrics: Metrics) -> None:
    if registry.refresh():
        metrics.reloads.inc()


async def _watch(registry: Registry, metrics: Metrics, interval: float) -> None:
    """Hot reload: poll the database's change token; rebuilds run in a worker thread."""
    while True:
        await asyncio.sleep(interval)
        try:
            await asyncio.to_thread(_refresh, registry, metrics)
        except Exception as exc:  # e.g. the database is briefly unreachable: keep serving, retry next poll
            metrics.reload_errors.inc()
            log.error("hot reload poll failed (serving the previous index): %s: %s", type(exc).__name__, exc)
