"""NLPs whose nonlinear part is a few SX functions of one node ("pieces") mapped over a
grid, the rest affine: IPOPT's derivatives assembled from each piece's own.

With z = A x + B p the inputs of a piece at its nodes, y(z; c) its outputs (c: constants
or parameters) and the NLP's f and g affine in (x, Y):

    ∂g/∂x = G_x + G_Y · blockdiag(∂y/∂z) · A,    ∇²ℒ = Aᵀ · blockdiag(∇²_z(sᵀy)) · A,

with s = σ ∂f/∂Y + G_Yᵀ λ the multipliers each node's outputs carry. Each block is one
evaluation of a small SX function. Letting CasADi differentiate the MX graph instead seeds
every mapped derivative with all the colours of the whole NLP, which is far slower, and
expanding it to SX inlines every node's derivatives (gigabytes for a robot arm's game).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import casadi as ca
import numpy as np


def casadi_name(text: str) -> str:
    """``text`` as a valid CasADi function name (a model's name inside a piece's): runs of
    characters other than letters and digits become one underscore, none at either end
    (CasADi refuses consecutive underscores, and :meth:`Piece.build` appends ``_jac`` and
    ``_hess``)."""
    return re.sub(r"[^0-9A-Za-z]+", "_", text).strip("_")


@dataclass
class Piece:
    """y = fn(z, c) at one node, with ∂y/∂z and ∇²_z(sᵀy) as SX functions (c: constants)."""

    fn: ca.Function
    jac: ca.Function
    hess: ca.Function
    nz: int
    ny: int

    @classmethod
    def build(cls, name: str, z: ca.SX, c: ca.SX, y: ca.SX, opts: dict | None = None,
              compiled: bool = False) -> "Piece":
        """``opts``: CasADi options of the three functions. ``compiled``: ``fn`` (with its
        first derivatives) and ``jac`` are compiled to C through the build cache
        (:func:`offline.buildcache.compiled_function`, gcc -O0), so a later process loads
        them. ``hess`` stays an SX function: compiled at -O0 it evaluates slower than
        CasADi's virtual machine, and gcc needs the most memory on it."""
        s, o = ca.SX.sym("s", y.size1()), dict(opts or {})
        fns = (ca.Function(name, [z, c], [y], o),
               ca.Function(f"{name}_jac", [z, c], [ca.jacobian(y, z)], o),
               ca.Function(f"{name}_hess", [z, c, s], [ca.hessian(ca.dot(s, y), z)[0]], o))
        if compiled:
            from offline.buildcache import compiled_function

            fns = (compiled_function(fns[0]), compiled_function(fns[1], derivatives=False), fns[2])
        return cls(fn=fns[0], jac=fns[1], hess=fns[2], nz=int(z.numel()), ny=int(y.numel()))


@dataclass
class _Call:
    piece: Piece
    Z: ca.MX  # inputs, nz × n (affine in x)
    C: object  # constants (DM) or parameter expressions (MX), nc × n
    Y: ca.MX  # the symbol standing for the outputs, ny × n


class PieceGraph:
    """Records the piece calls of an NLP under construction (:meth:`call` returns a symbol
    for the outputs) and then builds the NLP's real expressions and IPOPT's derivative
    functions from them (:meth:`finish`)."""

    def __init__(self) -> None:
        self.calls: list[_Call] = []

    def call(self, piece: Piece, Z, C=None) -> ca.MX:
        """A symbol (ny × n) for the piece's outputs at the n columns of ``Z`` (affine in the
        decision variables and parameters); ``C``: constants or parameter expressions (nc × n)."""
        n = int(Z.size2())
        C = ca.DM.zeros(0, n) if C is None else (C if isinstance(C, ca.MX) else ca.DM(C))
        Y = ca.MX.sym(f"Y{len(self.calls)}", piece.ny, n)
        self.calls.append(_Call(piece, Z, C, Y))
        return Y

    def finish(self, x: ca.MX, p: ca.MX, f, g, others: list) -> tuple:
        """(f, g, others) with the pieces' real (mapped) calls in place of their symbols,
        and the options ``{"jac_g": …, "hess_lag": …}`` for ``nlpsol``."""
        Ys = [c.Y for c in self.calls]
        real = [c.piece.fn.map(int(c.Z.size2()))(c.Z, c.C) for c in self.calls]
        # the affine structure, read off an SX expansion (cheap: it holds no piece)
        lin = ca.Function("pieces_affine", [x, p, *Ys], [f, g, *[ca.vec(c.Z) for c in self.calls]]).expand()
        xs, ps = ca.SX.sym("x", x.numel()), ca.SX.sym("p", p.numel())
        ys = [ca.SX.sym(f"y{k}", Y.numel()) for k, Y in enumerate(Ys)]
        out = lin(xs, ps, *[ca.reshape(y, Y.size1(), Y.size2()) for y, Y in zip(ys, Ys)])
        yv = ca.vertcat(*ys)
        mats = [ca.jacobian(out[1], xs), ca.jacobian(out[1], yv), ca.jacobian(out[0], yv)]
        mats += [ca.jacobian(z, xs) for z in out[2:]]
        if any(ca.depends_on(m_, ca.vertcat(xs, yv)) for m_ in mats):
            raise RuntimeError("PieceGraph: the NLP is not affine in x and the pieces' outputs")
        vals = ca.Function("pieces_affine_jac", [xs, ps, yv], mats)(0, 0, 0)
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
        opts = {"jac_g": ca.Function("pieces_jac_g", [x, p], [g_r, jac]),
                "hess_lag": ca.Function("pieces_hess_lag", [x, p, lam_f, lam_g], [hess])}
        return f_r, g_r, others_r, opts
