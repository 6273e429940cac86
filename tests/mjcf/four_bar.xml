<!-- a four-bar linkage: a closed chain (a connect between two moving bodies) that a pose
     spread joint by joint breaks -->
<mujoco model="four_bar">
  <compiler angle="radian"/>
  <option timestep="0.002"/>
  <worldbody>
    <body name="crank" pos="0 0 0">
      <joint name="a" type="hinge" axis="0 1 0" damping="0.01"/>
      <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.01" mass="0.1"/>
      <body name="coupler" pos="0.1 0 0">
        <joint name="b" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0.2" size="0.01" mass="0.1"/>
      </body>
    </body>
    <body name="rocker" pos="0.3 0 0">
      <joint name="c" type="hinge" axis="0 1 0"/>
      <geom type="capsule" fromto="0 0 0 0.1 0 0.2" size="0.01" mass="0.1"/>
    </body>
  </worldbody>
  <equality>
    <connect body1="coupler" body2="rocker" anchor="0.3 0 0.2"/>
  </equality>
  <actuator>
    <motor joint="a" gear="1" ctrlrange="-0.5 0.5"/>
  </actuator>
</mujoco>
