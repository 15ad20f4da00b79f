"""HTTP client for the rtlib library server (its routes: the server's OpenAPI page at ``/docs``).

:class:`LibraryClient` wraps one persistent :class:`httpx.Client` (connection reuse
matters: library RHC may query every control step, and a fresh TCP handshake per
query would dominate its per-step time). Results are pydantic models that mirror the
server's JSON contract; 4xx answers raise :class:`LibraryRequestError` carrying the
server's ``detail``; connection failures are retried with exponential backoff, since
a server that is starting (or restarting to swap in a new index) refuses connections
for a moment.
"""

from __future__ import annotations

import os
import time
from typing import Any, Literal

import httpx
import numpy as np
import orjson
from pydantic import BaseModel, ConfigDict, Field

QueryMethod = Literal["nearest", "idw", "tangent"]


class _Result(BaseModel):
    # Unknown fields from a newer server are ignored, not fatal: the client only
    # promises the documented contract.
    model_config = ConfigDict(extra="ignore", frozen=True)


class Health(_Result):
    """``GET /health``."""

    status: str = Field(description="'ok' when the server is serving.")
    libraries: int = Field(description="Number of libraries loaded.")


class Domain(_Result):
    low: list[float] = Field(description="Lower corner of the library's state domain.")
    high: list[float] = Field(description="Upper corner of the library's state domain.")


class LibrarySummary(_Result):
    """One entry of ``GET /libraries``."""

    name: str
    system: str
    solver: str
    state_dim: int
    control_dim: int
    n_trajectories: int
    horizon: float


class LibraryInfo(LibrarySummary):
    """``GET /libraries/{name}``: the summary plus names, domain and the problem config."""

    state_names: list[str]
    control_names: list[str]
    domain: Domain
    config: dict[str, Any] = Field(default_factory=dict, description="The library's ProblemSpec as JSON.")


class Plan(_Result):
    """The blended plan from the query state; ``t`` starts at 0."""

    t: list[float]
    u: list[list[float]]
    x: list[list[float]]

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, u, x) as float arrays of shapes (N,), (N, m), (N, n)."""
        return np.asarray(self.t, float), np.asarray(self.u, float), np.asarray(self.x, float)


class Neighbor(_Result):
    id: int
    distance: float
    weight: float


class QueryResult(_Result):
    """``POST /libraries/{name}/query``."""

    u: list[float] = Field(description="Control to apply now at the query state.")
    plan: Plan
    neighbors: list[Neighbor]
    in_domain: bool

    @property
    def u_array(self) -> np.ndarray:
        return np.asarray(self.u, dtype=float)


class BatchResult(_Result):
    results: list[QueryResult]


class Trajectory(_Result):
    """``GET /libraries/{name}/trajectories/{id}``; non-finite numbers arrive as ``None``."""

    id: int
    x0: list[float]
    status: str
    cost: float | None = None
    worst_case_cost: float | None = None
    gap: float | None = None
    t: list[float]
    u: list[list[float]]
    w: list[list[float]]
    theta: list[list[float]]
    x: list[list[float]]


class LibraryClientError(Exception):
    """Base class of the client's errors."""


class LibraryRequestError(LibraryClientError):
    """The server answered with an error status; ``detail`` is its explanation.

    Attributes
    ----------
    status_code:
        HTTP status (401 missing or wrong API token, 404 unknown library/trajectory, 422 bad
        input, 413 body too large, ...).
    detail:
        The server's ``detail`` field (a string, or FastAPI's list of validation errors).
    """

    def __init__(self, status_code: int, detail: Any, method: str, url: str):
        self.status_code = status_code
        self.detail = detail
        self.method = method
        self.url = url
        super().__init__(f"{method} {url} -> {status_code}: {detail}")


class LibraryConnectionError(LibraryClientError):
    """The server could not be reached after all retries."""


_RETRYABLE = (httpx.ConnectError, httpx.ConnectTimeout, httpx.RemoteProtocolError, httpx.ReadError)


