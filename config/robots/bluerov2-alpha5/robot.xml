<!--
  seagrasp robot "bluerov2-alpha5": a BlueROV2 Heavy class vehicle (4-DOF here: x, y, z, yaw) carrying
  a Reach Alpha 5 class arm (axis_e base rotate, axis_d shoulder, axis_c elbow, axis_b wrist rotate,
  axis_a jaw), a downward camera under the middle of the frame and a laser stripe emitter on the
  forearm. Numbers and their sources: NOTES.md next to this file.

  World frame z up (MuJoCo's); vehicle frame x forward, y to port, z up, origin at the centre of
  the frame (0.457 x 0.575 x 0.254 m). The arm's joint offsets, axes, ranges and link masses follow
  the public Alpha 5 description (reach_description); its base is mounted upside down under the
  vehicle (base z axis pointing down, base x forward), so axis_e is a vertical slew like the ARM 5E's
  and the arm works forward and down at axis_e = pi, the middle of its range. Joint zeros are the
  description's, so joint values are the real arm's readings (axis_a excepted: see the jaw).

  Body frames differ from the description's where the console's code needs its conventions: the
  forearm body (alpha_m2_1_3) and the wrist body (alpha_m1) have x along the forearm, the wrist's
  z is the fingers' closing direction, each finger body's x runs along the finger.

  This one file is loaded by MuJoCo (the scene adds floor, lights and objects) and by pinocchio
  (buildModelFromMJCF), so both see the same chain.
-->
<mujoco model="bluerov2_heavy_alpha5">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" density="1000" viscosity="0.0011" integrator="implicitfast" noslip_iterations="4"/>

  <default>
    <default class="link">
      <geom type="capsule" rgba="0.22 0.22 0.24 1" contype="1" conaffinity="1" friction="1 0.01 0.001"/>
    </default>
    <default class="finger">
      <geom type="box" rgba="0.12 0.12 0.14 1" friction="1.6 0.02 0.002" condim="4"
            solref="0.004 1" solimp="0.95 0.99 0.001"/>
    </default>
    <default class="hull">
      <geom contype="0" conaffinity="0" rgba="0.1 0.35 0.8 1"/>
    </default>
  </default>

  <worldbody>
    <!-- Vehicle joints hold the absolute world pose: qpos (x, y, z, yaw) = navigation pose. -->
    <body name="vehicle" pos="0 0 0">
      <!-- Added mass (surge 6.36, sway 7.12, heave 18.68 kg, yaw 0.222 kg m^2) as armature; linear
           damping scaled from robot.xml's by the effective mass (MuJoCo's fluid model adds the
           quadratic drag of the bodies' equivalent boxes). -->
      <joint name="vehicle_x" type="slide" axis="1 0 0" armature="6.36" damping="0.65"/>
      <joint name="vehicle_y" type="slide" axis="0 1 0" armature="7.12" damping="0.7"/>
      <joint name="vehicle_z" type="slide" axis="0 0 1" armature="18.68" damping="1.1"/>
      <joint name="vehicle_yaw" type="hinge" axis="0 0 1" armature="0.222" damping="0.15"/>
      <!-- 11.5 kg dry; the identified inertia (0.26 0.23 0.37 at 13.5 kg) scaled to this mass. -->
      <inertial pos="0 0 0" mass="11.5" diaginertia="0.22 0.20 0.32"/>
      <!-- BlueROV2 Heavy-like frame: 4" electronics tube, 3" battery tube, top foam, side panels,
           four vectored horizontal T200s at 45 deg and four vertical ones. Visual only. -->
      <geom name="hull_tube" class="hull" type="capsule" fromto="-0.12 0 0.03 0.17 0 0.03" size="0.057" rgba="0.8 0.8 0.85 0.6"/>
      <geom name="hull_battery" class="hull" type="capsule" fromto="-0.16 0 -0.075 0.08 0 -0.075" size="0.045" rgba="0.3 0.3 0.32 1"/>
      <geom name="hull_foam" class="hull" type="box" pos="0 0 0.097" size="0.2285 0.17 0.03"/>
      <geom name="hull_side_port" class="hull" type="box" pos="0 0.17 -0.015" size="0.2285 0.006 0.112" rgba="0.1 0.1 0.12 1"/>
      <geom name="hull_side_stbd" class="hull" type="box" pos="0 -0.17 -0.015" size="0.2285 0.006 0.112" rgba="0.1 0.1 0.12 1"/>
      <geom name="thruster_1" class="hull" type="cylinder" fromto="0.121 0.146 0 0.191 0.076 0" size="0.045" rgba="0.2 0.2 0.22 1"/>
      <geom name="thruster_2" class="hull" type="cylinder" fromto="0.121 -0.146 0 0.191 -0.076 0" size="0.045" rgba="0.2 0.2 0.22 1"/>
      <geom name="thruster_3" class="hull" type="cylinder" fromto="-0.121 0.146 0 -0.191 0.076 0" size="0.045" rgba="0.2 0.2 0.22 1"/>
      <geom name="thruster_4" class="hull" type="cylinder" fromto="-0.121 -0.146 0 -0.191 -0.076 0" size="0.045" rgba="0.2 0.2 0.22 1"/>
      <geom name="thruster_5" class="hull" type="cylinder" fromto="0.12 0.218 0.03 0.12 0.218 0.1" size="0.045" rgba="0.2 0.2 0.22 1"/>
      <geom name="thruster_6" class="hull" type="cylinder" fromto="0.12 -0.218 0.03 0.12 -0.218 0.1" size="0.045" rgba="0.2 0.2 0.22 1"/>
      <geom name="thruster_7" class="hull" type="cylinder" fromto="-0.12 0.218 0.03 -0.12 0.218 0.1" size="0.045" rgba="0.2 0.2 0.22 1"/>
      <geom name="thruster_8" class="hull" type="cylinder" fromto="-0.12 -0.218 0.03 -0.12 -0.218 0.1" size="0.045" rgba="0.2 0.2 0.22 1"/>
      <site name="thrusters" pos="0 0 0" size="0.01"/>
      <!-- Downward camera under the middle of the frame, on the centre line, 0.14 m to port of
           the arm: image right = vehicle +x (forward), image down = vehicle -y, so the stripe
           (along y on the floor) runs across image rows and the arm stays below the image's
           bottom edge. It sits 0.25 m aft of the elbow, which carries the laser: that distance
           is the triangulation's baseline (under the elbow, the light sheet would pass through
           the camera somewhere in the view and depth would be lost there). -->
      <camera name="down" pos="0 0 -0.135" xyaxes="1 0 0 0 1 0" fovy="46.83"/>
      <!-- The camera's OpenCV optical frame (x right, y down, z along the optical axis): the
           MuJoCo camera above rotated by pi about x. Pinocchio sees sites as frames. -->
      <site name="camera_optical" pos="0 0 -0.135" quat="0 1 0 0" size="0.01"/>
      <!-- A Water Linked DVL-A50 under the frame, behind the camera; z down along its beams. -->
      <site name="dvl" pos="-0.12 0 -0.14" quat="0 1 0 0" size="0.01"/>

      <!-- Alpha 5 base (M3 inline module) under the starboard front, upside down: its z axis
           points down, its x forward; the tube runs aft from the axis_e bearing. -->
      <body name="alpha_base" pos="0.08 -0.14 -0.15" quat="0 1 0 0">
        <inertial pos="-0.055 0 0" mass="0.341" diaginertia="0.0000682 0.000673 0.000673"/>
        <geom class="link" type="cylinder" fromto="0.02 0 0 -0.13 0 0" size="0.02"/>
        <body name="alpha_m2_1_1" pos="0 0 0.014">
          <joint name="axis_e" type="hinge" axis="0 0 1" range="0 6.10" armature="0.01" damping="0.2"/>
          <inertial pos="0 0 0.0165" mass="0.194" diaginertia="0.000037 0.000037 0.0000388"/>
          <geom class="link" type="cylinder" fromto="0 0 0 0 0 0.033" size="0.02"/>
          <!-- Upper arm (M2), 0.1453 m along and 0.04 m across between the axis_d and axis_c axes. -->
          <body name="alpha_m2" pos="-0.02 0 0.033">
            <joint name="axis_d" type="hinge" axis="0 1 0" range="-3.49 3.49" armature="0.01" damping="0.2"/>
            <inertial pos="-0.02 0 -0.0725" mass="0.429" diaginertia="0.0008907 0.0008907 0.0000858"/>
            <geom class="link" type="cylinder" fromto="-0.02 0 0 -0.02 0 -0.145" size="0.02"/>
            <!-- Forearm (M2-1-3 elbow module): the description's frame (rotated pi about z at
                 axis_c) turned -pi/2 about y so x runs along the forearm. -->
            <body name="alpha_m2_1_3" pos="-0.04 0 -0.1453" quat="0 0.7071068 0 0.7071068">
              <joint name="axis_c" type="hinge" axis="0 1 0" range="0 3.22" armature="0.01" damping="0.2"/>
              <inertial pos="0.0165 0 -0.02" mass="0.115" diaginertia="0.000023 0.0000219 0.0000219"/>
              <geom class="link" fromto="0 0 -0.02 0.033 0 -0.02" size="0.02"/>
              <!-- Laser stripe emitter on a bracket on the elbow module (it does not turn with
                   axis_b): x axis is the light plane's normal, z the beam centre, y across the fan.
                   The plane holds the elbow axis, so the stripe lies along the vehicle's y and
                   sweeping axis_c moves it along x; the beam leans 82 deg from the forearm, back
                   toward the camera, so the sheet meets the floor under the view at a slant and
                   stays 0.20-0.28 m from the camera over the sweep; the fan is turned 28 deg about
                   the normal toward the camera's side. -->
              <geom name="laser_housing" class="link" type="box" pos="0.02 0 0.015" size="0.03 0.015 0.015" rgba="0.05 0.05 0.05 1"/>
              <site name="laser" pos="0.02 0 0.03" quat="0.9676355 0.2412586 0.0718001 -0.0179018" size="0.01"/>
              <!-- Wrist (M1 with the jaw base): x along the forearm, z the fingers' closing
                   direction (the description's y), 2pi/3 about the forearm at axis_b = 0. -->
              <body name="alpha_m1" pos="0.033 0 -0.02" quat="0.9659258 0.2588190 0 0">
                <joint name="axis_b" type="hinge" axis="-1 0 0" range="0 3.22" armature="0.005" damping="0.1"/>
                <inertial pos="0.05 0 0" mass="0.2" diaginertia="0.00004 0.0001867 0.0001867"/>
                <geom class="link" type="cylinder" fromto="0 0 0 0.10665 0 0" size="0.02"/>
                <!-- Two parallel fingers 0.09 m long from the jaw base, sliding apart along z.
                     axis_a is each finger's travel: 0 = inner faces touching (closed), 0.025 =
                     0.05 m apart (open). jaw2 mirrors jaw1 through the equality below. -->
                <body name="jaw1" pos="0.10665 0 0">
                  <joint name="axis_a" type="slide" axis="0 0 1" range="0 0.025" armature="0.05" damping="2"/>
                  <inertial pos="0.045 0 0.006" mass="0.055" diaginertia="0.000004785 0.00004125 0.000037785"/>
                  <geom name="finger1" class="finger" pos="0.045 0 0.006" size="0.045 0.006 0.006"/>
                </body>
                <body name="jaw2" pos="0.10665 0 0">
                  <joint name="axis_a_mimic" type="slide" axis="0 0 -1" range="0 0.025" armature="0.05" damping="2"/>
                  <inertial pos="0.045 0 -0.006" mass="0.055" diaginertia="0.000004785 0.00004125 0.000037785"/>
                  <geom name="finger2" class="finger" pos="0.045 0 -0.006" size="0.045 0.006 0.006"/>
                </body>
                <!-- Hand frame H: Z = approach (out of the palm), Y = closing direction; 0.04 m
                     behind the fingertips, as on the ARM 5E model. -->
                <site name="hand" pos="0.15665 0 0" quat="0.5 0.5 0.5 0.5" size="0.01"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <joint name="jaw_mimic" joint1="axis_a_mimic" joint2="axis_a" polycoef="0 1 0 0 0"
           solref="0.005 1"/>
  </equality>

  <actuator>
    <!-- Thrusters: body-frame surge, sway, heave forces and a yaw torque, from eight T200s at
         16 V (5.25 kgf forward, 4.1 kgf reverse each): surge and sway 2 x 0.707 x (51.5 + 40.2) N,
         heave 2 x (51.5 + 40.2) N, yaw 0.1888 m x 2 x (51.5 + 40.2) N; 0.1 s time constant. -->
    <general name="surge" site="thrusters" gear="1 0 0 0 0 0" dyntype="filter" dynprm="0.1" ctrlrange="-130 130"/>
    <general name="sway" site="thrusters" gear="0 1 0 0 0 0" dyntype="filter" dynprm="0.1" ctrlrange="-130 130"/>
    <general name="heave" site="thrusters" gear="0 0 1 0 0 0" dyntype="filter" dynprm="0.1" ctrlrange="-180 180"/>
    <general name="yaw" site="thrusters" gear="0 0 0 0 0 1" dyntype="filter" dynprm="0.1" ctrlrange="-34 34"/>
    <!-- Position-controlled arm joints with the description's 9 N m effort limit (axis_b, the
         small wrist motor, less); the jaw's force range is the grip-force limit (two fingers
         pressing 10 N each). -->
    <position name="axis_e" joint="axis_e" kp="45" kv="3" forcerange="-9 9"/>
    <position name="axis_d" joint="axis_d" kp="45" kv="3" forcerange="-9 9"/>
    <position name="axis_c" joint="axis_c" kp="45" kv="3" forcerange="-9 9"/>
    <position name="axis_b" joint="axis_b" kp="10" kv="0.5" forcerange="-4 4"/>
    <position name="axis_a" joint="axis_a" kp="2000" kv="20" forcerange="-20 20"/>
  </actuator>
</mujoco>
