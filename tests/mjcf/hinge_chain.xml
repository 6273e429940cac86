<mujoco model="hinge_chain">
  <option timestep="0.01" integrator="RK4"/>
  <worldbody>
    <body name="a" pos="0 0 0">
      <joint name="j1" type="hinge" axis="0 1 0" damping="0.1"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.03" mass="1"/>
      <body name="b" pos="0 0 -0.4">
        <joint name="j2" type="hinge" axis="0 1 0" range="-90 90" damping="0.1"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.03" mass="1"/>
        <site name="tip" pos="0 0 -0.4"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="j1" gear="5" ctrlrange="-1 1"/>
    <motor joint="j2" gear="3"/>
  </actuator>
</mujoco>
