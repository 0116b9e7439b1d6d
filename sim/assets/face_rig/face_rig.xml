<!--
  nsa_face_rig: an animatronic head of 18 Dynamixel servos, as a builder would make it.
  Lengths in metres (MuJoCo); the marker sites sit at human-face scale, and sim/rig.py converts
  them to millimetres of the head frame. Head (skull body) frame: x forward out of the face,
  y to the performer's left, z up; origin at eye height on the head's mid-line, 130 mm above the
  neck pivot. Geometry and derivation: README.md beside this file.
  Joint names, limits and actuators must agree with config/rig.toml (tests/sim checks it).
-->
<mujoco model="nsa_face_rig">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <default class="face_rig">
      <joint type="hinge"/>
      <site type="sphere" size="0.002" rgba="1 0.2 0.2 1" group="4"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <geom contype="1" conaffinity="1" group="3" rgba="0.5 0.5 0.9 0.3" density="0"/>
      </default>
      <!-- Servo classes: armature stands for the gearbox's reflected rotor inertia, damping for
           the back-EMF and gear friction; kp and forcerange from the stall torque. -->
      <default class="xm430">
        <joint armature="0.01" damping="1.0"/>
        <position kp="30" forcerange="-4.1 4.1"/>
      </default>
      <default class="xl330">
        <joint armature="0.001" damping="0.15"/>
        <position kp="10" forcerange="-0.52 0.52"/>
      </default>
      <default class="xl430">
        <joint armature="0.001" damping="0.2"/>
        <position kp="10" forcerange="-1.4 1.4"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="skin" rgba="0.86 0.70 0.60 1"/>
    <material name="lip" rgba="0.72 0.38 0.38 1"/>
    <material name="brow" rgba="0.25 0.17 0.10 1"/>
    <material name="eye_white" rgba="0.95 0.95 0.95 1"/>
    <material name="iris" rgba="0.15 0.25 0.45 1"/>
    <material name="servo_black" rgba="0.12 0.12 0.12 1"/>
    <material name="frame_metal" rgba="0.60 0.62 0.65 1"/>
  </asset>

  <worldbody>
    <body name="pedestal" childclass="face_rig">
      <geom name="pedestal_column" class="collision" type="cylinder" size="0.03 0.1" pos="0 0 0.1"/>
      <geom name="pedestal_column_visual" class="visual" type="cylinder" size="0.03 0.1" pos="0 0 0.1"
            material="frame_metal"/>
      <body name="neck_yaw_link" pos="0 0 0.22">
        <inertial pos="0 0 0" mass="0.082" diaginertia="3e-5 3e-5 2e-5"/>
        <joint name="neck_yaw" class="xm430" axis="0 0 1" range="-0.60 0.60"/>
        <geom name="neck_yaw_servo" class="visual" type="box" size="0.014 0.017 0.02" material="servo_black"/>
        <body name="neck_pitch_link">
          <inertial pos="0 0 0" mass="0.082" diaginertia="3e-5 3e-5 2e-5"/>
          <joint name="neck_pitch" class="xm430" axis="0 1 0" range="-0.35 0.35"/>
          <geom name="neck_pitch_servo" class="visual" type="box" size="0.017 0.014 0.02" pos="0 0 0.02"
                material="servo_black"/>
          <body name="neck_roll_link">
            <inertial pos="0 0 0.04" mass="0.082" diaginertia="3e-5 3e-5 2e-5"/>
            <joint name="neck_roll" class="xm430" axis="1 0 0" range="-0.25 0.25"/>
            <geom name="neck_column" class="visual" type="capsule" fromto="0 0 0.02 0 0 0.07" size="0.018"
                  material="frame_metal"/>

            <body name="skull" pos="0 0 0.13" gravcomp="1">
              <inertial pos="0.01 0 0" mass="1.2" diaginertia="0.006 0.006 0.005"/>
              <geom name="skull_shell" class="visual" type="ellipsoid" size="0.078 0.075 0.105" material="skin"/>
              <geom name="skull_collision" class="collision" type="ellipsoid" size="0.078 0.075 0.105"/>
              <geom name="brow_ridge" class="visual" type="capsule" fromto="0.076 -0.05 0.02 0.076 0.05 0.02"
                    size="0.008" material="skin"/>
              <geom name="muzzle" class="visual" type="ellipsoid" size="0.040 0.036 0.030" pos="0.052 0 -0.056"
                    material="skin"/>
              <geom name="nose" class="visual" type="capsule" fromto="0.088 0 0 0.110 0 -0.032" size="0.009"
                    material="skin"/>
              <geom name="eye_l" class="visual" type="sphere" size="0.012" pos="0.070 0.032 0" material="eye_white"/>
              <geom name="iris_l" class="visual" type="sphere" size="0.004" pos="0.0795 0.032 0" material="iris"/>
              <geom name="eye_r" class="visual" type="sphere" size="0.012" pos="0.070 -0.032 0" material="eye_white"/>
              <geom name="iris_r" class="visual" type="sphere" size="0.004" pos="0.0795 -0.032 0" material="iris"/>
              <geom name="lid_lower_l" class="visual" type="capsule" fromto="0.0815 0.024 -0.0065 0.0815 0.040 -0.0065"
                    size="0.0025" material="skin"/>
              <geom name="lid_lower_r" class="visual" type="capsule" fromto="0.0815 -0.040 -0.0065 0.0815 -0.024 -0.0065"
                    size="0.0025" material="skin"/>
              <site name="site_FH_L" pos="0.080 0.035 0.055"/>
              <site name="site_FH_C" pos="0.088 0 0.060"/>
              <site name="site_FH_R" pos="0.080 -0.035 0.055"/>
              <site name="site_NB" pos="0.090 0 0"/>
              <site name="site_NT" pos="0.115 0 -0.035"/>
              <site name="site_LID_LO_L" pos="0.08269 0.032 -0.00592"/>
              <site name="site_LID_LO_R" pos="0.08269 -0.032 -0.00592"/>

              <body name="jaw" pos="0.020 0 -0.035" gravcomp="1">
                <inertial pos="0.045 0 -0.05" mass="0.12" diaginertia="1.5e-4 1.2e-4 1.5e-4"/>
                <joint name="jaw" class="xm430" axis="0 1 0" range="0 0.45"/>
                <geom name="jaw_chin" class="visual" type="sphere" size="0.014" pos="0.062 0 -0.060" material="skin"/>
                <geom name="jaw_side_l" class="visual" type="capsule" fromto="0.030 0.050 -0.048 0.062 0 -0.060"
                      size="0.010" material="skin"/>
                <geom name="jaw_side_r" class="visual" type="capsule" fromto="0.030 -0.050 -0.048 0.062 0 -0.060"
                      size="0.010" material="skin"/>
                <geom name="jaw_collision_l" class="collision" type="capsule"
                      fromto="0.030 0.050 -0.048 0.062 0 -0.060" size="0.010"/>
                <geom name="jaw_collision_r" class="collision" type="capsule"
                      fromto="0.030 -0.050 -0.048 0.062 0 -0.060" size="0.010"/>
                <site name="site_CHIN" pos="0.072 0 -0.065"/>
                <site name="site_JAW_L" pos="0.030 0.055 -0.050"/>
                <site name="site_JAW_R" pos="0.030 -0.055 -0.050"/>

                <body name="lower_lip" pos="0.045 0 -0.035" gravcomp="1">
                  <inertial pos="0.026 0 -0.002" mass="0.01" diaginertia="2e-6 2e-6 2e-6"/>
                  <joint name="lower_lip" class="xl330" axis="0 1 0" range="-0.20 0.50"/>
                  <geom name="lower_lip_pad" class="visual" type="capsule" fromto="0.026 -0.014 -0.002 0.026 0.014 -0.002"
                        size="0.006" material="lip"/>
                  <site name="site_LL_C" pos="0.032 0 -0.002"/>
                  <site name="site_LL_L" pos="0.029 0.012 0"/>
                  <site name="site_LL_R" pos="0.029 -0.012 0"/>
                </body>
              </body>

              <body name="upper_lip" pos="0.070 0 -0.045" gravcomp="1">
                <inertial pos="0.024 0 -0.013" mass="0.01" diaginertia="2e-6 2e-6 2e-6"/>
                <joint name="upper_lip" class="xl330" axis="0 -1 0" range="-0.15 0.35"/>
                <geom name="upper_lip_pad" class="visual" type="capsule" fromto="0.024 -0.014 -0.013 0.024 0.014 -0.013"
                      size="0.006" material="lip"/>
                <site name="site_UL_C" pos="0.030 0 -0.013"/>
                <site name="site_UL_L" pos="0.027 0.012 -0.015"/>
                <site name="site_UL_R" pos="0.027 -0.012 -0.015"/>
              </body>

              <body name="corner_l" pos="0.055 0.012 -0.065" gravcomp="1">
                <inertial pos="0.031 0.013 0" mass="0.008" diaginertia="1e-6 1e-6 1e-6"/>
                <joint name="corner_l_pull" class="xl330" axis="0 0 1" range="-0.25 0.45"/>
                <joint name="corner_l_raise" class="xl330" axis="0 -1 0" range="-0.40 0.40"/>
                <geom name="corner_l_pad" class="visual" type="sphere" size="0.005" pos="0.031 0.013 0" material="lip"/>
                <site name="site_MC_L" pos="0.035 0.013 0"/>
              </body>
              <body name="corner_r" pos="0.055 -0.012 -0.065" gravcomp="1">
                <inertial pos="0.031 -0.013 0" mass="0.008" diaginertia="1e-6 1e-6 1e-6"/>
                <joint name="corner_r_pull" class="xl330" axis="0 0 -1" range="-0.25 0.45"/>
                <joint name="corner_r_raise" class="xl330" axis="0 -1 0" range="-0.40 0.40"/>
                <geom name="corner_r_pad" class="visual" type="sphere" size="0.005" pos="0.031 -0.013 0" material="lip"/>
                <site name="site_MC_R" pos="0.035 -0.013 0"/>
              </body>

              <body name="cheek_l" pos="0.050 0.045 -0.025" gravcomp="1">
                <inertial pos="0.02 0 -0.012" mass="0.01" diaginertia="2e-6 2e-6 2e-6"/>
                <joint name="cheek_l" class="xl330" axis="0 -1 0" range="0 0.40"/>
                <geom name="cheek_l_pad" class="visual" type="ellipsoid" size="0.010 0.014 0.012" pos="0.018 0 -0.017"
                      material="skin"/>
                <site name="site_CHK_L" pos="0.025 0.003 -0.010"/>
                <site name="site_NL_L" pos="0.042 -0.020 -0.025"/>
              </body>
              <body name="cheek_r" pos="0.050 -0.045 -0.025" gravcomp="1">
                <inertial pos="0.02 0 -0.012" mass="0.01" diaginertia="2e-6 2e-6 2e-6"/>
                <joint name="cheek_r" class="xl330" axis="0 -1 0" range="0 0.40"/>
                <geom name="cheek_r_pad" class="visual" type="ellipsoid" size="0.010 0.014 0.012" pos="0.018 0 -0.017"
                      material="skin"/>
                <site name="site_CHK_R" pos="0.025 -0.003 -0.010"/>
                <site name="site_NL_R" pos="0.042 0.020 -0.025"/>
              </body>

              <body name="brow_inner_l" pos="0.060 0.015 0.020" gravcomp="1">
                <inertial pos="0.027 0 0" mass="0.005" diaginertia="1e-6 1e-6 1e-6"/>
                <joint name="brow_inner_l" class="xl330" axis="0 -1 0" range="-0.30 0.40"/>
                <geom name="brow_inner_l_pad" class="visual" type="capsule" fromto="0.027 -0.004 0 0.027 0.009 0"
                      size="0.0035" material="brow"/>
                <site name="site_BR_IN_L" pos="0.030 0 0"/>
              </body>
              <body name="brow_outer_l" pos="0.055 0.042 0.020" gravcomp="1">
                <inertial pos="0.024 0 0.002" mass="0.005" diaginertia="1e-6 1e-6 1e-6"/>
                <joint name="brow_outer_l" class="xl330" axis="0 -1 0" range="-0.30 0.40"/>
                <geom name="brow_outer_l_pad" class="visual" type="capsule" fromto="0.028 -0.012 0.004 0.017 0.012 0"
                      size="0.0035" material="brow"/>
                <site name="site_BR_MID_L" pos="0.031 -0.007 0.005"/>
                <site name="site_BR_OUT_L" pos="0.020 0.010 0"/>
              </body>
              <body name="brow_inner_r" pos="0.060 -0.015 0.020" gravcomp="1">
                <inertial pos="0.027 0 0" mass="0.005" diaginertia="1e-6 1e-6 1e-6"/>
                <joint name="brow_inner_r" class="xl330" axis="0 -1 0" range="-0.30 0.40"/>
                <geom name="brow_inner_r_pad" class="visual" type="capsule" fromto="0.027 -0.009 0 0.027 0.004 0"
                      size="0.0035" material="brow"/>
                <site name="site_BR_IN_R" pos="0.030 0 0"/>
              </body>
              <body name="brow_outer_r" pos="0.055 -0.042 0.020" gravcomp="1">
                <inertial pos="0.024 0 0.002" mass="0.005" diaginertia="1e-6 1e-6 1e-6"/>
                <joint name="brow_outer_r" class="xl330" axis="0 -1 0" range="-0.30 0.40"/>
                <geom name="brow_outer_r_pad" class="visual" type="capsule" fromto="0.028 0.012 0.004 0.017 -0.012 0"
                      size="0.0035" material="brow"/>
                <site name="site_BR_MID_R" pos="0.031 0.007 0.005"/>
                <site name="site_BR_OUT_R" pos="0.020 -0.010 0"/>
              </body>

              <!-- Upper lids pivot on the eye centre; at 0 rad the lid edge is 45 deg above the
                   eye's forward axis, at 1.2 rad it meets the lower lid (-25 deg). -->
              <body name="lid_l" pos="0.070 0.032 0" gravcomp="1">
                <inertial pos="0.009 0 0.009" mass="0.004" diaginertia="1e-6 1e-6 1e-6"/>
                <joint name="lid_l" class="xl430" axis="0 1 0" range="0 1.20"/>
                <geom name="lid_l_shell" class="visual" type="ellipsoid" size="0.0025 0.013 0.008" pos="0.0092 0 0.0092"
                      euler="0 -0.7854 0" material="skin"/>
                <site name="site_LID_UP_L" pos="0.0099 0 0.0099"/>
              </body>
              <body name="lid_r" pos="0.070 -0.032 0" gravcomp="1">
                <inertial pos="0.009 0 0.009" mass="0.004" diaginertia="1e-6 1e-6 1e-6"/>
                <joint name="lid_r" class="xl430" axis="0 1 0" range="0 1.20"/>
                <geom name="lid_r_shell" class="visual" type="ellipsoid" size="0.0025 0.013 0.008" pos="0.0092 0 0.0092"
                      euler="0 -0.7854 0" material="skin"/>
                <site name="site_LID_UP_R" pos="0.0099 0 0.0099"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- Parts that touch by design: the skull rests on the neck column and the jaw hinges
       inside the skull. Any other contact is a fault of the model (tests/sim checks ncon). -->
  <contact>
    <exclude name="skull_on_pedestal" body1="pedestal" body2="skull"/>
    <exclude name="jaw_in_skull" body1="skull" body2="jaw"/>
  </contact>

  <!-- One position actuator per servo, named after its joint; ctrlrange = joint range. -->
  <actuator>
    <position name="neck_pitch" class="xm430" joint="neck_pitch" ctrlrange="-0.35 0.35"/>
    <position name="neck_yaw" class="xm430" joint="neck_yaw" ctrlrange="-0.60 0.60"/>
    <position name="neck_roll" class="xm430" joint="neck_roll" ctrlrange="-0.25 0.25"/>
    <position name="jaw" class="xm430" joint="jaw" ctrlrange="0 0.45"/>
    <position name="upper_lip" class="xl330" joint="upper_lip" ctrlrange="-0.15 0.35"/>
    <position name="lower_lip" class="xl330" joint="lower_lip" ctrlrange="-0.20 0.50"/>
    <position name="corner_l_pull" class="xl330" joint="corner_l_pull" ctrlrange="-0.25 0.45"/>
    <position name="corner_l_raise" class="xl330" joint="corner_l_raise" ctrlrange="-0.40 0.40"/>
    <position name="corner_r_pull" class="xl330" joint="corner_r_pull" ctrlrange="-0.25 0.45"/>
    <position name="corner_r_raise" class="xl330" joint="corner_r_raise" ctrlrange="-0.40 0.40"/>
    <position name="cheek_l" class="xl330" joint="cheek_l" ctrlrange="0 0.40"/>
    <position name="cheek_r" class="xl330" joint="cheek_r" ctrlrange="0 0.40"/>
    <position name="brow_inner_l" class="xl330" joint="brow_inner_l" ctrlrange="-0.30 0.40"/>
    <position name="brow_outer_l" class="xl330" joint="brow_outer_l" ctrlrange="-0.30 0.40"/>
    <position name="brow_inner_r" class="xl330" joint="brow_inner_r" ctrlrange="-0.30 0.40"/>
    <position name="brow_outer_r" class="xl330" joint="brow_outer_r" ctrlrange="-0.30 0.40"/>
    <position name="lid_l" class="xl430" joint="lid_l" ctrlrange="0 1.20"/>
    <position name="lid_r" class="xl430" joint="lid_r" ctrlrange="0 1.20"/>
  </actuator>
</mujoco>
