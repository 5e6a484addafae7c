<!--
  Franka Emika Panda, 7 DoF, written for vger_jax from Franka's published data (no meshes).

  Kinematics: the modified (Craig) Denavit-Hartenberg table of the Franka documentation
  ("Robot and interface specifications"):

    joint   a (m)     d (m)    alpha (rad)
      1     0         0.333    0
      2     0         0        -pi/2
      3     0         0.316    pi/2
      4     0.0825    0        pi/2
      5    -0.0825    0.384    -pi/2
      6     0         0        pi/2
      7     0.088     0        pi/2
   flange   0         0.107    0

  T(i-1, i) = RotX(alpha) TransX(a) RotZ(theta) TransZ(d) = Trans((a, 0, 0) + RotX(alpha) (0, 0, d))
  RotX(alpha) RotZ(theta), so each body below has pos = (a, 0, 0) + RotX(alpha) (0, 0, d),
  quat = RotX(alpha) (w, x, y, z) and a hinge about its local z.
  Joint position limits (rad) and velocity limits (rad/s) are Franka's datasheet values; the
  velocity limits are the "velocity_limit" custom numeric (MJCF has no joint attribute for them).
  The end-effector site "ee" is the hand's TCP: 0.1034 m past the flange, rotated -pi/4 about z.

  Links are capsules (collision and visual geometry only; they never collide: contype 0);
  masses are approximate link masses (Gaz et al. 2019), inertias follow from the capsules.
  Sites named "sphere_*" are the collision spheres whose clearance the controller and the
  metrics use; their size is the radius. The base body "base" sits at the world origin; the
  arm's pose in the scene is applied in vger_jax.arm (a parameter, not part of this file).
  Keyframe "home" is Franka's "ready" pose (TCP at (0.307, 0, 0.487) m, pointing down).
  Actuators: a position servo and a velocity servo per joint (both used by the dynamics
  rollout: ctrl = [q_ref (7), qdot_ref (7)]); gravity is compensated (gravcomp="1").
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <custom>
    <numeric name="velocity_limit" data="2.175 2.175 2.175 2.175 2.61 2.61 2.61"/>
  </custom>
  <default>
    <joint type="hinge" axis="0 0 1" armature="0.1" damping="1"/>
    <geom type="capsule" contype="0" conaffinity="0" rgba="0.92 0.92 0.95 1"/>
    <site type="sphere" rgba="1 0.3 0.2 0.3" group="3"/>
    <default class="link_sphere">
      <site type="sphere"/>
    </default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0">
      <geom name="link0" type="cylinder" fromto="0 0 0 0 0 0.14" size="0.09" mass="2.9"/>
      <body name="link1" pos="0 0 0.333" gravcomp="1">
        <joint name="joint1" range="-2.8973 2.8973"/>
        <geom name="link1" fromto="0 0 -0.19 0 0 -0.04" size="0.06" mass="4.97"/>
        <site name="sphere_1a" class="link_sphere" pos="0 0 -0.12" size="0.075"/>
        <body name="link2" pos="0 0 0" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="link2" fromto="0 0 -0.06 0 0 0.06" size="0.06" mass="0.646"/>
          <geom name="link2_arm" fromto="0 0 0 0 -0.2 0" size="0.06" mass="0.2"/>
          <site name="sphere_2a" class="link_sphere" pos="0 0 0" size="0.075"/>
          <site name="sphere_2b" class="link_sphere" pos="0 -0.14 0" size="0.065"/>
          <body name="link3" pos="0 -0.316 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
            <joint name="joint3" range="-2.8973 2.8973"/>
            <geom name="link3" fromto="0 0 -0.14 0 0 0" size="0.055" mass="3.228"/>
            <geom name="link3_elbow" fromto="0 0 0 0.0825 0 0" size="0.055" mass="0.2"/>
            <site name="sphere_3a" class="link_sphere" pos="0 0 -0.08" size="0.065"/>
            <body name="link4" pos="0.0825 0 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4" fromto="0 0 -0.06 0 0 0.06" size="0.055" mass="3.587"/>
              <geom name="link4_arm" fromto="0 0 0 -0.0825 0.1 0" size="0.055" mass="0.2"/>
              <site name="sphere_4a" class="link_sphere" pos="0 0 0" size="0.07"/>
              <site name="sphere_4b" class="link_sphere" pos="-0.05 0.08 0" size="0.06"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
                <joint name="joint5" range="-2.8973 2.8973"/>
                <geom name="link5" fromto="0 0 -0.28 0 0 -0.02" size="0.05" mass="1.225"/>
                <geom name="link5_front" fromto="0 0.07 -0.24 0 0.07 -0.12" size="0.035" mass="0.1"/>
                <site name="sphere_5a" class="link_sphere" pos="0 0 -0.24" size="0.06"/>
                <site name="sphere_5b" class="link_sphere" pos="0 0.06 -0.17" size="0.05"/>
                <site name="sphere_5c" class="link_sphere" pos="0 0 -0.10" size="0.055"/>
                <site name="sphere_5d" class="link_sphere" pos="0 0 -0.02" size="0.06"/>
                <body name="link6" pos="0 0 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom name="link6" fromto="0 0 -0.03 0.088 0 0" size="0.05" mass="1.666"/>
                  <site name="sphere_6a" class="link_sphere" pos="0.0 0 -0.01" size="0.055"/>
                  <site name="sphere_6b" class="link_sphere" pos="0.088 0 0" size="0.055"/>
                  <body name="link7" pos="0.088 0 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                    <joint name="joint7" range="-2.8973 2.8973"/>
                    <geom name="link7" fromto="0 0 0 0 0 0.107" size="0.045" mass="0.735"/>
                    <site name="sphere_7a" class="link_sphere" pos="0 0 0.08" size="0.05"/>
                    <body name="hand" pos="0 0 0.107" quat="0.92387953 0 0 -0.38268343" gravcomp="1">
                      <geom name="hand" type="box" pos="0 0 0.03" size="0.025 0.1 0.03" mass="0.73"/>
                      <geom name="finger_left" type="box" pos="0 0.03 0.08" size="0.01 0.01 0.025" mass="0.015"/>
                      <geom name="finger_right" type="box" pos="0 -0.03 0.08" size="0.01 0.01 0.025" mass="0.015"/>
                      <site name="sphere_ha" class="link_sphere" pos="0 0.05 0.03" size="0.045"/>
                      <site name="sphere_hb" class="link_sphere" pos="0 -0.05 0.03" size="0.045"/>
                      <site name="sphere_hc" class="link_sphere" pos="0 0 0.085" size="0.035"/>
                      <site name="ee" pos="0 0 0.1034" size="0.01" rgba="0 0.6 1 1" group="2"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <keyframe>
    <key name="home" qpos="0 -0.785398163 0 -2.35619449 0 1.570796327 0.785398163"/>
  </keyframe>
  <actuator>
    <position name="pos1" joint="joint1" kp="600" ctrlrange="-2.8973 2.8973"/>
    <position name="pos2" joint="joint2" kp="600" ctrlrange="-1.7628 1.7628"/>
    <position name="pos3" joint="joint3" kp="600" ctrlrange="-2.8973 2.8973"/>
    <position name="pos4" joint="joint4" kp="600" ctrlrange="-3.0718 -0.0698"/>
    <position name="pos5" joint="joint5" kp="250" ctrlrange="-2.8973 2.8973"/>
    <position name="pos6" joint="joint6" kp="150" ctrlrange="-0.0175 3.7525"/>
    <position name="pos7" joint="joint7" kp="50" ctrlrange="-2.8973 2.8973"/>
    <velocity name="vel1" joint="joint1" kv="50" ctrlrange="-2.175 2.175"/>
    <velocity name="vel2" joint="joint2" kv="50" ctrlrange="-2.175 2.175"/>
    <velocity name="vel3" joint="joint3" kv="50" ctrlrange="-2.175 2.175"/>
    <velocity name="vel4" joint="joint4" kv="50" ctrlrange="-2.175 2.175"/>
    <velocity name="vel5" joint="joint5" kv="20" ctrlrange="-2.61 2.61"/>
    <velocity name="vel6" joint="joint6" kv="15" ctrlrange="-2.61 2.61"/>
    <velocity name="vel7" joint="joint7" kv="5" ctrlrange="-2.61 2.61"/>
  </actuator>
</mujoco>
