"""The class of parameter signals θ(t) an adversary may play over one horizon.

One statement, :class:`ThetaClass`, is read by both sides of a robust solve: the solver
(the θ(t) signals it defends against) and its certificate's best response (the θ(t) it
searches over, :class:`offline.certify.BestResponse`), so a certified plan is certified
against exactly the uncertainty it was designed for. Every class is a set of signals
piecewise constant on K equal pieces of the horizon T, θ_k for k = 0 … K − 1, inside the
box [θ_lb, θ_ub]:

* ``problem`` — K is the problem's ``theta_pieces`` (0: one value per piece of the
  certificate's fine grid), no other limit;
* ``constant`` — K = 1: one unknown value for the whole horizon;
* ``piecewise`` — K = ``pieces``;
* ``rate`` — K = ``pieces`` and |θ_{k+1} − θ_k| ≤ ρ · T / K per component: the staircase
  samples of a signal whose rate is at most ρ = ``rate`` (units of θ per second).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from offline.problem import SpecError

KINDS = ("problem", "constant", "piecewise", "rate")


class ThetaClass(BaseModel):
    """How θ(t) may vary over a horizon (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["problem", "constant", "piecewise", "rate"] = Field(
        "problem",
        description="'problem': piecewise constant on the problem's theta_pieces; 'constant': one value per "
        "horizon; 'piecewise': on `pieces` equal pieces; 'rate': on `pieces` pieces with |Δθ| ≤ rate·T/pieces "
        "between neighbours.",
    )
    pieces: int = Field(0, ge=0, le=5000, description="Equal pieces of the horizon ('piecewise', 'rate').")
    rate: list[float] = Field(
        default_factory=list,
        description="Largest |dθ/dt| per component of θ, units of θ per second ('rate'; one value applies to all).",
    )

    @model_validator(mode="after")
    def _check(self) -> "ThetaClass":
        if self.kind in ("piecewise", "rate") and self.pieces < 1:
            raise SpecError(f"theta_class.pieces: kind {self.kind!r} needs pieces ≥ 1, got {self.pieces}")
        if self.kind in ("problem", "constant") and self.pieces not in (0, 1 if self.kind == "constant" else 0):
            raise SpecError(f"theta_class.pieces: kind {self.kind!r} takes no pieces (the "
                            f"{'problem' if self.kind == 'problem' else 'class'} fixes them), got {self.pieces}")
        if self.kind == "rate":
            if not self.rate or not all(np.isfinite(r) and r >= 0 for r in self.rate):
                raise SpecError(f"theta_class.rate: kind 'rate' needs finite rates ≥ 0, got {self.rate}")
        elif self.rate:
            raise SpecError(f"theta_class.rate: only kind 'rate' takes a rate, got kind {self.kind!r}")
        return self

    def pieces_for(self, problem) -> int:
        """K for this problem (0: one value per piece of the certificate's fine grid)."""
        if self.kind == "problem":
            return int(problem.spec.theta_pieces)
        return 1 if self.kind == "constant" else int(self.pieces)

    def step_bound(self, problem) -> np.ndarray | None:
        """Largest |θ_{k+1} − θ_k| per component (q,), or None when neighbours are free."""
        if self.kind != "rate":
            return None
        q = problem.ntheta
        rate = np.asarray(self.rate, float)
        if rate.size not in (1, q):
            raise SpecError(f"theta_class.rate: give 1 or {q} rates (one per component of θ), got {rate.size}")
        return np.broadcast_to(rate, (q,)) * problem.horizon / self.pieces

    def project(self, theta: np.ndarray, problem) -> np.ndarray:
        """An admissible signal near ``theta`` (K, q) of this class: the box, then each
        step clipped to the rate bound in time order (the identity on admissible signals)."""
        lo, hi = problem.bounds("theta")
        th = np.clip(np.array(theta, float), lo, hi)
        step = self.step_bound(problem)
        if step is not None:
            for k in range(1, len(th)):
                th[k] = np.clip(th[k], th[k - 1] - step, th[k - 1] + step)
        return th

    def admits(self, theta: np.ndarray, problem, intervals: int | None = None, tol: float = 1e-7) -> bool:
        """Whether a signal on a uniform grid (M, q), M a multiple of K, belongs to the class."""
        th = np.asarray(theta, float)
        M = len(th)
        K = self.pieces_for(problem) or M
        if M % K:
            return False
        lo, hi = problem.bounds("theta")
        scale = tol * max(1.0, float(np.max(np.abs(th)))) if th.size else tol
        if np.any(th < lo - scale) or np.any(th > hi + scale):
            return False
        blocks = th.reshape(K, M // K, -1)
        if np.any(np.abs(blocks - blocks[:, :1]) > scale):
            return False
        step = self.step_bound(problem)
        return step is None or bool(np.all(np.abs(np.diff(blocks[:, 0], axis=0)) <= step + scale))

    def describe(self) -> str:
        if self.kind == "problem":
            return "θ piecewise constant on the problem's theta_pieces"
        if self.kind == "constant":
            return "θ constant over the horizon"
        if self.kind == "piecewise":
            return f"θ piecewise constant on {self.pieces} pieces"
        return f"θ on {self.pieces} pieces with |dθ/dt| ≤ {self.rate}"
