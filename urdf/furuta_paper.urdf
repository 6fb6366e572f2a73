<?xml version="1.0"?>
<!-- hybridsmm: Furuta pendulum, q = [theta, alpha]: theta arm angle about world +z,
     alpha pendulum angle about the arm axis (+y of the arm frame); alpha = 0 hangs down.
     With these axis signs M12 = +cos(alpha). Closed form:
     M11 = 1.334 + 1.3681 sin^2 a + 0.0013 cos^2 a, M12 = cos a, M22 = 1.3681,
     V = -9.81 cos a.
     Variant 'paper': frictionless joints (no <dynamics>), as in the SMM paper.
     Gravity is -z, 9.81 m/s^2 (simulator default). Parameters follow
     docs/protocol.rst (the systems). -->
<robot name="furuta">

  <!-- fixed root, massless -->
  <link name="world"/>

  <!-- actuated: shoulder torque about the vertical axis -->
  <joint name="arm_hinge" type="continuous">
    <parent link="world"/>
    <child link="arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="200" velocity="1000"/>
  </joint>

  <!-- arm 1 kg along +y, length 1 m, COM 0.5 m, I(COM) = diag(0.084, 0.0013, 0.084) -->
  <link name="arm">
    <inertial>
      <origin xyz="0 0.5 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.084" ixy="0" ixz="0" iyy="0.0013" iyz="0" izz="0.084"/>
    </inertial>
  </link>

  <!-- unactuated: at the arm tip, axis along the arm -->
  <joint name="pendulum_hinge" type="continuous">
    <parent link="arm"/>
    <child link="pendulum"/>
    <origin xyz="0 1 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <!-- pendulum 1 kg, COM 1.0 m below the elbow, I(COM) = diag(0.3681, 0.3681, 0.0013) -->
  <link name="pendulum">
    <inertial>
      <origin xyz="0 0 -1.0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.3681" ixy="0" ixz="0" iyy="0.3681" iyz="0" izz="0.0013"/>
    </inertial>
  </link>

  <transmission name="arm_hinge_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="arm_hinge">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="arm_motor">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
</robot>
