<!--
  Franka Emika Panda arm + hand, authored for VITaL Lab from published facts.

  Kinematics: Franka's published Denavit-Hartenberg parameters (d1 0.333, d3 0.316, a4 0.0825,
    a5 -0.0825, d5 0.384, a7 0.088, flange 0.107 m; hand rotated -45 deg about the flange axis,
    fingers 0.0584 m and TCP 0.1034 m from the flange).
  Joint limits and torque limits: Franka datasheet (87 Nm joints 1-4, 12 Nm joints 5-7).
  Link masses, centres of mass and inertia tensors: the identified values published with franka_ros
    (Gaz et al., "Dynamic identification of the Franka Emika Panda robot with retrieval of feasible
    parameters", RA-L 2019), as also used by dm-robotics-panda; joint damping and friction from the
    same identification.
  Deviations from the source models:
    - Visual and collision geometry are primitives (capsules and boxes, ~1% of the 126k faces of the
      packaged meshes) so that six cameras render fast on a CPU rasteriser.
    - Arm links collide with nothing (the lab's tasks never need self- or table collision of the arm);
      the hand and fingers collide with the props.
    - Joints are driven by torque motors (the Cartesian impedance controller computes torques).
    - The gripper is one force-limited position actuator on the finger-width tendon (ctrl in metres
      of opening, 0 to 0.08), standing in for the Franka Hand's grasp action.
    - Finger pads are flat 18 x 22 mm boxes; the left one carries the GelSight gel and, behind it, the
      orthographic camera that the tactile model renders depth with (sim_bridge/gelsight.py).
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="panda">
      <joint armature="0.1"/>
      <motor ctrlrange="-87 87"/>
      <default class="arm_visual">
        <geom type="capsule" contype="0" conaffinity="0" group="2" material="panda_white" mass="0"/>
      </default>
      <default class="finger_pad">
        <!-- collision bits 1 (props) and 2 (features that only the pads feel, e.g. grip ridges) -->
        <geom type="box" group="1" friction="1.2 0.01 0.001" solref="0.002 1" solimp="0.95 0.99 0.001"
              condim="4" material="panda_dark" mass="0" contype="3" conaffinity="3"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="panda_white" rgba="0.92 0.92 0.92 1" specular="0.3" shininess="0.4"/>
    <material name="panda_dark" rgba="0.18 0.18 0.2 1" specular="0.2"/>
    <material name="gel" rgba="0.75 0.78 0.82 1" specular="0.5"/>
  </asset>

  <worldbody>
    <body name="link0" childclass="panda">
      <inertial pos="-0.041018 -0.00014 0.049974" mass="0.629769"
                fullinertia="0.00315 0.00388 0.004285 8.2904e-07 0.00015 8.2299e-06"/>
      <geom class="arm_visual" type="cylinder" pos="-0.04 0 0.07" size="0.075 0.07"/>
      <body name="link1" pos="0 0 0.333">
        <inertial pos="0.003875 0.002081 -0.04762" mass="4.970684"
                  fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
        <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973" damping="0.0665" frictionloss="0.245"/>
        <geom class="arm_visual" fromto="0 0 -0.19 0 0 -0.02" size="0.06"/>
        <body name="link2" quat="1 -1 0 0">
          <inertial pos="-0.003141 -0.02872 0.003495" mass="0.646926"
                    fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" axis="0 0 1" range="-1.7628 1.7628" damping="0.1987" frictionloss="0.1523"/>
          <geom class="arm_visual" fromto="0 0 -0.06 0 0 0.06" size="0.06"/>
          <geom class="arm_visual" fromto="0 0 0 0 -0.2 0" size="0.06"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <inertial pos="0.027518 0.039252 -0.066502" mass="3.228604"
                      fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973" damping="0.0399" frictionloss="0.1827"/>
            <geom class="arm_visual" fromto="0 0 -0.12 0 0 -0.01" size="0.055"/>
            <geom class="arm_visual" fromto="0.0825 0 -0.05 0.0825 0 0.05" size="0.055"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <inertial pos="-0.05317 0.104419 0.027454" mass="3.587895"
                        fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" axis="0 0 1" range="-3.0718 -0.0698" damping="0.2257" frictionloss="0.3591"/>
              <geom class="arm_visual" fromto="-0.0825 0.1 0 -0.0825 0.3 0" size="0.05"/>
              <geom class="arm_visual" fromto="0 0 0 -0.0825 0.1 0" size="0.05"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <inertial pos="-0.011953 0.041065 -0.038437" mass="1.225946"
                          fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973" damping="0.1023" frictionloss="0.2669"/>
                <geom class="arm_visual" fromto="0 0.06 -0.12 0 0.06 -0.02" size="0.035"/>
                <geom class="arm_visual" fromto="0 0 -0.05 0 0 0.04" size="0.055"/>
                <body name="link6" quat="1 1 0 0">
                  <inertial pos="0.060149 -0.014117 -0.010517" mass="1.666555"
                            fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" axis="0 0 1" range="-0.0175 3.7525" damping="0.05" frictionloss="0.1658"/>
                  <geom class="arm_visual" fromto="0 0 -0.03 0 0 0.03" size="0.05"/>
                  <geom class="arm_visual" fromto="0 0 0 0.088 0 0" size="0.045"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                    <inertial pos="0.010517 -0.004252 0.061597" mass="0.735522"
                              fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                    <joint name="joint7" axis="0 0 1" range="-2.8973 2.8973" damping="0.0638" frictionloss="0.1"/>
                    <geom class="arm_visual" fromto="0 0 -0.02 0 0 0.08" size="0.045"/>
                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834">
                      <inertial pos="-0.01 0 0.03" mass="0.73" diaginertia="0.001 0.0025 0.0017"/>
                      <geom class="arm_visual" type="box" pos="0 0 0.03" size="0.025 0.1 0.028"/>
                      <geom class="arm_visual" type="cylinder" pos="0 0 0.005" size="0.045 0.005"/>
                      <site name="tcp" pos="0 0 0.1034" size="0.004" rgba="1 0 0 0.5" group="4"/>
                      <camera name="wrist" pos="0.075 0 0.03" xyaxes="0 1 0 0.864 0 0.504" fovy="70"/>
                      <geom class="arm_visual" type="box" pos="0.06 0 0.03" size="0.012 0.045 0.013" material="panda_dark"/>
                      <body name="left_finger" pos="0 0 0.0584">
                        <inertial pos="0 0.01 0.03" mass="0.015" diaginertia="2.375e-06 2.375e-06 7.5e-07"/>
                        <joint name="finger_left" type="slide" axis="0 1 0" range="0 0.04" damping="20" armature="0.05"/>
                        <geom class="arm_visual" type="box" pos="0 0.01 0.024" size="0.011 0.008 0.022" material="panda_dark"/>
                        <geom name="left_pad" class="finger_pad" pos="0 0.001 0.034" size="0.009 0.001 0.011" material="gel"/>
                        <site name="left_pad" pos="0 0 0.034" size="0.002" group="4"/>
                        <!-- GelSight Mini: orthographic camera 30 mm behind the gel looking at it; image
                             240 x 320 px at 0.0634 mm (15.2 x 20.3 mm), columns along the finger -->
                        <camera name="gelsight" pos="0 0.03 0.034" xyaxes="0 0 1 1 0 0" orthographic="true" fovy="0.015216"/>
                      </body>
                      <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1">
                        <inertial pos="0 0.01 0.03" mass="0.015" diaginertia="2.375e-06 2.375e-06 7.5e-07"/>
                        <joint name="finger_right" type="slide" axis="0 1 0" range="0 0.04" damping="20" armature="0.05"/>
                        <geom class="arm_visual" type="box" pos="0 0.01 0.024" size="0.011 0.008 0.022" material="panda_dark"/>
                        <geom name="right_pad" class="finger_pad" pos="0 0.001 0.034" size="0.009 0.001 0.011"/>
                        <site name="right_pad" pos="0 0 0.034" size="0.002" group="4"/>
                      </body>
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

  <equality>
    <joint name="finger_coupling" joint1="finger_left" joint2="finger_right" solimp="0.95 0.99 0.001" solref="0.005 1"/>
  </equality>

  <tendon>
    <fixed name="finger_width">
      <joint joint="finger_left" coef="1"/>
      <joint joint="finger_right" coef="1"/>
    </fixed>
  </tendon>

  <actuator>
    <motor name="joint1" joint="joint1" ctrlrange="-87 87"/>
    <motor name="joint2" joint="joint2" ctrlrange="-87 87"/>
    <motor name="joint3" joint="joint3" ctrlrange="-87 87"/>
    <motor name="joint4" joint="joint4" ctrlrange="-87 87"/>
    <motor name="joint5" joint="joint5" ctrlrange="-12 12"/>
    <motor name="joint6" joint="joint6" ctrlrange="-12 12"/>
    <motor name="joint7" joint="joint7" ctrlrange="-12 12"/>
    <!-- width servo: force = 10 kN/m * (ctrl - width) - 100 Ns/m * d(width), limited to 40 N, so a
         grasp (ctrl 0 on anything wider than 4 mm) squeezes with the full 40 N like the Franka Hand's
         force-controlled grasp -->
    <general name="gripper" tendon="finger_width" ctrlrange="0 0.08" forcerange="-40 40"
             gainprm="10000" biastype="affine" biasprm="0 -10000 -100"/>
  </actuator>
</mujoco>
