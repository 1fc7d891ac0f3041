<?xml version="1.0"?>
<!--
  pneumatic_3r: the Bobrow & McDonell (1998) pneumatic 3R arm.
  Every number that matters for the model is in /work/shared/ROBOT_SPEC.md; tests/test_arm.py
  checks that this file carries exactly those numbers.

  Frames and conventions (ROBOT_SPEC "Frames and joint conventions", MODEL.md 1.1):
    base   : origin on the table plane under joint 1, z up.
    joint1 : axis +z through the origin; q1 = 0 points the arm along +x.
    joint2 : horizontal axis at height d1 = 0.30 m; axis (0,-1,0) in link1, link 2 along its
             local +x, so q2 = elevation above the horizontal (positive raises the tip).
    joint3 : parallel to joint 2 at x = a2 = 0.4572 m along link 2; q3 = 0 outstretched.
    tip    : massless frame at x = a3 = 0.4572 m along link 3.
    tool   : 0.5 kg point mass (F/T sensor and Teflon rod) at the tip.
  Effort = torque capacity r A (p_s0 - p_atm) with A = pi 0.0762^2 / 4, p_s0 = 790825 Pa,
  p_atm = 101325 Pa and r = 0.0322, 0.0322, 0.0142 m (101.25, 101.25, 44.65 N m).
  Limits = ROBOT_SPEC "joint limits used by controllers".
  Visual geometry only (primitives); no collision geometry.
