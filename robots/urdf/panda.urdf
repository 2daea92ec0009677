<?xml version="1.0"?>
<!-- Franka Emika Panda for kisgmm, written by the project from the published kinematics,
     joint limits and link masses (see ../../../shared/reference/facts.md section 5). Collision and
     visual shapes are primitives sized like the real links. Frames follow the usual panda_* names:
     panda_link8 is the flange, panda_hand is yawed -pi/4 about it, the fingers slide 0-0.04 m each,
     and the grasp point (TCP) is 0.105 m below the flange along its z axis. -->
<robot name="panda">
  <link name="panda_link0">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="2.92"/>
      <inertia ixx="0.01168" ixy="0" ixz="0" iyy="0.01168" iyz="0" izz="0.01168"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.16"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.16"/></geometry>
    </collision>
  </link>

  <link name="panda_link1">
    <inertial>
      <origin xyz="0 0 -0.07" rpy="0 0 0"/>
      <mass value="4.970684"/>
      <inertia ixx="0.0198827" ixy="0" ixz="0" iyy="0.0198827" iyz="0" izz="0.0198827"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.11" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.22"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.11" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.22"/></geometry>
    </collision>
  </link>

  <link name="panda_link2">
    <inertial>
      <origin xyz="0 -0.07 0" rpy="0 0 0"/>
      <mass value="0.646926"/>
      <inertia ixx="0.0025877" ixy="0" ixz="0" iyy="0.0025877" iyz="0" izz="0.0025877"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.1 0" rpy="1.570796327 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 -0.1 0" rpy="1.570796327 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2"/></geometry>
    </collision>
  </link>

  <link name="panda_link3">
    <inertial>
      <origin xyz="0.04 0 -0.03" rpy="0 0 0"/>
      <mass value="3.228604"/>
      <inertia ixx="0.0129144" ixy="0" ixz="0" iyy="0.0129144" iyz="0" izz="0.0129144"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.14"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.14"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.0825 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.0825 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>

  <link name="panda_link4">
    <inertial>
      <origin xyz="-0.04 0.1 0" rpy="0 0 0"/>
      <mass value="3.587895"/>
      <inertia ixx="0.0143516" ixy="0" ixz="0" iyy="0.0143516" iyz="0" izz="0.0143516"/>
    </inertial>
    <visual>
      <origin xyz="-0.05 0.19 0" rpy="1.570796327 0 0"/>
      <geometry><cylinder radius="0.055" length="0.3"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.05 0.19 0" rpy="1.570796327 0 0"/>
      <geometry><cylinder radius="0.055" length="0.3"/></geometry>
    </collision>
  </link>

  <link name="panda_link5">
    <inertial>
      <origin xyz="0 0.04 -0.1" rpy="0 0 0"/>
      <mass value="1.225946"/>
      <inertia ixx="0.00490378" ixy="0" ixz="0" iyy="0.00490378" iyz="0" izz="0.00490378"/>
    </inertial>
    <visual>
      <origin xyz="0 0.04 -0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.18"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0.04 -0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.18"/></geometry>
    </collision>
  </link>

  <link name="panda_link6">
    <inertial>
      <origin xyz="0.05 0 0" rpy="0 0 0"/>
      <mass value="1.666555"/>
      <inertia ixx="0.00666622" ixy="0" ixz="0" iyy="0.00666622" iyz="0" izz="0.00666622"/>
    </inertial>
    <visual>
      <origin xyz="0.044 0 0" rpy="0 1.570796327 0"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.044 0 0" rpy="0 1.570796327 0"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </collision>
  </link>

  <link name="panda_link7">
    <inertial>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <mass value="0.735522"/>
      <inertia ixx="0.00294209" ixy="0" ixz="0" iyy="0.00294209" iyz="0" izz="0.00294209"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.09"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.09"/></geometry>
    </collision>
  </link>

  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
  </joint>

  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.570796327 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" velocity="2.175" effort="87"/>
  </joint>

  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.570796327 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
  </joint>

  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.570796327 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" velocity="2.175" effort="87"/>
  </joint>

  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.570796327 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
  </joint>

  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.570796327 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" velocity="2.61" effort="12"/>
  </joint>

  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.570796327 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
  </joint>

  <link name="panda_link8">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="1e-05"/>
    </inertial>
  </link>

  <joint name="panda_joint8" type="fixed">
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>

  <link name="panda_hand">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="0.73"/>
      <inertia ixx="0.00292" ixy="0" ixz="0" iyy="0.00292" iyz="0" izz="0.00292"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0325" rpy="0 0 0"/>
      <geometry><box size="0.05 0.2 0.065"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.0325" rpy="0 0 0"/>
      <geometry><box size="0.05 0.2 0.065"/></geometry>
    </collision>
  </link>

  <joint name="panda_hand_joint" type="fixed">
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
    <origin xyz="0 0 0" rpy="0 0 -0.7853981634"/>
  </joint>

  <link name="panda_leftfinger">
    <inertial>
      <origin xyz="0 0.006 0.025" rpy="0 0 0"/>
      <mass value="0.015"/>
      <inertia ixx="6e-05" ixy="0" ixz="0" iyy="6e-05" iyz="0" izz="6e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0.006 0.025" rpy="0 0 0"/>
      <geometry><box size="0.02 0.012 0.05"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0.006 0.025" rpy="0 0 0"/>
      <geometry><box size="0.02 0.012 0.05"/></geometry>
    </collision>
  </link>

  <joint name="panda_finger_joint1" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_leftfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" velocity="0.2" effort="20"/>
  </joint>

  <link name="panda_rightfinger">
    <inertial>
      <origin xyz="0 -0.006 0.025" rpy="0 0 0"/>
      <mass value="0.015"/>
      <inertia ixx="6e-05" ixy="0" ixz="0" iyy="6e-05" iyz="0" izz="6e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.006 0.025" rpy="0 0 0"/>
      <geometry><box size="0.02 0.012 0.05"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 -0.006 0.025" rpy="0 0 0"/>
      <geometry><box size="0.02 0.012 0.05"/></geometry>
    </collision>
  </link>

  <joint name="panda_finger_joint2" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_rightfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" velocity="0.2" effort="20"/>
  </joint>

</robot>
