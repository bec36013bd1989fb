<!--
  The VITaL lab bench: a table, the Panda on it, lights and the six cameras of the paper's setup
  (one on the wrist, four around the workspace, one overview from the top edge). Task files include
  this scene and add their props. Units: metres, kilograms, seconds. World origin: the robot base on
  the table top; x points away from the robot, z up.
-->
<mujoco model="vital_lab">
  <include file="panda.xml"/>

  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <size memory="8M"/>

  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.35 0.35 0.35" specular="0.1 0.1 0.1"/>
    <map znear="0.005" zfar="10"/>
  </visual>

  <default>
    <default class="prop">
      <geom condim="4" friction="0.9 0.01 0.001" solref="0.002 1" solimp="0.95 0.99 0.001"/>
    </default>
  </default>

  <asset>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.62 0.5 0.38" rgb2="0.58 0.46 0.35"
             width="64" height="64"/>
    <material name="table" texture="wood" texrepeat="8 8" specular="0.1"/>
    <material name="floor" rgba="0.3 0.32 0.35 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.5 -0.4 1.6" dir="0 0.3 -1" directional="true" castshadow="false"
           diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor" contype="0" conaffinity="0"/>
    <geom name="table" class="prop" type="box" pos="0.4 0 -0.025" size="0.6 0.6 0.025" material="table"/>

    <!-- Cameras aim at the work volume (objects at x 0.40-0.60, y -0.16-0.16, the arm up to 0.25 m
         above them) and frame it, as the paper's RealSense views do: 4:3 images, fields of view
         narrowed until that volume fills 30-50% of the frame (at 45-55 deg: 7-37%, and a 13 mm USB
         plug was one or two pixels wide at 48 x 64). -->
    <body name="workspace_center" pos="0.5 0 0.06"/>
    <camera name="front" pos="0.96 0 0.36" mode="targetbody" target="workspace_center" fovy="30"/>
    <camera name="left" pos="0.50 0.50 0.40" mode="targetbody" target="workspace_center" fovy="30"/>
    <camera name="right" pos="0.50 -0.50 0.40" mode="targetbody" target="workspace_center" fovy="30"/>
    <camera name="back" pos="0.16 -0.36 0.40" mode="targetbody" target="workspace_center" fovy="36"/>
    <camera name="top" pos="0.72 0 0.64" mode="targetbody" target="workspace_center" fovy="36"/>
  </worldbody>

  <keyframe>
    <!-- gripper pointing down above the workspace centre, fingers open -->
    <key name="home" qpos="0 -0.3 0 -2.2 0 1.9 0.785398 0.04 0.04"
         ctrl="0 0 0 0 0 0 0 0.08"/>
  </keyframe>
</mujoco>
