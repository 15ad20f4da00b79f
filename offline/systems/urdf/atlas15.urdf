<?xml version="1.0"?>
<!--
  atlas15: the 15-joint reduced Atlas of thesis §6.4 (back 3, per leg hip 3, knee 1, ankle 2),
  written for rtlib by offline/systems/atlas15_source.py (do not edit by hand; rerun it).

  Source of every mass, COM, inertia and joint origin: RobotLocomotion/drake examples/atlas/urdf/atlas_minimal_contact.urdf (commit 007f5fc9),
  Boston Dynamics' DRC Atlas. Joint limits: thesis Table 6.5 (right side; left hip yaw mirrored).
  Efforts: the source's. Whole source robot: 174.918 kg (published: about 160 kg, 150-180 kg).

  Fixed base: the right foot is the ground (flat, welded); the chain runs r_foot -> r_talus ->
  r_lleg -> r_uleg -> r_lglut -> r_uglut -> pelvis (the right-leg joints reversed: same name, negated
  axis, so the angle means what it means on the robot) -> back -> utorso, and pelvis -> left leg.
  World frame: origin on the ground below the right ankle, x forward, y left, z up.
  Locked upper body lumped into utorso: head, sensors, both arms at shoulder roll shx = +-1.3
  rad (arms down by the sides), every other arm joint and the neck at 0.
  Reversed links keep their source inertia axes (all leg frames are parallel at q = 0); their COMs
  are re-expressed from the new frame origins.
