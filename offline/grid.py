"""Grids of initial states for a trajectory library.

A grid is an ordered ``(n, nx)`` array of nominal initial states inside a box domain
(by default the system's ``domain_low``/``domain_high``). Order is deterministic, so
the row index of a point is its id. Spellings on the command line:

* ``tensor:11`` — 11 points per axis, ``tensor:11x7`` — one count per axis
  (``numpy.linspace`` on each axis, C order: the last axis varies fastest);
* ``sobol:256`` / ``halton:256`` — low-discrepancy points from ``scipy.stats.qmc``,
  scrambled with a fixed seed (0 unless ``seed=`` is given), so a spelling always
  gives the same points;
* ``points:FILE.csv`` (one state per line, comma separated, ``#`` comments) or
  ``points:FILE.npy`` (an ``(n, nx)`` array) — explicit states.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from offline.problem import SpecError

SPELLINGS = "tensor:N, tensor:NxMx… (one count per axis), sobol:N, halton:N, points:FILE.csv, points:FILE.npy"
_MAX_POINTS = 10_000_000


@dataclass(frozen=True)
class Grid:
    """An ordered set of initial states; ``points[i]`` has id ``i``."""

    spec: str
    points: np.ndarray
    low: np.ndarray
    high: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def dim(self) -> int:
        return int(self.points.shape[1])


def _domain(low, high) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(low, dtype=float).ravel()
    hi = np.asarray(high, dtype=float).ravel()
    if lo.shape != hi.shape or lo.size == 0:
        raise SpecError(f"domain: low and high need the same positive length, got {lo.size} and {hi.size}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise SpecError(f"domain: bounds must be finite, got low={lo.tolist()} high={hi.tolist()}")
    if np.any(lo > hi):
        i = int(np.argmax(lo > hi))
        raise SpecError(f"domain: low[{i}] = {lo[i]} is above high[{i}] = {hi[i]}")
    return lo, hi


def tensor_grid(low, high, counts) -> np.ndarray:
    """Tensor-product grid with ``counts[i]`` evenly spaced values on axis i (1 → centre)."""
    lo, hi = _domain(low, high)
    counts = [int(c) for c in np.broadcast_to(np.asarray(counts), lo.shape)]
    if any(c < 1 for c in counts):
        raise SpecError(f"grid: tensor counts must be ≥ 1, got {counts}")
    if int(np.prod(counts, dtype=float)) > _MAX_POINTS:
        raise SpecError(f"grid: tensor grid of {counts} has more than {_MAX_POINTS} points")
    axes = [np.linspace(a, b, c) if c > 1 else np.array([(a + b) / 2]) for a, b, c in zip(lo, hi, counts)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def qmc_grid(kind: str, low, high, n: int, seed: int = 0) -> np.ndarray:
    """``n`` scrambled Sobol or Halton points scaled to the box (deterministic per seed)."""
    from scipy.stats import qmc

    lo, hi = _domain(low, high)
    if n < 1 or n > _MAX_POINTS:
        raise SpecError(f"grid: {kind} count must be between 1 and {_MAX_POINTS}, got {n}")
    if kind == "sobol":
        engine = qmc.Sobol(d=lo.size, scramble=True, seed=seed)
    elif kind == "halton":
        engine = qmc.Halton(d=lo.size, scramble=True, seed=seed)
    else:
        raise SpecError(f"grid: unknown sequence {kind!r}; valid spellings: {SPELLINGS}")
    with warnings.catch_warnings():
        # Sobol's balance properties hold for powers of two; other counts are still valid points
        warnings.simplefilter("ignore", UserWarning)
        unit = engine.random(n)
    return qmc.scale(unit, lo, hi) if np.all(hi > lo) else lo + unit * (hi - lo)


def load_points(path: str | Path) -> np.ndarray:
    """States from a ``.csv`` (one per line, comma separated) or ``.npy`` file."""
    p = Path(path)
    if not p.is_file():
        raise SpecError(f"grid: points file {str(p)!r} does not exist")
    if p.suffix == ".npy":
        arr = np.load(p, allow_pickle=False)
    elif p.suffix == ".csv":
        rows = []
        for lineno, line in enumerate(p.read_text().splitlines(), start=1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            try:
                rows.append([float(v) for v in line.split(",")])
            except ValueError:
                raise SpecError(f"grid: {p.name} line {lineno}: expected comma-separated numbers, got {line!r}") from None
        if len({len(r) for r in rows}) > 1:
            raise SpecError(f"grid: {p.name}: every line needs the same number of values")
        arr = np.asarray(rows, dtype=float)
    else:
        raise SpecError(f"grid: points file must end in .csv or .npy, got {p.name!r}; valid spellings: {SPELLINGS}")
    arr = np.asarray(arr, dtype=float)
    if arr.ndim == 1 and arr.size:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] == 0:
        raise SpecError(f"grid: {p.name}: expected a non-empty (n, nx) table of states, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise SpecError(f"grid: {p.name}: states must be finite")
    return arr


_TENSOR = re.compile(r"^tensor:(\d+(?:x\d+)*)$")
_QMC = re.compile(r"^(sobol|halton):(\d+)$")


def parse_grid(text: str, low, high, *, seed: int = 0) -> Grid:
    """Turn a spelling such as ``tensor:11x7`` into a :class:`Grid` inside ``[low, high]``.

    Every point must lie in the domain (explicit points included): pass a wider
    ``low``/``high`` to cover states outside the system's default domain.
    """
    lo, hi = _domain(low, high)
    spec = (text or "").strip()
    if m := _TENSOR.match(spec):
        counts = [int(c) for c in m.group(1).split("x")]
        if len(counts) not in (1, lo.size):
            raise SpecError(f"grid: {spec!r} gives {len(counts)} counts for a {lo.size}-dimensional state; use one count or {lo.size}")
        pts = tensor_grid(lo, hi, counts if len(counts) > 1 else counts[0])
    elif m := _QMC.match(spec):
        pts = qmc_grid(m.group(1), lo, hi, int(m.group(2)), seed=seed)
    elif spec.startswith("points:") and len(spec) > len("points:"):
        pts = load_points(spec[len("points:") :])
    else:
        raise SpecError(f"grid: cannot read {text!r}; valid spellings: {SPELLINGS}")
    if pts.shape[1] != lo.size:
        raise SpecError(f"grid: points have {pts.shape[1]} values per state, the domain has {lo.size}")
    outside = np.any((pts < lo - 1e-12) | (pts > hi + 1e-12), axis=1)
    if np.any(outside):
        i = int(np.argmax(outside))
        raise SpecError(
            f"grid: point {i} = {pts[i].tolist()} is outside the domain low={lo.tolist()} high={hi.tolist()}; "
            "widen the domain (--low/--high) to include it"
        )
    return Grid(spec=spec, points=np.ascontiguousarray(pts, dtype=float), low=lo, high=hi)


__all__ = ["Grid", "SPELLINGS", "parse_grid", "tensor_grid", "qmc_grid", "load_points"]
