"""Galerkin approximation of the HJI value function (thesis §3.3, eq. 3.21, 3.30–3.35, 3.64).

For Ṽ(x) = Σᵢ cᵢ φᵢ(x) the HJI residual (eq. 3.21 as an equation) is

    R(x; c) = V_x f + ½ V_x M V_xᵀ + l,   V_x = Σᵢ cᵢ ∇φᵢ(x),

with M and l from :meth:`ControlAffineGame.hji_terms`.  R is quadratic in c, so the
residual and its exact Jacobian ∂R/∂c = ∇φ·(f + M V_xᵀ) are cheap at the quadrature nodes.

Equations solved (unknowns: the coefficients of the non-constant basis functions):

* Galerkin conditions ∫ R φᵢ dx / vol = 0 for every non-constant φᵢ (eq. 3.34; the test
  space is the trial space, as in eq. 3.33);
* V(x₀) = 0 at the equilibrium x₀ (eq. 3.64): the constant coefficient never enters R,
  so it is eliminated and set afterwards from V(x₀) = 0; a basis without a constant gets
  V(x₀) = 0 as one more equation;
* optionally R(x₀) = 0 (``origin_condition``), the extra condition the thesis uses right
  after eq. 3.64 to fix w₂ = 0 in the polynomial example.

The system is solved by a trust-region method: scipy ``least_squares`` (``trf``,
``dogbox``, ``lm``) or MINPACK's Powell-hybrid dogleg ``root(method="hybr")`` — the
latter is the closest to the "trust-region dogleg" of §3.4.3 and needs a square system.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.optimize import least_squares, root

from offline.problem import SpecError
from offline.value_function.bases import FourierBasis, PolynomialBasis, _as_batch, constant_index
from offline.value_function.game import ControlAffineGame
from offline.value_function.quadrature import Quadrature

Basis = PolynomialBasis | FourierBasis


class GalerkinSettings(BaseModel):
    """Settings of the Galerkin solve; unknown keys are rejected."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    method: Literal["trf", "dogbox", "lm", "hybr"] = Field(
        "trf",
        description="Trust-region solver: scipy least_squares 'trf'/'dogbox'/'lm', or root 'hybr' "
        "(Powell dogleg; square systems only, so origin_condition must be False).",
    )
    max_iterations: int = Field(
        200,
        ge=1,
        le=100000,
        description="Cap on residual evaluations (least_squares max_nfev, root maxfev). With the exact "
        "Jacobian one evaluation is one trust-region iteration for trf/dogbox.",
    )
    tol: float = Field(1e-12, gt=0, description="xtol = ftol = gtol of the solver.")
    origin_condition: bool = Field(False, description="Add R(x₀) = 0 as an equation (thesis, after eq. 3.64).")
    origin: list[float] | None = Field(None, description="Equilibrium x₀ with V(x₀) = 0; default the zero state.")
    starts: int = Field(
        1,
        ge=1,
        le=1000,
        description="Number of starts. The Galerkin system is quadratic and may have spurious roots "
        "(the eq. 3.60 system has one); start 1 is `initial`, the "
        "others add N(0, start_scale²) noise to it, and the root with the smallest RMS HJI residual wins.",
    )
    start_scale: float = Field(1.0, gt=0, description="Standard deviation of the extra starts' perturbation.")
    seed: int = Field(0, description="Seed of the extra starts.")
    root_tol: float = Field(
        1e-8,
        gt=0,
        description="A converged least-squares point whose equations exceed this (max-norm) is reported "
        "as status 'stationary' (a local minimum of the squared equations, not a root).",
    )

    @model_validator(mode="after")
    def _square_for_hybr(self):
        if self.method == "hybr" and self.origin_condition:
            raise SpecError("method: 'hybr' needs a square system; set origin_condition=False or use 'trf'")
        return self


