<!--
  Universal Robots UR5e, 6 DoF, written for vger_jax from Universal Robots' published data (no
  meshes). It also serves as the worked example of docs/ROBOTS.md (bringing your own arm).

  Kinematics: the standard Denavit-Hartenberg table of Universal Robots, "DH parameters for
  calculations of kinematics and dynamics" (universal-robots.com, support article, UR5e rows):

    joint   a (m)     d (m)    alpha (rad)   mass (kg)
      1     0         0.1625   pi/2          3.761
      2    -0.425     0        0             8.058
      3    -0.3922    0        0             2.846
      4     0         0.1333   pi/2          1.37
      5     0         0.0997   -pi/2         1.3
      6     0         0.0996   0             0.365

  Standard DH: T(i-1, i) = RotZ(theta_i) TransZ(d_i) TransX(a_i) RotX(alpha_i). Joint i turns
  about z of frame i-1, so body i sits at frame i-1 with its hinge about its local z, and the
  fixed rest of the row, TransZ(d_i) TransX(a_i) RotX(alpha_i), places body i+1 inside body i:
  pos = (a_i, 0, d_i), quat = RotX(alpha_i) = (cos(alpha_i/2), sin(alpha_i/2), 0, 0). The
  end-effector site "ee" is frame 6, the tool flange (UR's "tool0"). theta_i = q_i: UR's
  controller reports the same angles (the table has no joint offsets).

  Joint limits: the UR5e datasheet gives +-360 deg for every joint and 180 deg/s for every
  joint speed (the "velocity_limit" custom numeric, 3.1416 rad/s). The elbow gets +-180 deg
  here: with the links on the DH segments, the forearm lies on the upper arm at +-180 deg.

  Links are capsules along the DH segments (a_i, 0, d_i) and cylinders along the joint axes
  for the motor housings (visual and inertial only; they never collide: contype 0); each
  moving link's mass is the table's, split between its geoms (the fixed base's is a guess).
  Sites named "sphere_*" are the collision spheres that the controller and the metrics use
  (size = radius). The base body "base" sits at the world origin; the arm's pose in the
  scene is a parameter of vger_jax.arm.
  Keyframe "home": q = (0, -pi/2, pi/2, -pi/2, -pi/2, 0) rad, upper arm up, forearm level,
  flange at (-0.4919, -0.1333, 0.4879) m pointing down.
  Actuators: a position servo then a velocity servo per joint, ctrl = [q_ref (6), qdot_ref (6)],
  for the MJX dynamics rollout; gravity is compensated (gravcomp="1").
-->
<mujoco model="ur5e">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <custom>
    <numeric name="velocity_limit" data="3.1416 3.1416 3.1416 3.1416 3.1416 3.1416"/>
  </custom>
  <default>
    <joint type="hinge" axis="0 0 1" armature="0.1" damping="1"/>
    <geom type="capsule" contype="0" conaffinity="0" rgba="0.75 0.78 0.82 1"/>
    <site type="sphere" rgba="1 0.3 0.2 0.3" group="3"/>
    <default class="housing">
      <geom type="cylinder" rgba="0.35 0.55 0.75 1"/>
    </default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0">
      <geom name="base" class="housing" fromto="0 0 0 0 0 0.06" size="0.075" mass="4.0"/>
      <body name="shoulder_link" pos="0 0 0" gravcomp="1">
        <joint name="shoulder_pan" range="-6.2832 6.2832"/>
        <geom name="shoulder_column" fromto="0 0 0.06 0 0 0.1625" size="0.06" mass="3.761"/>
        <site name="sphere_1a" pos="0 0 0.11" size="0.075"/>
        <body name="upper_arm_link" pos="0 0 0.1625" quat="0.70710678 0.70710678 0 0" gravcomp="1">
          <joint name="shoulder_lift" range="-6.2832 6.2832"/>
          <geom name="shoulder_housing" class="housing" fromto="0 0 -0.07 0 0 0.07" size="0.06" mass="1.5"/>
          <geom name="upper_arm" fromto="0 0 0 -0.425 0 0" size="0.054" mass="6.558"/>
          <site name="sphere_2a" pos="0 0 0" size="0.075"/>
          <site name="sphere_2b" pos="-0.11 0 0" size="0.06"/>
          <site name="sphere_2c" pos="-0.22 0 0" size="0.06"/>
          <site name="sphere_2d" pos="-0.33 0 0" size="0.06"/>
          <body name="forearm_link" pos="-0.425 0 0" gravcomp="1">
            <joint name="elbow" range="-3.1416 3.1416"/>
            <geom name="elbow_housing" class="housing" fromto="0 0 -0.06 0 0 0.06" size="0.05" mass="0.8"/>
            <geom name="forearm" fromto="0 0 0 -0.3922 0 0" size="0.04" mass="2.046"/>
            <site name="sphere_3a" pos="0 0 0" size="0.065"/>
            <site name="sphere_3b" pos="-0.10 0 0" size="0.05"/>
            <site name="sphere_3c" pos="-0.20 0 0" size="0.05"/>
            <site name="sphere_3d" pos="-0.30 0 0" size="0.05"/>
            <body name="wrist_1_link" pos="-0.3922 0 0" gravcomp="1">
              <joint name="wrist_1" range="-6.2832 6.2832"/>
              <geom name="wrist_1" class="housing" fromto="0 0 -0.03 0 0 0.1333" size="0.04" mass="1.37"/>
              <site name="sphere_4a" pos="0 0 0" size="0.05"/>
              <site name="sphere_4b" pos="0 0 0.09" size="0.05"/>
              <body name="wrist_2_link" pos="0 0 0.1333" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                <joint name="wrist_2" range="-6.2832 6.2832"/>
                <geom name="wrist_2" class="housing" fromto="0 0 -0.04 0 0 0.0997" size="0.04" mass="1.3"/>
                <site name="sphere_5a" pos="0 0 0.06" size="0.05"/>
                <body name="wrist_3_link" pos="0 0 0.0997" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
                  <joint name="wrist_3" range="-6.2832 6.2832"/>
                  <geom name="wrist_3" class="housing" fromto="0 0 -0.04 0 0 0.0996" size="0.038" mass="0.365"/>
                  <site name="sphere_6a" pos="0 0 0.05" size="0.045"/>
                  <site name="ee" pos="0 0 0.0996" size="0.01" rgba="0 0.6 1 1" group="2"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <keyframe>
    <key name="home" qpos="0 -1.570796327 1.570796327 -1.570796327 -1.570796327 0"/>
  </keyframe>
  <actuator>
    <position name="pos_shoulder_pan" joint="shoulder_pan" kp="1000" ctrlrange="-6.2832 6.2832"/>
    <position name="pos_shoulder_lift" joint="shoulder_lift" kp="1000" ctrlrange="-6.2832 6.2832"/>
    <position name="pos_elbow" joint="elbow" kp="800" ctrlrange="-3.1416 3.1416"/>
    <position name="pos_wrist_1" joint="wrist_1" kp="200" ctrlrange="-6.2832 6.2832"/>
    <position name="pos_wrist_2" joint="wrist_2" kp="200" ctrlrange="-6.2832 6.2832"/>
    <position name="pos_wrist_3" joint="wrist_3" kp="100" ctrlrange="-6.2832 6.2832"/>
    <velocity name="vel_shoulder_pan" joint="shoulder_pan" kv="60" ctrlrange="-3.1416 3.1416"/>
    <velocity name="vel_shoulder_lift" joint="shoulder_lift" kv="60" ctrlrange="-3.1416 3.1416"/>
    <velocity name="vel_elbow" joint="elbow" kv="40" ctrlrange="-3.1416 3.1416"/>
    <velocity name="vel_wrist_1" joint="wrist_1" kv="10" ctrlrange="-3.1416 3.1416"/>
    <velocity name="vel_wrist_2" joint="wrist_2" kv="10" ctrlrange="-3.1416 3.1416"/>
    <velocity name="vel_wrist_3" joint="wrist_3" kv="5" ctrlrange="-3.1416 3.1416"/>
  </actuator>
</mujoco>
