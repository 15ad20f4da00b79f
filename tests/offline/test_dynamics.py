"""Our CasADi rigid-body algorithms against Pinocchio's C++ ones (cross-implementation agreement).

Agreement is measured norm-wise: ‖ours − pin‖∞ ≤ 1e-9 · max(‖pin‖∞, 1), on 25 random
states per robot (q uniform within ±π or the URDF limits, v and τ standard normal).
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from offline.dynamics import RigidBodyDynamics
from offline.problem import SpecError

URDF = Path(__file__).resolve().parents[2] / "offline" / "systems" / "urdf"
RTOL = 1e-9
N_STATES = 25


def _branched_model() -> pin.Model:
    """A tree with prismatic, unaligned revolute and unaligned prismatic joints."""
    rng = np.random.default_rng(7)
    m = pin.Model()

    def add(parent, joint, name):
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 0.3)
        j = m.addJoint(parent, joint, placement, name)
        A = rng.normal(size=(3, 3))
        m.appendBodyToJoint(j, pin.Inertia(float(rng.uniform(0.5, 5)), rng.normal(size=3) * 0.2, A @ A.T + np.eye(3) * 0.1),
                            pin.SE3.Identity())
        m.addBodyFrame(name + "_body", j, pin.SE3.Identity(), 0)
        return j

    a = add(0, pin.JointModelRZ(), "j1")
    b = add(a, pin.JointModelPX(), "j2")
    add(b, pin.JointModelRevoluteUnaligned(*(np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5]))), "j3")
    c = add(a, pin.JointModelPrismaticUnaligned(*(np.array([0.3, -1.0, 0.2]) / np.linalg.norm([0.3, -1.0, 0.2]))), "j4")
    add(c, pin.JointModelRY(), "j5")
    return m


def _with_armature() -> pin.Model:
    m = pin.buildSampleModelManipulator()
    m.armature = np.linspace(0.05, 0.5, m.nv)
    return m


MODELS = {
    "sample_with_armature": _with_armature,
    "biped3": lambda: pin.buildModelFromUrdf(str(URDF / "biped3.urdf")),
    "kr5": lambda: pin.buildModelFromUrdf(str(URDF / "kr5.urdf")),
    "sample_manipulator": pin.buildSampleModelManipulator,
    "branched_prismatic": _branched_model,
}


def _close(ours, ref, rtol=RTOL):
    ours, ref = np.asarray(ours, dtype=float), np.asarray(ref, dtype=float)
    assert ours.shape == ref.shape or ours.size == ref.size
    err = np.max(np.abs(ours.reshape(ref.shape) - ref))
    scale = max(np.max(np.abs(ref)), 1.0)
    assert err <= rtol * scale, f"error {err:.3e} > {rtol:g} · {scale:.3e}"


def _states(model, n=N_STATES, seed=0):
    rng = np.random.default_rng(seed)
    lo = np.maximum(model.lowerPositionLimit, -np.pi)
    hi = np.minimum(model.upperPositionLimit, np.pi)
    for _ in range(n):
        yield rng.uniform(lo, hi), rng.normal(size=model.nv), rng.normal(size=model.nv), rng.normal(size=model.nv) * 5


@pytest.fixture(params=sorted(MODELS), scope="module")
def robot(request):
    model = MODELS[request.param]()
    dyn = RigidBodyDynamics(model)
    return model, dyn, dyn.functions()


def test_rnea_crba_aba_gravity_agree_with_pinocchio(robot):
    model, dyn, F = robot
    data = model.createData()
    p = np.zeros(0)
    for q, v, a, tau in _states(model):
        _close(F.rnea(q, v, a, p), pin.rnea(model, data, q, v, a))
        _close(F.mass_matrix(q, p), pin.crba(model, data, q))
        _close(F.bias(q, v, p), pin.nonLinearEffects(model, data, q, v))
        _close(F.gravity(q, p), pin.computeGeneralizedGravity(model, data, q))
        _close(F.forward(q, v, tau, p), pin.aba(model, data, q, v, tau))


def test_forward_dynamics_jacobians_agree_with_aba_derivatives(robot):
    model, dyn, F = robot
    data = model.createData()
    n = model.nv
    q, v, tau = (ca.SX.sym(s, n) for s in ("q", "v", "tau"))
    acc = F.forward(q, v, tau, ca.DM.zeros(0))
    J = ca.Function("J", [q, v, tau], [ca.jacobian(acc, q), ca.jacobian(acc, v), ca.jacobian(acc, tau)])
    for qn, vn, _, tn in _states(model, seed=1):
        dq, dv, minv = pin.computeABADerivatives(model, data, qn, vn, tn)
        ours = J(qn, vn, tn)
        _close(ours[0], dq)
        _close(ours[1], dv)
        _close(ours[2], minv)


def test_frame_placements_agree_with_forward_kinematics(robot):
    model, dyn, F = robot
    data = model.createData()
    q = ca.SX.sym("q", model.nv)
    frames = [fr.name for fr in model.frames]
    outs = []
    for name in frames:
        R, p = dyn.frame_placement(q, name)
        outs += [R, p]
    fk = ca.Function("fk", [q], outs)
    com = ca.Function("com", [q], [dyn.center_of_mass(q)])
    for qn, *_ in _states(model, seed=2):
        pin.forwardKinematics(model, data, qn)
        pin.updateFramePlacements(model, data)
        res = fk(qn)
        for k, _name in enumerate(frames):
            _close(res[2 * k], data.oMf[k].rotation)
            _close(res[2 * k + 1], data.oMf[k].translation)
        # pin.centerOfMass, like ours, covers the moving bodies (not the universe's merged base).
        _close(com(qn), pin.centerOfMass(model, data, qn))


def test_symbolic_parameters_match_a_modified_pinocchio_model(robot):
    """Mass, COM, inertia and gravity as CasADi inputs equal Pinocchio with edited inertias."""
    model, dyn, _ = robot
    body = dyn.body_names[-1]
    names = ("gravity", f"mass:{body}", f"com:{body}", f"inertia:{body}")
    F = dyn.functions(names)
    assert F.p_nominal.size == 3 + 1 + 3 + 6
    rng = np.random.default_rng(3)
    for q, v, a, tau in _states(model, n=5, seed=4):
        g = rng.normal(size=3) * 5
        m = float(rng.uniform(0.5, 20))
        c = rng.normal(size=3) * 0.1
        A = rng.normal(size=(3, 3))
        I = A @ A.T + np.eye(3) * 0.05
        p = np.concatenate([g, [m], c, [I[0, 0], I[0, 1], I[1, 1], I[0, 2], I[1, 2], I[2, 2]]])
        mod = pin.Model(model)
        mod.gravity = pin.Motion(np.concatenate([g, np.zeros(3)]))
        mod.inertias[model.njoints - 1] = pin.Inertia(m, c, I)
        d = mod.createData()
        _close(F.rnea(q, v, a, p), pin.rnea(mod, d, q, v, a))
        _close(F.mass_matrix(q, p), pin.crba(mod, d, q))
        _close(F.forward(q, v, tau, p), pin.aba(mod, d, q, v, tau))
        _close(F.gravity(q, p), pin.computeGeneralizedGravity(mod, d, q))
        # Nominal parameters reproduce the unedited model.
        _close(F.rnea(q, v, a, F.p_nominal), pin.rnea(model, model.createData(), q, v, a))


def test_mass_offset_changes_torques_so_the_comparison_can_fail(robot):
    model, dyn, _ = robot
    body = dyn.body_names[-1]  # a distal body: its mass loads every joint
    F = dyn.functions((f"mass:{body}",))
    q, v, a, _ = next(_states(model, seed=5))
    ref = pin.rnea(model, model.createData(), q, v, a)
    moved = np.asarray(F.rnea(q, v, a, F.p_nominal + 1.0)).ravel()
    assert np.max(np.abs(moved - ref)) > 1e-6


def test_unsupported_joints_and_unknown_names_raise_spec_errors():
    m = pin.Model()
    m.addJoint(0, pin.JointModelRUBZ(), pin.SE3.Identity(), "wheel")
    with pytest.raises(SpecError, match="model: .*one degree of freedom"):
        RigidBodyDynamics(m)
    m2 = pin.Model()
    m2.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    with pytest.raises(SpecError, match="model:"):
        RigidBodyDynamics(m2)
    dyn = RigidBodyDynamics(MODELS["biped3"]())
    with pytest.raises(SpecError, match="body: unknown body 'head'"):
        dyn.functions(("mass:head",))
    with pytest.raises(SpecError, match="parameter: unknown parameter 'stiffness:torso'"):
        dyn.functions(("stiffness:torso",))
    with pytest.raises(SpecError, match="frame: unknown frame"):
        dyn.frame_placement(ca.SX.sym("q", 3), "nose")
