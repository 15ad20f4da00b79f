"""API token: ``Authorization: Bearer <token>`` on every route but ``/health``.

A pure ASGI middleware (as the others in :mod:`server.middleware`), so the check also
covers unmatched paths, ``/docs``, ``/openapi.json`` and ``/metrics``, and a refused
request never reaches the body parser. Tokens are compared in constant time.

Browsers cannot set a header when they navigate, so the ``/ui`` pages also accept a
cookie: ``POST /ui/login`` (a form; the token travels in the body, which access logs
do not record, never in the URL, which they do) sets an ``HttpOnly``,
``SameSite=Strict`` cookie scoped to ``/ui``. The cookie holds an HMAC of the token,
not the token. A ``/ui`` page asked for without a valid cookie answers 401 with the
login form.
"""

from __future__ import annotations

import hashlib
import hmac
import html
import ipaddress
import json
from urllib.parse import parse_qs

AUTH_MISSING = "authorization: missing API token (send 'Authorization: Bearer <token>')"
AUTH_WRONG = "authorization: wrong API token"
COOKIE = "rtlib_session"
OPEN_PATHS = ("/health",)
LOGIN_PATH = "/ui/login"
_MAX_FORM_BYTES = 16 * 1024


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback IP addresses (127.0.0.0/8, ::1); a host name
    other than ``localhost`` may resolve anywhere, so it is not loopback."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def session_value(token: str) -> str:
    """The /ui cookie's value for ``token``: an HMAC, so the cookie is not the token."""
    return hmac.new(token.encode(), b"rtlib /ui session", hashlib.sha256).hexdigest()


def _login_page(next_path: str, message: str = "") -> bytes:
    note = f'<p class="error">{html.escape(message)}</p>' if message else ""
    return (
        '<!doctype html><html lang="en"><head><meta charset="utf-8"><title>Sign in · rtlib</title>'
        '<link rel="icon" href="data:,"></head><body><main><h1>rtlib</h1>'
        f"<p>This server needs its API token.</p>{note}"
        f'<form method="post" action="{LOGIN_PATH}">'
        f'<input type="hidden" name="next" value="{html.escape(next_path, quote=True)}">'
        '<label>API token <input type="password" name="token" autocomplete="current-password" required></label> '
        '<button type="submit">Sign in</button></form></main></body></html>'
    ).encode()


async def _send(send, status: int, body: bytes, content_type: bytes, extra: list | None = None) -> None:
    headers = [(b"content-type", content_type), (b"content-length", str(len(body)).encode())] + (extra or [])
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def _safe_next(value: str) -> str:
    """Only a path under /ui (no scheme, no host, no ``//``): never an open redirect."""
    return value if value.startswith("/ui") and not value.startswith("//") and "\\" not in value and ":" not in value.split("?")[0] else "/ui"


class TokenMiddleware:
    """Refuse requests without the API token with 401 (see the module docstring)."""

    def __init__(self, app, token: str) -> None:
        self.app = app
        self._header = f"Bearer {token}".encode()
        self._token = token.encode()
        self._session = session_value(token).encode()

    def _headers(self, scope) -> tuple[bytes | None, bytes | None]:
        auth = cookie = None
        for key, value in scope.get("headers", ()):
            if key == b"authorization":
                auth = value
            elif key == b"cookie":
                cookie = value
        return auth, cookie

    def _cookie_ok(self, cookie: bytes | None) -> bool:
        if not cookie:
            return False
        for part in cookie.split(b";"):
            name, _, value = part.strip().partition(b"=")
            if name == COOKIE.encode() and hmac.compare_digest(value, self._session):
                return True
        return False

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        path = scope.get("path", "")
        if path in OPEN_PATHS:
            return await self.app(scope, receive, send)
        auth, cookie = self._headers(scope)
        if auth is not None and hmac.compare_digest(auth, self._header):
            return await self.app(scope, receive, send)
        is_ui = path == "/ui" or path.startswith("/ui/")
        if path == LOGIN_PATH:
            return await self._login(scope, receive, send)
        if is_ui and self._cookie_ok(cookie):
            return await self.app(scope, receive, send)
        if is_ui and scope.get("method") in ("GET", "HEAD") and auth is None:
            query = scope.get("query_string", b"").decode("latin-1")
            return await _send(send, 401, _login_page(path + (f"?{query}" if query else "")), b"text/html; charset=utf-8")
        detail = AUTH_MISSING if auth is None else AUTH_WRONG
        await _send(send, 401, json.dumps({"detail": detail}).encode(), b"application/json", [(b"www-authenticate", b"Bearer")])

    async def _login(self, scope, receive, send):
        if scope.get("method") != "POST":
            return await _send(send, 200, _login_page("/ui"), b"text/html; charset=utf-8")
        body, more = b"", True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                return
            body += message.get("body", b"")
            more = message.get("more_body", False)
            if len(body) > _MAX_FORM_BYTES:
                return await _send(send, 413, json.dumps({"detail": f"body: login form larger than {_MAX_FORM_BYTES} bytes"}).encode(), b"application/json")
        form = parse_qs(body.decode("utf-8", "replace"), keep_blank_values=True)
        token = form.get("token", [""])[0].encode()
        target = _safe_next(form.get("next", ["/ui"])[0])
        if not hmac.compare_digest(token, self._token):
            return await _send(send, 401, _login_page(target, "Wrong token."), b"text/html; charset=utf-8")
        cookie = f"{COOKIE}={self._session.decode()}; Path=/ui; HttpOnly; SameSite=Strict".encode()
        await _send(send, 303, b"", b"text/plain", [(b"location", target.encode("latin-1", "replace")), (b"set-cookie", cookie)])
