<!-- a free flyer on flat ground: four thrusters as site transmissions (thrust and a yaw torque), thrust up to twice its weight: a file neuroanimator was not tuned on (benchmarks/RESULTS.md, Any MuJoCo model) -->
<mujoco model="quad">
  <option timestep="0.005"/>
  <worldbody>
    <geom name="floor" type="plane" size="20 20 0.1"/>
    <body name="frame" pos="0 0 1">
      <freejoint/>
      <geom type="box" size="0.1 0.1 0.02" mass="0.5"/>
      <geom type="capsule" fromto="-0.2 0 0 0.2 0 0" size="0.01" mass="0.05"/>
      <geom type="capsule" fromto="0 -0.2 0 0 0.2 0" size="0.01" mass="0.05"/>
      <site name="r1" pos="0.2 0 0"/><site name="r2" pos="-0.2 0 0"/>
      <site name="r3" pos="0 0.2 0"/><site name="r4" pos="0 -0.2 0"/>
    </body>
  </worldbody>
  <actuator>
    <motor site="r1" gear="0 0 1 0 0 0.05" ctrlrange="0 3"/>
    <motor site="r2" gear="0 0 1 0 0 0.05" ctrlrange="0 3"/>
    <motor site="r3" gear="0 0 1 0 0 -0.05" ctrlrange="0 3"/>
    <motor site="r4" gear="0 0 1 0 0 -0.05" ctrlrange="0 3"/>
  </actuator>
</mujoco>
