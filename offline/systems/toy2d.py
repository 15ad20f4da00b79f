"""The 2-D uncertain system of thesis §3.4, §4.4 and §5.5.

ẋ₁ = x₂,  ẋ₂ = −(½ + θ)x₂⁵ − ½x₂³ − x₁ + x₂ w + (1 + θ)u,  h(x) = x₂,
γ = 1, θ ∈ [0, 0.5] (nominal 0), T = 3 s, P = I, Q = R = 1, domain [−1.5, 1.5]².

Variants:
* ``single`` — the model above;
* ``mm_theta`` — multi-model set 1 (§5.5): nominal plus two copies with fixed
  θ₁(t) = 0.5 sin(t + 5) and θ₂(t) = 0.5 sin(t − 5) (6 states);
* ``mm_filter`` — multi-model set 2: nominal plus a copy whose input passes a
  2nd-order low-pass filter (``options.cutoff_hz`` = 10, ``options.zeta`` = 1), 6 states.

Time in the θ signals is measured from the start of each horizon.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from offline.models.augment import with_input_filter, with_theta_signal
from offline.models.multi_model import multi_model
from offline.problem import Model, ProblemSpec, RobustProblem
from offline.systems.base import System

DOMAIN_LOW = np.array([-1.5, -1.5])
DOMAIN_HIGH = np.array([1.5, 1.5])


def nominal_model() -> Model:
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    w = ca.SX.sym("w", 1)
    th = ca.SX.sym("theta", 1)
    t = ca.SX.sym("t")
    x1, x2 = x[0], x[1]
    xdot = ca.vertcat(x2, -(0.5 + th) * x2**5 - 0.5 * x2**3 - x1 + x2 * w + (1 + th) * u)
    f = ca.Function("f", [x, u, w, th, t], [xdot], ["x", "u", "w", "theta", "t"], ["xdot"])
    h = ca.Function("h", [x], [x2], ["x"], ["z"])
    return Model(
        name="toy2d",
        f=f,
        h=h,
        state_names=("x1", "x2"),
        x_lb=np.full(2, -np.inf),
        x_ub=np.full(2, np.inf),
        P=np.eye(2),
        lift=np.eye(2),
    )


def default_spec(variant: str) -> ProblemSpec:
    options = {"cutoff_hz": 10.0, "zeta": 1.0} if variant == "mm_filter" else {}
    return ProblemSpec(
        system="toy2d",
        variant=variant,
        horizon=3.0,
        nodes=30,
        gamma=1.0,
        Q=[1.0],
        R=[1.0],
        u_lb=[-0.5],
        u_ub=[0.5],
        w_lb=[-np.inf],
        w_ub=[np.inf],
        theta_lb=[0.0],
        theta_ub=[0.5],
        theta_nominal=[0.0],
        aggregate="max" if variant == "single" else "sum",
        options=options,
    )


def build(spec: ProblemSpec) -> RobustProblem:
    nom = nominal_model()
    augmented: list[Model] = []
    if spec.variant == "mm_theta":
        augmented.append(with_theta_signal(nom, lambda t: 0.5 * ca.sin(t + 5.0), "toy2d:theta=0.5sin(t+5)"))
        augmented.append(with_theta_signal(nom, lambda t: 0.5 * ca.sin(t - 5.0), "toy2d:theta=0.5sin(t-5)"))
    elif spec.variant == "mm_filter":
        augmented.append(with_input_filter(nom, spec.options.get("cutoff_hz", 10.0), spec.options.get("zeta", 1.0)))
    ms = multi_model(nom, augmented, spec.aggregate)
    return RobustProblem(
        spec=spec,
        models=ms.models,
        control_names=("u",),
        disturbance_names=("w",),
        theta_names=("theta",),
        domain_low=DOMAIN_LOW.copy(),
        domain_high=DOMAIN_HIGH.copy(),
    )


SYSTEM = System(
    name="toy2d",
    description="2-D uncertain system of thesis §3.4/§4.4/§5.5",
    variants=("single", "mm_theta", "mm_filter"),
    default_spec=default_spec,
    builder=build,
)