class LibraryClient:
    """Typed client of one rtlib server.

    Parameters
    ----------
    base_url:
        e.g. ``"http://127.0.0.1:8000"``.
    timeout:
        Per-request timeout in seconds.
    retries:
        How many times a request is retried after a connection error (not after an
        HTTP error answer: those are the server's decision and are raised at once).
    backoff:
        First retry delay in seconds; it doubles on every further retry.
    transport:
        Optional httpx transport (e.g. ``httpx.ASGITransport(app)`` to talk to an app
        in-process).
    token:
        The server's API token, sent as ``Authorization: Bearer <token>`` on every
        request; default the ``RTLIB_API_TOKEN`` environment variable (none if unset).
    """

    def __init__(
        self,
        base_url: str,
        timeout: float = 5.0,
        retries: int = 3,
        backoff: float = 0.05,
        transport: httpx.BaseTransport | None = None,
        token: str | None = None,
    ):
        if retries < 0:
            raise ValueError(f"retries: must be >= 0, got {retries}")
        if not timeout > 0:
            raise ValueError(f"timeout: must be > 0, got {timeout}")
        if backoff < 0:
            raise ValueError(f"backoff: must be >= 0, got {backoff}")
        self.base_url = base_url.rstrip("/")
        self.retries = retries
        self.backoff = backoff
        self.attempts = 0  # total HTTP attempts made, for tests and diagnostics
        token = token if token is not None else os.environ.get("RTLIB_API_TOKEN") or None
        headers = {"Authorization": f"Bearer {token}"} if token else None
        self._http = httpx.Client(base_url=self.base_url, timeout=timeout, transport=transport, headers=headers)

    # -- plumbing ---------------------------------------------------------------
    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "LibraryClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _request(self, method: str, path: str, **kwargs) -> Any:
        delay = self.backoff
        for attempt in range(self.retries + 1):
            self.attempts += 1
            try:
                response = self._http.request(method, path, **kwargs)
            except _RETRYABLE as exc:
                if attempt == self.retries:
                    raise LibraryConnectionError(
                        f"{method} {self.base_url}{path}: {type(exc).__name__}: {exc} "
                        f"(after {self.retries + 1} attempts)"
                    ) from exc
                time.sleep(delay)
                delay *= 2.0
                continue
            if response.status_code >= 400:
                try:
                    detail = response.json().get("detail", response.text)
                except (ValueError, AttributeError):
                    detail = response.text
                raise LibraryRequestError(response.status_code, detail, method, f"{self.base_url}{path}")
            try:
                return orjson.loads(response.content)
            except orjson.JSONDecodeError as exc:
                raise LibraryRequestError(response.status_code, f"the answer is not JSON ({exc})", method,
                                          f"{self.base_url}{path}") from exc
        raise AssertionError("unreachable")  # pragma: no cover

    @staticmethod
    def _state(state, field: str = "state") -> list[float]:
        arr = np.asarray(state, dtype=float)
        if arr.ndim != 1:
            raise ValueError(f"{field}: expected a 1-D list of numbers, got shape {arr.shape}")
        # Non-finite values are not valid JSON; the server is the judge of everything
        # else (length, domain), so we only refuse what cannot be sent.
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{field}: values must be finite, got {arr.tolist()}")
        return arr.tolist()

    # -- API ----------------------------------------------------------------------
    def health(self) -> Health:
        return Health.model_validate(self._request("GET", "/health"))

    def libraries(self) -> list[LibrarySummary]:
        return [LibrarySummary.model_validate(d) for d in self._request("GET", "/libraries")]

    def library(self, name: str) -> LibraryInfo:
        return LibraryInfo.model_validate(self._request("GET", f"/libraries/{name}"))

    def query(
        self,
        name: str,
        state,
        k: int | None = None,
        method: QueryMethod | None = None,
        t: float | None = None,
    ) -> QueryResult:
        """Control now and the blended plan from ``state`` (optionally ``k`` neighbours)."""
        body: dict[str, Any] = {"state": self._state(state)}
        if k is not None:
            body["k"] = k
        if method is not None:
            body["method"] = method
        if t is not None:
            body["t"] = t
        return QueryResult.model_validate(self._request("POST", f"/libraries/{name}/query", json=body))

    def query_batch(self, name: str, states) -> list[QueryResult]:
        rows = [self._state(s, f"states[{i}]") for i, s in enumerate(states)]
        data = self._request("POST", f"/libraries/{name}/query/batch", json={"states": rows})
        return BatchResult.model_validate(data).results

    def trajectory(self, name: str, id: int, samples: int | None = None) -> Trajectory:
        params = {"samples": samples} if samples is not None else None
        return Trajectory.model_validate(self._request("GET", f"/libraries/{name}/trajectories/{id}", params=params))

    def wait_until_healthy(self, timeout: float = 30.0, interval: float = 0.1) -> Health:
        """Poll ``/health`` until it answers ``ok`` or ``timeout`` seconds pass."""
        deadline = time.monotonic() + timeout
        last: Exception | None = None
        while time.monotonic() < deadline:
            try:
                h = Health.model_validate(self._http.get("/health").json())
                if h.status == "ok":
                    return h
            except (httpx.HTTPError, ValueError) as exc:
                last = exc
            time.sleep(interval)
        raise LibraryConnectionError(f"{self.base_url}/health not ok within {timeout} s (last error: {last})")


__all__ = [
    "BatchResult",
    "Domain",
    "Health",
    "LibraryClient",
    "LibraryClientError",
    "LibraryConnectionError",
    "LibraryInfo",
    "LibraryRequestError",
    "LibrarySummary",
    "Neighbor",
    "Plan",
    "QueryResult",
    "Trajectory",
]
