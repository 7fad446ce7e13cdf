<?xml version="1.0"?>
<!--
  CPR Mover6, kinematics only: the same model as edgetrace's built-in `mover6`
  (services/kinematics/src/robot.rs), written as URDF so a cell can load it with
  `[robot] urdf = "mover6.urdf"`.

  Source of the geometry: CPR's own description, CPR-Robots/cpr_robot
  robots/CPRMover6.urdf.xacro: joint origins joint1 (0, 0, 0.130), joint2
  (0, 0, 0.0625), joint3 (0, 0, 0.190) rpy (0, pi/2, 0), joint4 (-0.06, 0, 0),
  joint5 (0, 0, 0.290), joint6 (0, 0, 0.055); axes -z, y, y, z, y, z. The flange
  is joint6's frame (link6).

  Limits and speeds (CPR's ROS driver src/CPRMover6.cpp, identical to CPRog's
  CPR_Mover6.xml SoftwareMinMax / JointVelocities), in degrees and degrees/s:
  A1 +-130, A2 -50/+60, A3 -110/+75, A4 +-140, A5 -70/+60, A6 +-120;
  30, 30, 30, 30, 40, 100 deg/s. Below in rad and rad/s (CPR's URDF itself
  declares every joint continuous with one speed; these are the driver's limits).
-->
<robot name="CPRMover6">
  <link name="base_link"/>
  <link name="link1"/>
  <link name="link2"/>
  <link name="link3"/>
  <link name="link4"/>
  <link name="link5"/>
  <link name="link6"/>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0.130" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <!-- +-130 deg, 30 deg/s -->
    <limit lower="-2.2689280275926285" upper="2.2689280275926285" velocity="0.5235987755982988" effort="0"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.0625" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <!-- -50 / +60 deg, 30 deg/s -->
    <limit lower="-0.8726646259971648" upper="1.0471975511965976" velocity="0.5235987755982988" effort="0"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 0.190" rpy="0 1.5707963267948966 0"/>
    <axis xyz="0 1 0"/>
    <!-- -110 / +75 deg, 30 deg/s -->
    <limit lower="-1.9198621771937625" upper="1.3089969389957472" velocity="0.5235987755982988" effort="0"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="-0.06 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <!-- +-140 deg, 30 deg/s -->
    <limit lower="-2.443460952792061" upper="2.443460952792061" velocity="0.5235987755982988" effort="0"/>
  </joint>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 0.290" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <!-- -70 / +60 deg, 40 deg/s -->
    <limit lower="-1.2217304763960306" upper="1.0471975511965976" velocity="0.6981317007977318" effort="0"/>
  </joint>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0 0 0.055" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <!-- +-120 deg, 100 deg/s -->
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="1.7453292519943295" effort="0"/>
  </joint>
</robot>
