<!--
  CLEVR-Play scene for igoal (re-implemented after CLEVR-Robot, not copied).
  The contract (state layout, units, what one env step does) is kernels/README.md.

  Everything moves in the horizontal plane: each body has two slide joints (x then y)
  and no other degree of freedom, so qpos = qvel-sized = 12 numbers (player first,
  then red, blue, green, purple, cyan) and qpos is the world x/y of each centre.
  All centres sit at one height (the spheres' equator, z = -0.325 + 0.13) so that
  every contact normal is horizontal; the table is drawn but does not collide.
-->
<mujoco model="clevr_play">
  <compiler angle="radian" autolimits="true"/>
  <!-- Warm start is disabled so that a substep is a pure function of (qpos, qvel):
       a kernel call then depends on nothing but its inputs, and splitting one call
       into two gives bit-identical results. ls_iterations is set explicitly
       (MuJoCo Warp warns at its own lower default). -->
  <option timestep="0.01" integrator="Euler" cone="pyramidal" solver="Newton"
          iterations="50" ls_iterations="50" tolerance="1e-10">
    <flag warmstart="disable"/>
  </option>
  <size memory="1M"/>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <!-- Frictionless contacts (condim 1): bodies cannot rotate, so tangential contact
         friction would only make touching spheres stick; rolling resistance is the
         joints' viscous damping instead. -->
    <geom condim="1" contype="1" conaffinity="1" solref="0.02 1" solimp="0.9 0.95 0.001"/>
    <default class="wall">
      <geom type="plane" size="2 2 0.1" rgba="0.6 0.6 0.6 0.15"/>
    </default>
    <default class="object">
      <!-- mass 1 kg, damping 4 N s/m: velocity time constant 0.25 s, so a pushed object
           comes to rest (speed < 1% of its start) within about 1.2 s = 12 env steps. -->
      <joint type="slide" damping="4" armature="0" frictionloss="0" limited="false"/>
      <geom type="sphere" size="0.13" mass="1"/>
    </default>
    <default class="player">
      <!-- mass 1 kg, damping 2 N s/m: time constant 0.5 s (speed x0.82 per env step
           with no action). -->
      <joint type="slide" damping="2" armature="0" frictionloss="0" limited="false"/>
      <geom type="sphere" size="0.05" mass="1" rgba="0.95 0.95 0.95 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0.2 2" dir="0 0 -1" directional="true"/>
    <camera name="top" pos="0 0.2 2.2" xyaxes="1 0 0 0 1 0"/>
    <!-- Table top at z = -0.325 (visual only). -->
    <geom name="table" type="plane" pos="0 0.2 -0.325" size="1 0.8 0.05"
          rgba="0.8 0.75 0.7 1" contype="0" conaffinity="0"/>
    <!-- Walls: object centres (radius 0.13) stay in x in [-0.6, 0.6], y in [-0.3, 0.7];
         the planes therefore lie 0.13 outside that box: x = -0.73 / 0.73,
         y = -0.43 / 0.83. The player (radius 0.05) is confined to
         x in [-0.68, 0.68], y in [-0.38, 0.78]. A plane's normal is its local +z. -->
    <geom name="wall_west"  class="wall" pos="-0.73 0.2 0" zaxis="1 0 0"/>
    <geom name="wall_east"  class="wall" pos="0.73 0.2 0"  zaxis="-1 0 0"/>
    <geom name="wall_south" class="wall" pos="0 -0.43 0"   zaxis="0 1 0"/>
    <geom name="wall_north" class="wall" pos="0 0.83 0"    zaxis="0 -1 0"/>

    <body name="player" pos="0 0 -0.195" childclass="player">
      <joint name="player_x" axis="1 0 0"/>
      <joint name="player_y" axis="0 1 0"/>
      <geom name="player"/>
    </body>
    <body name="red" pos="0 0 -0.195" childclass="object">
      <joint name="red_x" axis="1 0 0"/>
      <joint name="red_y" axis="0 1 0"/>
      <geom name="red" rgba="0.87 0.16 0.16 1"/>
    </body>
    <body name="blue" pos="0 0 -0.195" childclass="object">
      <joint name="blue_x" axis="1 0 0"/>
      <joint name="blue_y" axis="0 1 0"/>
      <geom name="blue" rgba="0.16 0.3 0.87 1"/>
    </body>
    <body name="green" pos="0 0 -0.195" childclass="object">
      <joint name="green_x" axis="1 0 0"/>
      <joint name="green_y" axis="0 1 0"/>
      <geom name="green" rgba="0.11 0.62 0.2 1"/>
    </body>
    <body name="purple" pos="0 0 -0.195" childclass="object">
      <joint name="purple_x" axis="1 0 0"/>
      <joint name="purple_y" axis="0 1 0"/>
      <geom name="purple" rgba="0.5 0.16 0.75 1"/>
    </body>
    <body name="cyan" pos="0 0 -0.195" childclass="object">
      <joint name="cyan_x" axis="1 0 0"/>
      <joint name="cyan_y" axis="0 1 0"/>
      <geom name="cyan" rgba="0.16 0.82 0.82 1"/>
    </body>
  </worldbody>

  <!-- A layout that satisfies the reset rule (centres >= 0.36 apart), for tests/demos. -->
  <keyframe>
    <key name="demo" qpos="0 -0.2  -0.4 0.0  0.0 0.3  0.4 0.0  -0.4 0.5  0.4 0.5"/>
  </keyframe>
</mujoco>