-->
<robot name="pneumatic_3r">

  <material name="aluminium">
    <color rgba="0.78 0.80 0.82 1.0"/>
  </material>
  <material name="steel">
    <color rgba="0.45 0.47 0.50 1.0"/>
  </material>
  <material name="air_cylinder_blue">
    <color rgba="0.08 0.16 0.45 1.0"/>
  </material>
  <material name="brass">
    <color rgba="0.85 0.60 0.20 1.0"/>
  </material>
  <material name="valve_black">
    <color rgba="0.12 0.12 0.13 1.0"/>
  </material>
  <material name="tool_dark">
    <color rgba="0.18 0.18 0.20 1.0"/>
  </material>
  <material name="sensor_silver">
    <color rgba="0.65 0.66 0.70 1.0"/>
  </material>

  <!-- ============================ fixed base ============================ -->
  <link name="base">
    <inertial>
      <!-- 12.1 kg: joint-1 cylinder, valve 1, plate, manifold. Never moves. -->
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <mass value="12.1"/>
      <inertia ixx="0.20" ixy="0" ixz="0" iyy="0.20" iyz="0" izz="0.25"/>
    </inertial>
    <!-- base plate -->
    <visual>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry>
        <box size="0.40 0.40 0.03"/>
      </geometry>
      <material name="steel"/>
    </visual>
    <!-- joint-1 air cylinder (vertical) -->
    <visual>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.05" length="0.16"/>
      </geometry>
      <material name="air_cylinder_blue"/>
    </visual>
    <!-- end caps of the joint-1 cylinder -->
    <visual>
      <origin xyz="0 0 0.0375" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.056" length="0.015"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.1825" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.056" length="0.015"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
    <!-- valve 1 -->
    <visual>
      <origin xyz="0.12 0.11 0.065" rpy="0 0 0"/>
      <geometry>
        <box size="0.07 0.05 0.07"/>
      </geometry>
      <material name="valve_black"/>
    </visual>
  </link>

  <!-- ============================ link 1: turret ============================ -->
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.28" upper="2.28" effort="101.2" velocity="6.0"/>
  </joint>

  <link name="link1">
    <inertial>
      <!-- 4.5 kg on the joint-1 axis: joint-2 cylinder, valve 2 -->
      <origin xyz="0 0 0.24" rpy="0 0 0"/>
      <mass value="4.5"/>
      <inertia ixx="0.030" ixy="0" ixz="0" iyy="0.030" iyz="0" izz="0.030"/>
    </inertial>
    <!-- joint-1 pulley / turntable on top of the base cylinder -->
    <visual>
      <origin xyz="0 0 0.2" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.0322" length="0.02"/>
      </geometry>
      <material name="brass"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.2175" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.085" length="0.015"/>
      </geometry>
      <material name="steel"/>
    </visual>
    <!-- joint-2 air cylinder: horizontal body carried by the turret -->
    <visual>
      <origin xyz="-0.04 0 0.255" rpy="0 1.5708 0"/>
      <geometry>
        <cylinder radius="0.038" length="0.26"/>
      </geometry>
      <material name="air_cylinder_blue"/>
    </visual>
    <visual>
      <origin xyz="-0.1775 0 0.255" rpy="0 1.5708 0"/>
      <geometry>
        <cylinder radius="0.044" length="0.015"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
    <visual>
      <origin xyz="0.0975 0 0.255" rpy="0 1.5708 0"/>
      <geometry>
        <cylinder radius="0.044" length="0.015"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
    <!-- clevis plates holding the joint-2 axle -->
    <visual>
      <origin xyz="0 0.058 0.275" rpy="0 0 0"/>
      <geometry>
        <box size="0.08 0.012 0.11"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
    <visual>
      <origin xyz="0 -0.058 0.275" rpy="0 0 0"/>
      <geometry>
        <box size="0.08 0.012 0.11"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
    <!-- valve 2 -->
    <visual>
      <origin xyz="-0.12 0 0.315" rpy="0 0 0"/>
      <geometry>
        <box size="0.07 0.05 0.05"/>
      </geometry>
      <material name="valve_black"/>
    </visual>
  </link>

  <!-- ============================ link 2 ============================ -->
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.30" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.70" upper="2.27" effort="101.2" velocity="6.0"/>
  </joint>

  <link name="link2">
    <inertial>
      <!-- 4.0 kg, COM 0.20 m along the link; 0.007 axial (x), 0.080 transverse -->
      <origin xyz="0.20 0 0" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.007" ixy="0" ixz="0" iyy="0.080" iyz="0" izz="0.080"/>
    </inertial>
    <!-- joint-2 pulley (fixed to link 2), along the joint axis -->
    <visual>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry>
        <cylinder radius="0.045" length="0.09"/>
      </geometry>
      <material name="brass"/>
    </visual>
    <!-- structural tube -->
    <visual>
      <origin xyz="0.2286 0 0" rpy="0 1.5708 0"/>
      <geometry>
        <cylinder radius="0.02" length="0.4572"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
    <!-- joint-3 air cylinder: the body of link 2 -->
    <visual>
      <origin xyz="0.20 0 0" rpy="0 1.5708 0"/>
      <geometry>
        <cylinder radius="0.036" length="0.22"/>
      </geometry>
      <material name="air_cylinder_blue"/>
    </visual>
    <visual>
      <origin xyz="0.0825 0 0" rpy="0 1.5708 0"/>
      <geometry>
        <cylinder radius="0.042" length="0.015"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
    <visual>
      <origin xyz="0.3175 0 0" rpy="0 1.5708 0"/>
      <geometry>
        <cylinder radius="0.042" length="0.015"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
    <!-- valve 3 -->
    <visual>
      <origin xyz="0.20 0 0.055" rpy="0 0 0"/>
      <geometry>
        <box size="0.07 0.045 0.04"/>
      </geometry>
      <material name="valve_black"/>
    </visual>
    <!-- elbow clevis plates -->
    <visual>
      <origin xyz="0.435 0.032 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.07 0.01 0.05"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
    <visual>
      <origin xyz="0.435 -0.032 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.07 0.01 0.05"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
  </link>

  <!-- ============================ link 3 ============================ -->
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.4572 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.59" upper="2.59" effort="44.7" velocity="6.0"/>
  </joint>

  <link name="link3">
    <inertial>
      <!-- 1.8 kg, COM 0.22 m along the link; 0.002 axial (x), 0.032 transverse -->
      <origin xyz="0.22 0 0" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.032" iyz="0" izz="0.032"/>
    </inertial>
    <!-- joint-3 pulley (fixed to link 3), along the joint axis -->
    <visual>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry>
        <cylinder radius="0.03" length="0.054"/>
      </geometry>
      <material name="brass"/>
    </visual>
    <!-- tube -->
    <visual>
      <origin xyz="0.19 0 0" rpy="0 1.5708 0"/>
      <geometry>
        <cylinder radius="0.016" length="0.38"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
  </link>

  <!-- ============================ tip frame and tool ============================ -->
  <joint name="tip_joint" type="fixed">
    <parent link="link3"/>
    <child link="tip"/>
    <origin xyz="0.4572 0 0" rpy="0 0 0"/>
  </joint>

  <!-- massless frame at the end of link 3 -->
  <link name="tip"/>

  <joint name="tool_joint" type="fixed">
    <parent link="tip"/>
    <child link="tool"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <link name="tool">
    <inertial>
      <!-- F/T sensor and Teflon rod: 0.5 kg point mass at the tip -->
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <!-- force/torque sensor disk -->
    <visual>
      <origin xyz="-0.0695 0 0" rpy="0 1.5708 0"/>
      <geometry>
        <cylinder radius="0.03" length="0.015"/>
      </geometry>
      <material name="sensor_silver"/>
    </visual>
    <!-- tool rod, ending at the tip -->
    <visual>
      <origin xyz="-0.031 0 0" rpy="0 1.5708 0"/>
      <geometry>
        <cylinder radius="0.009" length="0.062"/>
      </geometry>
      <material name="tool_dark"/>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.0095"/>
      </geometry>
      <material name="tool_dark"/>
    </visual>
  </link>
</robot>
