<?xml version="1.0"?>
<!--
  Universal Robots UR5e, kinematics only, written for edgetrace from the arm's
  published Denavit-Hartenberg parameters (Universal Robots, "DH parameters for
  calculations of kinematics and dynamics", support article, UR5e row):

    joint   theta   d (m)     a (m)     alpha (rad)
    1       q1      0.1625    0         pi/2
    2       q2      0        -0.425     0
    3       q3      0        -0.3922    0
    4       q4      0.1333    0         pi/2
    5       q5      0.0997    0        -pi/2
    6       q6      0.0996    0         0

  Standard DH: T_base_flange = prod_i Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i). Each
  joint below turns about its own z; its <origin> is the constant part of the
  previous row, Tz(d) Tx(a) Rx(alpha), i.e. xyz = (a, 0, d), rpy = (alpha, 0, 0).
  The fixed joint `flange` is the last row's constant part: the frame the DH
  table ends in (UR's tool0: z out of the tool flange).

  Limits: position +-2 pi rad and speed pi rad/s (180 deg/s) for every joint, as
  UR's data sheet gives (working range +-360 deg, maximum speed 180 deg/s).
-->
<robot name="UR5e">
  <link name="base_link"/>
  <link name="shoulder_link"/>
  <link name="upper_arm_link"/>
  <link name="forearm_link"/>
  <link name="wrist_1_link"/>
  <link name="wrist_2_link"/>
  <link name="wrist_3_link"/>
  <link name="flange"/>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="150"/>
  </joint>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <!-- row 1: d1 = 0.1625, alpha1 = pi/2 -->
    <origin xyz="0 0 0.1625" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="150"/>
  </joint>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <!-- row 2: a2 = -0.425 -->
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="150"/>
  </joint>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <!-- row 3: a3 = -0.3922 -->
    <origin xyz="-0.3922 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="28"/>
  </joint>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <!-- row 4: d4 = 0.1333, alpha4 = pi/2 -->
    <origin xyz="0 0 0.1333" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="28"/>
  </joint>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <!-- row 5: d5 = 0.0997, alpha5 = -pi/2 -->
    <origin xyz="0 0 0.0997" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="28"/>
  </joint>
  <joint name="flange" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="flange"/>
    <!-- row 6: d6 = 0.0996 -->
    <origin xyz="0 0 0.0996" rpy="0 0 0"/>
  </joint>
</robot>
