<!-- two free bodies on a height field: a ball with a motorized pendulum arm, and a loose block: a file neuroanimator was not tuned on (benchmarks/RESULTS.md, Any MuJoCo model) -->
<mujoco model="terrain_ball">
  <option timestep="0.004"/>
  <asset>
    <hfield name="bumps" nrow="5" ncol="5" size="3 3 0.3 0.1"
            elevation="0 0.2 0 0.2 0  0.2 0.5 0.3 0.5 0.2  0 0.3 0 0.3 0  0.2 0.5 0.3 0.5 0.2  0 0.2 0 0.2 0"/>
  </asset>
  <worldbody>
    <geom name="ground" type="hfield" hfield="bumps"/>
    <body name="roller" pos="0 0 0.8">
      <freejoint/>
      <geom type="sphere" size="0.15" mass="1"/>
      <body name="arm" pos="0 0 0.15">
        <joint name="swing" type="hinge" axis="1 0 0" range="-60 60"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.02" mass="0.1"/>
      </body>
    </body>
    <body name="block" pos="1 1 0.8">
      <freejoint/>
      <geom type="box" size="0.1 0.1 0.1" mass="0.5"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="swing" gear="1" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
