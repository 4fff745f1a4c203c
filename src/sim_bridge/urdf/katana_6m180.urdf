<?xml version="1.0"?>
<!--
  Katana 6M180 (Katana 300 family), 5 revolute joints, with the single rigid finger of the
  thesis as end effector. Written from ../shared/reference/facts.md:
    link lengths L0 = 0.2035 (base to shoulder), L1 = 0.1902 (upper arm), L2 = 0.1391 (forearm),
    L3 = 0.1916 (wrist to tool flange);
    q = 0 stretched along the base frame's +Y; axis 1 vertical (+Z), axes 2-4 parallel pitch
    axes (-X, so that positive q2/q3 lower the arm as in the closed form
    z = L0 - sin q2 L1 - sin(q2+q3) L2), axis 5 rolls about the last link (+Y);
    joint ranges of the Katana 300 with KNI 3.9.2.
  The wrist point (origin of link4) is the closed form's point; the tool flange is L3 further
  along the last link; the finger is a 0.10 m rod of radius 0.006 m from the flange along the
  last link's axis ending in a sphere of radius 0.015 m whose centre is frame finger_tip
  (z along the rod towards the wrist).
  base_link coincides with the world frame (base on the table top, z = 0).
  Geometry is primitive (cylinders, boxes, spheres); masses are plausible for the real arm
  (about 4.3 kg total), inertias those of the primitives.
-->
<robot name="katana_6m180">
  <material name="katana_grey"><color rgba="0.55 0.57 0.60 1.0"/></material>
  <material name="katana_dark"><color rgba="0.20 0.20 0.22 1.0"/></material>
  <material name="finger_red"><color rgba="0.80 0.15 0.10 1.0"/></material>

  <!-- Base: fixed housing from the table up to just below the shoulder. -->
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.0043" ixy="0" ixz="0" iyy="0.0043" iyz="0" izz="0.0041"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0825" length="0.08"/></geometry>
      <material name="katana_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0825" length="0.08"/></geometry>
    </collision>
  </link>

  <!-- Link 1: the turret rotating about the vertical axis, carrying the shoulder at z = L0. -->
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.14" rpy="0 0 0"/>
      <mass value="0.9"/>
      <inertia ixx="0.0023" ixy="0" ixz="0" iyy="0.0023" iyz="0" izz="0.0016"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.14" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
      <material name="katana_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.14" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
    </collision>
  </link>
  <joint name="katana_joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0255" upper="3.0255" effort="20.0" velocity="2.0"/>
    <dynamics damping="0.1" friction="0.0"/>
  </joint>

  <!-- Link 2: upper arm, L1 along +Y from the shoulder axis. -->
  <link name="link2">
    <inertial>
      <origin xyz="0 0.0951 0" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.0026" ixy="0" ixz="0" iyy="0.00045" iyz="0" izz="0.0026"/>
    </inertial>
    <visual>
      <origin xyz="0 0.0951 0" rpy="0 0 0"/>
      <geometry><box size="0.06 0.1902 0.05"/></geometry>
      <material name="katana_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.0951 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.13 0.04"/></geometry>
    </collision>
  </link>
  <joint name="katana_joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.2035" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-2.1686" upper="0.3273" effort="20.0" velocity="2.0"/>
    <dynamics damping="0.1" friction="0.0"/>
  </joint>

  <!-- Link 3: forearm, L2 along +Y from the elbow axis to the wrist point. -->
  <link name="link3">
    <inertial>
      <origin xyz="0 0.06955 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.0011" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0011"/>
    </inertial>
    <visual>
      <origin xyz="0 0.06955 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.1391 0.045"/></geometry>
      <material name="katana_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.06955 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.08 0.035"/></geometry>
    </collision>
  </link>
  <joint name="katana_joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0.1902 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.0000" upper="2.2218" effort="15.0" velocity="2.0"/>
    <dynamics damping="0.1" friction="0.0"/>
  </joint>

  <!-- Link 4: wrist pitch; its origin is the closed-form wrist point. -->
  <link name="link4">
    <inertial>
      <origin xyz="0 0.04 0" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0003"/>
    </inertial>
    <visual>
      <origin xyz="0 0.04 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.025" length="0.08"/></geometry>
      <material name="katana_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0.045 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.022" length="0.05"/></geometry>
    </collision>
  </link>
  <joint name="katana_joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0 0.1391 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-2.0333" upper="2.0281" effort="10.0" velocity="2.0"/>
    <dynamics damping="0.05" friction="0.0"/>
  </joint>

  <!-- Link 5: wrist roll about the last link's axis, L3 to the tool flange. -->
  <link name="link5">
    <inertial>
      <origin xyz="0 0.13 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.00006" iyz="0" izz="0.0003"/>
    </inertial>
    <visual>
      <origin xyz="0 0.1358 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.02" length="0.1116"/></geometry>
      <material name="katana_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.14 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.018" length="0.09"/></geometry>
    </collision>
  </link>
  <joint name="katana_joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.9898" upper="2.9932" effort="5.0" velocity="2.0"/>
    <dynamics damping="0.02" friction="0.0"/>
  </joint>

  <!-- Tool flange: L3 from the wrist point along the last link; carries the finger rod. -->
  <link name="tool_flange">
    <inertial>
      <origin xyz="0 0.05 0" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="0.000042" ixy="0" ixz="0" iyy="0.0000009" iyz="0" izz="0.000042"/>
    </inertial>
    <visual>
      <origin xyz="0 0.05 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.006" length="0.10"/></geometry>
      <material name="finger_red"/>
    </visual>
    <collision>
      <origin xyz="0 0.05 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.006" length="0.10"/></geometry>
    </collision>
  </link>
  <joint name="tool_flange_joint" type="fixed">
    <parent link="link5"/>
    <child link="tool_flange"/>
    <origin xyz="0 0.1916 0" rpy="0 0 0"/>
  </joint>

  <!-- Finger tip A: sphere centre 0.10 m beyond the flange, z along the rod towards the wrist
       (z_A = -y_flange, x_A = x_flange). -->
  <link name="finger_tip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.03"/>
      <inertia ixx="0.0000027" ixy="0" ixz="0" iyy="0.0000027" iyz="0" izz="0.0000027"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.015"/></geometry>
      <material name="finger_red"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.015"/></geometry>
    </collision>
  </link>
  <joint name="finger_tip_joint" type="fixed">
    <parent link="tool_flange"/>
    <child link="finger_tip"/>
    <origin xyz="0 0.10 0" rpy="1.5707963267948966 0 0"/>
  </joint>
</robot>
