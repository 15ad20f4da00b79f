"""A library's distance scale per state: nearest neighbours are taken in ``(x − centre) / scale``.

numpy only, so the server and the solvers use it without the store's dependencies.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def state_scale(low, high, scale: Sequence[float] | None = None) -> np.ndarray:
    """``scale`` checked (one finite value > 0 per state), or the domain's half-widths
    (1 where the domain has no width) when it is None or empty.

    Raises ``ValueError`` naming ``state_scale`` when a given scale does not fit the domain.
    """
    lo, hi = np.asarray(low, dtype=float).ravel(), np.asarray(high, dtype=float).ravel()
    if scale is None or len(scale) == 0:
        return np.where(hi > lo, (hi - lo) / 2, 1.0)
    s = np.asarray(scale, dtype=float).ravel()
    if s.shape != lo.shape or not np.all(np.isfinite(s)) or not np.all(s > 0):
        raise ValueError(f"state_scale: expected {lo.size} finite values > 0, got {list(scale)}")
    return s
