"""The stored-trajectory format: LGL meshes and evaluating a stored plan at any time.

A stored plan holds its values at the nodes of a mesh of equal Legendre–Gauss–Lobatto
intervals on [0, T] (thesis §4.3). On one interval with N nodes τ₁ = −1 < … < τ_N = 1
(±1 and the roots of P'_{N−1}) the plan is the polynomial through its node values,
evaluated by barycentric Lagrange interpolation; neighbouring intervals share their end
node, so K intervals of N nodes give K(N − 1) + 1 distinct node values.

Only numpy: the server evaluates plans with this module and needs no solver code.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre as npleg


@lru_cache(maxsize=64)
def _lgl_nodes_cached(n: int) -> np.ndarray:
    nodes = _lgl_nodes(n)
    nodes.flags.writeable = False
    return nodes


def lgl_nodes(n: int) -> np.ndarray:
    """LGL nodes on [−1, 1], ascending: ±1 and the roots of P'_{n−1} (cached, read-only)."""
    return _lgl_nodes_cached(int(n))


def _lgl_nodes(n: int) -> np.ndarray:
    if n < 2:
        raise ValueError(f"nodes: need at least 2 LGL nodes, got {n}")
    coeffs = np.zeros(n)
    coeffs[-1] = 1.0  # P_{n-1}
    interior = npleg.legroots(npleg.legder(coeffs)) if n > 2 else np.array([])
    return np.concatenate([[-1.0], np.sort(np.real(interior)), [1.0]])


def barycentric_weights(nodes: np.ndarray) -> np.ndarray:
    """Barycentric weights of ``nodes`` (cached for the read-only LGL node sets)."""
    if not nodes.flags.writeable:
        return _bary_cached(len(nodes))
    return _barycentric_weights(nodes)


@lru_cache(maxsize=64)
def _bary_cached(n: int) -> np.ndarray:
    lam = _barycentric_weights(lgl_nodes(n))
    lam.flags.writeable = False
    return lam


def _barycentric_weights(nodes: np.ndarray) -> np.ndarray:
    """Barycentric weights λ_j = 1 / Π_{k≠j} (τ_j − τ_k), scaled to max |λ| = 1."""
    diff = nodes[:, None] - nodes[None, :]
    np.fill_diagonal(diff, 1.0)
    lam = 1.0 / np.prod(diff, axis=1)
    return lam / np.max(np.abs(lam))


def interpolation_matrix(nodes: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Matrix L with p(points) = L @ p(nodes) (barycentric formula of the second kind)."""
    points = np.atleast_1d(np.asarray(points, dtype=float))
    lam = barycentric_weights(nodes)
    diff = points[:, None] - nodes[None, :]
    exact = np.isclose(diff, 0.0, atol=1e-14, rtol=0.0)
    diff[exact] = 1.0
    terms = lam[None, :] / diff
    mat = terms / terms.sum(axis=1, keepdims=True)
    rows = np.any(exact, axis=1)
    mat[rows] = exact[rows].astype(float)
    return mat


def mesh_times(nodes: int, intervals: int, horizon: float) -> np.ndarray:
    """Node times on [0, horizon] of ``intervals`` equal LGL intervals (shared end nodes once)."""
    h = horizon / intervals
    local = (lgl_nodes(nodes) + 1.0) * (h / 2.0)
    return np.concatenate([k * h + local[(1 if k else 0) :] for k in range(intervals)])


def interpolation_matrix_mesh(nodes: int, intervals: int, horizon: float, t: np.ndarray) -> np.ndarray:
    """Matrix L with p(t) = L @ p(mesh nodes), piecewise over equal LGL intervals of [0, horizon]."""
    tau = lgl_nodes(nodes)
    h = horizon / intervals
    n_points = intervals * (nodes - 1) + 1
    out = np.zeros((len(t), n_points))
    k = np.minimum((t // h).astype(int), intervals - 1)
    for j in np.unique(k):
        rows = k == j
        local = 2.0 * (t[rows] - j * h) / h - 1.0
        s = j * (nodes - 1)
        out[np.ix_(rows, np.arange(s, s + nodes))] = interpolation_matrix(tau, local)
    return out


def mesh_intervals(node_times: np.ndarray) -> int | None:
    """How many equal LGL intervals the mesh with these node times has (None: not an LGL mesh).

    A mesh of k intervals with N nodes each has k·(N − 1) + 1 distinct times; each
    divisor k of (len − 1) gives one candidate layout, and the times tell them apart.
    """
    return _mesh_intervals(np.ascontiguousarray(node_times, dtype=float).tobytes())


@lru_cache(maxsize=256)
def _mesh_intervals(key: bytes) -> int | None:
    # interpolate() runs in solver loops and on every control step of a played plan:
    # the layout of a given set of node times is worked out once
    t = np.frombuffer(key, dtype=float)
    n = len(t)
    span = float(t[-1] - t[0]) if n else 0.0
    if n < 2 or not span > 0:
        return None
    scaled = (t - t[0]) / span
    for k in range(1, n):
        if (n - 1) % k or (n - 1) // k + 1 < 3:
            continue
        if np.allclose(scaled, mesh_times((n - 1) // k + 1, k, 1.0), rtol=0.0, atol=1e-9):
            return k
    return None


def interpolate(node_times: np.ndarray, values: np.ndarray, t: np.ndarray, *, intervals: int | None = None) -> np.ndarray:
    """Evaluate node values (n_points × dim) at times ``t`` with the mesh interpolant.

    ``node_times`` are the times of an LGL mesh (as stored in a library); with
    ``intervals=None`` the layout is read off the times (:func:`mesh_intervals`), and
    times that are no LGL mesh (e.g. uniform plan samples) are interpolated piecewise
    linearly. t outside the nodes' span is clipped to it.
    """
    node_times = np.asarray(node_times, dtype=float)
    values = np.asarray(values, dtype=float)
    if intervals is None:
        intervals = mesh_intervals(node_times)
        if intervals is None:
            tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), node_times[0], node_times[-1])
            cols = values.reshape(len(node_times), -1)
            out = np.stack([np.interp(tt, node_times, c) for c in cols.T], axis=-1)
            return out.reshape((len(tt),) + values.shape[1:])
    nodes = (len(node_times) - 1) // intervals + 1
    horizon = float(node_times[-1] - node_times[0])
    tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)) - node_times[0], 0.0, horizon)
    return interpolation_matrix_mesh(nodes, intervals, horizon, tt) @ values


__all__ = [
    "lgl_nodes",
    "barycentric_weights",
    "interpolation_matrix",
    "mesh_times",
    "interpolation_matrix_mesh",
    "mesh_intervals",
    "interpolate",
]
