<?xml version="1.0"?>
<!--
  The paper's two-link arm with the parameters of PLANT.md's "Arm" table, in a
  horizontal plane: both joints about z, the links along x, q1 from +x, q2
  relative to link 1. Written for mbfc (MIT OR Apache-2.0, as the project).

  link 1: 1.0 kg uniform, lc1 = 0.175 m, I1 = 0.010208 kg m² about its centre,
          and the elbow actuator, a 0.7 kg point mass at the elbow (x = 0.35),
          merged into one inertial here (a point mass alone has no positive
          definite inertia tensor, which the loader requires of an inertial):
          m = 1.7 kg, com x = (1.0·0.175 + 0.7·0.35) / 1.7 = 0.24705882352941178,
          Izz about that com = 0.010208 + 1.0·(0.175 − x)² + 0.7·(0.35 − x)²
                             = 0.022818294117647058,
          so about the shoulder Izz + m x² = 0.126583 = I1 + m1 lc1² + m_e l1².
  link 2: m2 = 0.85 kg (sensor and tip included), lc2 = 0.2265 m, I2 = 0.01153.
  tool:   the tip, 0.35 m along link 2.

  Only Izz acts in the plane. Ixx (about the link's own axis) is a thin
  link's 1e-4 and Iyy = Izz, which satisfies the triangle inequality.
  The joints are continuous: the closed form has no position limits. The
  drive side (gear ratio 113, rotor inertia 1e-5 → Jr = 0.12769 per joint)
  is not in a URDF: it is the configuration's.
-->
<robot name="planar2">
  <link name="base">
    <visual>
      <geometry>
        <cylinder radius="0.04" length="0.05"/>
      </geometry>
    </visual>
  </link>

  <joint name="shoulder" type="continuous">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="30" velocity="10"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0.24705882352941178 0 0" rpy="0 0 0"/>
      <mass value="1.7"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="0.022818294117647058" iyz="0" izz="0.022818294117647058"/>
    </inertial>
    <visual>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.35 0.03 0.03"/>
      </geometry>
    </visual>
    <visual>
      <origin xyz="0.35 0 0" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.035" length="0.06"/>
      </geometry>
    </visual>
  </link>

  <joint name="elbow" type="continuous">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="30" velocity="10"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.2265 0 0" rpy="0 0 0"/>
      <mass value="0.85"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="0.01153" iyz="0" izz="0.01153"/>
    </inertial>
    <visual>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.35 0.025 0.025"/>
      </geometry>
    </visual>
  </link>

  <joint name="tip" type="fixed">
    <parent link="link2"/>
    <child link="tool"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
  </joint>

  <!-- The force sensor's point: where Fd is applied and Fe measured. -->
  <link name="tool">
    <visual>
      <geometry>
        <sphere radius="0.015"/>
      </geometry>
    </visual>
  </link>
</robot>
