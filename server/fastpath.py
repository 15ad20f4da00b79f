"""Pure ASGI fast path of ``POST /libraries/{name}/query``, the server's hot route.

A well-formed query for a served library is answered here: the body is parsed with
orjson and validated against :class:`server.schemas.QueryRequest` (the same pydantic
model, in the same python mode, FastAPI uses), the index answers, and the JSON bytes
of :mod:`server.encode` go out. Everything else — another route, a body that does
not parse or validate, an unknown library, a query the index refuses — is passed on,
body replayed, to the FastAPI route, whose error handlers write the usual 4xx. So
answers and errors are those of the route; only FastAPI's routing, dependency
resolution and re-encoding are skipped on the success path.

It sits inside the body limit (and the token guard and metrics), so those still apply.
"""

from __future__ import annotations

import orjson
from pydantic import ValidationError

from server.encode import query_json
from server.index import QueryError
from server.schemas import QueryRequest

_JSON = (b"content-type", b"application/json")


def _is_json(headers) -> bool:
    for key, value in headers:
        if key == b"content-type":
            return value.split(b";", 1)[0].strip().lower() == b"application/json"
    return False


class FastQuery:
    """ASGI middleware: answer valid single queries itself, pass everything else to ``app``.

    ``state`` is the app's ``state`` (its ``registry`` appears at start-up), ``metrics``
    the app's :class:`server.middleware.Metrics`, ``route`` the query route (set as
    ``scope["route"]`` for the metrics' route label).
    """

    def __init__(self, app, state, metrics, route=None) -> None:
        self.app = app
        self.state = state
        self.metrics = metrics
        self.route = route

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope.get("method") != "POST" or scope.get("root_path"):
            return await self.app(scope, receive, send)
        parts = scope.get("path", "").split("/")
        if len(parts) != 4 or parts[1] != "libraries" or parts[3] != "query" or not parts[2] or not _is_json(scope.get("headers", ())):
            return await self.app(scope, receive, send)
        chunks = []
        while True:
            message = await receive()
            if message["type"] != "http.request":  # client gone: nothing to answer
                return
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        answer = self._answer(parts[2], body)
        if answer is None:
            replay = [{"type": "http.request", "body": body, "more_body": False}]

            async def replay_receive():
                return replay.pop() if replay else await receive()

            return await self.app(scope, replay_receive, send)
        if self.route is not None:
            scope["route"] = self.route
        await send({"type": "http.response.start", "status": 200, "headers": [_JSON, (b"content-length", str(len(answer)).encode())]})
        await send({"type": "http.response.body", "body": answer})

    def _answer(self, name: str, body: bytes) -> bytes | None:
        registry = getattr(self.state, "registry", None)
        entry = None if registry is None else registry.get(name)
        if entry is None or entry.index is None:
            return None
        try:
            req = QueryRequest.model_validate(orjson.loads(body))
        except (orjson.JSONDecodeError, ValidationError):
            return None
        index = entry.index
        try:
            result = index.query(req.state, k=req.k, t=req.t, method=req.method)
        except QueryError:
            return None
        self.metrics.queries.labels(index.info.name, result.method, "true" if result.in_domain else "false").inc()
        return query_json(result)
