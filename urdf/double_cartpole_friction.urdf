<?xml version="1.0"?>
<!-- hybridsmm: double cartpole, q = [x, theta1, theta2] (theta2 relative), theta = 0 upright.
     Hinge axes +y. Closed form: M = [[21, 15c1 + 5c12, 5c12],
     [., 17 + 10c2, 3.5 + 5c2], [., ., 3.5]], V = 9.81 (15 c1 + 5 c12).
     Variant 'friction' (hybridsmm addition): viscous damping b and Coulomb friction c on
     every joint: revolute b=0.1 N m s/rad, c=0.05 N m; prismatic b=0.5 N s/m, c=0.2 N.
     Pinocchio's aba/rnea ignore these; hybridsmm applies them as b*qd + c*tanh(qd/0.01).
     Gravity is -z, 9.81 m/s^2 (simulator default). Parameters follow
     docs/protocol.rst (the systems). -->
<robot name="double_cartpole">

  <!-- fixed root, massless -->
  <link name="world"/>

  <!-- actuated: horizontal force on the cart -->
  <joint name="cart_slider" type="prismatic">
    <parent link="world"/>
    <child link="cart"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1000" upper="1000" effort="200" velocity="1000"/>
    <dynamics damping="0.5" friction="0.2"/>
  </joint>

  <!-- cart 1 kg (its rotational inertia does not enter M: prismatic joint) -->
  <link name="cart">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>

  <!-- unactuated -->
  <joint name="pole1_hinge" type="continuous">
    <parent link="cart"/>
    <child link="pole1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>

  <!-- pole 1: 10 kg, COM 0.5 m, I_yy(COM) = 1.0, length 1 m -->
  <link name="pole1">
    <inertial>
      <origin xyz="0 0 0.5" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="1.0" ixy="0" ixz="0" iyy="1.0" iyz="0" izz="0.01"/>
    </inertial>
  </link>

  <!-- unactuated, at the tip of pole 1, angle relative to pole 1 -->
  <joint name="pole2_hinge" type="continuous">
    <parent link="pole1"/>
    <child link="pole2"/>
    <origin xyz="0 0 1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>

  <!-- pole 2: 10 kg, COM 0.5 m from its pivot, I_yy(COM) = 1.0 -->
  <link name="pole2">
    <inertial>
      <origin xyz="0 0 0.5" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="1.0" ixy="0" ixz="0" iyy="1.0" iyz="0" izz="0.01"/>
    </inertial>
  </link>

  <transmission name="cart_slider_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="cart_slider">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="cart_motor">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
      <mechanicalReduction>1</mechanicalReduction>
    </actuator>
  </transmission>
</robot>
