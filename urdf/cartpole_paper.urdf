<?xml version="1.0"?>
<!-- hybridsmm: cartpole, q = [x, theta], theta = 0 upright (pole COM above the pivot).
     Pole hinge axis +y, so x_com = x + 0.5 sin(theta), z_com = 0.5 cos(theta).
     Closed form: M = [[11, 5 cos th], [5 cos th, 3.5]], V = 49.05 cos th.
     Variant 'paper': frictionless joints (no <dynamics>), as in the SMM paper.
     Gravity is -z, 9.81 m/s^2 (simulator default). Parameters follow
     docs/protocol.rst (the systems). -->
<robot name="cartpole">

  <!-- fixed root, massless -->
  <link name="world"/>

  <!-- actuated: horizontal force on the cart -->
  <joint name="cart_slider" type="prismatic">
    <parent link="world"/>
    <child link="cart"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1000" upper="1000" effort="200" velocity="1000"/>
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
  <joint name="pole_hinge" type="continuous">
    <parent link="cart"/>
    <child link="pole"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <!-- pole 10 kg, COM 0.5 m from the pivot, I_yy(COM) = 1.0 -->
  <link name="pole">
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
