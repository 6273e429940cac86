<!-- a planar arm moved by six muscles (activations) on spatial tendons that wrap cylinders at the shoulder and elbow, against gravity: a file neuroanimator was not tuned on (benchmarks/RESULTS.md, Any MuJoCo model) -->
<mujoco model="muscle_arm">
  <compiler angle="radian"/>
  <option timestep="0.002"/>
  <default>
    <muscle ctrllimited="true" ctrlrange="0 1"/>
  </default>
  <worldbody>
    <site name="sh_front" pos="0.05 0 0.12"/>
    <site name="sh_back" pos="-0.05 0 0.12"/>
    <body name="humerus" pos="0 0 0">
      <joint name="shoulder" type="hinge" axis="0 1 0" range="-1.5 2.0" damping="0.1"/>
      <geom name="humerus" type="capsule" fromto="0 0 0 0.3 0 0" size="0.025" mass="1.5"/>
      <geom name="sh_wrap" type="cylinder" pos="0 0 0" size="0.04 0.05" euler="1.5708 0 0" contype="0" conaffinity="0" mass="0"/>
      <site name="hum_in" pos="0.15 0 0.03"/>
      <site name="hum_out" pos="0.15 0 -0.03"/>
      <site name="el_front" pos="0.28 0 0.03"/>
      <site name="el_back" pos="0.28 0 -0.03"/>
      <body name="radius" pos="0.3 0 0">
        <joint name="elbow" type="hinge" axis="0 1 0" range="0 2.5" damping="0.05"/>
        <geom name="radius" type="capsule" fromto="0 0 0 0.28 0 0" size="0.02" mass="1.0"/>
        <geom name="el_wrap" type="cylinder" pos="0 0 0" size="0.03 0.05" euler="1.5708 0 0" contype="0" conaffinity="0" mass="0"/>
        <site name="rad_in" pos="0.05 0 0.02"/>
        <site name="rad_out" pos="0.05 0 -0.02"/>
        <site name="hand" pos="0.28 0 0"/>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="SF"><site site="sh_front"/><geom geom="sh_wrap"/><site site="hum_in"/></spatial>
    <spatial name="SE"><site site="sh_back"/><geom geom="sh_wrap"/><site site="hum_out"/></spatial>
    <spatial name="EF"><site site="el_front"/><geom geom="el_wrap"/><site site="rad_in"/></spatial>
    <spatial name="EE"><site site="el_back"/><geom geom="el_wrap"/><site site="rad_out"/></spatial>
    <spatial name="BF"><site site="sh_front"/><geom geom="sh_wrap"/><site site="el_front"/><geom geom="el_wrap"/><site site="rad_in"/></spatial>
    <spatial name="BE"><site site="sh_back"/><geom geom="sh_wrap"/><site site="el_back"/><geom geom="el_wrap"/><site site="rad_out"/></spatial>
  </tendon>
  <actuator>
    <muscle name="SF" tendon="SF" force="400"/>
    <muscle name="SE" tendon="SE" force="400"/>
    <muscle name="EF" tendon="EF" force="300"/>
    <muscle name="EE" tendon="EE" force="300"/>
    <muscle name="BF" tendon="BF" force="200"/>
    <muscle name="BE" tendon="BE" force="200"/>
  </actuator>
</mujoco>
