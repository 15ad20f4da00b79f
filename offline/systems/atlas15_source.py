"""Atlas source data and the generator of ``urdf/atlas15.urdf`` (thesis §6.4).

The numbers are carried over from the public Drake Atlas model, RobotLocomotion/drake,
``examples/atlas/urdf/atlas_minimal_contact.urdf`` (commit 007f5fc9), itself from Boston
Dynamics' DRC Atlas description; joint limits are those of thesis Table 6.5.

The generator turns the pelvis-rooted source tree into the fixed-base chain of
``atlas15``: ground = right (stance) foot → right ankle, knee, hip (reversed) → pelvis →
{back → torso with the locked upper body lumped in, left hip, knee, ankle → left foot}.
Reversing a joint keeps its angle's meaning: the reversed joint turns about the negated
axis, so q and Table 6.5's limits read as on the robot. Every leg joint origin of the
source has rpy = 0, so at q = 0 all frames are parallel to the world and a reversed link's
inertia keeps its axes; only its COM moves to the new frame origin.

Run ``python -m offline.systems.atlas15_source`` to rewrite the URDF.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

DEG = np.pi / 180.0
URDF = Path(__file__).with_name("urdf") / "atlas15.urdf"
SOURCE = "RobotLocomotion/drake examples/atlas/urdf/atlas_minimal_contact.urdf (commit 007f5fc9)"

# (mass kg, com xyz m, inertia (ixx, ixy, ixz, iyy, iyz, izz) kg m^2 about the COM) — right side.
LINKS = {
    "pelvis": (9.509, (0.0111, 0.0, 0.0271), (0.1244, 0.0008, -0.0007, 0.0958, -0.0005, 0.1167)),
    "ltorso": (2.270, (-0.0112984, -3.15366e-06, 0.0746835),
               (0.0039092, -5.04491e-08, -0.000342157, 0.00341694, 4.87119e-07, 0.00174492)),
    "mtorso": (0.799, (-0.00816266, -0.0131245, 0.0305974),
               (0.000454181, -6.10764e-05, 3.94009e-05, 0.000483282, 5.27463e-05, 0.000444215)),
    "utorso": (84.409, (-0.0622, 0.0023, 0.3157), (1.577, -0.032, 0.102, 1.602, 0.047, 0.565)),
    "head": (1.4199, (-0.075493, 3.3383e-05, 0.02774),
             (0.0039688, -1.5797e-06, -0.00089293, 0.0041178, -6.8415e-07, 0.0035243)),
    "uglut": (1.959, (0.00529262, 0.00344732, 0.00313046),
              (0.00074276, 3.79607e-08, -2.79549e-05, 0.000688179, 3.2735e-08, 0.00041242)),
    "lglut": (0.898, (0.0133341, -0.0170484, -0.0312052),
              (0.000691326, 2.24344e-05, 2.50508e-06, 0.00126856, -0.000137862, 0.00106487)),
    "uleg": (8.204, (0.0, 0.0, -0.21), (0.09, 0.0, 0.0, 0.09, 0.0, 0.02)),
    "lleg": (4.515, (0.001, 0.0, -0.187), (0.077, 0.0, -0.003, 0.076, 0.0, 0.01)),
    "talus": (0.125, (0.0, 0.0, 0.0), (1.01674e-05, 0.0, 0.0, 8.42775e-06, 0.0, 1.30101e-05)),
    "foot": (2.41, (0.027, 0.0, -0.067), (0.002, 0.0, 0.0, 0.007, 0.0, 0.008)),
    "clav": (4.466, (0.0, 0.0, -0.084), (0.011, 0.0, 0.0, 0.009, 0.004, 0.004)),
    "scap": (3.899, (0.0, 0.0, 0.0), (0.00319, 0.0, 0.0, 0.00583, 0.0, 0.00583)),
    "uarm": (4.386, (0.0, 0.065, 0.0), (0.00656, 0.0, 0.0, 0.00358, 0.0, 0.00656)),
    "larm": (3.248, (0.0, 0.0, 0.0), (0.00265, 0.0, 0.0, 0.00446, 0.0, 0.00446)),
    "ufarm": (2.4798, (0.00015, 0.08296, 0.00037), (0.012731, 0.0, 0.0, 0.002857, 0.0, 0.011948)),
    "lfarm": (0.648, (0.00017, -0.02515, 0.00163), (0.000764, 0.0, 0.0, 0.000429, 0.0, 0.000825)),
    "hand": (0.5839, (0.00016, -0.08159, 0.00002), (0.000388, 0.0, 0.0, 0.000477, 0.0, 0.000379)),
}
#: small sensor bodies of the source, fixed to the head or torso: (parent, mass, position in parent)
SENSORS = [
    ("head", 0.1, (0.0, 0.035, -0.002)), ("head", 0.1, (0.0, -0.035, -0.002)),  # stereo cameras
    ("head", 0.1, (0.01125, 0.0, 0.0105)), ("head", 0.1, (0.01125, 0.0, -0.0155)),  # LED frames
    ("head", 0.1, (-0.01443, 0.07452, 0.050346)), ("head", 0.1, (-0.01443, -0.07452, 0.050346)),
    ("head", 0.057664, (-0.0446 + 0.012428, 0.0004084, 0.0880 - 0.0041835)),  # hokuyo
    ("head", 0.01, (-0.0446 + 0.03, 0.0, 0.0880 + 0.015)),
    ("utorso", 0.1, (0.155, -0.121, 0.785)), ("utorso", 0.1, (0.155, 0.121, 0.785)),  # SA cameras
]
#: right-leg joints of the source, pelvis → foot: (name, parent-frame origin, axis)
RIGHT_LEG = [
    ("hpz", (0.0, -0.089, 0.0), (0, 0, 1)), ("hpx", (0.0, 0.0, 0.0), (1, 0, 0)),
    ("hpy", (0.05, -0.0225, -0.066), (0, 1, 0)), ("kny", (-0.05, 0.0, -0.374), (0, 1, 0)),
    ("aky", (0.0, 0.0, -0.422), (0, 1, 0)), ("akx", (0.0, 0.0, 0.0), (1, 0, 0)),
]
LEG_LINKS = ["uglut", "lglut", "uleg", "lleg", "talus", "foot"]  # child of each RIGHT_LEG joint
BACK = [("back_bkz", "pelvis", "ltorso", (-0.0125, 0.0, 0.0), (0, 0, 1)),
        ("back_bky", "ltorso", "mtorso", (0.0, 0.0, 0.162), (0, 1, 0)),
        ("back_bkx", "mtorso", "utorso", (0.0, 0.0, 0.05), (1, 0, 0))]
NECK = ((0.2546, 0.0, 0.6215), (0, 1, 0))  # utorso → head, locked at 0
#: arm joints of the source, utorso → hand: (name, right origin xyz, right axis, left rpy, left axis)
ARM = [
    ("shz", (0.1406, -0.2256, 0.4776), (0, 0, 1), (0, 0, np.pi), (0, 0, 1)),
    ("shx", (0.0, -0.11, -0.245), (1, 0, 0), (0, 0, 0), (-1, 0, 0)),
    ("ely", (0.0, -0.187, -0.016), (0, 1, 0), (0, 0, 0), (0, -1, 0)),
    ("elx", (0.0, -0.119, 0.0092), (1, 0, 0), (0, 0, 0), (-1, 0, 0)),
    ("uwy", (0.0, -0.29955, -0.00921), (0, 1, 0), (0, np.pi, 0), (0, -1, 0)),
    ("mwx", (0.0, 0.0, 0.0), (1, 0, 0), (0, 0, 0), (1, 0, 0)),
    ("lwy", (0.0, 0.0, 0.0), (0, 1, 0), (0, np.pi, 0), (0, -1, 0)),
]
ARM_LINKS = ["clav", "scap", "uarm", "larm", "ufarm", "lfarm", "hand"]
#: locked arm posture: shoulder roll 1.3 rad bringing the arms down by the sides, the rest 0
ARM_POSTURE = {"shx": 1.3}
#: thesis Table 6.5 (deg), right side; the left hip yaw range is mirrored
LIMITS = {"back_bkx": (-30, 30), "back_bky": (-12.6, 30.9), "back_bkz": (-38, 38),
          "hpx": (-30, 30), "hpy": (-92.4, 37.7), "hpz": (-45, 10), "kny": (0, 135),
          "akx": (-25, 25), "aky": (-52, 28)}
#: source URDF efforts (N m)
EFFORT = {"back_bkz": 106, "back_bky": 445, "back_bkx": 300, "hpz": 275, "hpx": 530, "hpy": 840,
          "kny": 890, "aky": 740, "akx": 360}
VELOCITY = 12.0  # rad/s, the source's leg and back joints
#: sole corners in the foot frame (right foot; the left mirrors y): toe/heel × outer/inner
SOLE_X, SOLE_Z = (0.1728, -0.0876), -0.07645
SOLE_Y_RIGHT = (-0.066, 0.0626)


def mirror(link: str) -> tuple:
    """Left-side inertial data from the right side's (y → −y)."""
    m, c, I = LINKS[link]
    ixx, ixy, ixz, iyy, iyz, izz = I
    return m, (c[0], -c[1], c[2]), (ixx, -ixy, ixz, iyy, -iyz, izz)


