"""The MCP game's nonlinear pieces as SX functions of one node, for the ``graph="mx"`` NLP.

The expanded (``"sx"``) NLP inlines the dynamics at every node of every scenario, and
IPOPT's exact Hessian then differentiates the inner stationarity conditions ∇ℒ = 0 once
more: third derivatives of f, inlined node by node. On a robot arm that graph needs
gigabytes. Here the same conditions (thesis eq. 4.33–4.41) are assembled in MX from a
few SX functions mapped over the nodes (:class:`NodePieces`):

* ``dyn(x, u, w, θ, λ; t) -> (f, ∇ₓ(λᵀf), ∇_w(λᵀf), ∇_θ(λᵀf))`` at a collocated node,
* ``stage(x, u, w) -> (ℓ, ∇ₓℓ, ∇_wℓ)`` at every node, ``terminal(x) -> (φ, ∇φ)``,
* ``comp(μ, v; b, mask, sign) -> μ·sign·(v − b)·mask``, the relaxed complementarity products.

Everything else (the differentiation matrix, the node-0 extrapolation, the quadrature,
the epigraph) is affine in the decision variables and the pieces' outputs, so IPOPT's
derivatives are assembled from each piece's own (:class:`offline.pieces.PieceGraph`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from offline.pieces import Piece, casadi_name
from offline.problem import Model, RobustProblem


class NodePieces:
    """The per-node pieces of one model (see the module docstring)."""

    def __init__(self, problem: RobustProblem, model: Model) -> None:
        nx, nu, nw, nq = model.nx, problem.nu, problem.nw, problem.ntheta
        self.sizes = (nx, nu, nw, nq)
        x, u, w = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("w", nw)
        th, t, lam = ca.SX.sym("theta", nq), ca.SX.sym("t"), ca.SX.sym("lam", nx)
        tag = casadi_name(model.name)
        f = ca.SX(model.f(x, u, w, th, t))
        lf = ca.dot(lam, f)
        self.dyn = Piece.build(f"mcp_dyn_{tag}", ca.vertcat(x, u, w, th, lam), t,
                               ca.vertcat(f, ca.gradient(lf, x), ca.gradient(lf, w), ca.gradient(lf, th)))
        ell = ca.SX(problem.stage_cost(model, x, u, w))
        self.stage = Piece.build(f"mcp_stage_{tag}", ca.vertcat(x, u, w), ca.SX.sym("none", 0),
                                 ca.vertcat(ell, ca.gradient(ell, x), ca.gradient(ell, w)))
        phi = ca.SX(problem.terminal_cost(model, x))
        self.terminal = Piece.build(f"mcp_terminal_{tag}", x, ca.SX.sym("none", 0), ca.vertcat(phi, ca.gradient(phi, x)))


def comp_piece(rows: int) -> Piece:
    """μ·sign·(v − b)·mask for ``rows`` entries; c = (b, mask, sign)."""
    mu, v = ca.SX.sym("mu", rows), ca.SX.sym("v", rows)
    b, mask, sign = ca.SX.sym("b", rows), ca.SX.sym("mask", rows), ca.SX.sym("sign")
    return Piece.build(f"mcp_comp_{rows}", ca.vertcat(mu, v), ca.vertcat(b, mask, sign), mu * (sign * (v - b)) * mask)


def extrapolation_matrix(extrap: np.ndarray, n: int) -> np.ndarray:
    """E (n − 1 × n) with V_full = V @ E: node 0 from the first nodes of V by ``extrap``
    (:func:`offline.solvers.base.node0_extrapolation`), the other nodes copied."""
    E = np.zeros((n - 1, n))
    E[: len(extrap), 0] = extrap
    E[np.arange(n - 1), np.arange(1, n)] = 1.0
    return E
