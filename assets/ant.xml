<!--
  hrl Ant, gear 150. Authored for hrl from the published facts of Gymnasium's Ant-v5 model
  (same bodies, joints, ranges, actuators, defaults, options and integrator), so that the same
  initial state and controls give the same trajectory as Gymnasium Ant-v5 on MuJoCo 3.17.0.
  The visual parts (skybox, textures, materials, light, the torso's `track` camera) are
  Gymnasium's too, so that frames compare with Ant-v5's `render()`; they do not affect physics.
  The offscreen buffer (visual/global) is as large as hrl_sim::MAX_FRAME_SIDE.

  Units: metres, radians in the compiled model (ranges below are in degrees).
  Environment step = 5 physics steps of 0.01 s (frame_skip 5, dt 0.05 s), RK4.
  hrl-sim inserts arena wall boxes (world-body geoms) at the marker after the floor, and builds
  the gear-30 variant (assets/ant_gear30.xml) by changing every motor's gear.
-->
<mujoco model="hrl_ant">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option integrator="RK4" timestep="0.01"/>
  <default>
    <!-- Leg joints: limited hinges with armature and damping 1 (the root joint overrides). -->
    <joint armature="1" damping="1" limited="true"/>
    <!-- Ant geoms collide with the floor and walls (conaffinity 1) but never with each other. -->
    <geom conaffinity="0" condim="3" density="5.0" friction="1 0.5 0.5" margin="0.01" rgba="0.8 0.6 0.4 1"/>
  </default>
  <visual>
    <global offwidth="1024" offheight="1024"/>
  </visual>
  <asset>
    <texture type="skybox" builtin="gradient" width="100" height="100" rgb1="1 1 1" rgb2="0 0 0"/>
    <texture name="texgeom" type="cube" builtin="flat" width="127" height="1278" mark="cross" markrgb="1 1 1" random="0.01" rgb1="0.8 0.6 0.4" rgb2="0.8 0.6 0.4"/>
    <texture name="texplane" type="2d" builtin="checker" width="100" height="100" rgb1="0 0 0" rgb2="0.8 0.8 0.8"/>
    <material name="MatPlane" texture="texplane" texrepeat="60 60" reflectance="0.5" shininess="1" specular="1"/>
    <material name="geom" texture="texgeom" texuniform="true"/>
  </asset>
  <worldbody>
    <light pos="0 0 1.3" dir="-0 0 -1.3" directional="true" cutoff="100" exponent="1" diffuse="1 1 1" specular=".1 .1 .1"/>
    <geom name="floor" type="plane" pos="0 0 0" size="40 40 40" conaffinity="1" condim="3" material="MatPlane" rgba="0.8 0.9 0.8 1"/>
    <!-- hrl:arena -->
    <body name="torso" pos="0 0 0.75">
      <camera name="track" mode="trackcom" pos="0 -3 0.3" xyaxes="1 0 0 0 0 1"/>
      <geom name="torso_geom" type="sphere" pos="0 0 0" size="0.25"/>
      <joint name="root" type="free" pos="0 0 0" armature="0" damping="0" limited="false" margin="0.01"/>
      <!-- Leg 1: front left (+x, +y). -->
      <body name="front_left_leg" pos="0 0 0">
        <geom name="aux_1_geom" type="capsule" fromto="0 0 0 0.2 0.2 0" size="0.08"/>
        <body name="aux_1" pos="0.2 0.2 0">
          <joint name="hip_1" type="hinge" pos="0 0 0" axis="0 0 1" range="-30 30"/>
          <geom name="left_leg_geom" type="capsule" fromto="0 0 0 0.2 0.2 0" size="0.08"/>
          <body name="front_left_foot" pos="0.2 0.2 0">
            <joint name="ankle_1" type="hinge" pos="0 0 0" axis="-1 1 0" range="30 70"/>
            <geom name="left_ankle_geom" type="capsule" fromto="0 0 0 0.4 0.4 0" size="0.08"/>
          </body>
        </body>
      </body>
      <!-- Leg 2: front right (-x, +y). -->
      <body name="front_right_leg" pos="0 0 0">
        <geom name="aux_2_geom" type="capsule" fromto="0 0 0 -0.2 0.2 0" size="0.08"/>
        <body name="aux_2" pos="-0.2 0.2 0">
          <joint name="hip_2" type="hinge" pos="0 0 0" axis="0 0 1" range="-30 30"/>
          <geom name="right_leg_geom" type="capsule" fromto="0 0 0 -0.2 0.2 0" size="0.08"/>
          <body name="front_right_foot" pos="-0.2 0.2 0">
            <joint name="ankle_2" type="hinge" pos="0 0 0" axis="1 1 0" range="-70 -30"/>
            <geom name="right_ankle_geom" type="capsule" fromto="0 0 0 -0.4 0.4 0" size="0.08"/>
          </body>
        </body>
      </body>
      <!-- Leg 3: back left (-x, -y). -->
      <body name="back_leg" pos="0 0 0">
        <geom name="aux_3_geom" type="capsule" fromto="0 0 0 -0.2 -0.2 0" size="0.08"/>
        <body name="aux_3" pos="-0.2 -0.2 0">
          <joint name="hip_3" type="hinge" pos="0 0 0" axis="0 0 1" range="-30 30"/>
          <geom name="back_leg_geom" type="capsule" fromto="0 0 0 -0.2 -0.2 0" size="0.08"/>
          <body name="back_foot" pos="-0.2 -0.2 0">
            <joint name="ankle_3" type="hinge" pos="0 0 0" axis="-1 1 0" range="-70 -30"/>
            <geom name="third_ankle_geom" type="capsule" fromto="0 0 0 -0.4 -0.4 0" size="0.08"/>
          </body>
        </body>
      </body>
      <!-- Leg 4: back right (+x, -y). -->
      <body name="right_back_leg" pos="0 0 0">
        <geom name="aux_4_geom" type="capsule" fromto="0 0 0 0.2 -0.2 0" size="0.08"/>
        <body name="aux_4" pos="0.2 -0.2 0">
          <joint name="hip_4" type="hinge" pos="0 0 0" axis="0 0 1" range="-30 30"/>
          <geom name="rightback_leg_geom" type="capsule" fromto="0 0 0 0.2 -0.2 0" size="0.08"/>
          <body name="right_back_foot" pos="0.2 -0.2 0">
            <joint name="ankle_4" type="hinge" pos="0 0 0" axis="1 1 0" range="30 70"/>
            <geom name="fourth_ankle_geom" type="capsule" fromto="0 0 0 0.4 -0.4 0" size="0.08"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <!-- Action order (Gymnasium's): hip_4, ankle_4, hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3.
       Controls are clamped by MuJoCo to [-1, 1]. -->
  <actuator>
    <motor joint="hip_4" ctrllimited="true" ctrlrange="-1 1" gear="150"/>
    <motor joint="ankle_4" ctrllimited="true" ctrlrange="-1 1" gear="150"/>
    <motor joint="hip_1" ctrllimited="true" ctrlrange="-1 1" gear="150"/>
    <motor joint="ankle_1" ctrllimited="true" ctrlrange="-1 1" gear="150"/>
    <motor joint="hip_2" ctrllimited="true" ctrlrange="-1 1" gear="150"/>
    <motor joint="ankle_2" ctrllimited="true" ctrlrange="-1 1" gear="150"/>
    <motor joint="hip_3" ctrllimited="true" ctrlrange="-1 1" gear="150"/>
    <motor joint="ankle_3" ctrllimited="true" ctrlrange="-1 1" gear="150"/>
  </actuator>
</mujoco>
