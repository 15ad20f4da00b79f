"""toy2d (thesis §3.4) as a control-affine game, its true plant, and a ready Fourier solve."""

from __future__ import annotations

import numpy as np

from offline.value_function.bases import FourierBasis
from offline.value_function.feedback import ValueFunctionController
from offline.value_function.galerkin import GalerkinProblem, GalerkinSettings, ValueFunction
from offline.value_function.game import ControlAffineGame, ControlWeight
from offline.value_function.quadrature import tensor_gauss_legendre

def toy2d_game(control_weight: ControlWeight = "example") -> ControlAffineGame:
    """The 2-D uncertain system as a control-affine game (thesis eq. 3.49 = eq. 4.45).

    f = [x₂, −½x₂⁵ − ½x₂³ − x₁],  g₁ = [0, x₂]ᵀ,  g₂ = [0, 1]ᵀ,  H₂ = [0, −x₂²]ᵀ,
    E₁ = x₂,  E₂ = 1,  h = x₂,  F = θ,  β = γ = 1.

    Caveat (thesis inconsistency): with these matrices Δf = H₂θE₁ = −θx₂³, whereas the
    dynamics eq. 3.46 (and :mod:`offline.systems.toy2d`) have −θx₂⁵.  H₂ and E₁ are kept
    as printed because they are what produces the HJI eq. 3.53 and the exact solution
    V = ½(x₁² + x₂²); closed-loop simulations use the true plant :func:`toy2d_plant`.
    """

    def f(x):
        x1, x2 = x[:, 0], x[:, 1]
        return np.stack([x2, -0.5 * x2**5 - 0.5 * x2**3 - x1], axis=1)

    def g1(x):
        return np.stack([np.zeros(len(x)), x[:, 1]], axis=1)[:, :, None]

    def g2(x):
        return np.broadcast_to(np.array([0.0, 1.0])[None, :, None], (len(x), 2, 1)).copy()

    def h(x):
        return x[:, 1:2].copy()

    def H2(x):
        return np.stack([np.zeros(len(x)), -x[:, 1] ** 2], axis=1)[:, :, None]

    def E1(x):
        return x[:, 1:2].copy()

    def E2(x):
        return np.ones((len(x), 1, 1))

    return ControlAffineGame.make(
        name="toy2d",
        n_states=2,
        n_controls=1,
        n_disturbances=1,
        f=f,
        g1=g1,
        g2=g2,
        h=h,
        H2=H2,
        E1=E1,
        E2=E2,
        beta=1.0,
        gamma=1.0,
        control_weight=control_weight,
        state_names=("x1", "x2"),
    )


def toy2d_plant(x: np.ndarray, u: float, w: float, theta: float) -> np.ndarray:
    """True toy2d dynamics eq. 3.46 for one state (same as :mod:`offline.systems.toy2d`)."""
    x1, x2 = x
    return np.array([x2, -(0.5 + theta) * x2**5 - 0.5 * x2**3 - x1 + x2 * w + (1 + theta) * u])


def toy2d_value_function(
    kind: str = "uncoupled",
    order: int = 15,
    half_width: float = 1.0,
    points: int = 32,
    max_iterations: int = 50,
    control_weight: ControlWeight = "example",
) -> ValueFunction:
    """Fourier-Galerkin value function of toy2d (thesis §3.4.3, Fig. 3.1).

    Galerkin domain [0, L]² (L = ``half_width``), basis box [0, 2L]², zero start.  The
    cosines are even in each state, so the result is also used for negative states (exact
    for the true V, which is even in x₁ and x₂ separately); valid for |xᵢ| ≤ L.
    """
    if kind not in ("uncoupled", "coupled"):
        from offline.problem import SpecError

        raise SpecError(f"kind: unknown Fourier basis {kind!r}; possible values: 'uncoupled', 'coupled'")
    game = toy2d_game(control_weight)
    box = [2.0 * half_width] * 2
    basis = getattr(FourierBasis, kind)(order, [0.0, 0.0], box)
    quad = tensor_gauss_legendre([0.0, 0.0], [half_width] * 2, points)
    return GalerkinProblem(game, basis, quad).solve(GalerkinSettings(max_iterations=max_iterations))


def toy2d_controller(**kwargs) -> ValueFunctionController:
    """`state -> u` controller from :func:`toy2d_value_function` (for the simulation harness)."""
    return ValueFunctionController(toy2d_value_function(**kwargs))
