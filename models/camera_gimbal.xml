<!--
  Camera gimbal: cable-wrapped pan (yaw, z) -> roll (x) -> tilt (pitch, y) carrying the camera.
  Matches config/camera_gimbal.toml (joint names, axes, order, limits).

  Frames: base frame = MuJoCo world, z up, x forward, y left. Every body has identity orientation
  at the zero pose, so the payload's xquat is Rz(yaw) Rx(roll) Ry(pitch) R_mount with R_mount the
  orientation of body "payload" in the pitch link (identity, as the config's mount_rpy_deg).
  Units: metres, kilograms, seconds, degrees (compiler default) for joint ranges.

  Servos are XM430-W350: 82 g, 28.5 x 46.5 x 34 mm (ROBOTIS e-manual, XM430-W350 specifications).
  The output shaft is normal to the 28.5 x 46.5 mm face, so a servo box is 34 mm deep along its axis.
  Joint armature / friction below are the XM430-W350 defaults of sim/motor.py; sim/rig.py's plant
  overwrites them from that table for the servo model named in the config.
-->
<mujoco model="camera_gimbal">
  <compiler angle="degree" autolimits="true" inertiafromgeom="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>

  <visual>
    <!-- the offscreen buffer holds a 1280 x 720 (720p) video frame -->
    <global offwidth="1280" offheight="720"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.35 0.35 0.35" specular="0.1 0.1 0.1"/>
    <quality shadowsize="2048" offsamples="0"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.68 0.85" rgb2="0.12 0.14 0.2"
             width="64" height="384"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.27 0.3" rgb2="0.35 0.37 0.4"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0"/>
    <material name="servo" rgba="0.12 0.12 0.13 1"/>
    <material name="bracket" rgba="0.72 0.74 0.78 1"/>
    <material name="camera" rgba="0.2 0.22 0.6 1"/>
    <material name="lens" rgba="0.05 0.05 0.05 1"/>
    <!-- scenery for the payload camera to look at: marker posts around the rig, one colour per heading -->
    <material name="post_x" rgba="0.85 0.2 0.2 1"/>
    <material name="post_y" rgba="0.2 0.7 0.25 1"/>
    <material name="post_nx" rgba="0.95 0.75 0.15 1"/>
    <material name="post_ny" rgba="0.25 0.45 0.9 1"/>
  </asset>

  <default>
    <!-- no contacts: the rig's parts never touch in this model; the joints carry all constraints -->
    <geom contype="0" conaffinity="0" density="0"/>
    <joint type="hinge" armature="0.0100" frictionloss="0.03" damping="0"/>
    <default class="xm430">
      <!-- XM430-W350 body: 82 g; half sizes for a shaft along x, y or z are chosen per use -->
      <geom type="box" mass="0.082" material="servo"/>
    </default>
    <default class="bracket">
      <geom type="box" material="bracket"/>
    </default>
  </default>

  <worldbody>
    <!-- no shadows: CPU rendering of shadow maps costs three times the frame -->
    <light name="key" pos="0.6 -0.6 1.2" dir="-0.5 0.5 -1" directional="true" diffuse="0.75 0.75 0.72" castshadow="false"/>
    <light name="fill" pos="-0.8 0.4 0.9" dir="0.8 -0.4 -0.5" directional="true" diffuse="0.3 0.32 0.38" castshadow="false"/>
    <light name="rim" pos="-0.2 0.9 0.6" dir="0.2 -0.9 -0.3" directional="true" diffuse="0.25 0.25 0.25" castshadow="false"/>
    <geom name="floor" type="plane" size="2 2 0.01" material="floor"/>
    <camera name="scene" pos="0.75 -0.55 0.62" xyaxes="0.59 0.81 0 -0.33 0.24 0.91" fovy="45"/>
    <!-- the video's camera: fixed in place, turning to keep the gimbal head (the yaw link's
         subtree) in the middle of the frame as it moves -->
    <camera name="track" mode="targetbodycom" target="yaw_link" pos="0.27 -0.22 0.47" fovy="40"/>
    <geom name="post_front" type="box" size="0.04 0.04 0.3" pos="1.6 0 0.3" material="post_x"/>
    <geom name="post_left" type="box" size="0.04 0.04 0.3" pos="0 1.6 0.3" material="post_y"/>
    <geom name="post_back" type="box" size="0.04 0.04 0.3" pos="-1.6 0 0.3" material="post_nx"/>
    <geom name="post_right" type="box" size="0.04 0.04 0.3" pos="0 -1.6 0.3" material="post_ny"/>

    <body name="base" pos="0 0 0">
      <geom name="base_plate" class="bracket" size="0.075 0.075 0.005" pos="0 0 0.005" mass="0.40"/>
      <geom name="post" type="cylinder" size="0.012 0.12" pos="0 0 0.13" material="bracket" mass="0.15"/>
      <!-- yaw servo standing on the post, shaft up (z) -->
      <geom name="yaw_servo" class="xm430" size="0.01425 0.02325 0.017" pos="0 0 0.267"/>

      <body name="yaw_link" pos="0 0 0.285">
        <joint name="yaw" axis="0 0 1" range="-330 330"/>
        <geom name="yaw_arm_h" class="bracket" size="0.05 0.015 0.003" pos="-0.045 0 0.004" mass="0.03"/>
        <geom name="yaw_arm_v" class="bracket" size="0.003 0.015 0.05" pos="-0.092 0 0.05" mass="0.03"/>
        <!-- roll servo, shaft forward (x), horn face at x = -0.07 -->
        <geom name="roll_servo" class="xm430" size="0.017 0.01425 0.02325" pos="-0.087 0 0.10"/>

        <body name="roll_link" pos="-0.07 0 0.10">
          <joint name="roll" axis="1 0 0" range="-45 45"/>
          <geom name="roll_arm_y" class="bracket" size="0.003 0.045 0.015" pos="0.004 -0.04 0" mass="0.02"/>
          <geom name="roll_arm_x" class="bracket" size="0.045 0.003 0.015" pos="0.046 -0.086 0" mass="0.02"/>
          <!-- pitch servo, shaft left (y), horn face at y = -0.05 -->
          <geom name="pitch_servo" class="xm430" size="0.01425 0.017 0.02325" pos="0.07 -0.067 0"/>

          <body name="pitch_link" pos="0.07 -0.05 0">
            <joint name="pitch" axis="0 1 0" range="-45 135"/>
            <geom name="pitch_plate" class="bracket" size="0.03 0.003 0.025" pos="0.01 0.004 0" mass="0.015"/>

            <!-- camera payload; its centre of mass sits 3 cm ahead of the pitch axis (nose-heavy) -->
            <body name="payload" pos="0.03 0.05 0" quat="1 0 0 0">
              <geom name="camera_body" type="box" size="0.04 0.045 0.035" material="camera" mass="0.26"/>
              <geom name="lens" type="cylinder" size="0.022 0.02" pos="0.06 0 0" zaxis="1 0 0"
                    material="lens" mass="0.06"/>
              <site name="boresight" pos="0.08 0 0" size="0.004" rgba="1 0 0 1"/>
              <!-- MuJoCo cameras look along their own -z with +y up: -z_cam = payload +x, y_cam = +z -->
              <camera name="payload_camera" pos="0.081 0 0" xyaxes="0 -1 0 0 0 1" fovy="60"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
