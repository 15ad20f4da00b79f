"""KUKA KR 5 sixx R650, operational-space tracking of thesis §6.3.

Model: ``urdf/kr5.urdf`` (dimensions, masses and inertias documented there) through
Pinocchio and :mod:`offline.dynamics`; q = (A1..A6) in URDF joint order, controls are
the six joint torques, disturbances w act on the same joints.

Tracking. The thesis's reference X = 0.6 sin t, Y = 0.15 sin t, Z = 0.6 cos t (eq. 6.27)
has a 0.6 m radius about the robot base, beyond this arm's reach around its shoulder.
The axes and the shape are kept, scaled by ``options.ref_scale`` (default 0.25, so a
0.15 m radius) and centred at (``ref_cx``, ``ref_cy``, ``ref_cz``) = (0.45, 0, 0.45) m
in the base frame, in front of the robot:

    p_ref(τ) = c + s · (0.6 sin τ, 0.15 sin τ, 0.6 cos τ).

Because ProblemSpec/RobustProblem's cost uses a time-independent h(x), the state
carries a clock: x = (q, q̇, τ), τ̇ = 1 (13 states). τ is the phase of the reference
at the start of the trajectory, so a library keyed on x stays correct under
receding-horizon replanning (the solver's own t restarts at 0 each replan).
h(x) = p_ee(q) − p_ref(τ), with p_ee the ``tool0`` (flange) position from the same
model's forward kinematics. Variant ``attractor`` adds the first-order task-space
attractor residual ė + K_P e (e = p_ee − p_ref, ė = J(q)q̇ − ṗ_ref, ``options.kp``),
the velocity-level part of thesis eq. 6.20 (the acceleration term depends on u and
cannot enter h(x)). ``options.joint_speed_output = 1`` appends the joint speeds q̇ to h
(Q then needs six more weights): the flange position leaves three directions of the arm
unweighted, a6 (the flange's own axis) entirely, so without it receding-horizon plans
may wind a6 up to its joint limit. ``options.posture_output = 1`` appends the posture
error q − q_ref(τ) (six more weights, after the speeds' if both): q_ref(τ) is the
reference's inverse kinematics (:func:`reference_state`) along the whole circle, a
Fourier series of order :data:`POSTURE_ORDER` fitted to :data:`POSTURE_SAMPLES` phases
(:func:`posture_reference`). On the circle it asks nothing the flange task does not; it
pulls the motion in the task's null space back to the circle's joint path (the part
OSC's null-space law plays).

Drives: :data:`ARMATURE` (estimated reflected rotor inertia) is added to M's diagonal.

Limits: joint ranges and speeds of thesis Table 6.3 as state bounds; torque bounds from
the URDF's estimated efforts; |w| ≤ 5 % of those. Uncertainty θ (variant dependent):
* ``single``/``attractor``/``mm_filter`` — mass-matrix scale, M → (1 + θ)M, θ ∈ [−0.2, 0.2];
* ``gravity`` — gravity mismatch, g → (1 + θ)g, θ ∈ [0, 2] (1–3 g, Fig. 6.11c–d).
``options.gravity_scale`` (default 1) gives every model of the other variants that many
g: a controller that assumes another gravity (Fig. 6.11c) with the usual θ.
``mm_filter`` adds a copy with a 10 Hz 2nd-order low-pass on all six inputs
(13 + 25 = 38 states; the thesis's 36 plus one clock per model). With
``options.filter_hold = 1`` (default) the filter acts on the deviation from the gravity
torque (:func:`offline.models.augment.with_robot_input_filter`, ``hold_gravity``), so the
filtered arm starts held; with 0 it starts at zero torque and the arm falls under
gravity while the filter rises, far off the circle within the horizon.

Cost weights: Q = 10⁴ m⁻² per axis (a 1 cm error weighs 1), R = 10⁻⁵ (100 N·m weighs
0.1), γ = 0.05. That γ is far below the arm's open-loop L2 gain from w to Q^½h
(:func:`offline.gain.open_loop_gain`), so the disturbance is held back by its box
|w| ≤ 5 % of the torque limits, not by γ: the inner maximisation is not concave, which
the exchange solver handles and MCP refuses; MCP needs γ above that gain.
Horizon 1 s, 30 LGL nodes. Domain of initial states: the clock over
one period and a box of ±0.05 rad, ±0.2 rad/s around the reference's inverse
kinematics at τ = 0 (:func:`reference_state`).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from offline.dynamics import RigidBodyDynamics
from offline.models.augment import with_robot_input_filter
from offline.models.multi_model import multi_model
from offline.models.robot import ParamOffset, RobotDescription, RobotModel, robot_model
from offline.problem import ProblemSpec, RobustProblem, SpecError
from offline.systems.base import System

URDF = Path(__file__).with_name("urdf") / "kr5.urdf"
EE_FRAME = "tool0"
JOINTS = ("a1", "a2", "a3", "a4", "a5", "a6")
STATE_NAMES = tuple(f"q{j}" for j in JOINTS) + tuple(f"dq{j}" for j in JOINTS) + ("clock",)
DEG = np.pi / 180.0
#: thesis Table 6.3
Q_LOW = np.array([-170, -190, -119, -190, -120, -358]) * DEG
Q_HIGH = np.array([170, 45, 165, 190, 120, 358]) * DEG
V_MAX = np.array([375, 300, 375, 410, 410, 660]) * DEG
TORQUE_MAX = np.array([300.0, 400.0, 200.0, 50.0, 50.0, 30.0])
#: the reference's period in the clock τ (state 12): f, h and q_ref(τ) are 2π-periodic in τ
CLOCK_PERIOD = 2 * np.pi
DEFAULT_OPTIONS = {"ref_scale": 0.25, "ref_cx": 0.45, "ref_cy": 0.0, "ref_cz": 0.45, "kp": 5.0,
                   "cutoff_hz": 10.0, "zeta": 1.0, "filter_hold": 1.0}
Q_SEED = np.array([0.0, -1.2, 1.2, 0.0, 0.0, 0.0])
#: Reflected motor-rotor inertia per axis (kg·m²), an estimate from typical rotor inertias
#: and gear ratios. URDF cannot carry it; without it the light wrist links make the
#: dynamics needlessly stiff.
ARMATURE = np.array([0.4, 0.4, 0.2, 0.05, 0.05, 0.03])
#: the posture reference q_ref(τ): inverse kinematics at this many equally spaced phases,
#: least-squares Fourier series of this order per joint
POSTURE_SAMPLES = 48
POSTURE_ORDER = 9


@lru_cache(maxsize=4)
def dynamics(gravity_scale: float = 1.0) -> RigidBodyDynamics:
    """The arm's rigid-body dynamics, its gravity ``gravity_scale`` × the URDF's."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(URDF))
    model.armature = ARMATURE.copy()
    if gravity_scale != 1.0:
        model.gravity = pin.Motion(np.concatenate([gravity_scale * model.gravity.linear, np.zeros(3)]))
    dyn = RigidBodyDynamics(model)
    if dyn.joint_names != JOINTS:
        raise SpecError(f"model: kr5 joints are {dyn.joint_names}, expected {JOINTS}")
    return dyn


