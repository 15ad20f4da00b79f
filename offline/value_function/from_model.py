"""Control-affine game from a CasADi :class:`offline.problem.Model` (e.g. biped3, thesis §6.2).

The thesis writes biped3's HJI by hand; here the pieces of eq. 1.8 are read off the
model's ``f(x, u, w, θ, t)`` with CasADi derivatives at θ = θ₀:

    f(x) = f(x, 0, 0, θ₀),   g₁ = ∂f/∂w,   g₂ = ∂f/∂u   (checked to be exact: affine model),

weighted costs are folded into the unweighted ½(‖z‖² − γ²‖w‖²) of eq. 3.4 by
ũ = R^{½}u and h̃ = Q^{½}h, and a scalar parameter θ ∈ [θ₀ − θ_u, θ₀ + θ_u] becomes the
admissible uncertainty (eq. 1.10) to first order in θ with F = (θ − θ₀)/θ_u · I (so
‖F‖ ≤ 1, β = 1) and the *matched* factorisation

    H₂ = g̃₂,   E₁ = θ_u g̃₂⁺ ∂f/∂θ,   E₂ = θ_u g̃₂⁺ ∂g̃₂/∂θ.

That factorisation is exact only when ∂f/∂θ and ∂g₂/∂θ lie in the range of g₂ (true for a
fully actuated mechanism such as biped3, where θ changes M(q) and G(q) only); otherwise
:func:`game_from_model` raises.  Other splittings H₂ → σH₂, E₁ → E₁/σ are equally
admissible and trade the two bound terms of eq. 3.14; σ = 1 is rtlib's choice, not the thesis's.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from offline.problem import Model, SpecError
from offline.value_function.game import ControlAffineGame, ControlWeight


def game_from_model(
    model: Model,
    *,
    Q=None,
    R=None,
    gamma: float = 1.0,
    theta_nominal: float = 0.0,
    theta_bound: float = 0.0,
    control_weight: ControlWeight = "example",
    probe: np.ndarray | None = None,
) -> ControlAffineGame:
    """Build a :class:`ControlAffineGame` from ``model`` (see the module docstring).

    Parameters
    ----------
    model
        CasADi model with ``f(x, u, w, theta, t)`` affine in u and w, and ``h(x)``.
    Q, R
        Diagonal output and control weights (default ones).
    gamma
        Attenuation level γ.
    theta_nominal, theta_bound
        θ₀ and the half-width θ_u of the parameter interval; θ_u = 0 ignores θ.
    probe
        States (P, n) used to check affinity and the matched factorisation (default:
        20 random states in [−0.1, 0.1]ⁿ).
    """
    f = model.f
    n, m, p = f.size1_in(0), f.size1_in(1), f.size1_in(2)
    nth = f.size1_in(3)
    Q = np.ones(model.h.size1_out(0)) if Q is None else np.asarray(Q, float).reshape(-1)
    R = np.ones(m) if R is None else np.asarray(R, float).reshape(-1)
    if Q.shape != (model.h.size1_out(0),) or np.any(Q < 0):
        raise SpecError(f"Q: expected {model.h.size1_out(0)} non-negative weights, got {Q.tolist()}")
    if R.shape != (m,) or np.any(R <= 0):
        raise SpecError(f"R: expected {m} positive weights, got {R.tolist()}")
    if theta_bound < 0 or (theta_bound > 0 and nth != 1):
        raise SpecError(f"theta_bound: must be >= 0 and needs exactly one parameter (model has {nth})")
    D = 1.0 / np.sqrt(R)  # u = D ũ

    x, u, w, th = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("w", p), ca.SX.sym("th", max(nth, 1))
    th_arg = th if nth else ca.DM.zeros(0)
    xdot = f(x, u, w, th_arg, 0.0)
    zero_u, zero_w = ca.DM.zeros(m), ca.DM.zeros(p)
    f0 = ca.substitute(ca.substitute(xdot, u, zero_u), w, zero_w)
    g1 = ca.jacobian(xdot, w)
    g2 = ca.mtimes(ca.jacobian(xdot, u), ca.DM(np.diag(D)))
    dfth = ca.jacobian(f0, th) if nth else ca.DM.zeros(n, 1)
    dg2th = ca.jacobian(ca.vec(g2), th) if nth else ca.DM.zeros(n * m, 1)
    th0 = ca.DM([theta_nominal] * max(nth, 1))
    pieces = [ca.substitute(e, th, th0) for e in (f0, g1, g2, dfth, dg2th)]
    fun = ca.Function("pieces", [x, u, w], pieces + [ca.substitute(xdot, th, th0)])
    hq = model.h

    def evaluate(xb: np.ndarray):
        xb = np.atleast_2d(np.asarray(xb, float))
        mapped = fun.map(xb.shape[0])
        out = mapped(xb.T, np.zeros((m, xb.shape[0])), np.zeros((p, xb.shape[0])))
        F0 = np.asarray(out[0]).T
        # a mapped (r × c) output is r × (c·Q) with the samples' blocks side by side
        G1 = np.asarray(out[1]).reshape(n, p, xb.shape[0], order="F").transpose(2, 0, 1)
        G2 = np.asarray(out[2]).reshape(n, m, xb.shape[0], order="F").transpose(2, 0, 1)
        Dth = np.asarray(out[3]).T  # (Q, n)
        DG2 = np.asarray(out[4]).reshape(n, m, xb.shape[0], order="F").transpose(2, 0, 1)
        return F0, G1, G2, Dth, DG2

    def pinv_g2(G2):
        return np.linalg.pinv(G2)  # (Q, m, n)

    def E1(xb):
        _, _, G2, Dth, _ = evaluate(xb)
        return theta_bound * np.einsum("qmn,qn->qm", pinv_g2(G2), Dth)

    def E2(xb):
        _, _, G2, _, DG2 = evaluate(xb)
        return theta_bound * np.einsum("qmn,qnk->qmk", pinv_g2(G2), DG2)

    def H2(xb):
        G2 = evaluate(xb)[2]
        return G2 if theta_bound > 0 else np.zeros_like(G2)

    def h(xb):
        xb = np.atleast_2d(np.asarray(xb, float))
        z = np.asarray(hq.map(xb.shape[0])(xb.T)).T.reshape(xb.shape[0], -1)
        return z * np.sqrt(Q)[None]

    # affinity and matched-uncertainty checks on probe states
    rng = np.random.default_rng(0)
    P = rng.uniform(-0.1, 0.1, size=(20, n)) if probe is None else np.atleast_2d(np.asarray(probe, float))
    F0, G1, G2, Dth, DG2 = evaluate(P)
    for k in range(min(len(P), 5)):
        uk, wk = rng.normal(size=m), rng.normal(size=p)
        full = np.asarray(fun(P[k], uk, wk)[-1]).ravel()
        affine = F0[k] + G1[k] @ wk + G2[k] @ (uk / D)
        if not np.allclose(full, affine, rtol=1e-8, atol=1e-8 * (1 + np.abs(full).max())):
            raise SpecError(f"model: {model.name} is not control-affine in u and w (mismatch {np.abs(full - affine).max():.2e})")
    if theta_bound > 0:
        e1, e2 = E1(P), E2(P)
        res1 = np.einsum("qnm,qm->qn", G2, e1) - theta_bound * Dth
        res2 = np.einsum("qnm,qmk->qnk", G2, e2) - theta_bound * DG2
        scale = 1e-8 * (1 + theta_bound * (np.abs(Dth).max() + np.abs(DG2).max()))
        if np.abs(res1).max() > scale or np.abs(res2).max() > scale:
            raise SpecError("theta_bound: ∂f/∂θ or ∂g₂/∂θ is not in the range of g₂ (unmatched uncertainty); use theta_bound=0")

    return ControlAffineGame.make(
        name=model.name,
        n_states=n,
        n_controls=m,
        n_disturbances=p,
        f=lambda xb: evaluate(xb)[0],
        g1=lambda xb: evaluate(xb)[1],
        g2=lambda xb: evaluate(xb)[2],
        h=h,
        H2=H2,
        E1=E1,
        E2=E2,
        beta=1.0,
        gamma=gamma,
        control_weight=control_weight,
        state_names=tuple(model.state_names),
        control_scale=tuple(D.tolist()),
    )


def value_function_for_problem(
    problem,
    *,
    basis: str = "polynomial",
    order: int = 4,
    points: int = 16,
    level: int = 4,
    max_iterations: int = 50,
    theta_bound: float | None = None,
    control_weight: ControlWeight = "example",
):
    """Galerkin value function for the nominal model of a :class:`RobustProblem`.

    This is the entry point the simulation harness wraps for the §6.2 baseline (biped3):
    ``ValueFunctionController(value_function_for_problem(get_system("biped3").problem()))``.

    The game takes Q, R, γ from the problem's spec and θ from its bounds (θ₀ = nominal,
    θ_u = the larger distance to a bound, unless ``theta_bound`` is given).  The Galerkin
    domain is ``problem.domain_low/high``, integrated by tensor Gauss–Legendre (``points``
    per axis) up to 3 states and a Smolyak grid of ``level`` above.  The start is the
    linearised game's quadratic V projected onto the basis (:mod:`.guess`).

    ``basis``: ``"polynomial"`` (all monomials of total degree ≤ ``order``),
    ``"fourier_uncoupled"`` or ``"fourier_coupled"`` (cosines of ``order``, basis box twice
    the domain about its centre).
    """
    from offline.value_function.bases import FourierBasis, PolynomialBasis
    from offline.value_function.galerkin import GalerkinProblem, GalerkinSettings
    from offline.value_function.guess import quadratic_guess
    from offline.value_function.quadrature import make_quadrature

    spec = problem.spec
    model = problem.models[0]
    th_lb, th_ub = np.asarray(spec.theta_lb, float), np.asarray(spec.theta_ub, float)
    th0 = np.asarray(spec.theta_nominal, float)
    if theta_bound is None:
        theta_bound = float(np.max(np.maximum(np.abs(th_ub - th0), np.abs(th_lb - th0)))) if th0.size == 1 else 0.0
    game = game_from_model(
        model, Q=spec.Q, R=spec.R, gamma=spec.gamma, theta_nominal=float(th0[0]) if th0.size else 0.0,
        theta_bound=theta_bound, control_weight=control_weight,
    )
    lo, hi = np.asarray(problem.domain_low, float), np.asarray(problem.domain_high, float)
    if basis == "polynomial":
        b = PolynomialBasis.total_degree(game.n_states, order)
    elif basis in ("fourier_uncoupled", "fourier_coupled"):
        c, half = 0.5 * (lo + hi), hi - lo
        b = getattr(FourierBasis, basis.split("_")[1])(order, c - half, c + half)
    else:
        raise SpecError(f"basis: unknown basis {basis!r}; possible values: 'polynomial', 'fourier_uncoupled', 'fourier_coupled'")
    quad = make_quadrature(lo, hi, points=points, level=level)
    start = quadratic_guess(game, b, quad)
    return GalerkinProblem(game, b, quad).solve(GalerkinSettings(max_iterations=max_iterations), start)
