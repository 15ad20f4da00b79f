"""Basis functions for the approximate value function Ṽ(x) = Σᵢ cᵢ φᵢ(x) (thesis §3.3).

* :class:`PolynomialBasis` — monomials ∏ⱼ xⱼ^{mⱼ} (eq. 3.37); :meth:`PolynomialBasis.thesis_3_60`
  is the 2-D basis {1, x₁, x₂, x₁²x₂², x₁², x₂²} of eq. 3.60.
* :class:`FourierBasis` — cosine terms cos(π c·x̃) (eq. 3.44) of the state scaled to the
  unit box, x̃ = (x − low)/(high − low).  ``coupled`` takes every c ∈ {0..k}ⁿ,
  ``uncoupled`` only the c with at most one non-zero entry (Table 3.1).

Basis sizes, and where the thesis's formulas disagree with its own Table 3.1:

* coupled: (k + 1)ⁿ functions (256 for k = 15, n = 2, as §3.4.3 states).  The
  2(k + 1)ⁿ of §3.3 counts sine *and* cosine terms of eq. 3.41; the cosine-only basis of
  eq. 3.44 that the thesis then uses has half of them.
* uncoupled: 1 + n·k functions (31 for k = 15, n = 2, as §3.4.3 states; 3, 5, 7 in
  Table 3.1).  The n(k + 1) of §3.3 counts the constant once per state.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from offline.problem import SpecError


def _as_batch(x: np.ndarray, n: int) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[1] != n:
        raise SpecError(f"x: expected shape (Q, {n}) or ({n},), got {np.shape(x)}")
    return x


@dataclass(frozen=True)
class PolynomialBasis:
    """Monomial basis φᵢ(x) = ∏ⱼ xⱼ^{eᵢⱼ} in the raw state (eq. 3.37, 3.60).

    Parameters
    ----------
    exponents
        Integer array (N, n), one row of exponents per basis function.
    """

    exponents: np.ndarray
    kind: str = field(default="polynomial", init=False)

    def __post_init__(self):
        e = np.asarray(self.exponents)
        if e.ndim != 2 or e.size == 0 or not np.issubdtype(e.dtype, np.integer) or (e < 0).any():
            raise SpecError("exponents: expected a non-empty (N, n) array of non-negative integers")
        if len({tuple(r) for r in e}) != len(e):
            raise SpecError("exponents: duplicate basis functions")
        object.__setattr__(self, "exponents", e.astype(int))

    @classmethod
    def thesis_3_60(cls) -> PolynomialBasis:
        """{1, x₁, x₂, x₁²x₂², x₁², x₂²} in the order w₀…w₅ of eq. 3.60."""
        return cls(np.array([[0, 0], [1, 0], [0, 1], [2, 2], [2, 0], [0, 2]]))

    @classmethod
    def total_degree(cls, n_states: int, degree: int) -> PolynomialBasis:
        """All monomials of total degree ≤ ``degree``."""
        if n_states < 1 or degree < 0:
            raise SpecError(f"degree: need n_states >= 1 and degree >= 0, got {n_states}, {degree}")
        rows = [c for c in itertools.product(range(degree + 1), repeat=n_states) if sum(c) <= degree]
        rows.sort(key=lambda c: (sum(c), c[::-1]))
        return cls(np.array(rows))

    @property
    def n_states(self) -> int:
        return self.exponents.shape[1]

    @property
    def size(self) -> int:
        return self.exponents.shape[0]

    def labels(self) -> list[str]:
        out = []
        for e in self.exponents:
            terms = [f"x{j + 1}" + (f"^{p}" if p > 1 else "") for j, p in enumerate(e) if p > 0]
            out.append("*".join(terms) or "1")
        return out

    def values(self, x: np.ndarray) -> np.ndarray:
        """φ(x), shape (Q, N)."""
        x = _as_batch(x, self.n_states)
        return np.prod(x[:, None, :] ** self.exponents[None], axis=2)

    def gradients(self, x: np.ndarray) -> np.ndarray:
        """∂φᵢ/∂xⱼ, shape (Q, N, n)."""
        x = _as_batch(x, self.n_states)
        e = self.exponents
        pw = x[:, None, :] ** e[None]  # (Q, N, n)
        out = np.empty((x.shape[0], self.size, self.n_states))
        for j in range(self.n_states):
            lower = np.where(e[:, j] > 0, e[:, j] - 1, 0)
            dj = e[None, :, j] * x[:, None, j] ** lower[None]
            others = np.prod(np.delete(pw, j, axis=2), axis=2)
            out[:, :, j] = dj * others
        return out

    def to_dict(self) -> dict:
        return {"kind": self.kind, "exponents": self.exponents.tolist()}


@dataclass(frozen=True)
class FourierBasis:
    """Cosine basis φ_c(x) = cos(π c·x̃), x̃ = (x − low)/(high − low) (eq. 3.44, Table 3.1).

    Parameters
    ----------
    frequencies
        Integer array (N, n) of the vectors c.
    low, high
        The box that maps to the unit cube; also the natural Galerkin domain.
    """

    frequencies: np.ndarray
    low: np.ndarray
    high: np.ndarray
    kind: str = "fourier"

    def __post_init__(self):
        c = np.asarray(self.frequencies)
        if c.ndim != 2 or c.size == 0 or not np.issubdtype(c.dtype, np.integer) or (c < 0).any():
            raise SpecError("frequencies: expected a non-empty (N, n) array of non-negative integers")
        lo = np.asarray(self.low, dtype=float).reshape(-1)
        hi = np.asarray(self.high, dtype=float).reshape(-1)
        if lo.shape != (c.shape[1],) or hi.shape != lo.shape or not np.all(hi > lo) or not np.all(np.isfinite(hi - lo)):
            raise SpecError(f"low/high: expected finite bounds of length {c.shape[1]} with high > low")
        object.__setattr__(self, "frequencies", c.astype(int))
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)

    @classmethod
    def coupled(cls, order: int, low, high) -> FourierBasis:
        """Every c ∈ {0, …, order}ⁿ: (order + 1)ⁿ functions."""
        n = len(np.atleast_1d(low))
        _check_order(order)
        c = np.array(list(itertools.product(range(order + 1), repeat=n)))
        return cls(c, low, high, kind="fourier_coupled")

    @classmethod
    def uncoupled(cls, order: int, low, high) -> FourierBasis:
        """The constant plus cos(kπx̃ⱼ), k = 1…order, per state: 1 + n·order functions.

        Structural limit: Ṽ = Σⱼ vⱼ(xⱼ), so ∂Ṽ/∂xⱼ depends on xⱼ alone.  For a mechanism
        x = (q, q̇) with g₂ = [0; M⁻¹B] the law u* = −S g₂ᵀV_xᵀ then sees q̇ only (through
        M(q) as a gain): no restoring torque at rest.  Fine for toy2d (u* = −2x₂ is a
        function of x₂ only); it cannot stabilise an inverted-pendulum-like biped3.
        """
        n = len(np.atleast_1d(low))
        _check_order(order)
        rows = [np.zeros(n, dtype=int)]
        for j in range(n):
            for k in range(1, order + 1):
                r = np.zeros(n, dtype=int)
                r[j] = k
                rows.append(r)
        return cls(np.array(rows), low, high, kind="fourier_uncoupled")

    @property
    def n_states(self) -> int:
        return self.frequencies.shape[1]

    @property
    def size(self) -> int:
        return self.frequencies.shape[0]

    def labels(self) -> list[str]:
        out = []
        for c in self.frequencies:
            terms = [f"{k}*pi*x{j + 1}" for j, k in enumerate(c) if k > 0]
            out.append(f"cos({' + '.join(terms)})" if terms else "1")
        return out

    def _phase(self, x: np.ndarray) -> np.ndarray:
        xs = (_as_batch(x, self.n_states) - self.low) / (self.high - self.low)
        return np.pi * xs @ self.frequencies.T  # (Q, N)

    def values(self, x: np.ndarray) -> np.ndarray:
        return np.cos(self._phase(x))

    def gradients(self, x: np.ndarray) -> np.ndarray:
        s = -np.sin(self._phase(x))  # (Q, N)
        scale = np.pi * self.frequencies / (self.high - self.low)  # (N, n)
        return s[:, :, None] * scale[None]

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "frequencies": self.frequencies.tolist(),
            "low": self.low.tolist(),
            "high": self.high.tolist(),
        }


def _check_order(order: int) -> None:
    if int(order) != order or order < 0:
        raise SpecError(f"order: must be a non-negative integer, got {order!r}")


def constant_index(basis) -> int | None:
    """Index of the constant basis function (all exponents/frequencies zero), if any."""
    rows = basis.exponents if isinstance(basis, PolynomialBasis) else basis.frequencies
    hits = np.flatnonzero(~rows.any(axis=1))
    return int(hits[0]) if hits.size else None
