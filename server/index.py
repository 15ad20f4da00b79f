"""In-memory index of one trajectory library: nearest stored x₀ and blended plans.

The thesis's online step (§6.5: trajectories "computed offline and interpolated
online") is, here: find the k stored initial states nearest the query state (in
domain-scaled units, :mod:`server.neighbors`), then blend their node trajectories.

Methods (request field ``method``):

``nearest``
    The plan of the nearest stored state, unchanged.
``idw``
    Inverse-distance weights ``wᵢ ∝ dᵢ^(−p)`` over the k neighbours (``p`` =
    ``idw_power``) blend the time-aligned node values Σ wᵢ uᵢ(t). All trajectories of a
    library share one LGL time grid, so blending node values blends the interpolants.
``tangent``
    Each neighbour's plan is first moved to the query state to first order with its
    stored sensitivity, uᵢ(t) + Sᵢ(t)(x − x₀ᵢ) with Sᵢ = ∂u/∂x₀, then blended with the
    same weights. Controls are clipped to the library's bounds afterwards: the linear
    correction knows nothing of saturation. The state plan of ``tangent`` is the
    blended state plan of ``idw`` (the library stores no ∂x/∂x₀).

A *feedback* library (config ``problem.feedback``, :mod:`offline.models.feedback`) stores
plans on the lifted state z = (x, x̄) from z(0) = (x₀, x₀); it is keyed and queried by the
plant state x (the first half of its states, domain and distance scale), and its served
``plan.x`` is the full z plan, so a client reads x̄ from its second half. It serves no
``tangent`` (its sensitivities would be with respect to z₀).

``in_domain`` is false when the state lies outside the domain box or when its
nearest stored state is farther than the *coverage radius*: on a tensor grid of
scaled spacing h the farthest any point of a cell is from a grid point is
h·√d/2 (euclidean; h·d/2 manhattan, h/2 chebyshev), so the radius is that with h
the largest nearest-neighbour spacing in the library, times ``coverage_factor``.

Everything that depends only on the library (tree, stacked node arrays, the
interpolation matrix from the nodes to the plan grid) is built once in
:meth:`LibraryIndex.build`; a query allocates only arrays of k × N × m numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from library_db.scale import state_scale
from library_db.trajectory import interpolation_matrix_mesh
from server.neighbors import ScaledNeighbors
from server.options import METHODS, IndexOptions, LibraryInfo, Method

_EXACT = 1e-12  # scaled distance below which a query "is" a stored state
_MAX_SCALED = 1e100  # largest |scaled coordinate| queried: beyond, squared distances overflow (trees find no neighbour)


class QueryError(ValueError):
    """A query the index cannot answer as asked; ``field`` names the request field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass
class QueryResult:
    """Answer to one query; arrays are read-only views or fresh small arrays.

    ``plan_t`` (P,), ``plan_u`` (P, m), ``plan_x`` (P, n); ``u`` (m,) the control at the
    requested time; ``ids``/``distance``/``weight`` (k,) of the neighbours, nearest first
    (distances in domain-scaled units).
    """

    u: np.ndarray
    plan_t: np.ndarray
    plan_u: np.ndarray
    plan_x: np.ndarray
    ids: np.ndarray
    distance: np.ndarray
    weight: np.ndarray
    in_domain: bool
    method: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict in the shape of the HTTP query response."""
        return {
            "u": self.u.tolist(),
            "plan": {"t": self.plan_t.tolist(), "u": self.plan_u.tolist(), "x": self.plan_x.tolist()},
            "neighbors": [
                {"id": i, "distance": d, "weight": w}
                for i, d, w in zip(self.ids.tolist(), self.distance.tolist(), self.weight.tolist())
            ],
            "in_domain": self.in_domain,
        }


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


class LibraryIndex:
    """One library, ready to answer queries; immutable once built (safe to share between threads).

    Build with :meth:`build` (arrays) or :meth:`from_library` (a
    :class:`library_db.read.LibraryData`).
    """

    def __init__(self) -> None:  # use build()/from_library()
        self.info: LibraryInfo
        self.options: IndexOptions
        self.ids: np.ndarray
        self.x0: np.ndarray
        self.t: np.ndarray
        self.u: np.ndarray
        self.x: np.ndarray
        self.sensitivity: np.ndarray | None
        self.neighbors: ScaledNeighbors
        self.coverage_radius: float
        self.plan_t: np.ndarray
        self._plan_matrix: np.ndarray | None
        self._id_pos: dict[int, int]

    # ------------------------------------------------------------------ building
    @classmethod
    def build(
        cls,
        *,
        info: LibraryInfo,
        ids,
        x0,
        t,
        u,
        x,
        sensitivity=None,
        intervals: int = 1,
        u_bounds: tuple | None = None,
        options: IndexOptions | None = None,
    ) -> "LibraryIndex":
        """Index stacked node arrays: ids (n,), x0 (n, d), t (N,), u (n, N, m), x (n, N, d),
        sensitivity (n, N, m, d) or None. ``u_bounds`` = (lb, ub) clip blended controls."""
        self = cls()
        self.options = opt = options or IndexOptions()
        self.info = info
        self.ids = np.asarray(ids, dtype=np.int64).ravel()
        self.x0 = _readonly(x0)
        self.t = _readonly(np.asarray(t, dtype=float).ravel())
        self.u = _readonly(u)
        self.x = _readonly(x)
        n = self.ids.size
        if n < 1:
            raise ValueError(f"ids: library {info.name!r} has no usable trajectories to index")
        d = len(info.domain_low)
        N = self.t.size
        if self.x0.shape != (n, d):
            raise ValueError(f"x0: expected shape {(n, d)}, got {self.x0.shape}")
        if self.u.ndim != 3 or self.u.shape[:2] != (n, N):
            raise ValueError(f"u: expected shape ({n}, {N}, m), got {self.u.shape}")
        if self.x.shape != (n, N, d):
            raise ValueError(f"x: expected shape {(n, N, d)}, got {self.x.shape}")
        m = self.u.shape[2]
        self.sensitivity = None if sensitivity is None else _readonly(sensitivity)
        if self.sensitivity is not None and self.sensitivity.shape != (n, N, m, d):
            raise ValueError(f"sensitivity: expected shape {(n, N, m, d)}, got {self.sensitivity.shape}")
        self.feedback = info.feedback
        if self.feedback is not None:
            if d % 2:
                raise ValueError(f"state_names: a feedback library stores (x, x̄), an even number of states, got {d}")
            d //= 2  # keyed by the plant state x, the first half of z = (x, x̄)
            self.sensitivity = None
        self._names = tuple(info.state_names[:d])
        self._key_x0 = _readonly(self.x0[:, :d])
        self._id_pos = {int(i): p for p, i in enumerate(self.ids.tolist())}
        # Sᵢ x₀ᵢ per trajectory (n, N·m): the tangent blend then needs two small products per query
        self._s_x0 = None if self.sensitivity is None else _readonly(np.einsum("knmd,kd->knm", self.sensitivity, self.x0).reshape(n, -1))

        low = np.asarray(info.domain_low, dtype=float)
        high = np.asarray(info.domain_high, dtype=float)
        # distances in the library's own scale (recorded with it), else the domain's half-widths
        scale = state_scale(low, high, info.state_scale)[:d]
        low, high = low[:d], high[:d]
        self._low, self._high = low, high
        self.neighbors = ScaledNeighbors(
            center=(low + high) / 2, half_width=scale, algorithm=opt.algorithm, metric=opt.metric, leaf_size=opt.leaf_size
        ).fit(self._key_x0)
        self._max_abs = float(_MAX_SCALED * np.min(np.abs(high - low) / 2) - np.max(np.abs((low + high) / 2)))
        geometry = {"euclidean": math.sqrt(d) / 2, "manhattan": d / 2, "chebyshev": 0.5}[opt.metric]
        spacing = self.neighbors.spacing()
        self.coverage_radius = float(opt.coverage_factor * geometry * spacing.max()) * (1 + 1e-9)

        if u_bounds is None:
            self._u_lb = self._u_ub = None
        else:
            lb = np.asarray(u_bounds[0], dtype=float).ravel()
            ub = np.asarray(u_bounds[1], dtype=float).ravel()
            if lb.shape != (m,) or ub.shape != (m,):
                raise ValueError(f"u_bounds: expected {m} lower and upper bounds, got {lb.size} and {ub.size}")
            finite = np.isfinite(lb).any() or np.isfinite(ub).any()
            self._u_lb, self._u_ub = (lb, ub) if finite else (None, None)

        horizon = float(self.t[-1] - self.t[0])
        self._intervals = int(intervals)
        self._nodes = (N - 1) // self._intervals + 1
        if self._intervals * (self._nodes - 1) + 1 != N:
            raise ValueError(f"intervals: {N} node times do not split into {intervals} LGL intervals")
        if opt.plan_samples is None:
            self.plan_t = _readonly(self.t - self.t[0])
            self._plan_matrix = None
        else:
            self.plan_t = _readonly(np.linspace(0.0, horizon, opt.plan_samples))
            self._plan_matrix = _readonly(interpolation_matrix_mesh(self._nodes, self._intervals, horizon, np.asarray(self.plan_t)))
        self._horizon = horizon
        self._row_at = lru_cache(maxsize=1024)(self._row_uncached)
        return self

    @classmethod
    def from_library(cls, data, options: IndexOptions | None = None) -> "LibraryIndex":
        """Index a :class:`library_db.read.LibraryData` (duck-typed: only attributes are read).

        The mesh comes from ``data.intervals``; ``data.u_lb``/``data.u_ub`` (one per
        control, else ignored) clip the ``tangent`` blend.
        """
        lb, ub = np.asarray(data.u_lb, dtype=float).ravel(), np.asarray(data.u_ub, dtype=float).ravel()
        m = len(data.control_names)
        bounds = (lb, ub) if lb.shape == ub.shape == (m,) else None
        info = LibraryInfo.from_library(data)
        if info.nodes is not None and info.intervals * (info.nodes - 1) + 1 != np.asarray(data.t).size:
            raise ValueError(
                f"nodes: library {info.name!r} records {info.intervals} x {info.nodes} LGL nodes but stores {np.asarray(data.t).size} node times"
            )
        return cls.build(
            info=info,
            ids=data.ids,
            x0=data.x0,
            t=data.t,
            u=data.u,
            x=data.x,
            sensitivity=data.sensitivity,
            intervals=info.intervals,
            u_bounds=bounds,
            options=options,
        )

    # ------------------------------------------------------------------ properties
    @property
    def n_trajectories(self) -> int:
        return int(self.ids.size)

    @property
    def state_dim(self) -> int:
        """Values of a query state (the plant's states for a feedback library)."""
        return int(self._key_x0.shape[1])

    @property
    def control_dim(self) -> int:
        return int(self.u.shape[2])

    @property
    def horizon(self) -> float:
        return self._horizon

    @property
    def intervals(self) -> int:
        """LGL intervals of the mesh of the node times."""
        return self._intervals

    @property
    def nodes(self) -> int:
        """LGL nodes per interval."""
        return self._nodes

    @property
    def has_sensitivity(self) -> bool:
        return self.sensitivity is not None

    @property
    def default_method(self) -> str:
        m = self.options.default_method
        return "idw" if m == "tangent" and self.sensitivity is None else m

    def default_k(self, method: str) -> int:
        """Neighbours used by ``method`` when a query gives no ``k`` (before capping at n)."""
        return {"nearest": 1, "idw": self.options.idw_k, "tangent": self.options.tangent_k}[method]

    def position(self, trajectory_id: int) -> int | None:
        """Row of ``trajectory_id`` in the stacked arrays, or None if it is not indexed."""
        return self._id_pos.get(int(trajectory_id))

    # ------------------------------------------------------------------ queries
    def _row_uncached(self, t: float) -> np.ndarray:
        return _readonly(interpolation_matrix_mesh(self._nodes, self._intervals, self._horizon, np.array([t]))[0])

    def _check(self, states: np.ndarray, k: int | None, t: float | None, method: str | None, field: str) -> tuple[int, float, str]:
        d = self.state_dim
        if states.ndim != 2 or states.shape[1] != d:
            got = states.shape[-1] if states.ndim >= 1 else 0
            raise QueryError(field, f"expected {d} values ({', '.join(self._names)}), got {got}")
        if not np.abs(states).max(initial=0.0) <= self._max_abs:  # one test for NaN, inf and too large
            if not np.all(np.isfinite(states)):
                raise QueryError(field, "values must be finite (no NaN or inf)")
            where = f"{field}[{int(np.argmax(np.abs(states).max(axis=1) > self._max_abs))}]" if field == "states" else field
            raise QueryError(where, f"values must be within ±{self._max_abs:.3g} (farther out, domain-scaled distances overflow)")
        method = method or self.default_method
        if method not in METHODS:
            raise QueryError("method", f"unknown value {method!r}; possible values: {', '.join(METHODS)}")
        if method == "tangent" and self.feedback is not None:
            raise QueryError("method", f"library {self.info.name!r} is a feedback library (plans on (x, x̄)); 'tangent' "
                             "is not served for it; use 'idw' or 'nearest'")
        if method == "tangent" and self.sensitivity is None:
            raise QueryError("method", f"'tangent' needs stored sensitivities and library {self.info.name!r} has none; use 'idw' or 'nearest'")
        n = self.n_trajectories
        if k is None:
            k = min(self.default_k(method), n)
        elif isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= n:
            raise QueryError("k", f"must be an integer in [1, {n}] (the library size), got {k!r}")
        if t is None:
            t = 0.0
        elif not (math.isfinite(t) and 0.0 <= t <= self._horizon):
            raise QueryError("t", f"must be in [0, {self._horizon:g}] (the horizon), got {t!r}")
        return int(k), float(t), method

    def _weights(self, dist: np.ndarray, method: str) -> np.ndarray:
        q, k = dist.shape
        if method == "nearest" or k == 1:
            return np.repeat(np.eye(1, k), q, axis=0)  # all weight on the nearest
        w = (np.maximum(dist[:, :1], _EXACT) / np.maximum(dist, _EXACT)) ** self.options.idw_power
        exact = dist[:, 0] <= _EXACT
        if exact.any():
            w[exact] = 0.0
            w[exact, 0] = 1.0
        return w / w.sum(axis=1, keepdims=True)

    def query_many(self, states, *, k: int | None = None, t: float | None = None, method: str | None = None, field: str = "states") -> list[QueryResult]:
        """Answer several states at once (one tree query, vectorised blending)."""
        states = np.asarray(states, dtype=float)
        if states.ndim == 1:
            states = states[None, :]
        k, t, method = self._check(states, k, t, method, field)
        dist, idx = self.neighbors.search(np.ascontiguousarray(self.neighbors.transform(states)), k)
        w = self._weights(dist, method)
        if method == "nearest":
            nodes_u = self.u[idx[:, 0]]
            nodes_x = self.x[idx[:, 0]]
        else:
            nodes_u = np.einsum("qk,qknm->qnm", w, self.u[idx])
            nodes_x = np.einsum("qk,qknd->qnd", w, self.x[idx])
            if method == "tangent":
                dx = states[:, None, :] - self.x0[idx]
                nodes_u += np.einsum("qk,qknmd,qkd->qnm", w, self.sensitivity[idx], dx)
        if self._plan_matrix is None:
            plan_u, plan_x = nodes_u, nodes_x
        else:
            plan_u = np.einsum("pn,qnm->qpm", self._plan_matrix, nodes_u)
            plan_x = np.einsum("pn,qnd->qpd", self._plan_matrix, nodes_x)
        u_now = nodes_u[:, 0, :] if t == 0.0 else np.einsum("n,qnm->qm", self._row_at(t), nodes_u)
        if self._u_lb is not None and method == "tangent":
            plan_u = np.clip(plan_u, self._u_lb, self._u_ub)
            u_now = np.clip(u_now, self._u_lb, self._u_ub)
        inside = np.all((states >= self._low) & (states <= self._high), axis=1) & (dist[:, 0] <= self.coverage_radius)
        ids = self.ids[idx]
        return [
            QueryResult(
                u=u_now[i],
                plan_t=self.plan_t,
                plan_u=plan_u[i],
                plan_x=plan_x[i],
                ids=ids[i],
                distance=dist[i],
                weight=w[i],
                in_domain=bool(inside[i]),
                method=method,
            )
            for i in range(states.shape[0])
        ]

    def query(self, state, *, k: int | None = None, t: float | None = None, method: str | None = None) -> QueryResult:
        """Answer one state (see the module docstring for the methods).

        The same arithmetic as :meth:`query_many` for one state, written with as few
        numpy calls as possible: this is the server's hot path.
        """
        s = np.asarray(state, dtype=float)
        if s.ndim != 1:
            raise QueryError("state", f"expected a flat list of {self.state_dim} numbers")
        k, t, method = self._check(s[None, :], k, t, method, "state")
        nb = self.neighbors
        dist, idx = nb.search(((s - nb.center) * nb._inv)[None, :], k)
        d, i = dist[0], idx[0]
        if d[0] <= _EXACT or method == "nearest" or k == 1:
            w = np.zeros(k)
            w[0] = 1.0
            j = i[0]
            nodes_u, nodes_x = self.u[j], self.x[j]  # read-only views: an exact hit returns the stored plan
            if method == "tangent" and d[0] > _EXACT:
                nodes_u = nodes_u + self.sensitivity[j] @ (s - self.x0[j])
        else:
            w = (d[0] / d) ** self.options.idw_power  # = d^(−p) once normalised, without underflow far away
            w /= w.sum()
            shape_u = self.u.shape[1:]
            nodes_u = (w @ self.u[i].reshape(k, -1)).reshape(shape_u)
            nodes_x = (w @ self.x[i].reshape(k, -1)).reshape(self.x.shape[1:])
            if method == "tangent":
                # Σ wᵢ Sᵢ (x − x₀ᵢ) = (Σ wᵢ Sᵢ) x − Σ wᵢ (Sᵢ x₀ᵢ), with Sᵢ x₀ᵢ precomputed at build
                S = (w @ self.sensitivity[i].reshape(k, -1)).reshape(-1, s.size)
                nodes_u += (S @ s - w @ self._s_x0[i]).reshape(shape_u)
        if self._plan_matrix is None:
            plan_u, plan_x = nodes_u, nodes_x
        else:
            plan_u, plan_x = self._plan_matrix @ nodes_u, self._plan_matrix @ nodes_x
        u_now = nodes_u[0] if t == 0.0 else self._row_at(t) @ nodes_u
        if self._u_lb is not None and method == "tangent":
            plan_u = np.clip(plan_u, self._u_lb, self._u_ub)
            u_now = np.clip(u_now, self._u_lb, self._u_ub)
        inside = bool((s >= self._low).all() and (s <= self._high).all() and d[0] <= self.coverage_radius)
        return QueryResult(
            u=u_now, plan_t=self.plan_t, plan_u=plan_u, plan_x=plan_x, ids=self.ids[i], distance=d, weight=w, in_domain=inside, method=method
        )


__all__ = ["LibraryIndex", "LibraryInfo", "IndexOptions", "QueryResult", "QueryError", "METHODS", "Method"]
