"""Starting guesses for the Galerkin solve: projections and the linearised game's quadratic V.

A zero start is a saddle of the squared Galerkin equations whenever the problem is
symmetric about an equilibrium in the middle of the domain (f odd, l even: then Jᵀr = 0
at c = 0 and every trust-region method stops at once; this happens for biped3 near
upright).  The quadratic V = ½xᵀPx of the linearised game, projected onto the basis, is
then the natural start (it is also what successive-Galerkin schemes start from).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg

from offline.problem import SpecError
from offline.value_function.game import ControlAffineGame
from offline.value_function.quadrature import Quadrature


def project(basis, quadrature: Quadrature, fn: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Least-squares coefficients c with Σ cᵢφᵢ ≈ fn on the quadrature nodes (|weights| as weights)."""
    x = quadrature.nodes
    sw = np.sqrt(np.abs(quadrature.weights))
    return np.linalg.lstsq(basis.values(x) * sw[:, None], fn(x) * sw, rcond=None)[0]


def linearised_value_matrix(game: ControlAffineGame, origin=None, eps: float = 1e-6) -> np.ndarray:
    """P of the linearised HJI  AᵀP + PA + P M₀ P + C = 0  (stabilising solution).

    A = ∂f/∂x, M₀ = M(x₀) of :meth:`ControlAffineGame.hji_terms`, C = ∂²l/∂x² (both by
    central differences), solved from the stable invariant subspace of the Hamiltonian
    matrix [[A, M₀], [−C, −Aᵀ]].  Raises :class:`SpecError` if there is none (γ too small).
    """
    n = game.n_states
    x0 = np.zeros(n) if origin is None else np.asarray(origin, float)
    E = np.eye(n) * eps
    A = (game.f(x0 + E) - game.f(x0 - E)).T / (2 * eps)
    _, M, _ = game.hji_terms(x0[None])
    M0 = 0.5 * (M[0] + M[0].T)

    def l_of(x):
        return game.hji_terms(x)[2]

    C = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            pts = np.array([x0 + E[i] + E[j], x0 + E[i] - E[j], x0 - E[i] + E[j], x0 - E[i] - E[j]])
            lv = l_of(pts)
            C[i, j] = (lv[0] - lv[1] - lv[2] + lv[3]) / (4 * eps**2)
    C = 0.5 * (C + C.T)
    H = np.block([[A, M0], [-C, -A.T]])
    T, Z, sdim = scipy.linalg.schur(H, output="real", sort="lhp")
    if sdim != n:
        raise SpecError(f"gamma: the linearised game has no stabilising solution ({sdim} stable modes of {2 * n})")
    X1, X2 = Z[:n, :n], Z[n:, :n]
    P = np.linalg.solve(X1.T, X2.T).T
    return 0.5 * (P + P.T)


def quadratic_guess(game: ControlAffineGame, basis, quadrature: Quadrature, origin=None) -> np.ndarray:
    """Coefficients of the projection of ½(x − x₀)ᵀP(x − x₀) (linearised game) onto ``basis``."""
    P = linearised_value_matrix(game, origin)
    x0 = np.zeros(game.n_states) if origin is None else np.asarray(origin, float)
    return project(basis, quadrature, lambda x: 0.5 * np.einsum("qi,ij,qj->q", x - x0, P, x - x0))