def total_mass() -> float:
    """Mass of the whole source robot (both arms, head and sensors included), kg."""
    legs = 2 * sum(LINKS[k][0] for k in LEG_LINKS)
    arms = 2 * sum(LINKS[k][0] for k in ARM_LINKS)
    body = sum(LINKS[k][0] for k in ("pelvis", "ltorso", "mtorso", "utorso", "head"))
    return legs + arms + body + sum(s[1] for s in SENSORS)


def _inertia(pin, data):
    m, c, I = data
    ixx, ixy, ixz, iyy, iyz, izz = I
    return pin.Inertia(m, np.array(c, float), np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))


def _rpy(pin, rpy):
    return pin.rpy.rpyToMatrix(*rpy)


def upper_body_inertia():
    """The utorso with head, sensors and both arms (locked at :data:`ARM_POSTURE`) lumped,
    as a ``pin.Inertia`` in the utorso frame; and the hand positions (for a posture check)."""
    import pinocchio as pin

    total = _inertia(pin, LINKS["utorso"])
    head = pin.SE3(np.eye(3), np.array(NECK[0]))
    total += head.act(_inertia(pin, LINKS["head"]))
    for parent, m, p in SENSORS:
        M = head if parent == "head" else pin.SE3.Identity()
        total += M.act(pin.Inertia(m, np.array(p, float), np.zeros((3, 3))))
    hands = {}
    for side in ("r", "l"):
        M = pin.SE3.Identity()
        for (name, xyz, axis_r, rpy_l, axis_l), link in zip(ARM, ARM_LINKS):
            xyz = np.array(xyz, float)
            if side == "l" and name == "shz":
                xyz[1] = -xyz[1]
            R0 = np.eye(3) if side == "r" else _rpy(pin, rpy_l)
            axis = np.array(axis_r if side == "r" else axis_l, float)
            angle = ARM_POSTURE.get(name, 0.0) * (1 if side == "r" else -1)
            M = M * pin.SE3(R0, xyz) * pin.SE3(pin.exp3(axis * angle), np.zeros(3))
            total += M.act(_inertia(pin, LINKS[link] if side == "r" else mirror(link)))
        hands[side] = M.translation.copy()
    return total, hands


