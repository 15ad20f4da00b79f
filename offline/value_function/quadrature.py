"""Gauss–Legendre quadrature over a box for the Galerkin integrals (thesis §3.3, eq. 3.34).

* n ≤ 3 states: tensor product of q-point Gauss–Legendre rules (qⁿ nodes, exact for
  polynomials of degree ≤ 2q − 1 in each variable).
* n > 3 states: Smolyak sparse grid (combination technique) built from the non-nested
  Gauss–Legendre rules with i points at 1-D level i.  Level ℓ uses the multi-indices
  d ≤ |i| ≤ d + ℓ with coefficients (−1)^{d+ℓ−|i|} C(d−1, d+ℓ−|i|); coincident nodes are
  merged.  It is exact for polynomials of total degree ≤ 2ℓ + 1 and resolves each
  single axis like a (ℓ + 1)-point rule, which is what an uncoupled basis needs.  Some
  weights are negative; that is harmless for Galerkin *equations* (a weighted sum set
  to zero) but means the RMS residual reported by the solver uses these weights too,
  so it is an estimate there, not a norm.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from math import comb
from typing import Literal

import numpy as np

from offline.problem import SpecError

QuadratureRule = Literal["auto", "tensor", "smolyak"]


@dataclass(frozen=True)
class Quadrature:
    """Nodes (Q, n) and weights (Q,) on the box [low, high]; weights sum to its volume."""

    nodes: np.ndarray
    weights: np.ndarray
    rule: str
    low: np.ndarray
    high: np.ndarray

    @property
    def volume(self) -> float:
        return float(np.prod(self.high - self.low))


def _gl01(q: int) -> tuple[np.ndarray, np.ndarray]:
    t, w = np.polynomial.legendre.leggauss(q)
    return 0.5 * (t + 1.0), 0.5 * w


def _check_box(low, high) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(low, dtype=float).reshape(-1)
    hi = np.asarray(high, dtype=float).reshape(-1)
    if lo.size == 0 or lo.shape != hi.shape or not np.all(hi > lo) or not np.all(np.isfinite(hi - lo)):
        raise SpecError("domain: expected finite low/high of equal length with high > low")
    return lo, hi


def tensor_gauss_legendre(low, high, points: int) -> Quadrature:
    """Tensor-product Gauss–Legendre rule with ``points`` nodes per dimension."""
    lo, hi = _check_box(low, high)
    if int(points) != points or points < 1:
        raise SpecError(f"points: must be a positive integer, got {points!r}")
    t, w = _gl01(int(points))
    n = lo.size
    grids = np.meshgrid(*([t] * n), indexing="ij")
    nodes = np.stack([g.reshape(-1) for g in grids], axis=1)
    wgrid = np.meshgrid(*([w] * n), indexing="ij")
    weights = np.prod(np.stack([g.reshape(-1) for g in wgrid], axis=1), axis=1)
    return Quadrature(lo + nodes * (hi - lo), weights * np.prod(hi - lo), "tensor", lo, hi)


def smolyak_gauss_legendre(low, high, level: int) -> Quadrature:
    """Smolyak sparse grid of Gauss–Legendre rules (1-D level i has i points)."""
    lo, hi = _check_box(low, high)
    if int(level) != level or level < 0:
        raise SpecError(f"level: must be a non-negative integer, got {level!r}")
    d, q = lo.size, lo.size + int(level)
    rules = {i: _gl01(i) for i in range(1, int(level) + 2)}
    acc: dict[tuple, float] = {}
    coords: dict[tuple, np.ndarray] = {}
    for idx in itertools.product(range(1, int(level) + 2), repeat=d):
        s = sum(idx)
        if not (max(d, q - d + 1) <= s <= q):
            continue
        coef = (-1) ** (q - s) * comb(d - 1, q - s)
        pts = [rules[i][0] for i in idx]
        wts = [rules[i][1] for i in idx]
        for combo in itertools.product(*[range(i) for i in idx]):
            x = np.array([pts[k][c] for k, c in enumerate(combo)])
            wt = coef * np.prod([wts[k][c] for k, c in enumerate(combo)])
            key = tuple(np.round(x, 12))
            acc[key] = acc.get(key, 0.0) + wt
            coords[key] = x
    keys = [k for k, v in acc.items() if abs(v) > 1e-15]
    nodes = np.array([coords[k] for k in keys])
    weights = np.array([acc[k] for k in keys])
    return Quadrature(lo + nodes * (hi - lo), weights * np.prod(hi - lo), "smolyak", lo, hi)


def make_quadrature(low, high, points: int = 40, rule: QuadratureRule = "auto", level: int | None = None) -> Quadrature:
    """Quadrature for the Galerkin integrals.

    ``rule="auto"`` takes the tensor rule with ``points`` per dimension up to 3 states and a
    Smolyak grid above (``level`` defaults to 5 there, i.e. 6-point resolution per axis,
    exact to total degree 11).
    """
    lo, hi = _check_box(low, high)
    if rule not in ("auto", "tensor", "smolyak"):
        raise SpecError(f"rule: unknown quadrature rule {rule!r}; possible values: 'auto', 'tensor', 'smolyak'")
    if rule == "tensor" or (rule == "auto" and lo.size <= 3):
        return tensor_gauss_legendre(lo, hi, points)
    return smolyak_gauss_legendre(lo, hi, 5 if level is None else level)
