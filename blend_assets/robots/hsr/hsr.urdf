<?xml version="1.0"?>
<!--
  HSR (Toyota Human Support Robot) for hmr-studio: kinematics from the public numbers of Toyota's
  hsrb_description (joint names, origins, axes, limits); geometry is our own set of simple
  primitives (box / cylinder / sphere) of roughly the right sizes. Metres, radians, x forward, z up.
  base_link's origin is on the floor (z = 0) at the centre of the base.
  Two materials: hsr_white (shell) and hsr_dark (bumper, joints, sensor face); the studio colours
  them by name.
  Design rules (tested in tests/pipeline/test_robot_kinematics.py):
   * all head geometry (head_tilt_link) lies >= 5 mm behind the camera's optical centre
     (head_tilt_link x <= -0.0855 while the optical centre is at x = -0.079796);
   * the hand geometry ends 2 mm behind the palm surface (hand_palm_link z <= -0.002), so a ray
     from the palm centre along +z (the approach axis) starts outside the robot;
   * the LiDAR (base_range_sensor_link) sits inside a notch of the base cylinder: LiDAR casts
     ignore base_link.
-->
<robot name="hsrb">
  <material name="hsr_white"><color rgba="0.92 0.92 0.92 1"/></material>
  <material name="hsr_dark"><color rgba="0.10 0.10 0.12 1"/></material>

  <!-- ===================== base ===================== -->
  <link name="base_link">
    <visual name="base_shell">
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.225" length="0.24"/></geometry>
      <material name="hsr_white"/>
    </visual>
    <visual name="base_bumper">
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.228" length="0.05"/></geometry>
      <material name="hsr_dark"/>
    </visual>
    <visual name="base_column">
      <origin xyz="-0.03 0 0.49" rpy="0 0 0"/>
      <geometry><box size="0.18 0.20 0.50"/></geometry>
      <material name="hsr_white"/>
    </visual>
    <collision name="base_shell">
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.225" length="0.24"/></geometry>
    </collision>
    <collision name="base_column">
      <origin xyz="-0.03 0 0.49" rpy="0 0 0"/>
      <geometry><box size="0.18 0.20 0.50"/></geometry>
    </collision>
  </link>

  <link name="base_range_sensor_link"/>
  <joint name="base_range_sensor_joint" type="fixed">
    <parent link="base_link"/>
    <child link="base_range_sensor_link"/>
    <origin xyz="0.1675 0 0.1844" rpy="0 0 0"/>
  </joint>

  <!-- ===================== torso and head ===================== -->
  <link name="torso_lift_link">
    <visual name="torso_column">
      <origin xyz="-0.03 0 -0.21" rpy="0 0 0"/>
      <geometry><box size="0.16 0.18 0.40"/></geometry>
      <material name="hsr_white"/>
    </visual>
    <collision name="torso_column">
      <origin xyz="-0.03 0 -0.21" rpy="0 0 0"/>
      <geometry><box size="0.16 0.18 0.40"/></geometry>
    </collision>
  </link>
  <joint name="torso_lift_joint" type="prismatic">
    <parent link="base_link"/>
    <child link="torso_lift_link"/>
    <origin xyz="0 0 0.752" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.345" effort="100" velocity="0.1"/>
    <mimic joint="arm_lift_joint" multiplier="0.5" offset="0"/>
  </joint>

  <link name="head_pan_link"/>
  <joint name="head_pan_joint" type="revolute">
    <parent link="torso_lift_link"/>
    <child link="head_pan_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.84" upper="1.75" effort="10" velocity="1.0"/>
  </joint>

  <link name="head_tilt_link">
    <visual name="head_neck">
      <origin xyz="-0.12 0 0.04" rpy="0 0 0"/>
      <geometry><box size="0.07 0.14 0.10"/></geometry>
      <material name="hsr_dark"/>
    </visual>
    <visual name="head_shell">
      <origin xyz="-0.1605 0 0.165" rpy="0 0 0"/>
      <geometry><box size="0.15 0.22 0.19"/></geometry>
      <material name="hsr_white"/>
    </visual>
    <visual name="head_sensor_face">
      <origin xyz="-0.0955 0 0.215" rpy="0 0 0"/>
      <geometry><box size="0.02 0.18 0.04"/></geometry>
      <material name="hsr_dark"/>
    </visual>
    <collision name="head_neck">
      <origin xyz="-0.12 0 0.04" rpy="0 0 0"/>
      <geometry><box size="0.07 0.14 0.10"/></geometry>
    </collision>
    <collision name="head_shell">
      <origin xyz="-0.1605 0 0.165" rpy="0 0 0"/>
      <geometry><box size="0.15 0.22 0.19"/></geometry>
    </collision>
    <collision name="head_sensor_face">
      <origin xyz="-0.0955 0 0.215" rpy="0 0 0"/>
      <geometry><box size="0.02 0.18 0.04"/></geometry>
    </collision>
  </link>
  <joint name="head_tilt_joint" type="revolute">
    <parent link="head_pan_link"/>
    <child link="head_tilt_link"/>
    <origin xyz="0.02 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.57" upper="0.52" effort="10" velocity="1.0"/>
  </joint>

  <!-- OpenCV optical frame: z forward, x right, y down -->
  <link name="head_rgbd_sensor_link"/>
  <joint name="head_rgbd_sensor_joint" type="fixed">
    <parent link="head_tilt_link"/>
    <child link="head_rgbd_sensor_link"/>
    <origin xyz="-0.079796 0.022 0.215172" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
  </joint>

  <!-- ===================== arm ===================== -->
  <link name="arm_lift_link">
    <visual name="arm_carriage">
      <origin xyz="0.09 0.06 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.12 0.10"/></geometry>
      <material name="hsr_dark"/>
    </visual>
    <collision name="arm_carriage">
      <origin xyz="0.09 0.06 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.12 0.10"/></geometry>
    </collision>
  </link>
  <joint name="arm_lift_joint" type="prismatic">
    <parent link="base_link"/>
    <child link="arm_lift_link"/>
    <origin xyz="0 0 0.340" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.69" effort="100" velocity="0.2"/>
  </joint>

  <link name="arm_flex_link">
    <visual name="upper_arm">
      <origin xyz="0.0025 0 0.1725" rpy="0 0 0"/>
      <geometry><box size="0.08 0.09 0.40"/></geometry>
      <material name="hsr_white"/>
    </visual>
    <collision name="upper_arm">
      <origin xyz="0.0025 0 0.1725" rpy="0 0 0"/>
      <geometry><box size="0.08 0.09 0.40"/></geometry>
    </collision>
  </link>
  <joint name="arm_flex_joint" type="revolute">
    <parent link="arm_lift_link"/>
    <child link="arm_flex_link"/>
    <origin xyz="0.141 0.078 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.62" upper="0.0" effort="100" velocity="1.0"/>
  </joint>

  <link name="arm_roll_link"/>
  <joint name="arm_roll_joint" type="revolute">
    <parent link="arm_flex_link"/>
    <child link="arm_roll_link"/>
    <origin xyz="0.005 0 0.345" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.09" upper="3.84" effort="10" velocity="1.0"/>
  </joint>

  <link name="wrist_flex_link">
    <visual name="wrist_joint">
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.042" length="0.09"/></geometry>
      <material name="hsr_dark"/>
    </visual>
    <collision name="wrist_joint">
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.042" length="0.09"/></geometry>
    </collision>
  </link>
  <joint name="wrist_flex_joint" type="revolute">
    <parent link="arm_roll_link"/>
    <child link="wrist_flex_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.92" upper="1.22" effort="10" velocity="1.0"/>
  </joint>

  <link name="wrist_roll_link">
    <visual name="wrist_barrel">
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.05"/></geometry>
      <material name="hsr_dark"/>
    </visual>
    <collision name="wrist_barrel">
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.05"/></geometry>
    </collision>
  </link>
  <joint name="wrist_roll_joint" type="revolute">
    <parent link="wrist_flex_link"/>
    <child link="wrist_roll_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.92" upper="3.67" effort="10" velocity="1.0"/>
  </joint>

  <link name="wrist_ft_sensor_frame"/>
  <joint name="wrist_ft_sensor_frame_joint" type="fixed">
    <parent link="wrist_roll_link"/>
    <child link="wrist_ft_sensor_frame"/>
    <origin xyz="0 0 0.0735" rpy="3.141592653589793 0 0"/>
  </joint>

  <!-- palm surface at z = 0; +z (away from the wrist) is the approach axis -->
  <link name="hand_palm_link">
    <visual name="hand">
      <origin xyz="0 0 -0.042" rpy="0 0 0"/>
      <geometry><box size="0.06 0.13 0.08"/></geometry>
      <material name="hsr_white"/>
    </visual>
    <visual name="palm_pad">
      <origin xyz="0 0 -0.006" rpy="0 0 0"/>
      <geometry><box size="0.062 0.06 0.008"/></geometry>
      <material name="hsr_dark"/>
    </visual>
    <collision name="hand">
      <origin xyz="0 0 -0.042" rpy="0 0 0"/>
      <geometry><box size="0.06 0.13 0.08"/></geometry>
    </collision>
  </link>
  <joint name="hand_palm_joint" type="fixed">
    <parent link="wrist_roll_link"/>
    <child link="hand_palm_link"/>
    <origin xyz="0.012 0 0.1405" rpy="0 0 3.141592653589793"/>
  </joint>
</robot>
