<?xml version="1.0"?>
<!-- tvude default arm: a 6-DOF anthropomorphic arm of about 4 kg, 0.6 m reach from the
     shoulder, 1 kg payload; harmonic drives of ratio 50 (drive data in default_arm.toml).
     At q = 0 the arm points straight up (+z). Numbers: docs/default-arm.md. -->
<robot name="tvude_default_arm">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.0012" ixy="0" ixz="0" iyy="0.0012" iyz="0" izz="0.0015"/>
    </inertial>
  </link>
  <joint name="base_yaw" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" velocity="3.0" effort="20"/>
    <dynamics damping="0.3" friction="1.0"/>
  </joint>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <mass value="0.9"/>
      <inertia ixx="0.000643125" ixy="0" ixz="0" iyy="0.000643125" iyz="0" izz="0.00091125"/>
    </inertial>
  </link>
  <joint name="shoulder_pitch" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094" upper="2.094" velocity="3.0" effort="30"/>
    <dynamics damping="0.3" friction="1.3"/>
  </joint>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0 0.008 0.1" rpy="0 0 0"/>
      <mass value="1.1"/>
      <inertia ixx="0.00653354" ixy="0" ixz="0" iyy="0.00653354" iyz="0" izz="0.00067375"/>
    </inertial>
  </link>
  <joint name="elbow_pitch" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0 0 0.26" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.618" upper="2.618" velocity="3.0" effort="15"/>
    <dynamics damping="0.2" friction="0.9"/>
  </joint>
  <link name="forearm_link">
    <inertial>
      <origin xyz="0 -0.005 0.07" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.00114" ixy="0" ixz="0" iyy="0.00114" iyz="0" izz="0.00036"/>
    </inertial>
  </link>
  <joint name="forearm_roll" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_link"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" velocity="4.0" effort="8"/>
    <dynamics damping="0.1" friction="0.6"/>
  </joint>
  <link name="wrist_link">
    <inertial>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0007125" ixy="0" ixz="0" iyy="0.0007125" iyz="0" izz="0.000225"/>
    </inertial>
  </link>
  <joint name="wrist_pitch" type="revolute">
    <parent link="wrist_link"/>
    <child link="wrist_pitch_link"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094" upper="2.094" velocity="4.0" effort="5"/>
    <dynamics damping="0.1" friction="0.9"/>
  </joint>
  <link name="wrist_pitch_link">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.000173333" ixy="0" ixz="0" iyy="0.000173333" iyz="0" izz="0.00018"/>
    </inertial>
  </link>
  <joint name="wrist_roll" type="continuous">
    <parent link="wrist_pitch_link"/>
    <child link="flange_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit velocity="5.0" effort="5"/>
    <dynamics damping="0.05" friction="0.4"/>
  </joint>
  <link name="flange_link">
    <inertial>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.00013" ixy="0" ixz="0" iyy="0.00013" iyz="0" izz="0.000135"/>
    </inertial>
  </link>
  <joint name="flange_fixed" type="fixed">
    <parent link="flange_link"/>
    <child link="flange"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
  </joint>
  <!-- the tool flange: a frame without inertia -->
  <link name="flange"/>
</robot>
