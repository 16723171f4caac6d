<!--
  TriFinger for the Object Reaching task (shared/REFERENCE.md section 2), built from capsules
  and boxes. Metres, radians, world z up, table top at z = 0.

  * Fixed base frame at z = 0.34, rotated -90 deg about z. Fingers at radius 0.0455 in that
    frame, rotated 0, -120, -240 deg about z. Per finger: joint 0 about (-1, 0, 0) at the base,
    joint 1 about (0, 1, 0) at (0, -0.014, 0), joint 2 about (0, 1, 0) at (0, -0.03745, -0.16),
    fingertip at (0, -0.008, -0.16) from joint 2. At zero configuration a finger points down.
  * Only finger_120 has joints. finger_0 and finger_240 are welded at the raised pose
    (-1.57, 0.074, -3.0) that the original PD-holds them at, so physics has 3 dofs.
  * Link masses are the TriFinger-Edu URDF values (0.14854, 0.14854, 0.0307, tip 0.01 kg);
    the centres of mass at the link midpoints are an assumption.
  * Cubes are mocap bodies, visual only. No geom collides with anything (contype =
    conaffinity = 0) and contacts and constraints are disabled: the fingertip centre cannot get
    lower than 0.34 - 0.3255 = 0.0145 m (the finger's full extension), so with a tip radius of
    0.0095 no part of the finger can reach the table; the PD targets lie inside the joint
    ranges, which are kept here for documentation. Finger-to-finger contacts (the original has
    self-collision) are not modelled either.
  * Torques: motors with gear 1, unclamped here: the environment computes the PD torque (kp 10,
    kd (0.1, 0.3, 0.001), clip 0.36, then CausalWorld's safety damping) and writes ctrl.
  * The camera "overview" is the task camera: looks at the origin from distance 0.6,
    yaw 0, pitch -60 deg, vertical field of view 60 deg.
-->
<mujoco model="trifinger_reaching">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable" constraint="disable"/>
  </option>
  <size nconmax="1" njmax="1"/>

  <default>
    <geom contype="0" conaffinity="0" group="0"/>
    <joint type="hinge" damping="0" armature="0" limited="true"/>
    <motor gear="1" ctrlrange="-0.36 0.36" ctrllimited="false"/>
  </default>

  <asset>
    <material name="table" rgba="0.31 0.27 0.25 1"/>
    <material name="housing" rgba="0.35 0.35 0.37 1"/>
    <material name="middle" rgba="0.55 0.55 0.57 1"/>
    <material name="lower" rgba="0.75 0.75 0.77 1"/>
    <material name="cube" rgba="1 1 1 1"/>
  </asset>

  <worldbody>
    <geom name="table" type="plane" size="0 0 0.01" pos="0 0 0" material="table"/>
    <camera name="overview" pos="0 -0.3 0.519615" xyaxes="1 0 0 0 0.866025 0.5" fovy="60"/>

    <body name="base" pos="0 0 0.34" axisangle="0 0 1 -1.570796">
      <!-- finger_0: welded at the raised pose -->
      <body name="finger_0" pos="-0.0455 0 0" axisangle="0 0 1 0">
        <body name="upper_link_0" axisangle="-1 0 0 -1.57">
          <geom name="housing_0" type="box" size="0.018 0.02 0.018" pos="0 -0.007 0" material="housing"/>
          <body name="middle_link_0" pos="0 -0.014 0" axisangle="0 1 0 0.074">
            <geom name="middle_0" type="capsule" fromto="0 0 0 0 -0.03745 -0.16" size="0.012" material="middle"/>
            <body name="lower_link_0" pos="0 -0.03745 -0.16" axisangle="0 1 0 -3.0">
              <geom name="lower_0" type="capsule" fromto="0 0 0 0 -0.008 -0.16" size="0.0095" material="lower"/>
              <site name="tip_0" pos="0 -0.008 -0.16" size="0.005"/>
            </body>
          </body>
        </body>
      </body>

      <!-- finger_120: the only moving finger -->
      <body name="finger_120" pos="0.02275 0.039404 0" axisangle="0 0 1 -2.094395">
        <body name="upper_link_120">
          <joint name="joint_0_120" axis="-1 0 0" range="-1.570796 1.570796"/>
          <inertial pos="0 -0.007 0" mass="0.14854" diaginertia="0.00003 0.00041 0.00041"/>
          <geom name="housing_120" type="box" size="0.018 0.02 0.018" pos="0 -0.007 0" material="housing"/>
          <body name="middle_link_120" pos="0 -0.014 0">
            <joint name="joint_1_120" axis="0 1 0" range="-1.570796 1.570796"/>
            <inertial pos="0 -0.018725 -0.08" mass="0.14854" diaginertia="0.00041 0.00041 0.00003"/>
            <geom name="middle_120" type="capsule" fromto="0 0 0 0 -0.03745 -0.16" size="0.012" material="middle"/>
            <body name="lower_link_120" pos="0 -0.03745 -0.16">
              <joint name="joint_2_120" axis="0 1 0" range="-3.141593 3.141593"/>
              <inertial pos="0 -0.004 -0.08" mass="0.0307" diaginertia="0.00012 0.00012 0.00001"/>
              <geom name="lower_120" type="capsule" fromto="0 0 0 0 -0.008 -0.16" size="0.0095" material="lower"/>
              <site name="tip_120" pos="0 -0.008 -0.16" size="0.005"/>
              <body name="tip_link_120" pos="0 -0.008 -0.16">
                <inertial pos="0 0 0" mass="0.01" diaginertia="1.67e-7 1.67e-7 1.67e-7"/>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- finger_240: welded at the raised pose -->
      <body name="finger_240" pos="0.02275 -0.039404 0" axisangle="0 0 1 -4.18879">
        <body name="upper_link_240" axisangle="-1 0 0 -1.57">
          <geom name="housing_240" type="box" size="0.018 0.02 0.018" pos="0 -0.007 0" material="housing"/>
          <body name="middle_link_240" pos="0 -0.014 0" axisangle="0 1 0 0.074">
            <geom name="middle_240" type="capsule" fromto="0 0 0 0 -0.03745 -0.16" size="0.012" material="middle"/>
            <body name="lower_link_240" pos="0 -0.03745 -0.16" axisangle="0 1 0 -3.0">
              <geom name="lower_240" type="capsule" fromto="0 0 0 0 -0.008 -0.16" size="0.0095" material="lower"/>
              <site name="tip_240" pos="0 -0.008 -0.16" size="0.005"/>
            </body>
          </body>
        </body>
      </body>
    </body>

    <body name="cube_0" mocap="true" pos="0.1 0 0.0325">
      <geom name="cube_0" type="box" size="0.0275 0.0275 0.0275" material="cube"/>
    </body>
    <body name="cube_1" mocap="true" pos="-0.1 0 0.0325">
      <geom name="cube_1" type="box" size="0.0275 0.0275 0.0275" material="cube"/>
    </body>
    <body name="cube_2" mocap="true" pos="0 -0.1 0.0325">
      <geom name="cube_2" type="box" size="0.0275 0.0275 0.0275" material="cube"/>
    </body>
    <body name="cube_3" mocap="true" pos="-0.07 -0.07 0.0325">
      <geom name="cube_3" type="box" size="0.0275 0.0275 0.0275" material="cube"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="motor_0_120" joint="joint_0_120"/>
    <motor name="motor_1_120" joint="joint_1_120"/>
    <motor name="motor_2_120" joint="joint_2_120"/>
  </actuator>
</mujoco>
