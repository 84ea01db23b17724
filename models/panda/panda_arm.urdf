<?xml version="1.0"?>
<!-- Franka Emika Panda arm, written from Franka's modified-DH table (a, d, alpha) and the
     identified inertial parameters of Gaz et al., "Dynamic Identification of the Franka Emika
     Panda Robot With Retrieval of Feasible Parameters", RA-L 2019. Link frames are the DH frames:
     joint i turns about z of panda_link<i>. Geometry is simple (capsules), visual only. -->
<robot name="panda">
  <material name="panda_white"><color rgba="0.92 0.92 0.92 1"/></material>
  <material name="panda_grey"><color rgba="0.35 0.35 0.38 1"/></material>
  <link name="panda_link0">
    <inertial><origin xyz="-0.041 0 0.05"/><mass value="0.63"/><inertia ixx="0.0032" ixy="0" ixz="0" iyy="0.0046" iyz="0" izz="0.0050"/></inertial>
    <visual><origin xyz="-0.03 0 0.07"/><geometry><box size="0.22 0.17 0.14"/></geometry><material name="panda_white"/></visual>
    <visual><origin xyz="0 0 0.1665" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.333"/></geometry><material name="panda_white"/></visual>
  </link>
  <link name="panda_link1">
    <inertial><origin xyz="0.003875 0.002081 -0.175"/><mass value="4.970684"/><inertia ixx="0.70337" ixy="-0.000139" ixz="0.006772" iyy="0.70661" iyz="0.019169" izz="0.009117"/></inertial>
    <visual><geometry><sphere radius="0.06"/></geometry><material name="panda_grey"/></visual>
  </link>
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/><child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
  </joint>
  <transmission name="panda_tran1"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint1"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_motor1"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <link name="panda_link2">
    <inertial><origin xyz="-0.003141 -0.02872 0.003495"/><mass value="0.646926"/><inertia ixx="0.007962" ixy="-0.003925" ixz="0.010254" iyy="0.02811" iyz="0.000704" izz="0.025995"/></inertial>
    <visual><geometry><sphere radius="0.06"/></geometry><material name="panda_grey"/></visual>
    <visual><origin xyz="0 -0.158 0" rpy="0 1.57079632679 -1.57079632679"/><geometry><cylinder radius="0.045" length="0.316"/></geometry><material name="panda_white"/></visual>
  </link>
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/><child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.57079632679 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" velocity="2.175" effort="87"/>
  </joint>
  <transmission name="panda_tran2"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint2"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_motor2"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <link name="panda_link3">
    <inertial><origin xyz="0.027518 0.039252 -0.066502"/><mass value="3.228604"/><inertia ixx="0.037242" ixy="-0.004761" ixz="-0.011396" iyy="0.036155" iyz="-0.012805" izz="0.01083"/></inertial>
    <visual><geometry><sphere radius="0.06"/></geometry><material name="panda_grey"/></visual>
    <visual><origin xyz="0.04125 0 0" rpy="0 1.57079632679 0"/><geometry><cylinder radius="0.045" length="0.0825"/></geometry><material name="panda_white"/></visual>
  </link>
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/><child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.57079632679 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
  </joint>
  <transmission name="panda_tran3"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint3"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_motor3"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <link name="panda_link4">
    <inertial><origin xyz="-0.05317 0.104419 0.027454"/><mass value="3.587895"/><inertia ixx="0.025853" ixy="0.007796" ixz="-0.001332" iyy="0.019552" iyz="0.008641" izz="0.028323"/></inertial>
    <visual><geometry><sphere radius="0.06"/></geometry><material name="panda_grey"/></visual>
    <visual><origin xyz="-0.04125 0.192 0" rpy="0 1.57079632679 1.78242313556"/><geometry><cylinder radius="0.045" length="0.392762332715"/></geometry><material name="panda_white"/></visual>
  </link>
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/><child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.57079632679 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" velocity="2.175" effort="87"/>
  </joint>
  <transmission name="panda_tran4"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint4"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_motor4"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <link name="panda_link5">
    <inertial><origin xyz="-0.011953 0.041065 -0.038437"/><mass value="1.225946"/><inertia ixx="0.035549" ixy="-0.002117" ixz="-0.004037" iyy="0.029474" iyz="0.000229" izz="0.008627"/></inertial>
    <visual><geometry><sphere radius="0.06"/></geometry><material name="panda_grey"/></visual>
  </link>
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/><child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.57079632679 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
  </joint>
  <transmission name="panda_tran5"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint5"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_motor5"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <link name="panda_link6">
    <inertial><origin xyz="0.060149 -0.014117 -0.010517"/><mass value="1.666555"/><inertia ixx="0.001964" ixy="0.000109" ixz="-0.001158" iyy="0.004354" iyz="0.000341" izz="0.005433"/></inertial>
    <visual><geometry><sphere radius="0.06"/></geometry><material name="panda_grey"/></visual>
    <visual><origin xyz="0.044 0 0" rpy="0 1.57079632679 0"/><geometry><cylinder radius="0.045" length="0.088"/></geometry><material name="panda_white"/></visual>
  </link>
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/><child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.57079632679 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" velocity="2.61" effort="12"/>
  </joint>
  <transmission name="panda_tran6"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint6"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_motor6"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <link name="panda_link7">
    <inertial><origin xyz="0.010517 -0.004252 0.061597"/><mass value="0.735522"/><inertia ixx="0.012516" ixy="-0.000428" ixz="-0.001196" iyy="0.010027" iyz="-0.000741" izz="0.004815"/></inertial>
    <visual><geometry><sphere radius="0.06"/></geometry><material name="panda_grey"/></visual>
    <visual><origin xyz="0 0 0.0535" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.107"/></geometry><material name="panda_white"/></visual>
  </link>
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/><child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.57079632679 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
  </joint>
  <transmission name="panda_tran7"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint7"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_motor7"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <link name="panda_link8"/>
  <joint name="panda_joint8" type="fixed">
    <parent link="panda_link7"/><child link="panda_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>
</robot>
