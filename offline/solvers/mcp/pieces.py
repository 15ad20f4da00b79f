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
the epigraph) is affine in the decision variables x and the pieces' outputs Y. With
z = A x the pieces' inputs (A constant), IPOPT's derivatives are then assembled from each
piece's own SX Jacobian and Hessian, evaluated node by node (:class:`PieceGraph`):

    ∂g/∂x = G_x + G_Y · blockdiag(∂y/∂z) · A,    ∇²ℒ = Aᵀ · blockdiag(∇²_z(sᵀy)) · A,

with s = σ ∂f/∂Y + G_Yᵀ λ the multipliers each node's outputs carry. Letting CasADi
differentiate the MX graph instead seeds every mapped derivative with all the colours
of the whole NLP, which is far slower.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from offline.problem import Model, RobustProblem


@dataclass
class Piece:
    """y = fn(z, c) at one node, with ∂y/∂z and ∇²_z(sᵀy) as SX functions (c: constants)."""

    fn: ca.Function
    jac: ca.Function
    hess: ca.Function
    nz: int
    ny: int

    @classmethod
    def build(cls, name: str, z: ca.SX, c: ca.SX, y: ca.SX) -> "Piece":
        s = ca.SX.sym("s", y.size1())
        return cls(fn=ca.Function(name, [z, c], [y]),
                   jac=ca.Function(f"{name}_jac", [z, c], [ca.jacobian(y, z)]),
                   hess=ca.Function(f"{name}_hess", [z, c, s], [ca.hessian(ca.dot(s, y), z)[0]]),
                   nz=int(z.numel()), ny=int(y.numel()))


class NodePieces:
    """The per-node pieces of one model (see the module docstring)."""

    def __init__(self, problem: RobustProblem, model: Model) -> None:
        nx, nu, nw, nq = model.nx, problem.nu, problem.nw, problem.ntheta
        self.sizes = (nx, nu, nw, nq)
        x, u, w = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("w", nw)
        th, t, lam = ca.SX.sym("theta", nq), ca.SX.sym("t"), ca.SX.sym("lam", nx)
        tag = _clean(model.name)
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


def _clean(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name)


def extrapolation_matrix(extrap: np.ndarray, n: int) -> np.ndarray:
    """E (n − 1 × n) with V_full = V @ E: node 0 from the first nodes of V by ``extrap``
    (:func:`offline.solvers.base.node0_extrapolation`), the other nodes copied."""
    E = np.zeros((n - 1, n))
    E[: len(extrap), 0] = extrap
    E[np.arange(n - 1), np.arange(1, n)] = 1.0
    return E


@dataclass
class _Call:
    piece: Piece
    Z: ca.MX  # inputs, nz × n (affine in x)
    C: ca.DM  # constants, nc × n
    Y: ca.MX  # the symbol standing for the outputs, ny × n


class PieceGraph:
    """Records the piece calls of an NLP under construction (:meth:`call` returns a symbol
    for the outputs) and then builds the NLP's real expressions and IPOPT's derivative
    functions from them (:meth:`finish`)."""

    def __init__(self) -> None:
        self.calls: list[_Call] = []

    def call(self, piece: Piece, Z, C=None) -> ca.MX:
        n = int(Z.size2())
        C = ca.DM.zeros(0, n) if C is None else ca.DM(C)
        Y = ca.MX.sym(f"Y{len(self.calls)}", piece.ny, n)
        self.calls.append(_Call(piece, Z, C, Y))
        return Y

    def finish(self, x: ca.MX, p: ca.MX, f, g, others: list) -> tuple:
        """(f, g, others) with the pieces' real (mapped) calls in place of their symbols,
        and the options ``{"jac_g": …, "hess_lag": …}`` for ``nlpsol``."""
        Ys = [c.Y for c in self.calls]
        real = [c.piece.fn.map(int(c.Z.size2()))(c.Z, c.C) for c in self.calls]
        # the affine structure, read off an SX expansion (cheap: it holds no piece)
        lin = ca.Function("mcp_affine", [x, p, *Ys], [f, g, *[ca.vec(c.Z) for c in self.calls]]).expand()
        xs, ps = ca.SX.sym("x", x.numel()), ca.SX.sym("p", p.numel())
        ys = [ca.SX.sym(f"y{k}", Y.numel()) for k, Y in enumerate(Ys)]
        out = lin(xs, ps, *[ca.reshape(y, Y.size1(), Y.size2()) for y, Y in zip(ys, Ys)])
        yv = ca.vertcat(*ys)
        mats = [ca.jacobian(out[1], xs), ca.jacobian(out[1], yv), ca.jacobian(out[0], yv)]
        mats += [ca.jacobian(z, xs) for z in out[2:]]
        if any(ca.depends_on(m_, ca.vertcat(xs, yv)) for m_ in mats):
            raise RuntimeError("mcp graph 'mx': the NLP is not affine in x and the pieces' outputs")
        vals = ca.Function("mcp_affine_jac", [xs, ps, yv], mats)(0, 0, 0)
        Gx, GY, fY, As = vals[0], vals[1], vals[2], vals[3:]
        offs = np.cumsum([0] + [c.piece.ny * int(c.Z.size2()) for c in self.calls])
        f_r, g_r, *others_r = ca.substitute([f, g, *others], Ys, real)
        jac = Gx
        for k, c in enumerate(self.calls):
            n = int(c.Z.size2())
            J = ca.diagcat(*ca.horzsplit(c.piece.jac.map(n)(c.Z, c.C), c.piece.nz))
            jac = jac + ca.mtimes(GY[:, int(offs[k]):int(offs[k + 1])], ca.mtimes(J, As[k]))
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
        s = ca.mtimes(GY.T, lam_g) + lam_f * fY.T
        hess = 0
        for k, c in enumerate(self.calls):
            n = int(c.Z.size2())
            S = ca.reshape(s[int(offs[k]):int(offs[k + 1])], c.piece.ny, n)
            H = ca.diagcat(*ca.horzsplit(c.piece.hess.map(n)(c.Z, c.C, S), c.piece.nz))
            hess = hess + ca.mtimes(As[k].T, ca.mtimes(H, As[k]))
        hess = ca.triu(hess) if not isinstance(hess, int) else ca.MX(x.numel(), x.numel())
        opts = {"jac_g": ca.Function("mcp_jac_g", [x, p], [g_r, jac]),
                "hess_lag": ca.Function("mcp_hess_lag", [x, p, lam_f, lam_g], [hess])}
        return f_r, g_r, others_r, opts
