<!--
  quadmj: the MuJoCo twin of the report's planar quadrotor with a suspended load.

  Coordinates: the report's plane is MuJoCo's x-z plane (x right, z up); the camera looks
  along +y. Joint order (qpos): xp (slide, world x), yp (slide, world z), theta (hinge),
  alpha (hinge of the load, relative to the drone: the report's absolute alpha is
  theta + q_alpha; quadmj.twin converts). Both hinges turn about -y, so positive angles
  are counter-clockwise on screen, as in the report's figure: thrust points along
  (-sin theta, cos theta) and the load sits at (xp + L sin alpha, yp - L cos alpha).

  Parameters are Table 1 of the report: M = 0.028 kg, m = 0.04 kg, J = 0.001 kg m^2,
  g = 9.81 m/s^2, L = 0.2 m, l = 0.05 m. The load is a point mass (explicit inertial with
  a negligible inertia); the link and every visual geom carry no mass. Contacts are
  disabled: nothing but the rotors, gravity (and, in variants, air) acts on the flight.
  Actuators: Fl and Fr, thrust [N] along the body z axis at -l and +l on the body x axis,
  so Fs = Fl + Fr and Fd = Fr - Fl. A rotor pushes, it cannot pull: each thrust lies in
  [0, F_max] with F_max = (M + m) g = 0.66708 N (thrust-to-weight ratio 2), which MuJoCo
  enforces by clamping ctrl to ctrlrange (quadmj's Params.F_max, Mismatch.rotor_max and
  --rotor-limits off change it through MjSpec).
-->
<mujoco model="quadrotor_load">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.005" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <visual>
    <global offwidth="1920" offheight="1080" azimuth="90" elevation="-5"/>
    <quality shadowsize="1024" offsamples="4"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
    <map znear="0.01" zfar="50"/>
    <rgba haze="0.82 0.88 0.95 1"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.62 0.76 0.92" rgb2="0.96 0.97 1.0"
             width="256" height="256"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.90 0.91 0.92" rgb2="0.82 0.84 0.86"
             mark="edge" markrgb="0.70 0.72 0.75" width="400" height="400"/>
    <material name="floor" texture="grid" texrepeat="10 10" texuniform="true" reflectance="0.08"/>
    <material name="frame" rgba="0.16 0.18 0.22 1" specular="0.3" shininess="0.5"/>
    <material name="arm" rgba="0.30 0.33 0.38 1"/>
    <material name="rotor" rgba="0.95 0.42 0.18 0.85"/>
    <material name="link" rgba="0.45 0.45 0.48 1"/>
    <material name="load" rgba="0.16 0.45 0.85 1" specular="0.5" shininess="0.7"/>
  </asset>

  <worldbody>
    <light name="key" pos="1 -3 4" dir="0 0.6 -0.8" directional="true" castshadow="true"
           diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
    <!-- A plane's third size is only its render subdivision [m]: 1 m draws 72 quads instead of
         28800 at 0.05 m, the same pixels (lights are directional) for ~1 ms less per frame. -->
    <geom name="floor" type="plane" pos="1 0 -0.6" size="6 3 1" material="floor"/>
    <!-- Fixed camera that frames the report's flights, (0, 0) -> (2, 1) with the load below. -->
    <camera name="side" pos="1.0 -3.1 0.05" xyaxes="1 0 0 0 -0.09 1" fovy="35"/>

    <body name="drone" pos="0 0 0">
      <joint name="xp" type="slide" axis="1 0 0"/>
      <joint name="yp" type="slide" axis="0 0 1"/>
      <joint name="theta" type="hinge" axis="0 -1 0"/>
      <inertial pos="0 0 0" mass="0.028" diaginertia="0.001 0.001 0.001"/>
      <geom name="frame" type="box" size="0.016 0.016 0.006" material="frame" mass="0"/>
      <geom name="arm" type="capsule" fromto="-0.05 0 0.002 0.05 0 0.002" size="0.004"
            material="arm" mass="0"/>
      <geom name="motor_left" type="cylinder" pos="-0.05 0 0.006" size="0.006 0.006"
            material="frame" mass="0"/>
      <geom name="motor_right" type="cylinder" pos="0.05 0 0.006" size="0.006 0.006"
            material="frame" mass="0"/>
      <geom name="rotor_left" type="cylinder" pos="-0.05 0 0.0135" size="0.026 0.0015"
            material="rotor" mass="0"/>
      <geom name="rotor_right" type="cylinder" pos="0.05 0 0.0135" size="0.026 0.0015"
            material="rotor" mass="0"/>
      <site name="rotor_left" pos="-0.05 0 0" size="0.003"/>
      <site name="rotor_right" pos="0.05 0 0" size="0.003"/>
      <!-- The IMU at the drone's centre of mass, aligned with the body (quadmj.sensors). -->
      <site name="imu" pos="0 0 0" size="0.002" rgba="0 0 0 0"/>
      <!-- Follows the drone from the side. -->
      <camera name="track" mode="track" pos="0 -0.8 0.0175" xyaxes="1 0 0 0 0.15 1" fovy="21.35"/>

      <body name="load" pos="0 0 0">
        <joint name="alpha" type="hinge" axis="0 -1 0"/>
        <inertial pos="0 0 -0.2" mass="0.04" diaginertia="1e-12 1e-12 1e-12"/>
        <geom name="link" type="capsule" fromto="0 0 0 0 0 -0.2" size="0.0018" material="link"
              mass="0"/>
        <geom name="load" type="sphere" pos="0 0 -0.2" size="0.016" material="load" mass="0"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="Fl" site="rotor_left" gear="0 0 1 0 0 0" ctrllimited="true" ctrlrange="0 0.66708"/>
    <motor name="Fr" site="rotor_right" gear="0 0 1 0 0 0" ctrllimited="true" ctrlrange="0 0.66708"/>
  </actuator>

  <!--
    Sensors (quadmj.sensors reads them by name; quadmj adds the noise and biases):
    motion capture of the drone (its position and pitch), a body IMU at the centre of mass
    (accelerometer: specific force in the body frame, gyro: body rate), and an encoder on
    the load hinge (the angle of the link relative to the drone, alpha - theta).
  -->
  <sensor>
    <framepos name="mocap_pos" objtype="xbody" objname="drone"/>
    <jointpos name="mocap_pitch" joint="theta"/>
    <jointpos name="load_encoder" joint="alpha"/>
    <accelerometer name="imu_acc" site="imu"/>
    <gyro name="imu_gyro" site="imu"/>
  </sensor>
</mujoco>
