"""Global solutions: HJI value-function approximation by Galerkin's method (thesis Ch. 3).

Typical use (toy2d, thesis §3.4)::

    from offline.value_function import (FourierBasis, GalerkinProblem, GalerkinSettings, tensor_gauss_legendre,
                                        ValueFunctionController, toy2d_game)
    game = toy2d_game()
    basis = FourierBasis.uncoupled(15, low=[0, 0], high=[2, 2])   # basis box 2x the domain
    quad = tensor_gauss_legendre([0, 0], [1, 1], 32)     # Galerkin domain [0, 1]^2
    vf = GalerkinProblem(game, basis, quad).solve(GalerkinSettings(max_iterations=50))
    controller = ValueFunctionController(vf)      # state -> u, eq. 3.19
"""

from offline.value_function.bases import FourierBasis, PolynomialBasis
from offline.value_function.feedback import Trajectory, ValueFunctionController, simulate
from offline.value_function.galerkin import (
    GalerkinProblem,
    GalerkinSettings,
    ResidualStats,
    ValueFunction,
    solve_value_function,
)
from offline.value_function.game import ControlAffineGame
from offline.value_function.toy2d import toy2d_controller, toy2d_game, toy2d_plant, toy2d_value_function
from offline.value_function.quadrature import (
    Quadrature,
    make_quadrature,
    smolyak_gauss_legendre,
    tensor_gauss_legendre,
)

__all__ = [
    "ControlAffineGame",
    "FourierBasis",
    "GalerkinProblem",
    "GalerkinSettings",
    "PolynomialBasis",
    "Quadrature",
    "ResidualStats",
    "Trajectory",
    "ValueFunction",
    "ValueFunctionController",
    "make_quadrature",
    "simulate",
    "smolyak_gauss_legendre",
    "solve_value_function",
    "tensor_gauss_legendre",
    "toy2d_controller",
    "toy2d_game",
    "toy2d_plant",
    "toy2d_value_function",
]