def reference(tau, options: dict | None = None):
    """p_ref(τ) and ṗ_ref(τ) (CasADi or numpy τ)."""
    o = {**DEFAULT_OPTIONS, **(options or {})}
    s = o["ref_scale"]
    c = [o["ref_cx"], o["ref_cy"], o["ref_cz"]]
    lib = ca if isinstance(tau, (ca.SX, ca.MX, ca.DM)) else np
    p = [c[0] + s * 0.6 * lib.sin(tau), c[1] + s * 0.15 * lib.sin(tau), c[2] + s * 0.6 * lib.cos(tau)]
    v = [s * 0.6 * lib.cos(tau), s * 0.15 * lib.cos(tau), -s * 0.6 * lib.sin(tau)]
    if lib is ca:
        return ca.vertcat(*p), ca.vertcat(*v)
    return np.array(p, dtype=float), np.array(v, dtype=float)


def ee_functions() -> ca.Function:
    """``ee(q, dq) -> (p, v, J)``: flange position, velocity and translational Jacobian."""
    dyn = dynamics()
    q, dq = ca.SX.sym("q", 6), ca.SX.sym("dq", 6)
    p = dyn.frame_placement(q, EE_FRAME)[1]
    J = ca.jacobian(p, q)
    return ca.Function("ee", [q, dq], [p, ca.mtimes(J, dq), J], ["q", "dq"], ["p", "v", "J"])


