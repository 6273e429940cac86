<mujoco model="slider">
  <option timestep="0.005"/>
  <worldbody>
    <body name="cart">
      <joint name="x" type="slide" axis="1 0 0" range="-1 1" damping="0.5"/>
      <geom type="box" size="0.1 0.05 0.05" mass="2"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="x" gear="10" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