-->
<robot name="atlas15">
  <link name="world"/>
  <joint name="stance_weld" type="fixed">
    <parent link="world"/>
    <child link="r_foot"/>
    <origin xyz="0 0 0.07645" rpy="0 0 0"/>
  </joint>
  <link name="r_foot">
    <inertial>
      <mass value="2.41"/>
      <origin xyz="0.027 0 -0.067" rpy="0 0 0"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.007" iyz="0" izz="0.008"/>
    </inertial>
  </link>
  <joint name="r_leg_akx" type="revolute">
    <parent link="r_foot"/>
    <child link="r_talus"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.436332313" upper="0.436332313" effort="360" velocity="12"/>
  </joint>
  <link name="r_talus">
    <inertial>
      <mass value="0.125"/>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <inertia ixx="1.01674e-05" ixy="0" ixz="0" iyy="8.42775e-06" iyz="0" izz="1.30101e-05"/>
    </inertial>
  </link>
  <joint name="r_leg_aky" type="revolute">
    <parent link="r_talus"/>
    <child link="r_lleg"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.907571211" upper="0.4886921906" effort="740" velocity="12"/>
  </joint>
  <link name="r_lleg">
    <inertial>
      <mass value="4.515"/>
      <origin xyz="0.001 0 0.235" rpy="0 0 0"/>
      <inertia ixx="0.077" ixy="0" ixz="-0.003" iyy="0.076" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <joint name="r_leg_kny" type="revolute">
    <parent link="r_lleg"/>
    <child link="r_uleg"/>
    <origin xyz="0 0 0.422" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="2.35619449" effort="890" velocity="12"/>
  </joint>
  <link name="r_uleg">
    <inertial>
      <mass value="8.204"/>
      <origin xyz="0.05 0 0.164" rpy="0 0 0"/>
      <inertia ixx="0.09" ixy="0" ixz="0" iyy="0.09" iyz="0" izz="0.02"/>
    </inertial>
  </link>
  <joint name="r_leg_hpy" type="revolute">
    <parent link="r_uleg"/>
    <child link="r_lglut"/>
    <origin xyz="0.05 0 0.374" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.612684229" upper="0.657989128" effort="840" velocity="12"/>
  </joint>
  <link name="r_lglut">
    <inertial>
      <mass value="0.898"/>
      <origin xyz="-0.0366659 0.0054516 0.0347948" rpy="0 0 0"/>
      <inertia ixx="0.000691326" ixy="2.24344e-05" ixz="2.50508e-06" iyy="0.00126856" iyz="-0.000137862" izz="0.00106487"/>
    </inertial>
  </link>
  <joint name="r_leg_hpx" type="revolute">
    <parent link="r_lglut"/>
    <child link="r_uglut"/>
    <origin xyz="-0.05 0.0225 0.066" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.5235987756" upper="0.5235987756" effort="530" velocity="12"/>
  </joint>
  <link name="r_uglut">
    <inertial>
      <mass value="1.959"/>
      <origin xyz="0.00529262 0.00344732 0.00313046" rpy="0 0 0"/>
      <inertia ixx="0.00074276" ixy="3.79607e-08" ixz="-2.79549e-05" iyy="0.000688179" iyz="3.2735e-08" izz="0.00041242"/>
    </inertial>
  </link>
  <joint name="r_leg_hpz" type="revolute">
    <parent link="r_uglut"/>
    <child link="pelvis"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.7853981634" upper="0.1745329252" effort="275" velocity="12"/>
  </joint>
  <link name="pelvis">
    <inertial>
      <mass value="9.509"/>
      <origin xyz="0.0111 0.089 0.0271" rpy="0 0 0"/>
      <inertia ixx="0.1244" ixy="0.0008" ixz="-0.0007" iyy="0.0958" iyz="-0.0005" izz="0.1167"/>
    </inertial>
  </link>
  <joint name="back_bkz" type="revolute">
    <parent link="pelvis"/>
    <child link="ltorso"/>
    <origin xyz="-0.0125 0.089 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.6632251158" upper="0.6632251158" effort="106" velocity="12"/>
  </joint>
  <link name="ltorso">
    <inertial>
      <mass value="2.27"/>
      <origin xyz="-0.0112984 -3.15366e-06 0.0746835" rpy="0 0 0"/>
      <inertia ixx="0.0039092" ixy="-5.04491e-08" ixz="-0.000342157" iyy="0.00341694" iyz="4.87119e-07" izz="0.00174492"/>
    </inertial>
  </link>
  <joint name="back_bky" type="revolute">
    <parent link="ltorso"/>
    <child link="mtorso"/>
    <origin xyz="0 0 0.162" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.2199114858" upper="0.5393067389" effort="445" velocity="12"/>
  </joint>
  <link name="mtorso">
    <inertial>
      <mass value="0.799"/>
      <origin xyz="-0.00816266 -0.0131245 0.0305974" rpy="0 0 0"/>
      <inertia ixx="0.000454181" ixy="-6.10764e-05" ixz="3.94009e-05" iyy="0.000483282" iyz="5.27463e-05" izz="0.000444215"/>
    </inertial>
  </link>
  <joint name="back_bkx" type="revolute">
    <parent link="mtorso"/>
    <child link="utorso"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5235987756" upper="0.5235987756" effort="300" velocity="12"/>
  </joint>
  <link name="utorso">
    <inertial>
      <mass value="126.117964"/>
      <origin xyz="0.005915393762 0.003320589273 0.244657751" rpy="0 0 0"/>
      <inertia ixx="11.74839881" ixy="-0.04896194202" ixz="1.26505322" iyy="7.602694957" iyz="0.4500128905" izz="7.174358494"/>
    </inertial>
  </link>
  <joint name="l_leg_hpz" type="revolute">
    <parent link="pelvis"/>
    <child link="l_uglut"/>
    <origin xyz="0 0.178 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.1745329252" upper="0.7853981634" effort="275" velocity="12"/>
  </joint>
  <link name="l_uglut">
    <inertial>
      <mass value="1.959"/>
      <origin xyz="0.00529262 -0.00344732 0.00313046" rpy="0 0 0"/>
      <inertia ixx="0.00074276" ixy="-3.79607e-08" ixz="-2.79549e-05" iyy="0.000688179" iyz="-3.2735e-08" izz="0.00041242"/>
    </inertial>
  </link>
  <joint name="l_leg_hpx" type="revolute">
    <parent link="l_uglut"/>
    <child link="l_lglut"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5235987756" upper="0.5235987756" effort="530" velocity="12"/>
  </joint>
  <link name="l_lglut">
    <inertial>
      <mass value="0.898"/>
      <origin xyz="0.0133341 0.0170484 -0.0312052" rpy="0 0 0"/>
      <inertia ixx="0.000691326" ixy="-2.24344e-05" ixz="2.50508e-06" iyy="0.00126856" iyz="0.000137862" izz="0.00106487"/>
    </inertial>
  </link>
  <joint name="l_leg_hpy" type="revolute">
    <parent link="l_lglut"/>
    <child link="l_uleg"/>
    <origin xyz="0.05 0.0225 -0.066" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.612684229" upper="0.657989128" effort="840" velocity="12"/>
  </joint>
  <link name="l_uleg">
    <inertial>
      <mass value="8.204"/>
      <origin xyz="0 0 -0.21" rpy="0 0 0"/>
      <inertia ixx="0.09" ixy="-0" ixz="0" iyy="0.09" iyz="-0" izz="0.02"/>
    </inertial>
  </link>
  <joint name="l_leg_kny" type="revolute">
    <parent link="l_uleg"/>
    <child link="l_lleg"/>
    <origin xyz="-0.05 0 -0.374" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="2.35619449" effort="890" velocity="12"/>
  </joint>
  <link name="l_lleg">
    <inertial>
      <mass value="4.515"/>
      <origin xyz="0.001 0 -0.187" rpy="0 0 0"/>
      <inertia ixx="0.077" ixy="-0" ixz="-0.003" iyy="0.076" iyz="-0" izz="0.01"/>
    </inertial>
  </link>
  <joint name="l_leg_aky" type="revolute">
    <parent link="l_lleg"/>
    <child link="l_talus"/>
    <origin xyz="0 0 -0.422" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.907571211" upper="0.4886921906" effort="740" velocity="12"/>
  </joint>
  <link name="l_talus">
    <inertial>
      <mass value="0.125"/>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <inertia ixx="1.01674e-05" ixy="-0" ixz="0" iyy="8.42775e-06" iyz="-0" izz="1.30101e-05"/>
    </inertial>
  </link>
  <joint name="l_leg_akx" type="revolute">
    <parent link="l_talus"/>
    <child link="l_foot"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.436332313" upper="0.436332313" effort="360" velocity="12"/>
  </joint>
  <link name="l_foot">
    <inertial>
      <mass value="2.41"/>
      <origin xyz="0.027 0 -0.067" rpy="0 0 0"/>
      <inertia ixx="0.002" ixy="-0" ixz="0" iyy="0.007" iyz="-0" izz="0.008"/>
    </inertial>
  </link>
  <!-- ground height in the pelvis frame at q = 0: -0.93845 m; hands at q = 0 in the utorso frame: r 0.1406 -0.4822 -0.3552, l 0.1406 0.4822 -0.3552 -->
</robot>
