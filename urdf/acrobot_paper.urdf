<?xml version="1.0"?>
<!-- hybridsmm: acrobot, q = [q1, q2] (q2 relative), q = 0 hangs down (links along -z).
     Both hinge axes +y. Closed form: M11 = 2.663 + 2 cos q2, M12 = 1.33 + cos q2,
     M22 = 1.33, V = -14.715 cos q1 - 9.81 cos(q1 + q2).
     Variant 'paper': frictionless joints (no <dynamics>), as in the SMM paper.
     Gravity is -z, 9.81 m/s^2 (simulator default). Parameters follow
     docs/protocol.rst (the systems). -->
<robot name="acrobot">

  <!-- fixed root, massless -->
  <link name="world"/>

  <!-- unactuated -->
  <joint name="shoulder" type="continuous">
    <parent link="world"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <!-- link 1: 1 kg, COM 0.5 m, I_yy(COM) = 0.083, length 1 m -->
  <link name="link1">
    <inertial>
      <origin xyz="0 0 -0.5" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.083" ixy="0" ixz="0" iyy="0.083" iyz="0" izz="0.001"/>
    </inertial>
  </link>

  <!-- actuated: elbow torque, at the tip of link 1 -->
  <joint name="elbow" type="continuous">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 -1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="200" velocity="1000"/>
  </joint>

  <!-- link 2: 1 kg, COM 1.0 m from the elbow, I_yy(COM) = 0.33 -->
  <link name="link2">
    <inertial>
      <origin xyz="0 0 -1.0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.33" ixy="0" ixz="0" iyy="0.33" iyz="0" izz="0.001"/>
    </inertial>
  </link>

  <transmission name="elbow_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="elbow">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="elbow_motor">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
</robot>
