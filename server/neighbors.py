"""Nearest neighbours of initial states on scikit-learn's contract (``fit`` then ``query``).

A library's key is the nominal initial state x₀. Components have different units
and ranges (an angle next to a velocity), so every state is mapped to the unit box
first, ``z = (x − centre) / half_width`` with the domain's centre and half-widths;
distances are then measured in those dimensionless units.

Three interchangeable backends share one constructor and ``fit`` → ``query`` →
``(dist, idx)``:

* ``kd_tree`` — :class:`sklearn.neighbors.KDTree`;
* ``ckdtree`` — :class:`scipy.spatial.cKDTree`, the same tree idea with a smaller
  per-call overhead (scikit-learn validates every query array; see
  ``benchmarks/bench_server.py``);
* ``brute`` — exact search with numpy; the oracle the trees are tested against, and
  enough for small libraries.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Algorithm = Literal["kd_tree", "ckdtree", "brute"]
Metric = Literal["euclidean", "manhattan", "chebyshev"]

ALGORITHMS: tuple[str, ...] = ("kd_tree", "ckdtree", "brute")
METRICS: tuple[str, ...] = ("euclidean", "manhattan", "chebyshev")
_MINKOWSKI_P = {"euclidean": 2.0, "manhattan": 1.0, "chebyshev": np.inf}


class NeighborError(ValueError):
    """Bad constructor argument or query; the message names the field."""


def pairwise_scaled(a: np.ndarray, b: np.ndarray, metric: str) -> np.ndarray:
    """All distances between rows of ``a`` (q, d) and ``b`` (n, d) under ``metric``."""
    diff = np.abs(a[:, None, :] - b[None, :, :])
    if metric == "euclidean":
        return np.sqrt(np.einsum("qnd,qnd->qn", diff, diff))
    if metric == "manhattan":
        return diff.sum(axis=2)
    return diff.max(axis=2)


class ScaledNeighbors:
    """k nearest stored initial states, in domain-scaled coordinates.

    Parameters
    ----------
    center, half_width:
        Domain centre and half-widths (one per state component); a state is scaled
        to ``(x − center) / half_width`` before any distance is taken.
    algorithm:
        ``"kd_tree"`` (scikit-learn), ``"ckdtree"`` (scipy) or ``"brute"`` (numpy).
    metric:
        ``"euclidean"``, ``"manhattan"`` or ``"chebyshev"`` in scaled coordinates.
    leaf_size:
        Tree leaf size (ignored by ``brute``).
    """

    def __init__(
        self,
        *,
        center,
        half_width,
        algorithm: Algorithm = "kd_tree",
        metric: Metric = "euclidean",
        leaf_size: int = 40,
    ) -> None:
        if algorithm not in ALGORITHMS:
            raise NeighborError(f"algorithm: unknown value {algorithm!r}; possible values: {', '.join(ALGORITHMS)}")
        if metric not in METRICS:
            raise NeighborError(f"metric: unknown value {metric!r}; possible values: {', '.join(METRICS)}")
        if isinstance(leaf_size, bool) or not isinstance(leaf_size, int) or leaf_size < 1:
            raise NeighborError(f"leaf_size: must be an integer ≥ 1, got {leaf_size!r}")
        center = np.asarray(center, dtype=float).ravel()
        half_width = np.asarray(half_width, dtype=float).ravel()
        if center.shape != half_width.shape:
            raise NeighborError(f"half_width: expected {center.size} values like center, got {half_width.size}")
        if not (np.all(np.isfinite(half_width)) and np.all(half_width > 0)):
            raise NeighborError(f"half_width: must be finite and > 0, got {half_width.tolist()}")
        if not np.all(np.isfinite(center)):
            raise NeighborError(f"center: must be finite, got {center.tolist()}")
        self.center = center
        self.half_width = half_width
        self.algorithm = algorithm
        self.metric = metric
        self.leaf_size = leaf_size
        self._inv = 1.0 / half_width
        self._tree = None
        self._data: np.ndarray | None = None

    @property
    def dim(self) -> int:
        return self.center.size

    @property
    def n_samples(self) -> int:
        return 0 if self._data is None else self._data.shape[0]

    def transform(self, X) -> np.ndarray:
        """Scaled coordinates of raw states ``X`` (q, d)."""
        return (np.asarray(X, dtype=float) - self.center) * self._inv

    def fit(self, X) -> "ScaledNeighbors":
        """Store the states ``X`` (n, d) and build the tree once."""
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise NeighborError(f"X: expected shape (n, {self.dim}), got {X.shape}")
        if X.shape[0] < 1:
            raise NeighborError("X: need at least one state to fit")
        if not np.all(np.isfinite(X)):
            raise NeighborError("X: stored states must be finite")
        data = np.ascontiguousarray(self.transform(X))
        if self.algorithm == "kd_tree":
            from sklearn.neighbors import KDTree

            self._tree = KDTree(data, leaf_size=self.leaf_size, metric=self.metric)
        elif self.algorithm == "ckdtree":
            from scipy.spatial import cKDTree

            self._tree = cKDTree(data, leafsize=self.leaf_size)
        else:
            self._tree = None
        self._data = data
        return self

    def query(self, X, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Distances and indices of the ``k`` nearest stored states, nearest first.

        ``X`` is (q, d) raw states; returns ``(dist, idx)``, both (q, k). Ties are
        broken by index only in the brute backend; the trees may order equal
        distances differently.
        """
        if self._data is None:
            raise NeighborError("fit: call fit(X) before query")
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= self.n_samples:
            raise NeighborError(f"k: must be an integer in [1, {self.n_samples}], got {k!r}")
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise NeighborError(f"X: expected shape (q, {self.dim}), got {X.shape}")
        return self.search(np.ascontiguousarray(self.transform(X)), int(k))

    def search(self, z: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`query` on already scaled, C-contiguous ``z`` (q, d) with a checked ``k``.

        The server's hot path validates once itself and calls this directly.
        """
        if self.algorithm == "kd_tree":
            dist, idx = self._tree.query(z, k=k)
        elif self.algorithm == "ckdtree":
            dist, idx = self._tree.query(z, k=k, p=_MINKOWSKI_P[self.metric])
            if k == 1:
                dist, idx = dist[:, None], idx[:, None]
        else:
            d = pairwise_scaled(z, self._data, self.metric)
            if k < self.n_samples:
                part = np.argpartition(d, k - 1, axis=1)[:, :k]
            else:
                part = np.broadcast_to(np.arange(self.n_samples), d.shape).copy()
            pd = np.take_along_axis(d, part, axis=1)
            order = np.lexsort((part, pd), axis=1)
            idx = np.take_along_axis(part, order, axis=1)
            dist = np.take_along_axis(pd, order, axis=1)
        return np.asarray(dist, dtype=float), np.asarray(idx, dtype=np.intp)

    def spacing(self) -> np.ndarray:
        """Distance from each stored state to its nearest other stored state (n,)."""
        if self.n_samples < 2:
            return np.full(self.n_samples, np.inf)
        dist, _ = self.query(self._data * self.half_width + self.center, k=2)
        return dist[:, 1]
