"""Finite-horizon L2 gain from the disturbance to the cost's output, for the concavity test of γ.

With the control held fixed, the inner problem max_w ½∫(‖h(x)‖²_Q − γ²‖w‖²)dt + ½x(T)ᵀPx(T)
has, along a trajectory and to second order in a small w, the curvature of

    ½‖G w‖² − ½γ²‖w‖²,    G: w ↦ (Q^½ h_x δx(t), P^½ δx(T)),

where δx solves the dynamics linearised along that trajectory (δx(0) = 0). It is concave
there only if γ exceeds the operator norm ‖G‖, the open-loop L2 gain: below it the
adversary gains by growing w until a bound stops it, the inner maximum sits on the box
boundary, and first-order (MCP) conditions admit minima and saddles as well. Terms from
the curvature of f and h (λᵀf_xx, ...) are left out, so the gain is a guide for γ, not a
proof of concavity; the MCP solver's saddle check tests the real thing after a solve.

G is built on ``steps`` uniform steps with zero-order-hold w (exact per-step exponentials
of the linearisation at each step's start) and its norm is the largest singular value.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.linalg import expm

from library_db.trajectory import interpolate
from offline.problem import Model, RobustProblem


def linear_gain(A: np.ndarray, B: np.ndarray, C: np.ndarray, dt: float,
                P_half: np.ndarray | None = None) -> float:
    """L2 gain of ẋ = A(t)x + B(t)w, z = C(t)x, x(0) = 0, plus a terminal output P^½x(T).

    ``A`` (n, nx, nx), ``B`` (n, nx, nw), ``C`` (n, nz, nx): the matrices at the start of
    each of the n steps of length ``dt`` (C may have n + 1, the last for the end); w is
    constant on each step and z is sampled at the step ends (‖z‖² ≈ dt Σ|z_k|²).
    """
    A, B, C = (np.asarray(M, float) for M in (A, B, C))
    if A.ndim != 3 or B.ndim != 3 or C.ndim != 3:
        raise ValueError("A, B, C: expected one matrix per step, shapes (n, nx, nx), (n, nx, nw), (n or n + 1, nz, nx)")
    n = A.shape[0]
    nx, nw = B.shape[1], B.shape[2]
    X = np.zeros((nx, n * nw))  # δx after k steps as a linear map of the stacked w
    rows = []
    block = np.zeros((nx + nw, nx + nw))
    for k in range(n):
        block[:nx, :nx], block[:nx, nx:] = A[k], B[k]
        E = expm(block * dt)
        X = E[:nx, :nx] @ X
        X[:, k * nw:(k + 1) * nw] += E[:nx, nx:]
        rows.append(C[min(k + 1, C.shape[0] - 1)] @ X)
    G = np.vstack(rows)
    if P_half is not None:
        G = np.vstack([G, np.asarray(P_half, float) @ X / np.sqrt(dt)])
    return float(np.linalg.svd(G, compute_uv=False)[0])


def psd_sqrt(P: np.ndarray) -> np.ndarray:
    """The symmetric square root of a positive semi-definite matrix (negative eigenvalues of
    round-off clipped to 0)."""
    lam, V = np.linalg.eigh(0.5 * (P + P.T))
    return (V * np.sqrt(np.clip(lam, 0.0, None))) @ V.T


def lti_gain(A, B, C, horizon: float, steps: int = 200, P_half=None) -> float:
    """:func:`linear_gain` of a time-invariant system over ``horizon``."""
    def rep(M):
        return np.repeat(np.asarray(M, float)[None], steps, axis=0)
    return linear_gain(rep(A), rep(B), rep(C), horizon / steps, P_half)


def _jacobians(model: Model, nw: int, ntheta: int) -> ca.Function:
    # MX: the Jacobians become calls of f's own derivative functions (inlining a robot's
    # dynamics into SX and differentiating it is slow)
    x, u = ca.MX.sym("x", model.nx), ca.MX.sym("u", model.f.size1_in(1))
    w, th = ca.MX.sym("w", nw), ca.MX.sym("theta", ntheta)
    t = ca.MX.sym("t")
    xdot = model.f(x, u, w, th, t)
    z = model.h(x)
    return ca.Function("lin", [x, u, w, th, t], [ca.jacobian(xdot, x), ca.jacobian(xdot, w), ca.jacobian(z, x)])


def open_loop_gain(problem: RobustProblem, t_nodes, x_nodes, u_nodes, steps: int = 200) -> float:
    """Open-loop L2 gain of ``problem`` along a planned trajectory (w = 0, θ nominal).

    ``x_nodes`` is a list with one (n_nodes, nx_α) array per model (a Solution's ``x``)
    and ``u_nodes`` (n_nodes, nu) the control, both on the node times ``t_nodes``.
    Each model's disturbance-to-output map is weighted by the problem's Q and P; under
    ``aggregate = "max"`` every model has its own adversary (the largest gain counts),
    under ``"sum"`` one w drives all of them (their maps are stacked).
    """
    t_nodes = np.asarray(t_nodes, float)
    dt = problem.horizon / steps
    ts = t_nodes[0] + dt * np.arange(steps + 1)
    us = interpolate(t_nodes, np.asarray(u_nodes, float), ts)
    lo, hi = problem.bounds("u")
    us = np.clip(us, lo, hi)
    q_half = np.sqrt(np.asarray(problem.spec.Q, float))
    th = problem.theta_nominal
    stacked = []
    cache = problem.extras.setdefault("_gain_jacobians", {})
    for a, model in enumerate(problem.models):
        xs = interpolate(t_nodes, np.asarray(x_nodes[a], float), ts)
        if (a, steps) not in cache:
            cache[a, steps] = _jacobians(model, problem.nw, problem.ntheta).map(steps + 1)
        lin = cache[a, steps]
        Jx, Jw, Hx = (np.asarray(m) for m in lin(xs.T, us.T, np.zeros((problem.nw, steps + 1)),
                                                   np.tile(th[:, None], (1, steps + 1)), ts - t_nodes[0]))
        nx, nw = model.nx, problem.nw
        A = Jx.reshape(nx, steps + 1, nx).transpose(1, 0, 2)[:-1]
        B = Jw.reshape(nx, steps + 1, nw).transpose(1, 0, 2)[:-1]
        C = q_half[None, :, None] * Hx.reshape(-1, steps + 1, nx).transpose(1, 0, 2)
        P = problem.spec.P_scale * np.asarray(model.P, float)
        stacked.append((A, B, C, psd_sqrt(P) if np.any(P) else None))
    if problem.spec.aggregate == "max" or len(stacked) == 1:
        return max(linear_gain(A, B, C, dt, Ph) for A, B, C, Ph in stacked)
    # one shared w: block-diagonal states, the same input columns
    from scipy.linalg import block_diag

    A = np.stack([block_diag(*[s[0][k] for s in stacked]) for k in range(steps)])
    B = np.stack([np.vstack([s[1][k] for s in stacked]) for k in range(steps)])
    C = np.stack([block_diag(*[s[2][k] for s in stacked]) for k in range(steps + 1)])
    Phs = [s[3] if s[3] is not None else np.zeros((0, s[0].shape[1])) for s in stacked]
    Ph = block_diag(*Phs) if any(p.size for p in Phs) else None
    return linear_gain(A, B, C, dt, Ph)
