<?xml version="1.0"?>
<!--
  Planar three-link biped of thesis §6.2 (Fig. 6.1, Table 6.1), written for rtlib.

  Frame: x forward, z up, every joint rotates about +y (a positive angle tilts a link's
  +z axis towards +x). The stance foot is pinned to the ground (fixed base, no contact
  model); the chain is ground -> stance leg -> {torso, swing leg}.

  Table 6.1 (m kg, r m, I_y kg m^2, l m):
    stance leg 10.9, 0.37, 0.57, 0.77;  torso 65, 0.4, 4.3, -;  swing leg 12.6, 0.43, 0.85, 0.81.

  Choices the table leaves open (documented, not from the thesis):
  * r is measured from the hip for both legs and for the torso (stance-leg COM 0.77-0.37 = 0.40 m
    above the ankle; swing-leg COM 0.43 m below the hip; torso COM 0.40 m above the hip).
  * I_y is about the link's COM. Ixx and Izz never enter planar motion about y; they are set to
    I_y and 0.01 kg m^2 only so that each inertia is physically valid.
  * URDF joint coordinates are the relative joint angles (ankle, hip_torso = torso relative to
    the stance leg, hip_swing = swing leg relative to the stance leg). The thesis coordinates
    (q1 ankle, q2 torso from vertical, q3 swing relative to stance) map as
    q_urdf = (q1, q2 - q1, q3); see offline/systems/biped3.py.
  * Joint limits and the 500 N m effort are rtlib defaults (the thesis bounds torques at +-500 in
    one run); velocity limits 10 rad/s are generous guesses.
-->
<robot name="biped3">
  <link name="ground"/>

  <joint name="ankle" type="revolute">
    <parent link="ground"/>
    <child link="stance_leg"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="1.0" effort="500" velocity="10"/>
  </joint>
  <link name="stance_leg">
    <inertial>
      <origin xyz="0 0 0.40" rpy="0 0 0"/>
      <mass value="10.9"/>
      <inertia ixx="0.57" ixy="0" ixz="0" iyy="0.57" iyz="0" izz="0.01"/>
    </inertial>
  </link>

  <joint name="hip_torso" type="revolute">
    <parent link="stance_leg"/>
    <child link="torso"/>
    <origin xyz="0 0 0.77" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="500" velocity="10"/>
  </joint>
  <link name="torso">
    <inertial>
      <origin xyz="0 0 0.40" rpy="0 0 0"/>
      <mass value="65"/>
      <inertia ixx="4.3" ixy="0" ixz="0" iyy="4.3" iyz="0" izz="0.01"/>
    </inertial>
  </link>

  <joint name="hip_swing" type="revolute">
    <parent link="stance_leg"/>
    <child link="swing_leg"/>
    <origin xyz="0 0 0.77" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="500" velocity="10"/>
  </joint>
  <link name="swing_leg">
    <inertial>
      <origin xyz="0 0 -0.43" rpy="0 0 0"/>
      <mass value="12.6"/>
      <inertia ixx="0.85" ixy="0" ixz="0" iyy="0.85" iyz="0" izz="0.01"/>
    </inertial>
  </link>

  <joint name="swing_foot_joint" type="fixed">
    <parent link="swing_leg"/>
    <child link="swing_foot"/>
    <origin xyz="0 0 -0.81" rpy="0 0 0"/>
  </joint>
  <link name="swing_foot"/>
</robot>