def reference_state(tau: float = 0.0, options: dict | None = None) -> np.ndarray:
    """A state on the reference: inverse kinematics of p_ref(τ) near :data:`Q_SEED`,
    joint velocities J⁺ṗ_ref(τ), clock τ."""
    ee = ee_functions()
    p_ref, v_ref = reference(float(tau), options)
    q = ca.SX.sym("q", 6)
    err = ee(q, ca.DM.zeros(6))[0] - p_ref
    nlp = {"x": q, "f": ca.sumsqr(q - Q_SEED), "g": err}  # the reference point exactly, nearest the seed
    solver = ca.nlpsol("ik", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                                             "ipopt.tol": 1e-12})
    res = solver(x0=Q_SEED, lbx=Q_LOW, ubx=Q_HIGH, lbg=0, ubg=0)
    qs = np.asarray(res["x"]).ravel()
    p, _, J = (np.asarray(v) for v in ee(qs, np.zeros(6)))
    if not solver.stats()["success"] or np.linalg.norm(p.ravel() - p_ref) > 1e-9:
        raise SpecError(f"options: the reference point {p_ref.round(3).tolist()} is out of the arm's reach")
    dq = np.linalg.pinv(J) @ v_ref
    return np.concatenate([qs, dq, [float(tau)]])


def _fourier_basis(tau, order: int):
    lib = ca if isinstance(tau, (ca.SX, ca.MX, ca.DM)) else np
    terms = [lib.cos(0 * tau) if lib is np else ca.DM.ones(1)]
    for k in range(1, order + 1):
        terms += [lib.cos(k * tau), lib.sin(k * tau)]
    return terms


@lru_cache(maxsize=8)
def _posture_coefficients(ref_key: tuple) -> np.ndarray:
    options = dict(ref_key)
    taus = np.arange(POSTURE_SAMPLES) * 2 * np.pi / POSTURE_SAMPLES
    Q = np.stack([reference_state(t, options)[:6] for t in taus])
    A = np.column_stack(_fourier_basis(taus, POSTURE_ORDER))
    return np.linalg.lstsq(A, Q, rcond=None)[0]  # (2·order + 1) × 6


def posture_reference(tau, options: dict | None = None):
    """q_ref(τ): the circle's joint path, the inverse kinematics of p_ref(τ) nearest
    :data:`Q_SEED` (:func:`reference_state`) as a fitted Fourier series (CasADi or numpy τ)."""
    o = {**DEFAULT_OPTIONS, **(options or {})}
    coef = _posture_coefficients(tuple((k, float(o[k])) for k in ("ref_scale", "ref_cx", "ref_cy", "ref_cz")))
    basis = _fourier_basis(tau, POSTURE_ORDER)
    if isinstance(tau, (ca.SX, ca.MX, ca.DM)):
        return ca.mtimes(ca.DM(coef).T, ca.vertcat(*basis))
    return np.asarray(basis, dtype=float).T @ coef if np.ndim(tau) else np.asarray(basis, dtype=float) @ coef


def _output(options: dict, attractor: bool):
    dyn = dynamics()
    speeds = bool(options.get("joint_speed_output", 0.0))
    posture = bool(options.get("posture_output", 0.0))
    q_ref = (lambda tau: posture_reference(tau, options)) if posture else None

    def h(x, qj, vj):
        p = dyn.frame_placement(qj, EE_FRAME)[1]
        p_ref, v_ref = reference(x[12], options)
        out = p - p_ref
        if attractor:
            edot = ca.mtimes(ca.jacobian(p, qj), vj) - v_ref
            out = ca.vertcat(out, edot + options["kp"] * out)
        # the joint speeds as extra outputs: the only part of the cost that sees the three
        # null-space directions of the 3-D task (a6 does not move the flange at all)
        if speeds:
            out = ca.vertcat(out, vj)
        # the posture error: pulls the null space towards the circle's joint path
        return ca.vertcat(out, qj - q_ref(x[12])) if posture else out

    return h


def nominal_model(options: dict | None = None, attractor: bool = False,
                  theta: tuple[ParamOffset, ...] = (ParamOffset("mass_matrix"),)) -> RobotModel:
    o = {**DEFAULT_OPTIONS, **(options or {})}
    g = float(o.get("gravity_scale", 1.0))
    desc = RobotDescription(
        dynamics=dynamics(g), name="kr5" + ("+attractor" if attractor else "") + (f"@{g:g}g" if g != 1.0 else ""),
        state_names=STATE_NAMES,
        coords=np.eye(6), input_map=np.eye(6), output=_output(o, attractor),
        x_lb=np.concatenate([Q_LOW, -V_MAX, [-np.inf]]), x_ub=np.concatenate([Q_HIGH, V_MAX, [np.inf]]),
        P=np.zeros((13, 13)), theta=theta, ntheta=1, clock=True,
    )
    return robot_model(desc)