def _fmt(v) -> str:
    return " ".join(f"{float(x) + 0.0:.10g}" for x in v)


def _link(name: str, m: float, c, I3) -> str:
    I3 = np.asarray(I3, float)
    return (f'  <link name="{name}">\n    <inertial>\n      <mass value="{m:.10g}"/>\n'
            f'      <origin xyz="{_fmt(c)}" rpy="0 0 0"/>\n'
            f'      <inertia ixx="{I3[0, 0]:.10g}" ixy="{I3[0, 1]:.10g}" ixz="{I3[0, 2]:.10g}" '
            f'iyy="{I3[1, 1]:.10g}" iyz="{I3[1, 2]:.10g}" izz="{I3[2, 2]:.10g}"/>\n    </inertial>\n  </link>\n')


def _joint(name, parent, child, xyz, axis, lim, effort) -> str:
    lo, hi = lim[0] * DEG, lim[1] * DEG
    return (f'  <joint name="{name}" type="revolute">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
            f'    <origin xyz="{_fmt(xyz)}" rpy="0 0 0"/>\n    <axis xyz="{_fmt(axis)}"/>\n'
            f'    <limit lower="{lo:.10g}" upper="{hi:.10g}" effort="{effort}" velocity="{VELOCITY:g}"/>\n  </joint>\n')


