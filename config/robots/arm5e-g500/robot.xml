<!--
  seagrasp robot: a 4-DOF floating vehicle (x, y, z, yaw, like the method's tank prototype) carrying
  an ARM 5E-like arm (Slew, Shoulder, Elbow, JawRotate, two-finger jaw), a downward camera near the
  arm base and a laser stripe emitter on the forearm.

  World frame z up (MuJoCo's). Link lengths, joint offsets and limits follow the UWSim URDF of the
  ARM 5E (ROBOT.md), converted from its z-down frames: the arm base is mounted upright and the Slew
  axis is +z, so the URDF's Slew range -1.571..0.549 about -z becomes -0.549..1.571 about +z.
  Limits are the URDF's except JawRotate (the hardware controller's +/-3.14) and the jaw (our
  own two-finger design, see below).

  This one file is loaded by MuJoCo (the scene adds floor, lights and objects around it) and by
  pinocchio (buildModelFromMJCF) for kinematics, so both see the same chain.
-->
<mujoco model="seagrasp_robot">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" density="1000" viscosity="0.0011" integrator="implicitfast" noslip_iterations="4"/>

  <default>
    <default class="link">
      <geom type="capsule" rgba="0.85 0.55 0.15 1" contype="1" conaffinity="1" friction="1 0.01 0.001"/>
    </default>
    <default class="finger">
      <geom type="box" rgba="0.25 0.25 0.28 1" friction="1.6 0.02 0.002" condim="4"
            solref="0.004 1" solimp="0.95 0.99 0.001"/>
    </default>
    <default class="hull">
      <geom contype="0" conaffinity="0" rgba="0.95 0.8 0.1 1"/>
    </default>
  </default>

  <worldbody>
    <!-- Vehicle joints hold the absolute world pose: qpos (x, y, z, yaw) = navigation pose. -->
    <body name="vehicle" pos="0 0 0">
      <!-- Added mass of ~49 kg in surge/sway/heave enters as armature on the slide joints. -->
      <joint name="vehicle_x" type="slide" axis="1 0 0" armature="49" damping="5"/>
      <joint name="vehicle_y" type="slide" axis="0 1 0" armature="49" damping="5"/>
      <joint name="vehicle_z" type="slide" axis="0 0 1" armature="49" damping="5"/>
      <joint name="vehicle_yaw" type="hinge" axis="0 0 1" armature="8" damping="5"/>
      <inertial pos="0 0 0" mass="98" diaginertia="8 14 14"/>
      <!-- Girona 500-like hull: two upper floats and a lower cylinder, 1.4 m long. -->
      <geom name="hull_port" class="hull" type="capsule" fromto="-0.6 0.3 0.2 0.6 0.3 0.2" size="0.16"/>
      <geom name="hull_stbd" class="hull" type="capsule" fromto="-0.6 -0.3 0.2 0.6 -0.3 0.2" size="0.16"/>
      <geom name="hull_low" class="hull" type="capsule" fromto="-0.6 0 -0.18 0.6 0 -0.18" size="0.14" rgba="0.3 0.3 0.32 1"/>
      <geom name="frame_fore" class="hull" type="box" pos="0.45 0 0.02" size="0.04 0.3 0.2" rgba="0.3 0.3 0.32 1"/>
      <geom name="frame_aft" class="hull" type="box" pos="-0.45 0 0.02" size="0.04 0.3 0.2" rgba="0.3 0.3 0.32 1"/>
      <site name="thrusters" pos="0 0 0" size="0.01"/>
      <!-- Downward camera under the hull near the arm base: image right = vehicle +x (forward),
           image down = vehicle -y, so the stripe (along y on the floor) runs across image rows. -->
      <camera name="down" pos="0.75 0.15 -0.36" xyaxes="1 0 0 0 1 0" fovy="46.83"/>
      <!-- The camera's OpenCV optical frame (x right, y down, z along the optical axis): the
           MuJoCo camera above rotated by pi about x. Pinocchio sees sites as frames. -->
      <site name="camera_optical" pos="0.75 0.15 -0.36" quat="0 1 0 0" size="0.01"/>
      <!-- The DVL in the lower hull, forward of the centre; z down along its beams' axis. -->
      <site name="dvl" pos="0.55 -0.1 -0.38" quat="0 1 0 0" size="0.01"/>

      <body name="arm_base" pos="0.7 0 -0.32">
        <geom class="link" type="cylinder" size="0.06 0.03" rgba="0.3 0.3 0.32 1"/>
        <body name="part1">
          <joint name="Slew" type="hinge" axis="0 0 1" range="-0.549 1.571" armature="0.05" damping="2"/>
          <inertial pos="0.04 0 -0.06" mass="2.0" diaginertia="0.01 0.01 0.01"/>
          <geom class="link" fromto="0 0 -0.02 0.077 0 -0.13" size="0.04"/>
          <body name="part2" pos="0.077 0 -0.13" quat="0.994545 0 0.104310 0">
            <joint name="Shoulder" type="hinge" axis="0 1 0" range="0 1.587" armature="0.05" damping="2"/>
            <inertial pos="0.22 0 0" mass="3.5" diaginertia="0.005 0.06 0.06"/>
            <geom class="link" fromto="0 0 0 0.44278 0 0" size="0.035"/>
            <body name="part3" pos="0.44278 0 0" quat="0.991431 0 0.130626 0">
              <joint name="Elbow" type="hinge" axis="0 1 0" range="0 2.153" armature="0.05" damping="2"/>
              <inertial pos="0.16 0 0.03" mass="2.5" diaginertia="0.004 0.025 0.025"/>
              <geom class="link" fromto="0 0 0 0.32 0 0.077" size="0.03"/>
              <geom class="link" type="box" pos="0.3 0 0.17" size="0.03 0.025 0.04" rgba="0.1 0.1 0.1 1"/>
              <!-- Laser stripe emitter ("sls"): x axis is the light plane's normal, z the beam centre.
                   The URDF's mount (pitch pi/2) turned 15 deg about the normal, which keeps the
                   plane and aims the fan at the camera's side of the arm. -->
              <site name="laser" pos="0.3 0 0.2" quat="0.701057 -0.092296 0.701057 0.092296" size="0.01"/>
              <body name="part4_base" pos="0.32 0 0.077" quat="0.7071068 0.7071068 0 0">
                <joint name="JawRotate" type="hinge" axis="1 0 0" range="-3.14 3.14" armature="0.02" damping="1"/>
                <inertial pos="0.04 0 0" mass="0.8" diaginertia="0.001 0.002 0.002"/>
                <geom class="link" type="cylinder" fromto="0 0 0 0.07 0 0" size="0.04" rgba="0.3 0.3 0.32 1"/>
                <!-- Two-finger jaw: fingers hinge about the wrist's y axis and close along its z axis.
                     JawOpening 0 = parallel fingers 0.07 m apart; negative closes further. -->
                <body name="jaw1" pos="0.07 0 0.035">
                  <joint name="JawOpening" type="hinge" axis="0 -1 0" range="-0.35 0.75" armature="0.01" damping="0.5"/>
                  <inertial pos="0.05 0 0" mass="0.15" diaginertia="0.0001 0.0002 0.0002"/>
                  <geom name="finger1" class="finger" pos="0.055 0 0.008" size="0.055 0.02 0.006"/>
                </body>
                <body name="jaw2" pos="0.07 0 -0.035">
                  <joint name="JawMimic" type="hinge" axis="0 1 0" range="-0.35 0.75" armature="0.01" damping="0.5"/>
                  <inertial pos="0.05 0 0" mass="0.15" diaginertia="0.0001 0.0002 0.0002"/>
                  <geom name="finger2" class="finger" pos="0.055 0 -0.008" size="0.055 0.02 0.006"/>
                </body>
                <!-- Hand frame H: Z = approach (out of the palm), Y = closing direction. -->
                <site name="hand" pos="0.14 0 0" quat="0.5 0.5 0.5 0.5" size="0.01"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <joint name="jaw_mimic" joint1="JawMimic" joint2="JawOpening" polycoef="0 1 0 0 0"
           solref="0.005 1"/>
  </equality>

  <actuator>
    <!-- Thrusters: body-frame surge, sway, heave forces and a yaw torque, with the 0.2 s time
         constant of the Girona 500's thrusters. -->
    <general name="surge" site="thrusters" gear="1 0 0 0 0 0" dyntype="filter" dynprm="0.2" ctrlrange="-150 150"/>
    <general name="sway" site="thrusters" gear="0 1 0 0 0 0" dyntype="filter" dynprm="0.2" ctrlrange="-150 150"/>
    <general name="heave" site="thrusters" gear="0 0 1 0 0 0" dyntype="filter" dynprm="0.2" ctrlrange="-150 150"/>
    <general name="yaw" site="thrusters" gear="0 0 0 0 0 1" dyntype="filter" dynprm="0.2" ctrlrange="-40 40"/>
    <!-- Position-controlled arm joints; the jaw's force range is the grip-force limit. -->
    <position name="Slew" joint="Slew" kp="300" kv="30" forcerange="-60 60"/>
    <position name="Shoulder" joint="Shoulder" kp="600" kv="60" forcerange="-120 120"/>
    <position name="Elbow" joint="Elbow" kp="400" kv="40" forcerange="-80 80"/>
    <position name="JawRotate" joint="JawRotate" kp="40" kv="4" forcerange="-10 10"/>
    <position name="JawOpening" joint="JawOpening" kp="40" kv="2" forcerange="-8 8"/>
  </actuator>
</mujoco>
