"""Legendre–Gauss–Lobatto (LGL) pseudospectral collocation (thesis §4.3).

Trajectories are polynomials through their values at the LGL nodes of each mesh
interval.  On one interval with N nodes τ₁ = −1 < … < τ_N = 1 (the roots of
(1 − τ²) P'_{N−1}(τ)):

* the quadrature ∫₋₁¹ p(τ) dτ ≈ Σ wᵢ p(τᵢ) is exact for degree ≤ 2N − 3,
* the differentiation matrix D gives p'(τᵢ) = Σ_j D_ij p(τ_j) exactly for
  degree ≤ N − 1,
* barycentric Lagrange interpolation evaluates the polynomial anywhere.

Several mesh intervals share their end nodes, so a trajectory over K intervals of
N nodes has K(N − 1) + 1 distinct node values. The nodes, the mesh and the
interpolant are the stored-trajectory format and live in :mod:`library_db.trajectory`;
this module adds what a transcription needs on top (quadrature, differentiation).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.polynomial import legendre as npleg

from library_db.trajectory import barycentric_weights, interpolation_matrix_mesh, lgl_nodes, mesh_times


def lgl_weights(nodes: np.ndarray) -> np.ndarray:
    """LGL quadrature weights wᵢ = 2 / (n(n − 1) P_{n−1}(τᵢ)²)."""
    n = len(nodes)
    coeffs = np.zeros(n)
    coeffs[-1] = 1.0
    p = npleg.legval(nodes, coeffs)
    return 2.0 / (n * (n - 1) * p**2)


def differentiation_matrix(nodes: np.ndarray) -> np.ndarray:
    """D with p'(τᵢ) = Σ_j D_ij p(τ_j), from barycentric weights (negative-sum trick)."""
    lam = barycentric_weights(nodes)
    diff = nodes[:, None] - nodes[None, :]
    np.fill_diagonal(diff, 1.0)
    d = (lam[None, :] / lam[:, None]) / diff
    np.fill_diagonal(d, 0.0)
    np.fill_diagonal(d, -d.sum(axis=1))
    return d


@dataclass(frozen=True)
class LGL:
    """LGL transcription of a horizon [0, T]: ``nodes`` per interval, ``intervals`` pieces.

    Parameters
    ----------
    nodes:
        LGL nodes per mesh interval (N ≥ 3; the thesis uses 30–50 on one interval).
    intervals:
        Number of equal mesh intervals; neighbouring intervals share their end node.
    """

    nodes: int = 30
    intervals: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.nodes, int) or self.nodes < 3:
            raise ValueError(f"nodes: must be an integer ≥ 3, got {self.nodes!r}")
        if not isinstance(self.intervals, int) or self.intervals < 1:
            raise ValueError(f"intervals: must be an integer ≥ 1, got {self.intervals!r}")

    @cached_property
    def tau(self) -> np.ndarray:
        """LGL nodes of one interval on [−1, 1]."""
        return lgl_nodes(self.nodes)

    @property
    def n_points(self) -> int:
        """Distinct node values over the whole mesh."""
        return self.intervals * (self.nodes - 1) + 1

    def times(self, horizon: float) -> np.ndarray:
        """Node times on [0, horizon] for the whole mesh (shared end nodes once)."""
        return mesh_times(self.nodes, self.intervals, horizon)

    def quadrature(self, horizon: float) -> np.ndarray:
        """Weights q with ∫₀ᵀ p dt ≈ q @ p(nodes) over the whole mesh."""
        h = horizon / self.intervals
        w = lgl_weights(self.tau) * (h / 2.0)
        q = np.zeros(self.n_points)
        for k in range(self.intervals):
            s = k * (self.nodes - 1)
            q[s : s + self.nodes] += w
        return q

    def derivative(self, horizon: float) -> np.ndarray:
        """Block matrix D_T with ṗ(nodes) ≈ D_T @ p(nodes), one row per collocation row.

        Each interval contributes its own N rows (so a shared end node is collocated
        on both sides); the result has shape (intervals·N, n_points).
        """
        h = horizon / self.intervals
        d = differentiation_matrix(self.tau) * (2.0 / h)
        out = np.zeros((self.intervals * self.nodes, self.n_points))
        for k in range(self.intervals):
            s = k * (self.nodes - 1)
            out[k * self.nodes : (k + 1) * self.nodes, s : s + self.nodes] = d
        return out

    def collocation_rows(self) -> np.ndarray:
        """Node index (into the mesh points) of each row of :meth:`derivative`."""
        return np.concatenate(
            [k * (self.nodes - 1) + np.arange(self.nodes) for k in range(self.intervals)]
        )

    def interpolation(self, horizon: float, t: np.ndarray) -> np.ndarray:
        """Matrix L with p(t) = L @ p(nodes); piecewise over the mesh, t clipped to [0, T]."""
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, horizon)
        return interpolation_matrix_mesh(self.nodes, self.intervals, horizon, t)