def default_spec(variant: str) -> ProblemSpec:
    nq = 6 if variant == "attractor" else 3
    theta = ([0.0], [2.0]) if variant == "gravity" else ([-0.2], [0.2])
    options = dict(DEFAULT_OPTIONS)
    return ProblemSpec(
        system="kr5", variant=variant, horizon=1.0, nodes=30, gamma=0.05,
        Q=[1e4] * 3 + ([1e2] * 3 if nq == 6 else []), R=[1e-5] * 6,
        u_lb=(-TORQUE_MAX).tolist(), u_ub=TORQUE_MAX.tolist(),
        w_lb=(-0.05 * TORQUE_MAX).tolist(), w_ub=(0.05 * TORQUE_MAX).tolist(),
        theta_lb=theta[0], theta_ub=theta[1], theta_nominal=[0.0],
        aggregate="sum" if variant == "mm_filter" else "max", options=options,
    )


def build(spec: ProblemSpec) -> RobustProblem:
    attractor = spec.variant == "attractor"
    o = {**DEFAULT_OPTIONS, **spec.options}
    if o.get("joint_speed_output", 0.0) not in (0.0, 1.0):
        raise SpecError(f"options.joint_speed_output: must be 0 or 1 (append q̇ to h), got {o['joint_speed_output']}")
    if o.get("posture_output", 0.0) not in (0.0, 1.0):
        raise SpecError(f"options.posture_output: must be 0 or 1 (append q − q_ref(τ) to h), "
                        f"got {o['posture_output']}")
    nh = ((6 if attractor else 3) + (6 if o.get("joint_speed_output", 0.0) else 0)
          + (6 if o.get("posture_output", 0.0) else 0))
    if len(spec.Q) != nh:
        raise SpecError(f"Q: kr5 variant {spec.variant!r} has {nh} outputs, got {len(spec.Q)} weights")
    if len(spec.R) != 6 or len(spec.w_lb) != 6 or len(spec.theta_lb) != 1:
        raise SpecError("R/w_lb/theta_lb: kr5 has 6 controls, 6 disturbances and 1 parameter")
    g = o.get("gravity_scale", 1.0)
    if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0 < g < np.inf:
        raise SpecError(f"options.gravity_scale: must be a number > 0 (the model's gravity in g), got {g!r}")
    if g != 1.0 and spec.variant == "gravity":
        raise SpecError(f"options.gravity_scale: variant 'gravity' sets the model's gravity through θ "
                        f"(g → (1 + θ)g); give gravity_scale 1 or another variant, got {g!r}")
    theta = (ParamOffset("gravity", 2, float(dynamics().gravity0[2])),) if spec.variant == "gravity" else (
        ParamOffset("mass_matrix"),)
    nom = nominal_model(o, attractor, theta)
    if o["filter_hold"] not in (0.0, 1.0):
        raise SpecError(f"options.filter_hold: must be 0 (filter starts at zero torque) or 1 (starts holding "
                        f"the gravity torque), got {o['filter_hold']}")
    extra = [with_robot_input_filter(nom, o["cutoff_hz"], o["zeta"], hold_gravity=bool(o["filter_hold"]))
             ] if spec.variant == "mm_filter" else []
    ms = multi_model(nom, extra, spec.aggregate)
    x_ref = reference_state(0.0, o)
    span = np.concatenate([np.full(6, 0.05), np.full(6, 0.2)])
    low = np.concatenate([x_ref[:12] - span, [0.0]])
    high = np.concatenate([x_ref[:12] + span, [2 * np.pi]])
    return RobustProblem(
        spec=spec, models=ms.models, control_names=tuple(f"tau_{j}" for j in JOINTS),
        disturbance_names=tuple(f"w_{j}" for j in JOINTS),
        theta_names=("gravity_scale_offset",) if spec.variant == "gravity" else ("mass_matrix_scale_offset",),
        domain_low=low, domain_high=high, extras={"ee": ee_functions(), "x_ref0": x_ref},
    )


SYSTEM = System(
    name="kr5",
    description="KUKA KR 5 sixx R650 operational-space circle tracking (thesis §6.3)",
    variants=("single", "attractor", "mm_filter", "gravity"),
    default_spec=default_spec,
    builder=build,
    periodic_states={12: CLOCK_PERIOD},
)
