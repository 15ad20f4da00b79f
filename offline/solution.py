"""The typed result of every solver (house style 6: never swallow a failure)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from library_db.trajectory import interpolate

Status = Literal["optimal", "certified", "not_certified", "failed"]


@dataclass
class Solution:
    """One robust (or nominal) open-loop trajectory from an initial state.

    Attributes
    ----------
    t:
        Node times, shape (N,), starting at 0.
    x:
        Node states per model, list of arrays (N, nx_α); ``x[0]`` is the nominal model
        under the solution's own (w, θ).
    u, w, theta:
        Node values (N, m), (N, p), (N, q). For ``exchange`` (w, θ) are the worst
        scenario found, sampled at the nodes.
    cost:
        The cost the solver claims (its own objective / epigraph bound).
    worst_case_cost:
        Fine-grid best response of (w, θ) to this u (:func:`offline.certify.certify`).
    gap:
        Relative certification gap (worst_case_cost − cost) / max(|worst_case_cost|, 1e-6).
    status:
        ``optimal`` (solver converged, not a certificate), ``certified`` (exchange gap
        ≤ tol), ``not_certified`` (exchange stopped at its round cap) or ``failed``.
    sensitivity:
        Optional ∂u(tᵢ)/∂x₀ at the nodes, shape (N, m, n_nominal).
    defect:
        Max-norm difference between the collocated nominal states and a tight scipy
        re-simulation of the same u, w, θ (NaN when not measured).
    """

    solver: str
    x0: np.ndarray
    t: np.ndarray
    x: list[np.ndarray]
    u: np.ndarray
    w: np.ndarray
    theta: np.ndarray
    cost: float
    worst_case_cost: float = float("nan")
    gap: float = float("nan")
    status: Status = "optimal"
    iterations: int = 0
    solve_time_s: float = 0.0
    message: str = ""
    sensitivity: np.ndarray | None = None
    defect: float = float("nan")
    u_bounds: tuple[np.ndarray, np.ndarray] | None = None
    extras: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status != "failed"

    def at(self, t) -> dict[str, np.ndarray]:
        """Interpolated u, w, θ, x (nominal) at times ``t`` (barycentric, clipped to the horizon).

        u is saturated at ``u_bounds``: between nodes the polynomial may overshoot a bound
        slightly, and an actuator saturates (the certificate integrates the same clipped u).
        """
        u = interpolate(self.t, self.u, t)
        if self.u_bounds is not None:
            u = np.clip(u, self.u_bounds[0], self.u_bounds[1])
        return {
            "u": u,
            "w": interpolate(self.t, self.w, t),
            "theta": interpolate(self.t, self.theta, t),
            "x": interpolate(self.t, self.x[0], t),
        }

    def samples(self, n: int = 301) -> dict[str, list]:
        """Uniform-time samples of the interpolants, as JSON-ready lists."""
        tt = np.linspace(self.t[0], self.t[-1], n)
        s = self.at(tt)
        return {"t": tt.tolist(), **{k: v.tolist() for k, v in s.items()}}

    def to_dict(self, samples: int | None = 301) -> dict:
        d = {
            "solver": self.solver,
            "status": self.status,
            "success": self.success,
            "x0": self.x0.tolist(),
            "cost": self.cost,
            "worst_case_cost": self.worst_case_cost,
            "gap": self.gap,
            "solve_time_s": self.solve_time_s,
            "iterations": self.iterations,
            "message": self.message,
            "defect": self.defect,
            "t": self.t.tolist(),
            "x": [xa.tolist() for xa in self.x],
            "u": self.u.tolist(),
            "w": self.w.tolist(),
            "theta": self.theta.tolist(),
            "sensitivity": None if self.sensitivity is None else self.sensitivity.tolist(),
        }
        if samples:
            d["samples"] = self.samples(samples)
        return d

    def to_json(self, samples: int | None = 301) -> str:
        return json.dumps(json_safe(self.to_dict(samples)))

    def summary(self) -> str:
        return (
            f"{self.solver}: status={self.status} cost={self.cost:.6g} worst_case={self.worst_case_cost:.6g} "
            f"gap={self.gap:.3g} iterations={self.iterations} time={self.solve_time_s:.3f}s"
        ) + (f" ({self.message})" if self.status == "failed" and self.message else "")


def json_safe(obj):
    """Replace non-finite floats by None (recursively) so the JSON is standard."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [json_safe(v) for v in obj]
    return obj


def relative_gap(worst_case: float, claimed: float, floor: float = 1e-6) -> float:
    """(worst − claimed) / max(|worst|, floor); the floor keeps states next to the
    equilibrium, where both costs vanish, from reporting rounding noise as a gap."""
    return (worst_case - claimed) / max(abs(worst_case), floor)


__all__ = ["Solution", "Status", "json_safe", "relative_gap"]
