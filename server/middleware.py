"""Pure ASGI middleware: Prometheus request metrics and the request body size limit.

Both are plain ASGI callables rather than Starlette ``BaseHTTPMiddleware``: that one
runs every request through an extra task and memory stream, which costs more than
the whole index query.
"""

from __future__ import annotations

import json
import time

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

# sub-millisecond buckets: an index query is far cheaper than the HTTP around it
LATENCY_BUCKETS = (25e-6, 50e-6, 100e-6, 250e-6, 500e-6, 1e-3, 2.5e-3, 5e-3, 10e-3, 25e-3, 50e-3, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0)


class Metrics:
    """The server's Prometheus collectors, in their own registry (one per app)."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        self.requests = Counter(
            "rtlib_http_requests", "HTTP requests by route template, method and status.", ("route", "method", "status"), registry=self.registry
        )
        self.latency = Histogram(
            "rtlib_http_request_duration_seconds",
            "Wall time from the first byte of the request to the last byte of the response, per route.",
            ("route", "method"),
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.queries = Counter(
            "rtlib_queries", "Answered states by library, method and in_domain flag.", ("library", "method", "in_domain"), registry=self.registry
        )
        self.libraries = Gauge("rtlib_libraries", "Libraries served.", registry=self.registry)
        self.trajectories = Gauge("rtlib_library_trajectories", "Indexed trajectories per library.", ("library",), registry=self.registry)
        self.reloads = Counter("rtlib_index_reloads", "Snapshots published by the hot reload.", registry=self.registry)
        self.reload_errors = Counter("rtlib_index_reload_errors", "Failed database polls or library loads.", registry=self.registry)


class MetricsMiddleware:
    """Count and time every HTTP request under its route template (``/libraries/{name}/query``)."""

    def __init__(self, app, metrics: Metrics, routes=None) -> None:
        self.app = app
        self.metrics = metrics
        self.routes = routes  # callable returning the app's routes, for requests rejected before routing

    def _template(self, scope) -> str:
        route = scope.get("route")
        if route is not None:
            return route.path
        # e.g. a 413 from the body limit or a 401: find the route the request was aimed at
        return _find_template(self.routes() if self.routes is not None else (), scope)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        start = time.perf_counter()
        status = 500

        async def send_wrapper(message):
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            template = self._template(scope)
            method = scope.get("method", "")
            self.metrics.requests.labels(template, method, str(status)).inc()
            self.metrics.latency.labels(template, method).observe(time.perf_counter() - start)


def _find_template(routes, scope) -> str:
    """Path template of the route ``scope`` fully matches, looking into included routers
    (which have no path of their own); unmatched paths share one label, so scanners
    cannot blow up the label set."""
    from starlette.routing import Match

    for candidate in routes:
        match, _ = candidate.matches(scope)
        if match != Match.FULL:
            continue
        path = getattr(candidate, "path", None)
        if path is not None:
            return path
        inner = getattr(getattr(candidate, "original_router", candidate), "routes", None)
        if inner is not None:
            found = _find_template(inner, scope)
            if found != "<unmatched>":
                return found
    return "<unmatched>"


async def _send_json(send, status: int, body: dict) -> None:
    data = json.dumps(body).encode()
    await send({"type": "http.response.start", "status": status, "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode())]})
    await send({"type": "http.response.body", "body": data})


class BodyLimitMiddleware:
    """Reject request bodies above ``max_bytes`` with 413 before the app parses them.

    A declared ``Content-Length`` is checked up front; a chunked body is read (up to
    the limit) and replayed to the app, so the app never sees more than the limit.
    """

    def __init__(self, app, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = int(max_bytes)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope.get("method") in ("GET", "HEAD", "OPTIONS"):
            return await self.app(scope, receive, send)
        detail = f"body: request body larger than {self.max_bytes} bytes"
        length = None
        for key, value in scope.get("headers", ()):
            if key == b"content-length":
                length = value
                break
        if length is not None:
            if not length.isdigit():
                return await _send_json(send, 400, {"detail": "content-length: not a non-negative integer"})
            if int(length) > self.max_bytes:
                return await _send_json(send, 413, {"detail": detail})
            return await self.app(scope, receive, send)
        chunks, size = [], 0
        while True:
            message = await receive()
            if message["type"] != "http.request":
                break
            size += len(message.get("body", b""))
            if size > self.max_bytes:
                return await _send_json(send, 413, {"detail": detail})
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        replay = [{"type": "http.request", "body": b"".join(chunks), "more_body": False}]

        async def replay_receive():
            return replay.pop() if replay else await receive()

        return await self.app(scope, replay_receive, send)
