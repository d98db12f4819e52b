<?xml version="1.0"?>
<!-- Aerial blimp: prolate ellipsoidal envelope (semi-axes 2, 0.6, 0.6 m), gondola, two side thrusters, one vertical thruster.
     Base frame: envelope centre = centre of buoyancy, x forward, y left, z up. Helium mass is part of the
     envelope mass. Aerodynamics (buoyancy, drag, thrust, wind) are applied by coopsim/world/blimp.py.
     Numbers must agree with coopsim/world/specs.py (checked by tests/test_world_robots.py). -->
<robot name="blimp">
  <material name="envelope"><color rgba="0.85 0.85 0.90 1"/></material>
  <material name="fin"><color rgba="0.20 0.30 0.80 1"/></material>
  <material name="dark"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="orange"><color rgba="1.0 0.45 0.0 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.60969"/>
      <inertia ixx="0.231796" ixy="0" ixz="0" iyy="1.40365" iyz="0" izz="1.40365"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.6" length="2.8"/></geometry>
      <material name="envelope"/>
    </visual>
    <visual>
      <origin xyz="1.4 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.6"/></geometry>
      <material name="envelope"/>
    </visual>
    <visual>
      <origin xyz="-1.4 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.6"/></geometry>
      <material name="envelope"/>
    </visual>
    <visual>
      <origin xyz="-1.8 0 0.48" rpy="0 0 0"/>
      <geometry><box size="0.45 0.02 0.5"/></geometry>
      <material name="fin"/>
    </visual>
    <visual>
      <origin xyz="-1.8 0 -0.48" rpy="0 0 0"/>
      <geometry><box size="0.45 0.02 0.5"/></geometry>
      <material name="fin"/>
    </visual>
    <visual>
      <origin xyz="-1.8 0.48 0" rpy="0 0 0"/>
      <geometry><box size="0.45 0.5 0.02"/></geometry>
      <material name="fin"/>
    </visual>
    <visual>
      <origin xyz="-1.8 -0.48 0" rpy="0 0 0"/>
      <geometry><box size="0.45 0.5 0.02"/></geometry>
      <material name="fin"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.6" length="2.8"/></geometry>
    </collision>
    <collision>
      <origin xyz="1.4 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.6"/></geometry>
    </collision>
    <collision>
      <origin xyz="-1.4 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.6"/></geometry>
    </collision>
  </link>
  <link name="gondola">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.71339"/>
      <inertia ixx="0.00892389" ixy="0" ixz="0" iyy="0.0260578" iyz="0" izz="0.0285564"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.4 0.2 0.15"/></geometry>
      <material name="dark"/>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.9 0.02"/></geometry>
      <material name="dark"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><box size="0.03 0.03 0.14"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.4 0.2 0.15"/></geometry>
    </collision>
  </link>
  <joint name="gondola_joint" type="fixed">
    <parent link="base_link"/>
    <child link="gondola"/>
    <origin xyz="0 0 -0.72" rpy="0 0 0"/>
  </joint>
  <link name="thruster_left">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.08"/>
      <inertia ixx="5.33333e-06" ixy="0" ixz="0" iyy="5.33333e-06" iyz="0" izz="5.33333e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 1.5708 0"/>
      <geometry><box size="0.12 0.12 0.1"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
  <joint name="thruster_left_joint" type="fixed">
    <parent link="gondola"/>
    <child link="thruster_left"/>
    <origin xyz="0 0.45 0" rpy="0 0 0"/>
  </joint>
  <link name="thruster_right">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.08"/>
      <inertia ixx="5.33333e-06" ixy="0" ixz="0" iyy="5.33333e-06" iyz="0" izz="5.33333e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 1.5708 0"/>
      <geometry><box size="0.12 0.12 0.1"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
  <joint name="thruster_right_joint" type="fixed">
    <parent link="gondola"/>
    <child link="thruster_right"/>
    <origin xyz="0 -0.45 0" rpy="0 0 0"/>
  </joint>
  <link name="thruster_vertical">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.08"/>
      <inertia ixx="5.33333e-06" ixy="0" ixz="0" iyy="5.33333e-06" iyz="0" izz="5.33333e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 1.5708 0"/>
      <geometry><box size="0.12 0.12 0.08"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
  <joint name="thruster_vertical_joint" type="fixed">
    <parent link="gondola"/>
    <child link="thruster_vertical"/>
    <origin xyz="-0.28 0 0" rpy="0 -1.5708 0"/>
  </joint>
  <link name="down_camera">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.025"/>
      <inertia ixx="1.66667e-06" ixy="0" ixz="0" iyy="1.66667e-06" iyz="0" izz="1.66667e-06"/>
    </inertial>
  </link>
  <joint name="down_camera_joint" type="fixed">
    <parent link="gondola"/>
    <child link="down_camera"/>
    <origin xyz="0.1 0 -0.085" rpy="0 1.5708 0"/>
  </joint>
  <link name="camera">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.025"/>
      <inertia ixx="1.66667e-06" ixy="0" ixz="0" iyy="1.66667e-06" iyz="0" izz="1.66667e-06"/>
    </inertial>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="gondola"/>
    <child link="camera"/>
    <origin xyz="0.21 0 0" rpy="0 0 0"/>
  </joint>
  <link name="gps">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.025"/>
      <inertia ixx="1.66667e-06" ixy="0" ixz="0" iyy="1.66667e-06" iyz="0" izz="1.66667e-06"/>
    </inertial>
  </link>
  <joint name="gps_joint" type="fixed">
    <parent link="gondola"/>
    <child link="gps"/>
    <origin xyz="-0.1 0.05 0.075" rpy="0 0 0"/>
  </joint>
  <link name="compass">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.025"/>
      <inertia ixx="1.66667e-06" ixy="0" ixz="0" iyy="1.66667e-06" iyz="0" izz="1.66667e-06"/>
    </inertial>
  </link>
  <joint name="compass_joint" type="fixed">
    <parent link="gondola"/>
    <child link="compass"/>
    <origin xyz="-0.1 -0.05 0.075" rpy="0 0 0"/>
  </joint>
  <link name="imu">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.025"/>
      <inertia ixx="1.66667e-06" ixy="0" ixz="0" iyy="1.66667e-06" iyz="0" izz="1.66667e-06"/>
    </inertial>
  </link>
  <joint name="imu_joint" type="fixed">
    <parent link="gondola"/>
    <child link="imu"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="baro">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.025"/>
      <inertia ixx="1.66667e-06" ixy="0" ixz="0" iyy="1.66667e-06" iyz="0" izz="1.66667e-06"/>
    </inertial>
  </link>
  <joint name="baro_joint" type="fixed">
    <parent link="gondola"/>
    <child link="baro"/>
    <origin xyz="-0.15 0 0" rpy="0 0 0"/>
  </joint>
</robot>
