<?xml version="1.0"?>
<!--
  KUKA KR 5 sixx R650 (thesis §6.3), written for rtlib from public facts plus documented estimates.
  This is NOT a KUKA-supplied model. Use it for algorithm work, not for controlling a real arm.

  Kinematics (metres; nominal dimensions of the KR 5 sixx R650 data-sheet drawing as recalled by the
  author, not re-checked against the sheet in this repository - verify before relying on them):
    A1 (vertical) to A2 axis height d1 = 0.335, A2 forward offset a1 = 0.075,
    upper arm A2-A3 a2 = 0.270, elbow offset a3 = 0.090, forearm A3-wrist centre d4 = 0.295,
    wrist centre to flange d6 = 0.080. Horizontal reach of the wrist centre with the arm stretched:
    0.075 + 0.270 + 0.295 = 0.64 m (thesis: "maximum stretch of 0.65 m").
  Zero pose of this URDF: upper arm horizontal along +x, forearm horizontal along +x above it
  (same as KUKA's zero: the mastering pose A2 = -90 deg, A3 = +90 deg has the upper arm vertical).
  Axis directions: A2, A3, A5 about +y, so positive A2 lowers the arm (KUKA's A2 range
  +45/-190 deg then reads directly); A1 about +z, A4 and A6 about +x. KUKA's signs for A1, A4, A6
  may be opposite; their ranges are symmetric, so the limits are unaffected.

  Joint limits from thesis Table 6.3 (range, speed):
    A1 +-170 deg, 375 deg/s; A2 +45/-190 deg, 300 deg/s; A3 +165/-119 deg, 375 deg/s;
    A4 +-190 deg, 410 deg/s; A5 +-120 deg, 410 deg/s; A6 +-358 deg, 660 deg/s.
  Efforts (N m) are rtlib estimates (KUKA does not publish joint torques): 300, 400, 200, 50, 50, 30;
  the A2 holding torque with the arm stretched is about 220 N m with the masses below.

  Masses (kg; estimates that sum to the 127 kg robot mass of the thesis):
    base 31 (fixed; merged into the world by Pinocchio), link1 (rotating column) 29,
    link2 (upper arm) 22, link3 (elbow / A4 motor housing) 20, link4 (forearm) 14,
    link5 (wrist) 9, link6 (flange) 2.  Sum = 127.
  Inertias about each COM from simple solids of the link's rough outer size:
    link1 solid cylinder r 0.12 m, h 0.335 m (axis z); link2 box 0.27 x 0.12 x 0.12 m;
    link3 cube 0.15 m; link4 cylinder r 0.06 m, L 0.195 m (axis x);
    link5 cylinder r 0.05 m, L 0.08 m (axis x); link6 disc r 0.04 m, t 0.02 m (axis x).
  Centres of mass (estimates): about the middle of each link's span in its joint frame
    (link1 0.03 m forward, 0.20 m up the column; link2 half the upper arm, 0.135 m; link3 between the
    elbow axis and the A4 housing, (0.06, 0, 0.06); link4 0.10 m along the forearm; link5 0.04 m and
    link6 0.01 m along the wrist axis). The fixed base's inertia (0.30, 0.30, 0.40 kg m2) is a guess
    and does not enter the dynamics (Pinocchio merges the base into the world).
  The 5 kg payload is not included (add it as a mass offset on link6 through theta).

  Not expressible in URDF, set in offline/systems/kr5.py (ARMATURE): reflected motor-rotor inertia
    added to the diagonal of M, 0.4, 0.4, 0.2, 0.05, 0.05, 0.03 kg m2 for A1..A6, an estimate from
    rotor inertias of 0.05-0.3e-4 kg m2 through gear ratios of about 80-120 (J_rotor * ratio^2).
    Without it the wrist (link6 I_xx = 0.0016 kg m2) makes the dynamics needlessly stiff.
  Checked numbers (tests/offline/test_kr5.py): moving masses plus base sum to 127 kg; the stretched
    horizontal reach of the wrist centre is 0.64 m; the limits equal Table 6.3.
-->
<robot name="kr5">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.08"/>
      <mass value="31"/>
      <inertia ixx="0.30" ixy="0" ixz="0" iyy="0.30" iyz="0" izz="0.40"/>
    </inertial>
  </link>

  <joint name="a1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.96706" upper="2.96706" effort="300" velocity="6.54498"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.03 0 0.20"/>
      <mass value="29"/>
      <inertia ixx="0.3756" ixy="0" ixz="0" iyy="0.3756" iyz="0" izz="0.2088"/>
    </inertial>
  </link>

  <joint name="a2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.075 0 0.335" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.31613" upper="0.785398" effort="400" velocity="5.23599"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.135 0 0"/>
      <mass value="22"/>
      <inertia ixx="0.0528" ixy="0" ixz="0" iyy="0.1600" iyz="0" izz="0.1600"/>
    </inertial>
  </link>

  <joint name="a3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.270 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.07694" upper="2.87979" effort="200" velocity="6.54498"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.06 0 0.06"/>
      <mass value="20"/>
      <inertia ixx="0.075" ixy="0" ixz="0" iyy="0.075" iyz="0" izz="0.075"/>
    </inertial>
  </link>

  <joint name="a4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0.100 0 0.090" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-3.31613" upper="3.31613" effort="50" velocity="7.15585"/>
  </joint>
  <link name="link4">
    <inertial>
      <origin xyz="0.10 0 0"/>
      <mass value="14"/>
      <inertia ixx="0.0252" ixy="0" ixz="0" iyy="0.0569" iyz="0" izz="0.0569"/>
    </inertial>
  </link>

  <joint name="a5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0.195 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.09440" upper="2.09440" effort="50" velocity="7.15585"/>
  </joint>
  <link name="link5">
    <inertial>
      <origin xyz="0.04 0 0"/>
      <mass value="9"/>
      <inertia ixx="0.01125" ixy="0" ixz="0" iyy="0.0104" iyz="0" izz="0.0104"/>
    </inertial>
  </link>

  <joint name="a6" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0.080 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-6.24828" upper="6.24828" effort="30" velocity="11.51917"/>
  </joint>
  <link name="link6">
    <inertial>
      <origin xyz="0.01 0 0"/>
      <mass value="2"/>
      <inertia ixx="0.0016" ixy="0" ixz="0" iyy="0.00087" iyz="0" izz="0.00087"/>
    </inertial>
  </link>

  <joint name="flange" type="fixed">
    <parent link="link6"/><child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>
</robot>
