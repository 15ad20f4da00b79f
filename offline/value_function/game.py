"""Control-affine game with admissible uncertainties (thesis Def. 1.3–1.4, eq. 1.8–1.10, 3.1–3.3).

    ẋ = f(x) + H₂(x) F E₁(x) + g₁(x) w + g₂(x) (I + F E₂(x)) u,   z = [h(x), u],
    ‖F‖² ≤ β,   cost ½∫(‖z‖² − γ²‖w‖²) dt.

This description is numpy-only and independent of the CasADi :class:`offline.problem.Model`:
the HJI residual needs the pieces f, g₁, g₂, h, H₂, E₁, E₂ separately, which a lumped
``f(x, u, w, θ)`` does not expose.

Every callable is vectorised over a batch of states ``x`` of shape ``(Q, n)``:

======  ==============  =========================================
field   returns         meaning
======  ==============  =========================================
f       ``(Q, n)``      drift
g1      ``(Q, n, p)``   disturbance input matrix (p disturbances)
g2      ``(Q, n, m)``   control input matrix (m controls)
h       ``(Q, k)``      penalised output
H2      ``(Q, n, m)``   weight of F in Δf = H₂ F E₁ (F is m × s)
E1      ``(Q, s)``      weight of F in Δf
E2      ``(Q, s, m)``   weight of F in Δg₂ = g₂ F E₂
======  ==============  =========================================

The same F appears in Δf and Δg₂, which forces H₂ to have m columns.

The control weight S (the constant in u* and in the HJI)
-------------------------------------------------------
Eq. 3.19 prints u* = −(2I + ¼β²E₂ᵀE₂)ᵀ g₂ᵀV_xᵀ and eq. 3.21 the matching quadratic
term −½V_x g₂(2I + ¼β²E₂ᵀE₂)g₂ᵀV_xᵀ.  For toy2d (β = E₂ = 1) that constant is 2.25,
yet the worked example evaluates it as 2: eq. 3.53 has (x₂⁴ + x₂² − **2**), eq. 3.58
gives u* = −**2**x₂, and the Galerkin system eq. 3.67 printed in the thesis is reproduced
exactly with 2 and not with 2.25 (checked in the tests).  Only S = 2I makes
V = ½(x₁² + x₂²) an exact solution of the HJI *equation*; with S = 2.25 the same V
leaves the residual −x₂²/8 (it still satisfies the HJI *inequality* 3.21, but a Galerkin
solve of R = 0 no longer returns it).  Hence:

* ``control_weight="example"`` (default): S = 2I, consistent with eq. 3.53, 3.58, 3.67
  and the known toy2d solution (V, u* = −2x₂, w* = x₂²);
* ``control_weight="printed"``: S = 2I + ¼β²E₂ᵀE₂ exactly as printed in eq. 3.19/3.21.

Both the HJI and u* use the same S, which is how the thesis pairs them.  Note also that
minimising the bound (3.18) over u with the cost ½‖u‖² would give the quadratic term
−½V_x g₂ S Sᵀ g₂ᵀ V_xᵀ rather than −½V_x g₂ S g₂ᵀ V_xᵀ; this module follows the thesis's
equations, not a re-derivation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from offline.problem import SpecError

ControlWeight = Literal["example", "printed"]
Batch = Callable[[np.ndarray], np.ndarray]

_FIELDS = ("f", "g1", "g2", "h", "H2", "E1", "E2")


@dataclass(frozen=True)
class ControlAffineGame:
    """Control-affine H∞ game with admissible uncertainties (thesis eq. 1.8–1.10).

    Build it with :meth:`make`, which checks every shape at a probe state.
    """

    name: str
    n_states: int
    n_controls: int
    n_disturbances: int
    f: Batch
    g1: Batch
    g2: Batch
    h: Batch
    H2: Batch
    E1: Batch
    E2: Batch
    beta: float = 1.0
    """Bound on the uncertainty, ‖F‖² ≤ β (enters as β², as in eq. 3.13–3.21)."""
    gamma: float = 1.0
    """Attenuation level γ."""
    control_weight: ControlWeight = "example"
    """Which constant S to use in u* and in the HJI; see the module docstring."""
    state_names: tuple[str, ...] = ()
    control_scale: tuple[float, ...] | None = None
    """Physical control u = control_scale ⊙ ũ when the game is written in scaled controls
    ũ = R^{½}u (a weighted cost ½uᵀRu becomes the ½‖ũ‖² of eq. 3.4); None means 1."""

    @classmethod
    def make(cls, **kwargs) -> ControlAffineGame:
        """Construct and validate; bad input raises :class:`SpecError` naming the field."""
        if kwargs.get("control_weight", "example") not in ("example", "printed"):
            raise SpecError(
                f"control_weight: unknown value {kwargs['control_weight']!r}; possible values: 'example', 'printed'"
            )
        for name in ("beta", "gamma"):
            v = kwargs.get(name, 1.0)
            if not np.isfinite(v) or v <= 0:
                raise SpecError(f"{name}: must be a positive finite number, got {v!r}")
        n = int(kwargs.get("n_states", 0))
        if n < 1:
            raise SpecError(f"n_states: must be >= 1, got {n}")
        game = cls(**kwargs)
        game._check_shapes()
        return game

    def _check_shapes(self) -> None:
        n, m, p = self.n_states, self.n_controls, self.n_disturbances
        x = np.full((3, n), 0.3)
        out = {}
        for name in _FIELDS:
            fn = getattr(self, name)
            if not callable(fn):
                raise SpecError(f"{name}: must be a callable of a (Q, n) state batch")
            out[name] = np.asarray(fn(x), dtype=float)
        s = out["E1"].shape[-1] if out["E1"].ndim == 2 else -1
        expected = {
            "f": (3, n),
            "g1": (3, n, p),
            "g2": (3, n, m),
            "H2": (3, n, m),
            "E1": (3, s),
            "E2": (3, s, m),
        }
        for name, shape in expected.items():
            if out[name].shape != shape:
                raise SpecError(f"{name}: expected shape {shape} for a batch of 3 states, got {out[name].shape}")
        if out["h"].ndim != 2 or out["h"].shape[0] != 3:
            raise SpecError(f"h: expected shape (3, k) for a batch of 3 states, got {out['h'].shape}")

    # ------------------------------------------------------------------ HJI pieces
    def control_matrix(self, x: np.ndarray) -> np.ndarray:
        """S(x), shape (Q, m, m): 2I (``example``) or 2I + ¼β²E₂ᵀE₂ (``printed``, eq. 3.19)."""
        Q = x.shape[0]
        S = np.broadcast_to(2.0 * np.eye(self.n_controls), (Q, self.n_controls, self.n_controls)).copy()
        if self.control_weight == "printed":
            E2 = self.E2(x)
            S += 0.25 * self.beta**2 * np.einsum("qsi,qsj->qij", E2, E2)
        return S

    def hji_terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Drift, quadratic form and source of the HJI residual (eq. 3.21).

        R(x) = V_x f + ½ V_x M V_xᵀ + l, with
        M = γ⁻² g₁g₁ᵀ + H₂H₂ᵀ − g₂ S g₂ᵀ  and  l = ½‖h‖² + ½β²E₁ᵀE₁.

        Returns ``f (Q, n)``, ``M (Q, n, n)``, ``l (Q,)``.
        """
        g1, g2, H2 = self.g1(x), self.g2(x), self.H2(x)
        S = self.control_matrix(x)
        M = (
            np.einsum("qip,qjp->qij", g1, g1) / self.gamma**2
            + np.einsum("qir,qjr->qij", H2, H2)
            - np.einsum("qia,qab,qjb->qij", g2, S, g2)
        )
        h, E1 = self.h(x), self.E1(x)
        l = 0.5 * np.sum(h**2, axis=1) + 0.5 * self.beta**2 * np.sum(E1**2, axis=1)
        return self.f(x), M, l

    def feedback(self, x: np.ndarray, Vx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """u* = −Sᵀ g₂ᵀ V_xᵀ and w* = γ⁻² g₁ᵀ V_xᵀ (eq. 3.19) for rows ``Vx`` (Q, n)."""
        S = self.control_matrix(x)
        u = -np.einsum("qba,qib,qi->qa", S, self.g2(x), Vx)
        w = np.einsum("qip,qi->qp", self.g1(x), Vx) / self.gamma**2
        if self.control_scale is not None:
            u = u * np.asarray(self.control_scale)[None, :]
        return u, w

    def xdot(self, x: np.ndarray, u: np.ndarray, w: np.ndarray, F: np.ndarray | float = 0.0) -> np.ndarray:
        """Right-hand side of eq. 1.8 with Δf, Δg₂ from eq. 1.10; F is (m, s) or a scalar; u physical."""
        x = np.atleast_2d(x)
        u = np.atleast_2d(u)
        if self.control_scale is not None:
            u = u / np.asarray(self.control_scale)[None, :]
        w = np.atleast_2d(w)
        F = np.broadcast_to(np.asarray(F, dtype=float), (self.n_controls, self.E1(x).shape[1]))
        g2 = self.g2(x)
        dF = np.einsum("qir,rs,qs->qi", self.H2(x), F, self.E1(x))
        gain = np.eye(self.n_controls)[None] + np.einsum("rs,qsm->qrm", F, self.E2(x))
        return self.f(x) + dF + np.einsum("qip,qp->qi", self.g1(x), w) + np.einsum("qir,qrm,qm->qi", g2, gain, u)
