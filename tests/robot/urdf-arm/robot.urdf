<?xml version="1.0"?>
<!--
  urdf-arm: a robot made up for the tests, described as URDF the way a ROS package would be.

  A 4-DOF floating vehicle (prismatic x, y, z and a continuous yaw from `world`, through small
  dummy links: the navigation pose is the joints' values) with a box hull 1.2 x 0.7 x 0.35 m,
  and under its front a 3-joint arm: `turret` (about the vehicle's z), `shoulder` and `elbow`
  (about y, positive pitches the link down), then a fixed wrist and a two-finger jaw hinged like
  the ARM 5E's (fingers along the wrist's x, closing across its z; `jaw_follower` mirrors `jaw`).
  With shoulder + elbow = pi/2 the forearm and the jaw point straight down.

  Frames the console reads, each a link on a fixed joint (MuJoCo sites once compiled):
  `camera_optical` (OpenCV optical frame, looking down: x = vehicle +x, y = vehicle -y),
  `laser` on the forearm's underside (x = the light plane's normal, in the arm's plane and
  pitched 0.9 rad up from the forearm's axis; z = the beam centre, away from the forearm; the fan
  spreads along y, across the arm's plane; its origin lies outside the forearm's geometry, as the
  sim's laser rays skip only the laser's own link), `hand` (H: z = approach,
  along the fingers; y = the closing direction; x = y cross z), `thrusters` (where thrust acts).
  Lengths in m, angles in rad, masses in kg.