def _mat(data) -> tuple:
    m, c, I = data
    ixx, ixy, ixz, iyy, iyz, izz = I
    return m, np.array(c, float), np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def urdf_text() -> str:
    """The ``atlas15`` URDF (see the module docstring)."""
    upper, hands = upper_body_inertia()
    # Right-leg joint positions in the pelvis frame at q = 0 (all rpy = 0).
    pos, p = [], np.zeros(3)
    for _, xyz, _ in RIGHT_LEG:
        p = p + np.array(xyz)
        pos.append(p.copy())
    ankle = pos[-1]
    ground_z = ankle[2] + SOLE_Z
    out = [f"""<?xml version="1.0"?>
<!--
  atlas15: the 15-joint reduced Atlas of thesis §6.4 (back 3, per leg hip 3, knee 1, ankle 2),
  written for rtlib by offline/systems/atlas15_source.py (do not edit by hand; rerun it).

  Source of every mass, COM, inertia and joint origin: {SOURCE},
  Boston Dynamics' DRC Atlas. Joint limits: thesis Table 6.5 (right side; left hip yaw mirrored).
  Efforts: the source's. Whole source robot: {total_mass():.3f} kg (published: about 160 kg, 150-180 kg).

  Fixed base: the right foot is the ground (flat, welded); the chain runs r_foot -> r_talus ->
  r_lleg -> r_uleg -> r_lglut -> r_uglut -> pelvis (the right-leg joints reversed: same name, negated
  axis, so the angle means what it means on the robot) -> back -> utorso, and pelvis -> left leg.
  World frame: origin on the ground below the right ankle, x forward, y left, z up.
  Locked upper body lumped into utorso: head, sensors, both arms at shoulder roll shx = +-{ARM_POSTURE['shx']}
  rad (arms down by the sides), every other arm joint and the neck at 0.
  Reversed links keep their source inertia axes (all leg frames are parallel at q = 0); their COMs
  are re-expressed from the new frame origins.
-->
<robot name="atlas15">
  <link name="world"/>
  <joint name="stance_weld" type="fixed">
    <parent link="world"/>
    <child link="r_foot"/>
    <origin xyz="0 0 {-SOLE_Z:.10g}" rpy="0 0 0"/>
  </joint>
"""]
    out.append(_link("r_foot", *_mat(LINKS["foot"])))
    # Reversed right leg: the body after reversed joint k (k = akx … hpz) is the source parent of
    # joint k, with its frame at joint k's position.
    parents = ["pelvis"] + LEG_LINKS[:-1]  # source parent link of each joint
    prev_link, prev_pos = "r_foot", ankle
    for k in reversed(range(len(RIGHT_LEG))):
        name, _, axis = RIGHT_LEG[k]
        body = parents[k]
        body_name = "pelvis" if body == "pelvis" else f"r_{body}"
        src_origin = np.zeros(3) if k == 0 else pos[k - 1]  # source frame of `body`, pelvis coordinates
        m, c, I = _mat(LINKS[body])
        com = src_origin + c - pos[k]
        out.append(_joint(f"r_leg_{name}", prev_link, body_name, pos[k] - prev_pos, -np.array(axis, float),
                          LIMITS[name], EFFORT[name]))
        out.append(_link(body_name, m, com, I))
        prev_link, prev_pos = body_name, pos[k]
    pelvis_at = pos[0]  # the pelvis frame sits at the right hpz joint
    # Back: pelvis -> ltorso -> mtorso -> utorso (lumped upper body).
    at = -pelvis_at
    parent = "pelvis"
    for name, _, child, xyz, axis in BACK:
        out.append(_joint(name, parent, child, at + np.array(xyz), axis, LIMITS[name], EFFORT[name]))
        if child == "utorso":
            out.append(_link(child, upper.mass, upper.lever, upper.inertia))
        else:
            out.append(_link(child, *_mat(LINKS[child])))
        at, parent = np.zeros(3), child
    # Left leg, source direction.
    at, parent = -pelvis_at, "pelvis"
    for (name, xyz, axis), link in zip(RIGHT_LEG, LEG_LINKS):
        xyz = np.array(xyz, float) * np.array([1, -1, 1])
        lim = LIMITS[name] if name != "hpz" else (-LIMITS[name][1], -LIMITS[name][0])
        out.append(_joint(f"l_leg_{name}", parent, f"l_{link}", at + xyz, axis, lim, EFFORT[name]))
        out.append(_link(f"l_{link}", *_mat(mirror(link))))
        at, parent = np.zeros(3), f"l_{link}"
    out.append(f"  <!-- ground height in the pelvis frame at q = 0: {ground_z:.5f} m; hands at q = 0 in the utorso "
               f"frame: r {_fmt(np.round(hands['r'], 4))}, l {_fmt(np.round(hands['l'], 4))} -->\n")
    out.append("</robot>\n")
    return "".join(out)


if __name__ == "__main__":  # pragma: no cover
    URDF.write_text(urdf_text())
    print(f"wrote {URDF} (source robot {total_mass():.3f} kg)")
