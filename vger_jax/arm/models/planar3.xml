<!--
  A planar 3-link arm for fast tests: hinges about the world z axis, links along local x of
  lengths 0.40, 0.30 and 0.20 m (reach 0.90 m), moving in the plane z = 0 of its base frame.
  Joint position limits (rad) are the ranges below; velocity limits (rad/s) are the
  "velocity_limit" custom numeric. The end-effector site "ee" is the tip of link 3; sites
  named "sphere_*" are collision spheres (size = radius). Gravity acts along -z, normal to
  the plane, so it exerts no joint torque. Keyframe "home": q = (0.3, 0.9, 0.9) rad.
  Actuators: ctrl = [q_ref (3), qdot_ref (3)].
-->
<mujoco model="planar3">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <custom>
    <numeric name="velocity_limit" data="2.0 2.5 3.0"/>
  </custom>
  <default>
    <joint type="hinge" axis="0 0 1" armature="0.02" damping="0.1"/>
    <geom type="capsule" contype="0" conaffinity="0" size="0.03" rgba="0.92 0.92 0.95 1"/>
    <site type="sphere" rgba="1 0.3 0.2 0.3" group="3"/>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0">
      <geom name="base" type="cylinder" fromto="0 0 -0.05 0 0 0.0" size="0.06" mass="1"/>
      <body name="link1" pos="0 0 0">
        <joint name="joint1" range="-2.8 2.8"/>
        <geom name="link1" fromto="0 0 0 0.4 0 0" mass="1.0"/>
        <site name="sphere_1a" pos="0.15 0 0" size="0.04"/>
        <site name="sphere_1b" pos="0.30 0 0" size="0.04"/>
        <body name="link2" pos="0.4 0 0">
          <joint name="joint2" range="-2.6 2.6"/>
          <geom name="link2" fromto="0 0 0 0.3 0 0" mass="0.7"/>
          <site name="sphere_2a" pos="0.0 0 0" size="0.04"/>
          <site name="sphere_2b" pos="0.15 0 0" size="0.04"/>
          <body name="link3" pos="0.3 0 0">
            <joint name="joint3" range="-2.6 2.6"/>
            <geom name="link3" fromto="0 0 0 0.2 0 0" mass="0.4"/>
            <site name="sphere_3a" pos="0.0 0 0" size="0.035"/>
            <site name="sphere_3b" pos="0.12 0 0" size="0.035"/>
            <site name="ee" pos="0.2 0 0" size="0.01" rgba="0 0.6 1 1" group="2"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <keyframe>
    <key name="home" qpos="0.3 0.9 0.9"/>
  </keyframe>
  <actuator>
    <position name="pos1" joint="joint1" kp="200" ctrlrange="-2.8 2.8"/>
    <position name="pos2" joint="joint2" kp="120" ctrlrange="-2.6 2.6"/>
    <position name="pos3" joint="joint3" kp="60" ctrlrange="-2.6 2.6"/>
    <velocity name="vel1" joint="joint1" kv="20" ctrlrange="-2.0 2.0"/>
    <velocity name="vel2" joint="joint2" kv="12" ctrlrange="-2.5 2.5"/>
    <velocity name="vel3" joint="joint3" kv="6" ctrlrange="-3.0 3.0"/>
  </actuator>
</mujoco>
