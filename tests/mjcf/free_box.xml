<mujoco model="free_box">
  <option timestep="0.005" integrator="implicitfast"/>
  <worldbody>
    <geom name="floor" type="plane" size="10 10 0.1"/>
    <body name="box" pos="0 0 0.3">
      <freejoint name="root"/>
      <geom type="box" size="0.2 0.1 0.05" mass="1"/>
      <body name="flap" pos="0.2 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0" range="-60 60" damping="0.05"/>
        <geom type="box" pos="0.1 0 0" size="0.1 0.08 0.01" mass="0.2"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="hinge" gear="1" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
