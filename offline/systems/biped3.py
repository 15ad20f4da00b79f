"""Planar three-link biped of thesis §6.2 (Fig. 6.1, Table 6.1), standing balance.

Model: ``urdf/biped3.urdf`` through Pinocchio and :mod:`offline.dynamics`.

Coordinates (thesis): q₁ stance-ankle angle, q₂ torso angle from the vertical, q₃ swing
leg relative to the stance leg; x = (q₁, q₂, q₃, q̇₁, q̇₂, q̇₃), all angles positive
about +y (leaning forward, +x). The URDF joints hold the *relative* angles, so

    ankle = q₁,   hip_torso = q₂ − q₁,   hip_swing = q₃      (:data:`COORDS`).

Controls u = (τ_ankle, τ_hip_torso, τ_hip_swing) are the three joint-motor torques
(N·m) and the disturbances w₁..w₃ act on the same joints (u + w drives the robot). The
generalised forces in the thesis coordinates are ``COORDSᵀ · input_map · (u + w)``.
θ is the torso-mass offset (kg; nominal 65 kg, default bounds ±10 kg).

Cost: h(x) = x with Q = (100, 100, 100, 1, 1, 1), R = 10⁻⁴ I (100 N·m costs like
0.1 rad), |u| ≤ 500 N·m (the thesis's bounded run, §6.2.2), |w| ≤ 50 N·m, horizon
0.5 s. Terminal weight P: the LQR Riccati solution of the upright linearisation for Q
and R (so the short horizon stands in for an infinite one). γ = 5: the inner
maximisation over w is concave only if γ exceeds the open-loop L2 gain from w to
(Q^½x, P^½x(T)) over the horizon (u is fixed in the inner problem); the upright
linearisation is unstable, so that gain (:func:`offline.gain.open_loop_gain` along
x ≡ 0) grows fast with the horizon and long horizons need huge γ. State bounds:
|q₁| ≤ 0.8, |q₂| ≤ 1.2, |q₃| ≤ 1.0 rad, |q̇| ≤ 10 rad/s. Domain of initial states (upright
standing with initial velocities): |qᵢ| ≤ 0.1 rad, |q̇ᵢ| ≤ 0.5 rad/s.

Variants:
* ``single`` — the nominal model (6 states);
* ``mm_filter`` — nominal + a copy whose three inputs pass the 10 Hz 2nd-order
  low-pass (``options.cutoff_hz``, ``options.zeta``; thesis §6.2, Fig. 6.5): 18 states;
* ``mm_theta`` — nominal + a "true plant" with θ(t) = A sin(2π f t) (``options.theta_amp``
  = 10 kg, ``options.theta_hz`` = 0.5), the sinusoidal torso-mass variation of S3/S4.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.linalg import solve_continuous_are

from offline.dynamics import RigidBodyDynamics
from offline.models.augment import with_parameter_signal, with_robot_input_filter
from offline.models.multi_model import multi_model
from offline.models.robot import ParamOffset, RobotDescription, RobotModel, robot_model
from offline.problem import ProblemSpec, RobustProblem, SpecError
from offline.systems.base import System

URDF = Path(__file__).with_name("urdf") / "biped3.urdf"
STATE_NAMES = ("q1", "q2", "q3", "dq1", "dq2", "dq3")
CONTROL_NAMES = ("tau_ankle", "tau_hip_torso", "tau_hip_swing")
JOINTS = ("ankle", "hip_torso", "hip_swing")  # URDF joints, in the order of the controls
DOMAIN_LOW = np.array([-0.1, -0.1, -0.1, -0.5, -0.5, -0.5])
DOMAIN_HIGH = -DOMAIN_LOW
X_UB = np.array([0.8, 1.2, 1.0, 10.0, 10.0, 10.0])
TORSO_MASS = 65.0
#: thesis coordinates → URDF joint angles, rows in the named joint order (ankle, hip_torso, hip_swing)
THESIS_TO_JOINTS = np.array([[1.0, 0.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


@lru_cache(maxsize=1)
def dynamics() -> RigidBodyDynamics:
    import pinocchio as pin

    return RigidBodyDynamics(pin.buildModelFromUrdf(str(URDF)))


def joint_maps() -> tuple[np.ndarray, np.ndarray]:
    """(COORDS, input_map) in Pinocchio's joint order (which need not be the URDF's).

    ``q_pin = COORDS @ q_thesis``; ``tau_pin = input_map @ u`` with u in control order.
    """
    dyn = dynamics()
    perm = np.zeros((3, 3))
    for k, name in enumerate(JOINTS):
        perm[dyn.joint_names.index(name), k] = 1.0
    return perm @ THESIS_TO_JOINTS, perm


def _description(theta: tuple[ParamOffset, ...], P: np.ndarray, name: str = "biped3") -> RobotDescription:
    coords, emap = joint_maps()
    return RobotDescription(
        dynamics=dynamics(), name=name, state_names=STATE_NAMES, coords=coords, input_map=emap,
        output=lambda x, qj, vj: x, x_lb=-X_UB, x_ub=X_UB.copy(), P=P, theta=theta, ntheta=1,
    )


TORSO_OFFSET = (ParamOffset("mass:torso"),)


def nominal_model(P: np.ndarray | None = None) -> RobotModel:
    """The biped with θ = torso-mass offset; ``P`` defaults to zero."""
    return robot_model(_description(TORSO_OFFSET, np.zeros((6, 6)) if P is None else P))


def lqr_terminal_weight(Q, R) -> np.ndarray:
    """Riccati solution of the upright linearisation (θ = 0) for h(x) = x."""
    m = nominal_model()
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 3)
    xd = m.f(x, u, ca.DM.zeros(3), ca.DM.zeros(1), 0)
    AB = ca.Function("AB", [x, u], [ca.jacobian(xd, x), ca.jacobian(xd, u)])
    A, B = (np.asarray(v) for v in AB(np.zeros(6), np.zeros(3)))
    return solve_continuous_are(A, B, np.diag(Q), np.diag(R))


def com_function() -> ca.Function:
    """Horizontal COM position and velocity, ``com(x, theta) -> (x_com, v_com)`` (Fig. 6.2, 6.7)."""
    dyn = dynamics()
    coords, _ = joint_maps()
    x, th = ca.SX.sym("x", 6), ca.SX.sym("theta", 1)
    qj = ca.mtimes(ca.DM(coords), x[:3])
    c = dyn.center_of_mass(qj, {"mass:torso": TORSO_MASS + th})[0]
    v = ca.mtimes(ca.jacobian(c, x[:3]), x[3:])
    return ca.Function("com", [x, th], [c, v], ["x", "theta"], ["x_com", "v_com"])


def default_spec(variant: str) -> ProblemSpec:
    options = {"cutoff_hz": 10.0, "zeta": 1.0} if variant == "mm_filter" else {}
    if variant == "mm_theta":
        options = {"theta_amp": 10.0, "theta_hz": 0.5}
    return ProblemSpec(
        system="biped3", variant=variant, horizon=0.5, nodes=30, gamma=5.0,
        Q=[100.0, 100.0, 100.0, 1.0, 1.0, 1.0], R=[1e-4] * 3,
        u_lb=[-500.0] * 3, u_ub=[500.0] * 3, w_lb=[-50.0] * 3, w_ub=[50.0] * 3,
        theta_lb=[-10.0], theta_ub=[10.0], theta_nominal=[0.0],
        aggregate="max" if variant == "single" else "sum", options=options,
    )


def build(spec: ProblemSpec) -> RobustProblem:
    if len(spec.Q) != 6:
        raise SpecError(f"Q: biped3 has 6 outputs (h(x) = x), got {len(spec.Q)} weights")
    if len(spec.R) != 3 or len(spec.w_lb) != 3 or len(spec.theta_lb) != 1:
        raise SpecError("R/w_lb/theta_lb: biped3 has 3 controls, 3 disturbances and 1 parameter (torso-mass offset)")
    P = lqr_terminal_weight(spec.Q, spec.R)
    nom = nominal_model(P)
    if spec.variant == "single":
        ms = multi_model(nom, [], spec.aggregate)
    elif spec.variant == "mm_filter":
        cut, zeta = spec.options.get("cutoff_hz", 10.0), spec.options.get("zeta", 1.0)
        ms = multi_model(nom, [with_robot_input_filter(nom, cut, zeta)], spec.aggregate)
    elif spec.variant == "mm_theta":
        amp, hz = spec.options.get("theta_amp", 10.0), spec.options.get("theta_hz", 0.5)
        sig = with_parameter_signal(nom, [lambda t: amp * ca.sin(2 * np.pi * hz * t)], f"biped3:theta={amp:g}sin(2pi{hz:g}t)")
        ms = multi_model(nom, [sig], spec.aggregate)
    else:  # pragma: no cover - System.spec rejects unknown variants first
        raise SpecError(f"variant: unknown variant {spec.variant!r}")
    return RobustProblem(
        spec=spec, models=ms.models, control_names=CONTROL_NAMES, disturbance_names=("w1", "w2", "w3"),
        theta_names=("torso_mass_offset",), domain_low=DOMAIN_LOW.copy(), domain_high=DOMAIN_HIGH.copy(),
        extras={"com": com_function()},
    )


SYSTEM = System(
    name="biped3",
    description="planar three-link biped, standing balance (thesis §6.2)",
    variants=("single", "mm_filter", "mm_theta"),
    default_spec=default_spec,
    builder=build,
)
