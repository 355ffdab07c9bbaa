<?xml version="1.0"?>
<!--
  The KUKA youBot as the live viewer draws it (youbot-hil foxglove): the base box, its four
  mecanum wheels and the 5-DOF arm, in boxes, cylinders and spheres.

  For the viewer only: the controller is model-free and never reads this file.

  Offsets are the public youbot_description numbers: arm mount on the base at (0.143, 0, 0.046) m,
  wheels at (+-0.228, +-0.158, -0.034) m, link offsets of the arm as firmware_sim's ArmGeometry has
  them. Joint angles are those of the daemon's telemetry q (arm joints 1-5, rad): measured from the
  candle pose (the arm straight up), so every joint origin here has no rotation; youbot_description's
  angles are q = offset -/+ theta (offsets 170, 65, -146, 102.5, 167.5 deg). Joint 1 turns about z,
  joints 2-4 pitch about y (positive leans the arm towards +x), joint 5 turns the gripper about z.
  base_footprint is on the floor under the base: odometry (x, y, phi) places it.
-->
<robot name="youbot">
  <material name="base_grey"><color rgba="0.30 0.30 0.32 1"/></material>
  <material name="wheel_black"><color rgba="0.10 0.10 0.10 1"/></material>
  <material name="kuka_orange"><color rgba="1.00 0.50 0.05 1"/></material>
  <material name="joint_grey"><color rgba="0.55 0.55 0.58 1"/></material>
  <material name="tool_red"><color rgba="0.85 0.10 0.10 1"/></material>

  <link name="base_footprint"/>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.58 0.38 0.092"/></geometry>
      <material name="base_grey"/>
    </visual>
  </link>
  <!-- the wheels' centres are 0.034 m below base_link, their radius 0.0475 m: base_link is 0.0815 m up -->
  <joint name="base_footprint_joint" type="fixed">
    <parent link="base_footprint"/>
    <child link="base_link"/>
    <origin xyz="0 0 0.0815" rpy="0 0 0"/>
  </joint>

  <link name="wheel_fl">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.0475" length="0.07"/></geometry>
      <material name="wheel_black"/>
    </visual>
  </link>
  <joint name="wheel_joint_fl" type="fixed">
    <parent link="base_link"/>
    <child link="wheel_fl"/>
    <origin xyz="0.228 0.158 -0.034" rpy="0 0 0"/>
  </joint>
  <link name="wheel_fr">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.0475" length="0.07"/></geometry>
      <material name="wheel_black"/>
    </visual>
  </link>
  <joint name="wheel_joint_fr" type="fixed">
    <parent link="base_link"/>
    <child link="wheel_fr"/>
    <origin xyz="0.228 -0.158 -0.034" rpy="0 0 0"/>
  </joint>
  <link name="wheel_rl">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.0475" length="0.07"/></geometry>
      <material name="wheel_black"/>
    </visual>
  </link>
  <joint name="wheel_joint_rl" type="fixed">
    <parent link="base_link"/>
    <child link="wheel_rl"/>
    <origin xyz="-0.228 0.158 -0.034" rpy="0 0 0"/>
  </joint>
  <link name="wheel_rr">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.0475" length="0.07"/></geometry>
      <material name="wheel_black"/>
    </visual>
  </link>
  <joint name="wheel_joint_rr" type="fixed">
    <parent link="base_link"/>
    <child link="wheel_rr"/>
    <origin xyz="-0.228 -0.158 -0.034" rpy="0 0 0"/>
  </joint>

  <link name="arm_link_0">
    <visual>
      <origin xyz="0.012 0 0.036" rpy="0 0 0"/>
      <geometry><box size="0.16 0.13 0.072"/></geometry>
      <material name="kuka_orange"/>
    </visual>
  </link>
  <joint name="arm_mount" type="fixed">
    <parent link="base_link"/>
    <child link="arm_link_0"/>
    <origin xyz="0.143 0 0.046" rpy="0 0 0"/>
  </joint>

  <link name="arm_link_1">
    <visual>
      <origin xyz="0 0 -0.012" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.048"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <visual>
      <origin xyz="0.02 0 0.012" rpy="0 0 0"/>
      <geometry><box size="0.09 0.08 0.04"/></geometry>
      <material name="kuka_orange"/>
    </visual>
  </link>
  <joint name="arm_joint_1" type="revolute">
    <parent link="arm_link_0"/>
    <child link="arm_link_1"/>
    <origin xyz="0.024 0 0.096" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9496" upper="2.9496" effort="9.5" velocity="1.5708"/>
  </joint>

  <link name="arm_link_2">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.0775" rpy="0 0 0"/>
      <geometry><box size="0.06 0.07 0.155"/></geometry>
      <material name="kuka_orange"/>
    </visual>
  </link>
  <joint name="arm_joint_2" type="revolute">
    <parent link="arm_link_1"/>
    <child link="arm_link_2"/>
    <origin xyz="0.033 0 0.019" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.1345" upper="1.5708" effort="9.5" velocity="1.5708"/>
  </joint>

  <link name="arm_link_3">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.035" length="0.08"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.0675" rpy="0 0 0"/>
      <geometry><box size="0.05 0.06 0.135"/></geometry>
      <material name="kuka_orange"/>
    </visual>
  </link>
  <joint name="arm_joint_3" type="revolute">
    <parent link="arm_link_2"/>
    <child link="arm_link_3"/>
    <origin xyz="0 0 0.155" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.6354" upper="2.5482" effort="6.0" velocity="1.5708"/>
  </joint>

  <link name="arm_link_4">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="0.03" length="0.07"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <visual>
      <origin xyz="-0.001 0 0.065" rpy="0 0 0"/>
      <geometry><box size="0.045 0.05 0.13"/></geometry>
      <material name="kuka_orange"/>
    </visual>
  </link>
  <joint name="arm_joint_4" type="revolute">
    <parent link="arm_link_3"/>
    <child link="arm_link_4"/>
    <origin xyz="0 0 0.135" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.7890" upper="1.7890" effort="2.0" velocity="1.5708"/>
  </joint>

  <link name="arm_link_5">
    <visual>
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.025" length="0.02"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><box size="0.04 0.09 0.02"/></geometry>
      <material name="base_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0.03 0.06" rpy="0 0 0"/>
      <geometry><box size="0.015 0.01 0.04"/></geometry>
      <material name="base_grey"/>
    </visual>
    <visual>
      <origin xyz="0 -0.03 0.06" rpy="0 0 0"/>
      <geometry><box size="0.015 0.01 0.04"/></geometry>
      <material name="base_grey"/>
    </visual>
  </link>
  <joint name="arm_joint_5" type="revolute">
    <parent link="arm_link_4"/>
    <child link="arm_link_5"/>
    <origin xyz="-0.002 0 0.130" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9234" upper="2.9234" effort="1.0" velocity="1.5708"/>
  </joint>

  <!-- the point the pose sensor measures (chi): on joint 5's axis, between the fingers -->
  <link name="tool_point">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.008"/></geometry>
      <material name="tool_red"/>
    </visual>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="arm_link_5"/>
    <child link="tool_point"/>
    <origin xyz="0 0 0.067" rpy="0 0 0"/>
  </joint>
</robot>
