<mujoco model="ball_joint">
  <option timestep="0.005"/>
  <worldbody>
    <body name="bob" pos="0 0 1">
      <joint name="ball" type="ball" damping="0.05"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.03" mass="0.5"/>
      <geom type="sphere" pos="0 0 -0.5" size="0.06" mass="1"/>
    </body>
  </worldbody>
</mujoco>
