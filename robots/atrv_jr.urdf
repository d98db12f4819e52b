<?xml version="1.0"?>
<!-- iRobot ATRV-Jr (thesis appendix B): skid-steer, r_w = 0.10 m, d = 0.40 m, 50 kg + 5 kg sensors.
     Base frame: centre of the four wheel axles, x forward, y left, z up (REP 103). Primitives only;
     low-poly visuals, no sub-pixel shapes (DESIGN.md §10): the sonar transducers and wheel hubs have
     frames and inertia but no visual, thin masts are boxes.
     Numbers must agree with coopsim/world/specs.py (checked by tests/test_world_robots.py). -->
<robot name="atrv_jr">
  <material name="red"><color rgba="0.75 0.08 0.06 1"/></material>
  <material name="black"><color rgba="0.08 0.08 0.08 1"/></material>
  <material name="blue"><color rgba="0.10 0.25 0.75 1"/></material>
  <material name="grey"><color rgba="0.55 0.55 0.55 1"/></material>
  <material name="yellow"><color rgba="0.90 0.80 0.10 1"/></material>
  <material name="white"><color rgba="0.9 0.9 0.9 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <mass value="42"/>
      <inertia ixx="0.4844" ixy="0" ixz="0" iyy="1.5148" iyz="0" izz="1.6604"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><box size="0.62 0.3 0.22"/></geometry>
      <material name="red"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.18" rpy="0 0 0"/>
      <geometry><box size="0.558 0.45 0.02"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><box size="0.62 0.3 0.22"/></geometry>
    </collision>
  </link>
  <link name="front_left_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <mass value="2"/>
      <inertia ixx="0.00606667" ixy="0" ixz="0" iyy="0.00606667" iyz="0" izz="0.01"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.1" length="0.08"/></geometry>
      <material name="black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.1"/></geometry>
    </collision>
  </link>
  <joint name="front_left_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="front_left_wheel"/>
    <origin xyz="0.2 0.2 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="40" velocity="16"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="rear_left_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <mass value="2"/>
      <inertia ixx="0.00606667" ixy="0" ixz="0" iyy="0.00606667" iyz="0" izz="0.01"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.1" length="0.08"/></geometry>
      <material name="black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.1"/></geometry>
    </collision>
  </link>
  <joint name="rear_left_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="rear_left_wheel"/>
    <origin xyz="-0.2 0.2 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="40" velocity="16"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="front_right_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <mass value="2"/>
      <inertia ixx="0.00606667" ixy="0" ixz="0" iyy="0.00606667" iyz="0" izz="0.01"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.1" length="0.08"/></geometry>
      <material name="black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.1"/></geometry>
    </collision>
  </link>
  <joint name="front_right_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="front_right_wheel"/>
    <origin xyz="0.2 -0.2 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="40" velocity="16"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="rear_right_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <mass value="2"/>
      <inertia ixx="0.00606667" ixy="0" ixz="0" iyy="0.00606667" iyz="0" izz="0.01"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.1" length="0.08"/></geometry>
      <material name="black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.1"/></geometry>
    </collision>
  </link>
  <joint name="rear_right_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="rear_right_wheel"/>
    <origin xyz="-0.2 -0.2 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="40" velocity="16"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="laser">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.000166667" ixy="0" ixz="0" iyy="0.000166667" iyz="0" izz="0.000166667"/>
    </inertial>
    <visual>
      <origin xyz="-0.08 0 -0.005" rpy="0 0 0"/>
      <geometry><box size="0.16 0.16 0.19"/></geometry>
      <material name="blue"/>
    </visual>
  </link>
  <joint name="laser_joint" type="fixed">
    <parent link="base_link"/>
    <child link="laser"/>
    <origin xyz="0.33 0 0.29" rpy="0 0 0"/>
  </joint>
  <link name="sonar_0">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_0_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_0"/>
    <origin xyz="0.31 -0.12 0.08" rpy="0 0 -0.523599"/>
  </joint>
  <link name="sonar_1">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_1_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_1"/>
    <origin xyz="0.31 -0.06 0.08" rpy="0 0 -0.261799"/>
  </joint>
  <link name="sonar_2">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_2_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_2"/>
    <origin xyz="0.31 0 0.08" rpy="0 0 0"/>
  </joint>
  <link name="sonar_3">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_3_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_3"/>
    <origin xyz="0.31 0.06 0.08" rpy="0 0 0.261799"/>
  </joint>
  <link name="sonar_4">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_4_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_4"/>
    <origin xyz="0.31 0.12 0.08" rpy="0 0 0.523599"/>
  </joint>
  <link name="sonar_5">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_5_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_5"/>
    <origin xyz="0.24 0.24 0.13" rpy="0 0 1.5708"/>
  </joint>
  <link name="sonar_6">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_6_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_6"/>
    <origin xyz="0.12 0.24 0.13" rpy="0 0 1.5708"/>
  </joint>
  <link name="sonar_7">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_7_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_7"/>
    <origin xyz="0 0.24 0.13" rpy="0 0 1.5708"/>
  </joint>
  <link name="sonar_8">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_8_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_8"/>
    <origin xyz="-0.12 0.24 0.13" rpy="0 0 1.5708"/>
  </joint>
  <link name="sonar_9">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_9_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_9"/>
    <origin xyz="-0.24 0.24 0.13" rpy="0 0 1.5708"/>
  </joint>
  <link name="sonar_10">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_10_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_10"/>
    <origin xyz="-0.31 0.08 0.08" rpy="0 0 3.14159"/>
  </joint>
  <link name="sonar_11">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_11_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_11"/>
    <origin xyz="-0.31 -0.08 0.08" rpy="0 0 3.14159"/>
  </joint>
  <link name="sonar_12">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_12_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_12"/>
    <origin xyz="-0.24 -0.24 0.13" rpy="0 0 -1.5708"/>
  </joint>
  <link name="sonar_13">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_13_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_13"/>
    <origin xyz="-0.12 -0.24 0.13" rpy="0 0 -1.5708"/>
  </joint>
  <link name="sonar_14">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_14_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_14"/>
    <origin xyz="0 -0.24 0.13" rpy="0 0 -1.5708"/>
  </joint>
  <link name="sonar_15">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_15_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_15"/>
    <origin xyz="0.12 -0.24 0.13" rpy="0 0 -1.5708"/>
  </joint>
  <link name="sonar_16">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0294118"/>
      <inertia ixx="1.96078e-06" ixy="0" ixz="0" iyy="1.96078e-06" iyz="0" izz="1.96078e-06"/>
    </inertial>
  </link>
  <joint name="sonar_16_joint" type="fixed">
    <parent link="base_link"/>
    <child link="sonar_16"/>
    <origin xyz="0.24 -0.24 0.13" rpy="0 0 -1.5708"/>
  </joint>
  <link name="camera">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="6.66667e-05" ixy="0" ixz="0" iyy="6.66667e-05" iyz="0" izz="6.66667e-05"/>
    </inertial>
    <visual>
      <origin xyz="-0.05 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.13 0.1"/></geometry>
      <material name="white"/>
    </visual>
    <visual>
      <origin xyz="-0.05 0 -0.16" rpy="0 0 0"/>
      <geometry><box size="0.04 0.04 0.22"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="base_link"/>
    <child link="camera"/>
    <origin xyz="0.12 0 0.49" rpy="0 0 0"/>
  </joint>
  <link name="gps">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="2e-05" ixy="0" ixz="0" iyy="2e-05" iyz="0" izz="2e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.03"/></geometry>
      <material name="white"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <geometry><box size="0.02 0.02 0.24"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <joint name="gps_joint" type="fixed">
    <parent link="base_link"/>
    <child link="gps"/>
    <origin xyz="-0.22 0 0.44" rpy="0 0 0"/>
  </joint>
  <link name="compass">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="1.33333e-05" ixy="0" ixz="0" iyy="1.33333e-05" iyz="0" izz="1.33333e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.06 0.06 0.03"/></geometry>
      <material name="black"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.08" rpy="0 0 0"/>
      <geometry><box size="0.02 0.02 0.14"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <joint name="compass_joint" type="fixed">
    <parent link="base_link"/>
    <child link="compass"/>
    <origin xyz="-0.05 0.1 0.34" rpy="0 0 0"/>
  </joint>
  <link name="imu">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="3.33333e-05" ixy="0" ixz="0" iyy="3.33333e-05" iyz="0" izz="3.33333e-05"/>
    </inertial>
  </link>
  <joint name="imu_joint" type="fixed">
    <parent link="base_link"/>
    <child link="imu"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
  </joint>
</robot>
