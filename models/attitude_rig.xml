<!--
  Attitude test rig: yaw (z) -> pitch (y) -> roll (x), outer first, every joint multi-turn (no
  range limit), so the payload can take any attitude and the middle joint can pass +-90 deg.
  Matches config/attitude_rig.toml (joint names, axes, order; limits +-92000 deg are wider than
  any MuJoCo limit is useful for, so the joints are unlimited here).

  Frames: base frame = MuJoCo world, z up, x forward, y left. All bodies have identity orientation
  at the zero pose: payload xquat = Rz(yaw) Ry(pitch) Rx(roll) R_mount (R_mount = identity).
  The three axes meet at the payload centre (0, 0, 0.45) so the rig balances like a real one;
  small offsets of the servo bodies leave a little gravity load on pitch and roll.
  Servos are XM430-W350: 82 g, 28.5 x 46.5 x 34 mm (ROBOTIS e-manual, XM430-W350 specifications).
-->
<mujoco model="attitude_rig">
  <compiler angle="degree" autolimits="true" inertiafromgeom="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>

  <visual>
    <!-- the offscreen buffer holds a 1280 x 720 (720p) video frame -->
    <global offwidth="1280" offheight="720"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.35 0.35 0.35" specular="0.1 0.1 0.1"/>
    <quality offsamples="0"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.68 0.85" rgb2="0.12 0.14 0.2"
             width="64" height="384"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.27 0.3" rgb2="0.35 0.37 0.4"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0"/>
    <material name="servo" rgba="0.12 0.12 0.13 1"/>
    <material name="frame" rgba="0.72 0.74 0.78 1"/>
    <material name="vehicle" rgba="0.85 0.45 0.1 1"/>
    <material name="nose" rgba="0.8 0.1 0.1 1"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" density="0"/>
    <joint type="hinge" limited="false" armature="0.0100" frictionloss="0.03" damping="0"/>
    <default class="xm430">
      <geom type="box" mass="0.082" material="servo"/>
    </default>
    <default class="frame">
      <geom type="box" material="frame"/>
    </default>
  </default>

  <worldbody>
    <!-- no shadows: CPU rendering of shadow maps costs three times the frame -->
    <light name="key" pos="0.8 -0.8 1.5" dir="-0.5 0.5 -1" directional="true" diffuse="0.75 0.75 0.72" castshadow="false"/>
    <light name="fill" pos="-0.8 0.4 0.9" dir="0.8 -0.4 -0.5" directional="true" diffuse="0.3 0.32 0.38" castshadow="false"/>
    <geom name="floor" type="plane" size="1.5 1.5 0.01" material="floor"/>
    <camera name="scene" pos="1.1 -0.8 0.85" xyaxes="0.59 0.81 0 -0.25 0.18 0.95" fovy="45"/>
    <!-- the video's camera: fixed in place, aimed at the point where the three axes meet (the
         pitch link's origin, the payload's centre), which never moves -->
    <camera name="track" mode="targetbody" target="pitch_link" pos="0.42 -0.36 0.6" fovy="40"/>

    <body name="base" pos="0 0 0">
      <geom name="base_plate" class="frame" size="0.12 0.12 0.006" pos="0 0 0.006" mass="0.8"/>
      <geom name="column" type="cylinder" size="0.015 0.105" pos="0 0 0.117" material="frame" mass="0.25"/>
      <!-- yaw servo on the column, shaft up -->
      <geom name="yaw_servo" class="xm430" size="0.01425 0.02325 0.017" pos="0 0 0.239"/>

      <body name="yaw_link" pos="0 0 0.256">
        <joint name="yaw" axis="0 0 1"/>
        <!-- U-fork: cross bar and two uprights reaching the pitch axis at z = 0.45 -->
        <geom name="fork_bar" class="frame" size="0.004 0.16 0.012" pos="0 0 0.006" mass="0.06"/>
        <geom name="fork_left" class="frame" size="0.004 0.012 0.1" pos="0 0.156 0.1" mass="0.04"/>
        <geom name="fork_right" class="frame" size="0.004 0.012 0.1" pos="0 -0.156 0.1" mass="0.04"/>
        <!-- pitch servo on the right upright, shaft along y -->
        <geom name="pitch_servo" class="xm430" size="0.01425 0.017 0.02325" pos="0 -0.139 0.194"/>

        <body name="pitch_link" pos="0 0 0.194">
          <joint name="pitch" axis="0 1 0"/>
          <!-- ring (square frame) turning about y, carrying the roll servo at its back -->
          <geom name="ring_left" class="frame" size="0.11 0.004 0.01" pos="0 0.12 0" mass="0.03"/>
          <geom name="ring_right" class="frame" size="0.11 0.004 0.01" pos="0 -0.12 0" mass="0.03"/>
          <geom name="ring_front" class="frame" size="0.004 0.12 0.01" pos="0.11 0 0" mass="0.03"/>
          <geom name="ring_back" class="frame" size="0.004 0.12 0.01" pos="-0.11 0 0" mass="0.03"/>
          <!-- roll servo inside the back of the ring, shaft forward (x) -->
          <geom name="roll_servo" class="xm430" size="0.017 0.01425 0.02325" pos="-0.089 0 0"/>

          <body name="roll_link" pos="0 0 0">
            <joint name="roll" axis="1 0 0"/>
            <geom name="roll_shaft" type="cylinder" size="0.005 0.018" pos="-0.054 0 0" zaxis="1 0 0"
                  material="frame" mass="0.01"/>
            <!-- the payload: a vehicle mock-up with its IMU; forward = +x (the vehicle's nose) -->
            <body name="payload" pos="0 0 0" quat="1 0 0 0">
              <geom name="fuselage" type="box" size="0.06 0.03 0.015" material="vehicle" mass="0.20"/>
              <geom name="nose" type="box" size="0.012 0.012 0.012" pos="0.065 0 0" material="nose" mass="0.01"/>
              <geom name="fin" type="box" size="0.015 0.002 0.02" pos="-0.045 0 0.03" material="vehicle" mass="0.005"/>
              <site name="imu" pos="0 0 0" size="0.006" rgba="0 1 0 1"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
