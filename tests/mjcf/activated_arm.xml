<!-- a two-link arm whose actuators have activations (a filtered motor, an integrated velocity
     servo, a muscle), and a mocap target marker: state beyond qpos and qvel, fixed scenery -->
<mujoco model="activated_arm">
  <compiler angle="radian"/>
  <option timestep="0.005"/>
  <worldbody>
    <body name="target" mocap="true" pos="0.3 0 0.2">
      <geom type="sphere" size="0.02" contype="0" conaffinity="0"/>
    </body>
    <body name="upper">
      <joint name="shoulder" type="hinge" axis="0 1 0" range="-2 2" damping="0.05"/>
      <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.02" mass="0.5"/>
      <body name="fore" pos="0.25 0 0">
        <joint name="elbow" type="hinge" axis="0 1 0" range="-2.5 2.5" damping="0.05"/>
        <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.018" mass="0.3"/>
        <site name="hand" pos="0.2 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <general name="shoulder_filter" joint="shoulder" dyntype="filter" dynprm="0.1" gainprm="3"
             ctrlrange="-1 1"/>
    <intvelocity name="elbow_servo" joint="elbow" kp="5" actrange="-2.5 2.5" ctrlrange="-3 3"/>
    <muscle name="shoulder_muscle" joint="shoulder" ctrlrange="0 1"/>
  </actuator>
  <keyframe>
    <key name="bent" qpos="0.5 -0.8" act="0.2 -0.8 0.3"/>
  </keyframe>
</mujoco>