-->
<robot name="urdf_arm">
  <link name="world"/>

  <!-- Vehicle DOF: dummy links carry the x, y, z slides; the yaw turns the hull. -->
  <link name="vehicle_x_link">
    <inertial><mass value="0.01"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="vehicle_y_link">
    <inertial><mass value="0.01"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="vehicle_z_link">
    <inertial><mass value="0.01"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="vehicle_x" type="prismatic">
    <parent link="world"/><child link="vehicle_x_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-100" upper="100" effort="1000" velocity="1"/>
  </joint>
  <joint name="vehicle_y" type="prismatic">
    <parent link="vehicle_x_link"/><child link="vehicle_y_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-100" upper="100" effort="1000" velocity="1"/>
  </joint>
  <joint name="vehicle_z" type="prismatic">
    <parent link="vehicle_y_link"/><child link="vehicle_z_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-100" upper="100" effort="1000" velocity="1"/>
  </joint>
  <joint name="vehicle_yaw" type="continuous">
    <parent link="vehicle_z_link"/><child link="base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>

  <!-- The hull: a 60 kg box (inertia of a solid box of that size). -->
  <link name="base_link">
    <inertial>
      <mass value="60"/>
      <inertia ixx="3.06" iyy="7.81" izz="9.65" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="1.2 0.7 0.35"/></geometry>
    </collision>
  </link>

  <link name="thrusters"/>
  <joint name="thrusters_joint" type="fixed">
    <parent link="base_link"/><child link="thrusters"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <!-- Downward camera 1.5 cm under the hull, 0.15 m behind the arm base. -->
  <link name="camera_optical"/>
  <joint name="camera_joint" type="fixed">
    <parent link="base_link"/><child link="camera_optical"/>
    <origin xyz="0.5 0.1 -0.19" rpy="3.141592653589793 0 0"/>
  </joint>

  <!-- The DVL under the hull, its z down along the beams' axis. -->
  <link name="dvl"/>
  <joint name="dvl_joint" type="fixed">
    <parent link="base_link"/><child link="dvl"/>
    <origin xyz="0.3 0 -0.19" rpy="3.141592653589793 0 0"/>
  </joint>

  <!-- The arm. -->
  <link name="turret_link">
    <inertial>
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.003" iyy="0.003" izz="0.002" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.06"/></geometry>
    </collision>
  </link>
  <joint name="turret" type="revolute">
    <parent link="base_link"/><child link="turret_link"/>
    <origin xyz="0.65 0 -0.2" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.2" upper="1.2" effort="50" velocity="0.5"/>
  </joint>

  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.002" iyy="0.026" izz="0.026" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision>
      <origin xyz="0.175 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.035" length="0.35"/></geometry>
    </collision>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="turret_link"/><child link="upper_arm_link"/>
    <origin xyz="0 0 -0.08" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.3" upper="1.6" effort="100" velocity="0.5"/>
  </joint>

  <link name="forearm_link">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.001" iyy="0.015" izz="0.015" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision>
      <origin xyz="0.15 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.3"/></geometry>
    </collision>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm_link"/><child link="forearm_link"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="2.4" effort="70" velocity="0.5"/>
  </joint>

  <!-- Laser stripe emitter under the forearm, turned 0.9 rad about its fan direction from the
       plane normal to the forearm: the light plane is upright when shoulder + elbow = 0.9, and
       the stripe on the floor runs along the vehicle's y. -->
  <link name="laser">
    <inertial><mass value="0.1"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision>
      <origin xyz="0 0 -0.012" rpy="0 0 0"/>
      <geometry><box size="0.04 0.03 0.02"/></geometry>
    </collision>
  </link>
  <joint name="laser_joint" type="fixed">
    <parent link="forearm_link"/><child link="laser"/>
    <origin xyz="0.2 0 -0.05" rpy="3.141592653589793 -0.9 0"/>
  </joint>

  <!-- Wrist: the forearm's frame turned by pi/2 about its x (its y is the forearm's z). -->
  <link name="wrist_link">
    <inertial>
      <origin xyz="0.025 0 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.0004" iyy="0.0004" izz="0.0004" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision>
      <origin xyz="0.025 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.035" length="0.05"/></geometry>
    </collision>
  </link>
  <joint name="wrist_joint" type="fixed">
    <parent link="forearm_link"/><child link="wrist_link"/>
    <origin xyz="0.3 0 0" rpy="1.5707963267948966 0 0"/>
  </joint>

  <!-- Two 0.09 m fingers hinged 0.03 m either side of the wrist axis; jaw 0 = parallel,
       inner faces 0.064 m apart; positive opens. -->
  <link name="finger1_link">
    <inertial>
      <origin xyz="0.045 0 0.008" rpy="0 0 0"/>
      <mass value="0.12"/>
      <inertia ixx="1e-5" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision>
      <origin xyz="0.045 0 0.008" rpy="0 0 0"/>
      <geometry><box size="0.09 0.03 0.012"/></geometry>
    </collision>
  </link>
  <joint name="jaw" type="revolute">
    <parent link="wrist_link"/><child link="finger1_link"/>
    <origin xyz="0.05 0 0.03" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-0.4" upper="0.8" effort="6" velocity="0.5"/>
  </joint>
  <link name="finger2_link">
    <inertial>
      <origin xyz="0.045 0 -0.008" rpy="0 0 0"/>
      <mass value="0.12"/>
      <inertia ixx="1e-5" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision>
      <origin xyz="0.045 0 -0.008" rpy="0 0 0"/>
      <geometry><box size="0.09 0.03 0.012"/></geometry>
    </collision>
  </link>
  <joint name="jaw_follower" type="revolute">
    <parent link="wrist_link"/><child link="finger2_link"/>
    <origin xyz="0.05 0 -0.03" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.4" upper="0.8" effort="6" velocity="0.5"/>
    <mimic joint="jaw" multiplier="1" offset="0"/>
  </joint>

  <!-- H, 0.04 m short of the fingertips: z along the fingers (the wrist's x), y across them
       (the closing direction, the wrist's z), x = y cross z (the wrist's y). It is 0.1 m past the
       wrist, given from the forearm (the wrist's pose composed with that) rather than from the
       wrist link: pinocchio 4.1 reads an MJCF site on a jointless body under another jointless
       body at the wrong place (stack-of-tasks/pinocchio#2934), and the console loads the MJCF
       compiled from this file with pinocchio. -->
  <link name="hand"/>
  <joint name="hand_joint" type="fixed">
    <parent link="forearm_link"/><child link="hand"/>
    <origin xyz="0.4 0 0" rpy="0 -1.5707963267948966 3.141592653589793"/>
  </joint>
</robot>
