<!--
  Kinova Gen3 7-DOF arm (no gripper), written for demospace from the published Gen3 facts:
  joint frames, link masses, centres of mass and inertia tensors as in Kinova's own URDF
  (ros_kortex, gen3 7dof, "bracelet with vision" link), joint ranges from the Gen3 user guide
  (joints 2, 4 and 6 limited; 1, 3, 5 and 7 turn without limit). Rotations are exact
  multiples of pi/2 (the URDF rounds pi to 3.1416). Geoms are capsules for drawing and
  collision only; they carry no mass (inertial elements give the dynamics).
  Collision geometry: every link capsule and the table (a plane at the base's mounting
  height, z = 0) have contype = conaffinity = 1, so MuJoCo finds self-collisions (bodies that
  are not parent and child) and link-table contacts; the base is excluded from the table it
  stands on. Contacts are switched off for the dynamics (flag contact="disable"): simulation
  and inverse dynamics never feel them; demospace's collision checker (collision.py) turns
  them on in its own copy of the model.
  "flange" is the tool interface (URDF end_effector_link, 0.061525 m below joint 7);
  demospace adds the tool (fork) site in code at a configurable transform from it.
-->
<mujoco model="kinova_gen3">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" axis="0 0 1" damping="0" armature="0" frictionloss="0"/>
    <geom type="capsule" density="0" rgba="0.75 0.75 0.78 1" contype="1" conaffinity="1"/>
    <site size="0.01" rgba="1 0.3 0.2 1"/>
  </default>
  <worldbody>
    <light pos="0 -1 2" dir="0 0.5 -1"/>
    <geom name="table" type="plane" size="2 2 0.1" rgba="0.9 0.9 0.9 1"/>
    <body name="base_link" pos="0 0 0">
      <inertial pos="-0.000648 -0.000166 0.084487" mass="1.697"
                fullinertia="0.004622 0.004495 0.002079 9e-06 6e-05 9e-06"/>
      <geom name="base_link" fromto="0 0 0 0 0 0.15" size="0.05"/>
      <body name="shoulder_link" pos="0 0 0.15643" quat="0 1 0 0">
        <inertial pos="-2.3e-05 -0.010364 -0.07336" mass="1.3773"
                  fullinertia="0.00457 0.004831 0.001409 1e-06 2e-06 0.000448"/>
        <joint name="joint_1"/>
        <geom name="shoulder_link" fromto="0 0 0 0 0 -0.128" size="0.046"/>
        <body name="half_arm_1_link" pos="0 0.005375 -0.12838" quat="0.7071067811865476 0.7071067811865476 0 0">
          <inertial pos="-4.4e-05 -0.09958 -0.013278" mass="1.1636"
                    fullinertia="0.011088 0.001072 0.011255 5e-06 0 -0.000691"/>
          <joint name="joint_2" range="-2.2497294 2.2497294"/>
          <geom name="half_arm_1_link" fromto="0 0 0 0 -0.21 0" size="0.045"/>
          <body name="half_arm_2_link" pos="0 -0.21038 -0.006375" quat="0.7071067811865476 -0.7071067811865476 0 0">
            <inertial pos="-4.4e-05 -0.006641 -0.117892" mass="1.1636"
                      fullinertia="0.010932 0.011127 0.001043 0 -7e-06 0.000606"/>
            <joint name="joint_3"/>
            <geom name="half_arm_2_link" fromto="0 0 0 0 0 -0.21" size="0.045"/>
            <body name="forearm_link" pos="0 0.006375 -0.21038" quat="0.7071067811865476 0.7071067811865476 0 0">
              <inertial pos="-1.8e-05 -0.075478 -0.015006" mass="0.9302"
                        fullinertia="0.008147 0.000631 0.008316 -1e-06 0 -0.0005"/>
              <joint name="joint_4" range="-2.5795966 2.5795966"/>
              <geom name="forearm_link" fromto="0 0 0 0 -0.208 0" size="0.04"/>
              <body name="spherical_wrist_1_link" pos="0 -0.20843 -0.006375" quat="0.7071067811865476 -0.7071067811865476 0 0">
                <inertial pos="1e-06 -0.009432 -0.063883" mass="0.6781"
                          fullinertia="0.001596 0.001607 0.000399 0 0 0.000256"/>
                <joint name="joint_5"/>
                <geom name="spherical_wrist_1_link" fromto="0 0 0 0 0 -0.106" size="0.035"/>
                <body name="spherical_wrist_2_link" pos="0 0.00017505 -0.10593" quat="0.7071067811865476 0.7071067811865476 0 0">
                  <inertial pos="1e-06 -0.045483 -0.00965" mass="0.6781"
                            fullinertia="0.001641 0.00041 0.001641 0 0 -0.000278"/>
                  <joint name="joint_6" range="-2.0996311 2.0996311"/>
                  <geom name="spherical_wrist_2_link" fromto="0 0 0 0 -0.106 0" size="0.035"/>
                  <body name="bracelet_link" pos="0 -0.10593 -0.00017505" quat="0.7071067811865476 -0.7071067811865476 0 0">
                    <inertial pos="-0.000281 -0.011402 -0.029798" mass="0.5006"
                              fullinertia="0.000587 0.000369 0.000609 3e-06 3e-06 0.000118"/>
                    <joint name="joint_7"/>
                    <geom name="bracelet_link" fromto="0 0 0 0 0 -0.06" size="0.04"/>
                    <site name="flange" pos="0 0 -0.061525" quat="0 1 0 0"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <exclude body1="world" body2="base_link"/>
    <!-- neighbours through the fixed base: the base capsule and the shoulder's overlap at joint 1 -->
    <exclude body1="base_link" body2="shoulder_link"/>
  </contact>
</mujoco>
