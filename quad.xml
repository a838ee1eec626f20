<!--
  The flying room of the paper (IV.A, Fig. 2): a quadrotor with 14 rangefinders
  (layout A, Fig. 3a) inside a closed 9 m x 9 m x 6 m box. Units: m, kg, s.
  The 4 extra arm-tip rangefinders of the rejected layout B (Fig. 3b) live here
  too; env.py reads only the set of the layout it is asked for.
-->
<mujoco model="quadrotor_room">
  <!-- Compiler: angles in degrees, inertia from the geoms' masses. -->
  <compiler angle="degree" inertiafromgeom="true"/>

  <!-- Physics: 0.01 s Euler steps (the authors' settings), air density 1.2 kg/m^3
       gives drag through MuJoCo's inertia-box fluid model; one control step
       (0.01 s, 100 Hz, as the authors' code) is one physics step. -->
  <option timestep="0.01" integrator="Euler" density="1.2" gravity="0 0 -9.81">
    <!-- No silent reset on a diverging state: env.py sees it and ends the episode. -->
    <flag autoreset="disable"/>
  </option>

  <!-- Defaults: the room is semi-transparent but not fully (alpha 0 would hide
       it from the rangefinders); quadrotor parts share one colour scheme. -->
  <default>
    <default class="room">
      <geom type="box" rgba="0.6 0.7 0.8 0.15" contype="1" conaffinity="1"/>
    </default>
    <default class="quad">
      <geom contype="1" conaffinity="1" rgba="0.2 0.2 0.2 1"/>
      <site size="0.005" rgba="1 0.3 0.1 1"/>
    </default>
  </default>

  <!-- A brighter headlight so GIFs from the chase camera are readable. -->
  <visual>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512"
             rgb1="0.25 0.3 0.35" rgb2="0.35 0.4 0.45"/>
    <material name="floor" texture="grid" texrepeat="9 9" rgba="1 1 1 0.8"/>
  </asset>

  <worldbody>
    <light pos="0 0 5.8" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>

    <!-- The room (IV.A): inner faces at x, y = +-4.5 m, floor z = 0, ceiling
         z = 6 m; slabs 0.1 m thick, so each box's centre sits 0.05 m outside. -->
    <geom name="floor"   class="room" pos="0 0 -0.05"   size="4.6 4.6 0.05" material="floor"/>
    <geom name="ceiling" class="room" pos="0 0 6.05"    size="4.6 4.6 0.05"/>
    <geom name="wall_px" class="room" pos="4.55 0 3"    size="0.05 4.6 3.1"/>
    <geom name="wall_nx" class="room" pos="-4.55 0 3"   size="0.05 4.6 3.1"/>
    <geom name="wall_py" class="room" pos="0 4.55 3"    size="4.6 0.05 3.1"/>
    <geom name="wall_ny" class="room" pos="0 -4.55 3"   size="4.6 0.05 3.1"/>

    <!-- The quadrotor (III.A): one rigid body with a free joint, so MuJoCo integrates
         m v' = R F_b and J w' = -w x J w + tau_a; every part is a geom of
         this body, so contacts are only quadrotor-to-room and every rangefinder
         ignores the quadrotor itself. Masses: plate 0.07 + arms 4 x 0.005 +
         rotors 4 x 0.015 = 0.15 kg (the authors' model: about 0.15 kg). -->
    <body name="quad" pos="0 0 3" childclass="quad">
      <freejoint name="root"/>
      <!-- A camera that follows the drone from behind and above, for GIFs and the viewer. -->
      <camera name="chase" mode="trackcom" pos="0 -2.2 1.2" xyaxes="1 0 0 0 0.48 0.88"/>
      <geom name="plate" type="box" size="0.1 0.1 0.01" mass="0.07"/>
      <!-- Arms at 45 degrees, 0.22 m from the centre to the rotor axis. -->
      <geom name="arm1" type="capsule" size="0.008" fromto="0 0 0  0.15556349  0.15556349 0" mass="0.005"/>
      <geom name="arm2" type="capsule" size="0.008" fromto="0 0 0 -0.15556349  0.15556349 0" mass="0.005"/>
      <geom name="arm3" type="capsule" size="0.008" fromto="0 0 0 -0.15556349 -0.15556349 0" mass="0.005"/>
      <geom name="arm4" type="capsule" size="0.008" fromto="0 0 0  0.15556349 -0.15556349 0" mass="0.005"/>
      <!-- Rotors of 0.05 m radius; 1 and 3 spin one way, 2 and 4 the other. -->
      <geom name="rotor1" type="cylinder" size="0.05 0.005" pos=" 0.15556349  0.15556349 0.015" mass="0.015" rgba="0.9 0.2 0.2 0.7"/>
      <geom name="rotor2" type="cylinder" size="0.05 0.005" pos="-0.15556349  0.15556349 0.015" mass="0.015" rgba="0.2 0.4 0.9 0.7"/>
      <geom name="rotor3" type="cylinder" size="0.05 0.005" pos="-0.15556349 -0.15556349 0.015" mass="0.015" rgba="0.9 0.2 0.2 0.7"/>
      <geom name="rotor4" type="cylinder" size="0.05 0.005" pos=" 0.15556349 -0.15556349 0.015" mass="0.015" rgba="0.2 0.4 0.9 0.7"/>

      <!-- Where each rotor's thrust acts: site z = body z. -->
      <site name="thrust1" pos=" 0.15556349  0.15556349 0.015"/>
      <site name="thrust2" pos="-0.15556349  0.15556349 0.015"/>
      <site name="thrust3" pos="-0.15556349 -0.15556349 0.015"/>
      <site name="thrust4" pos=" 0.15556349 -0.15556349 0.015"/>

      <!-- IMU at the centre (IV.A: alpha and omega). -->
      <site name="imu" pos="0 0 0"/>

      <!-- Rangefinder sites: each measures along its own +z axis.
           Layout A and B share the plate edges and top/bottom (6 sensors). -->
      <site name="rf_edge_px" pos=" 0.1 0 0" zaxis=" 1  0 0"/>
      <site name="rf_edge_nx" pos="-0.1 0 0" zaxis="-1  0 0"/>
      <site name="rf_edge_py" pos="0  0.1 0" zaxis=" 0  1 0"/>
      <site name="rf_edge_ny" pos="0 -0.1 0" zaxis=" 0 -1 0"/>
      <site name="rf_top"     pos="0 0  0.01" zaxis="0 0  1"/>
      <site name="rf_bottom"  pos="0 0 -0.01" zaxis="0 0 -1"/>
      <!-- Layout A (Fig. 3a): at mid-arm (0.18 m out, past the plate's corner at
           0.141 m), two sensors pointing sideways, perpendicular to the arm.
           Arm k points at 45 + 90 (k - 1) degrees; its sensors at +-90 from it. -->
      <site name="rf_arm1_l" pos=" 0.12727922  0.12727922 0" zaxis="-1  1 0"/>
      <site name="rf_arm1_r" pos=" 0.12727922  0.12727922 0" zaxis=" 1 -1 0"/>
      <site name="rf_arm2_l" pos="-0.12727922  0.12727922 0" zaxis="-1 -1 0"/>
      <site name="rf_arm2_r" pos="-0.12727922  0.12727922 0" zaxis=" 1  1 0"/>
      <site name="rf_arm3_l" pos="-0.12727922 -0.12727922 0" zaxis=" 1 -1 0"/>
      <site name="rf_arm3_r" pos="-0.12727922 -0.12727922 0" zaxis="-1  1 0"/>
      <site name="rf_arm4_l" pos=" 0.12727922 -0.12727922 0" zaxis=" 1  1 0"/>
      <site name="rf_arm4_r" pos=" 0.12727922 -0.12727922 0" zaxis="-1 -1 0"/>
      <!-- Layout B (Fig. 3b): one sensor at each arm's tip, pointing outward. -->
      <site name="rf_tip1" pos=" 0.15556349  0.15556349 0" zaxis=" 1  1 0"/>
      <site name="rf_tip2" pos="-0.15556349  0.15556349 0" zaxis="-1  1 0"/>
      <site name="rf_tip3" pos="-0.15556349 -0.15556349 0" zaxis="-1 -1 0"/>
      <site name="rf_tip4" pos=" 0.15556349 -0.15556349 0" zaxis=" 1 -1 0"/>
    </body>
  </worldbody>

  <!-- Rotors: command in [0, 1]; gear = (0 0 k 0 0 +-c k): thrust k per unit
       command along body z, and a yaw reaction torque of c = 0.1 N m per newton
       (the authors' ratio); diagonal rotors (1, 3) and (2, 4) share a sign.
       k = m g / (4 u_hover) = 0.15 * 9.81 / (4 * 0.34) = 1.08198529 N, so that
       0.34 on all four rotors balances gravity (V.B). The authors' released
       model has k = 1 N and m about 0.147 kg, which hovers at 0.368. -->
  <actuator>
    <general name="rotor1" site="thrust1" ctrlrange="0 1" gear="0 0 1.08198529 0 0  0.108198529"/>
    <general name="rotor2" site="thrust2" ctrlrange="0 1" gear="0 0 1.08198529 0 0 -0.108198529"/>
    <general name="rotor3" site="thrust3" ctrlrange="0 1" gear="0 0 1.08198529 0 0  0.108198529"/>
    <general name="rotor4" site="thrust4" ctrlrange="0 1" gear="0 0 1.08198529 0 0 -0.108198529"/>
  </actuator>

  <!-- Sensors (IV.A): IMU first, then every rangefinder, cut off at 3 m.
       A miss reads -1 in MuJoCo; env.py turns it into the 3 m cut-off. -->
  <sensor>
    <accelerometer name="accel" site="imu"/>
    <gyro          name="gyro"  site="imu"/>
    <rangefinder name="rf_edge_px" site="rf_edge_px" cutoff="3"/>
    <rangefinder name="rf_edge_nx" site="rf_edge_nx" cutoff="3"/>
    <rangefinder name="rf_edge_py" site="rf_edge_py" cutoff="3"/>
    <rangefinder name="rf_edge_ny" site="rf_edge_ny" cutoff="3"/>
    <rangefinder name="rf_top"     site="rf_top"     cutoff="3"/>
    <rangefinder name="rf_bottom"  site="rf_bottom"  cutoff="3"/>
    <rangefinder name="rf_arm1_l"  site="rf_arm1_l"  cutoff="3"/>
    <rangefinder name="rf_arm1_r"  site="rf_arm1_r"  cutoff="3"/>
    <rangefinder name="rf_arm2_l"  site="rf_arm2_l"  cutoff="3"/>
    <rangefinder name="rf_arm2_r"  site="rf_arm2_r"  cutoff="3"/>
    <rangefinder name="rf_arm3_l"  site="rf_arm3_l"  cutoff="3"/>
    <rangefinder name="rf_arm3_r"  site="rf_arm3_r"  cutoff="3"/>
    <rangefinder name="rf_arm4_l"  site="rf_arm4_l"  cutoff="3"/>
    <rangefinder name="rf_arm4_r"  site="rf_arm4_r"  cutoff="3"/>
    <rangefinder name="rf_tip1"    site="rf_tip1"    cutoff="3"/>
    <rangefinder name="rf_tip2"    site="rf_tip2"    cutoff="3"/>
    <rangefinder name="rf_tip3"    site="rf_tip3"    cutoff="3"/>
    <rangefinder name="rf_tip4"    site="rf_tip4"    cutoff="3"/>
  </sensor>

  <!-- Hover at the room's centre: each rotor at m g / (4 k) = 0.34. -->
  <keyframe>
    <key name="hover" qpos="0 0 3 1 0 0 0" ctrl="0.34 0.34 0.34 0.34"/>
  </keyframe>
</mujoco>