class GalerkinProblem:
    """Galerkin system for one (game, basis, quadrature); build once, solve many times.

    The basis values, gradients and HJI terms at the quadrature nodes are computed here
    and reused by every :meth:`solve` (different starts, settings or iteration caps).

    The Galerkin domain is the quadrature's box, deliberately separate from a Fourier
    basis's scaling box: every cos(π c·x̃) has zero slope on the faces of its own box, so a
    value function whose gradient is non-zero on the domain boundary (toy2d: V_x = x) is
    only representable if the basis box is larger than the domain.  For toy2d the fit is on
    [0, L]² with the basis box [0, 2L]² (a half-period of the cosines covers the domain
    and V_x(0) = 0 holds by construction); with the basis box equal to the domain even
    the projection of the exact V leaves a large residual.
    """

    def __init__(self, game: ControlAffineGame, basis: Basis, quadrature: Quadrature):
        if not isinstance(game, ControlAffineGame):
            raise SpecError("game: expected a ControlAffineGame (see ControlAffineGame.make)")
        if not isinstance(basis, PolynomialBasis | FourierBasis):
            raise SpecError("basis: expected a PolynomialBasis or FourierBasis")
        if basis.n_states != game.n_states:
            raise SpecError(f"basis: has {basis.n_states} states, game has {game.n_states}")
        if not isinstance(quadrature, Quadrature):
            raise SpecError("quadrature: expected a Quadrature (see make_quadrature)")
        if quadrature.nodes.shape[1] != game.n_states:
            raise SpecError(f"quadrature: has {quadrature.nodes.shape[1]} dimensions, game has {game.n_states}")
        self.game, self.basis, self.quadrature = game, basis, quadrature
        x = quadrature.nodes
        self._phi = basis.values(x)
        self._grad = basis.gradients(x)
        self._f, self._M, self._l = game.hji_terms(x)
        self._w = quadrature.weights / quadrature.volume
        self.constant = constant_index(basis)
        self.free = np.array([i for i in range(basis.size) if i != self.constant], dtype=int)

    def residual_at(self, x: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
        """HJI residual R(x) (eq. 3.21 with = 0) for a batch of states."""
        x = _as_batch(x, self.game.n_states)
        f, M, l = self.game.hji_terms(x)
        return _residual(self.basis.gradients(x), f, M, l, np.asarray(coefficients, float))[0]

    def _origin(self, settings: GalerkinSettings) -> np.ndarray:
        x0 = np.zeros(self.game.n_states) if settings.origin is None else np.asarray(settings.origin, float)
        if x0.shape != (self.game.n_states,):
            raise SpecError(f"origin: expected {self.game.n_states} values, got {len(x0)}")
        return x0

    def solve(self, settings: GalerkinSettings | None = None, initial: np.ndarray | None = None) -> ValueFunction:
        """Solve the Galerkin system from ``initial`` (full coefficient vector; default zeros).

        With ``settings.starts > 1`` the best root over all starts is returned (see
        :class:`GalerkinSettings`); ``nfev``/``solve_time_s`` then cover all starts.
        """
        settings = settings or GalerkinSettings()
        N = self.basis.size
        c_init = np.zeros(N) if initial is None else np.asarray(initial, dtype=float).reshape(-1)
        if c_init.shape != (N,):
            raise SpecError(f"initial: expected {N} coefficients, got {c_init.size}")
        rng = np.random.default_rng(settings.seed)
        best, nfev, njev, elapsed = None, 0, 0, 0.0
        for k in range(settings.starts):
            c0 = c_init if k == 0 else c_init + settings.start_scale * rng.standard_normal(N)
            vf = self._solve_once(settings, c0)
            nfev, njev, elapsed = nfev + vf.nfev, njev + vf.njev, elapsed + vf.solve_time_s
            key = (vf.status != "converged", vf.stats.rms if np.isfinite(vf.stats.rms) else np.inf)
            if best is None or key < best[0]:
                best = (key, vf)
        vf = best[1]
        if settings.starts == 1:
            return vf
        return dataclasses.replace(vf, nfev=nfev, njev=njev, solve_time_s=elapsed, message=f"best of {settings.starts} starts: {vf.message}")

    def _solve_once(self, settings: GalerkinSettings, c_init: np.ndarray) -> ValueFunction:
        N, free = self.basis.size, self.free
        x0 = self._origin(settings)
        phi0 = self.basis.values(x0)[0]
        need_v0_row = self.constant is None and np.any(np.abs(phi0) > 0)
        if settings.method == "hybr" and need_v0_row:
            raise SpecError("method: 'hybr' needs a square system; this basis has no constant term for V(x0) = 0")
        grad0 = self.basis.gradients(x0)
        f0, M0, l0 = self.game.hji_terms(x0[None])
        phi_t = self._phi[:, free]  # test functions
        w = self._w

        def full(cf: np.ndarray) -> np.ndarray:
            c = np.zeros(N)
            c[free] = cf
            if self.constant is not None:
                c[self.constant] = -(phi0[free] @ cf) / phi0[self.constant]
            return c

        def equations(cf):
            c = full(cf)
            R, dR = _residual(self._grad, self._f, self._M, self._l, c)
            eq = [phi_t.T @ (w * R)]
            jac = [phi_t.T @ (w[:, None] * dR[:, free])]
            if settings.origin_condition:
                R0, dR0 = _residual(grad0, f0, M0, l0, c)
                eq.append(R0)
                jac.append(dR0[:, free])
            if need_v0_row:
                eq.append(np.array([phi0 @ c]))
                jac.append(phi0[None, free])
            return np.concatenate(eq), np.vstack(jac)

        cache: dict = {}

        def fun(cf):
            cache["x"] = cf.copy()
            cache["v"] = equations(cf)
            return cache["v"][0]

        def jac(cf):
            if "x" not in cache or not np.array_equal(cache["x"], cf):
                fun(cf)
            return cache["v"][1]

        tic = time.perf_counter()
        try:
            cf, nfev, njev, status, message = self._run_solver(settings, fun, jac, c_init[free])
        except (ValueError, np.linalg.LinAlgError) as exc:  # scipy refuses non-finite residuals
            cf, nfev, njev, status, message = c_init[free], 0, 0, "failed", f"solver error: {exc}"
        elapsed = time.perf_counter() - tic
        return self._result(settings, full, equations, cf, nfev, njev, status, message, elapsed, grad0, f0, M0, l0, phi0)

    @staticmethod
    def _run_solver(settings, fun, jac, start):
        if settings.method == "hybr":
            sol = root(fun, start, jac=jac, method="hybr", options={"maxfev": settings.max_iterations, "xtol": settings.tol})
            cf, nfev, njev = sol.x, int(sol.nfev), int(getattr(sol, "njev", 0))
            status = "converged" if sol.status == 1 else ("max_iterations" if sol.status == 2 else "failed")
            message = str(sol.message)
        else:
            sol = least_squares(
                fun,
                start,
                jac=jac,
                method=settings.method,
                max_nfev=settings.max_iterations,
                xtol=settings.tol,
                ftol=settings.tol,
                gtol=settings.tol,
            )
            cf, nfev, njev = sol.x, int(sol.nfev), int(sol.njev or 0)
            status = "converged" if sol.status > 0 else ("max_iterations" if sol.status == 0 else "failed")
            message = str(sol.message)
        return cf, nfev, njev, status, message

    def _result(self, settings, full, equations, cf, nfev, njev, status, message, elapsed, grad0, f0, M0, l0, phi0):
        w, free = self._w, self.free
        c = full(cf)
        eqs = equations(cf)[0]
        R = _residual(self._grad, self._f, self._M, self._l, c)[0]
        stats = ResidualStats(
            rms=float(np.sqrt(abs(np.sum(w * R**2)))),
            max_abs=float(np.max(np.abs(R))),
            galerkin_norm=float(np.linalg.norm(eqs[: free.size])),
            origin_residual=float(_residual(grad0, f0, M0, l0, c)[0][0]),
            value_at_origin=float(phi0 @ c),
        )
        if status == "converged" and not np.max(np.abs(eqs), initial=0.0) <= settings.root_tol:
            status = "stationary"
            message = f"equations not satisfied (max {np.max(np.abs(eqs)):.2e} > root_tol); solver said: {message}"
        if not np.all(np.isfinite(c)):
            status, message = "failed", f"non-finite coefficients; solver said: {message}"
        return ValueFunction(
            game=self.game,
            basis=self.basis,
            coefficients=c,
            stats=stats,
            status=status,
            message=message,
            nfev=nfev,
            njev=njev,
            solve_time_s=elapsed,
            quadrature_rule=self.quadrature.rule,
            quadrature_nodes=int(self.quadrature.nodes.shape[0]),
            settings=settings,
        )


def _residual(grad, f, M, l, c):
    """R (Q,) and ∂R/∂c (Q, N) at the points where ``grad`` (Q, N, n) was evaluated."""
    p = np.einsum("qin,i->qn", grad, c)
    Mp = np.einsum("qij,qj->qi", M, p)
    R = np.sum(p * f, axis=1) + 0.5 * np.sum(p * Mp, axis=1) + l
    dR = np.einsum("qin,qn->qi", grad, f + Mp)  # M is symmetric
    return R, dR


@dataclass(frozen=True)
class ResidualStats:
    """HJI residual of a solution over the Galerkin domain."""

    rms: float
    """√(∫R² dx / vol) by the quadrature (an estimate for Smolyak grids: signed weights)."""
    max_abs: float
    """max |R| over the quadrature nodes."""
    galerkin_norm: float
    """‖(∫Rφᵢ dx / vol)ᵢ‖₂ over the non-constant test functions."""
    origin_residual: float
    """R(x₀)."""
    value_at_origin: float
    """Ṽ(x₀) (zero up to rounding)."""


@dataclass(frozen=True)
class ValueFunction:
    """An approximate value function Ṽ = Σ cᵢφᵢ with its feedback laws (eq. 3.19)."""

    game: ControlAffineGame
    basis: Basis
    coefficients: np.ndarray
    stats: ResidualStats
    status: Literal["converged", "max_iterations", "stationary", "failed"]
    message: str
    nfev: int
    njev: int
    solve_time_s: float
    quadrature_rule: str
    quadrature_nodes: int
    settings: GalerkinSettings = field(default_factory=GalerkinSettings)

    @property
    def success(self) -> bool:
        return self.status == "converged"

    def value(self, x: np.ndarray) -> np.ndarray:
        """Ṽ(x) for a batch (Q,) or a single state (scalar array)."""
        x = np.asarray(x, float)
        v = self.basis.values(x) @ self.coefficients
        return v if x.ndim == 2 else v[0]

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """V_x(x), rows (Q, n) or (n,)."""
        x = np.asarray(x, float)
        g = np.einsum("qin,i->qn", self.basis.gradients(x), self.coefficients)
        return g if x.ndim == 2 else g[0]

    def residual(self, x: np.ndarray) -> np.ndarray:
        """HJI residual R(x) (eq. 3.21 with equality)."""
        x = np.asarray(x, float)
        xb = _as_batch(x, self.game.n_states)
        f, M, l = self.game.hji_terms(xb)
        r = _residual(self.basis.gradients(xb), f, M, l, self.coefficients)[0]
        return r if x.ndim == 2 else r[0]

    def feedback(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u*(x), w*(x)) of eq. 3.19 with the game's control weight S."""
        x = np.asarray(x, float)
        xb = _as_batch(x, self.game.n_states)
        u, w = self.game.feedback(xb, self.gradient(xb))
        return (u, w) if x.ndim == 2 else (u[0], w[0])

    def u(self, x: np.ndarray) -> np.ndarray:
        """Control u*(x) = −Sᵀ g₂ᵀ V_xᵀ."""
        return self.feedback(x)[0]

    def w(self, x: np.ndarray) -> np.ndarray:
        """Worst-case disturbance w*(x) = γ⁻² g₁ᵀ V_xᵀ."""
        return self.feedback(x)[1]

    def to_dict(self) -> dict:
        return {
            "game": self.game.name,
            "control_weight": self.game.control_weight,
            "basis": self.basis.to_dict(),
            "basis_size": self.basis.size,
            "coefficients": self.coefficients.tolist(),
            "status": self.status,
            "message": self.message,
            "nfev": self.nfev,
            "njev": self.njev,
            "solve_time_s": self.solve_time_s,
            "quadrature": {"rule": self.quadrature_rule, "nodes": self.quadrature_nodes},
            "residual": self.stats.__dict__.copy(),
            "settings": self.settings.model_dump(),
        }


def solve_value_function(
    game: ControlAffineGame,
    basis: Basis,
    quadrature: Quadrature,
    settings: GalerkinSettings | None = None,
    initial: np.ndarray | None = None,
) -> ValueFunction:
    """One-shot :class:`GalerkinProblem` build and solve."""
    return GalerkinProblem(game, basis, quadrature).solve(settings, initial)
