<!-- a two-joint finger: a motor on a fixed tendon coupling both joints, a position servo without a ctrlrange, a pneumatic cylinder (filter dynamics: an activation) on a spatial tendon: a file neuroanimator was not tuned on (benchmarks/RESULTS.md, Any MuJoCo model) -->
<mujoco model="tendon_finger">
  <compiler angle="radian"/>
  <option timestep="0.002"/>
  <worldbody>
    <body name="proximal" pos="0 0 0.5">
      <joint name="mcp" type="hinge" axis="0 1 0" range="-0.3 1.6" damping="0.02"/>
      <geom type="capsule" fromto="0 0 0 0.06 0 0" size="0.01" mass="0.05"/>
      <site name="s1" pos="0.03 0 -0.012"/>
      <body name="distal" pos="0.06 0 0">
        <joint name="pip" type="hinge" axis="0 1 0" range="0 1.8" damping="0.02" stiffness="0.05"/>
        <geom type="capsule" fromto="0 0 0 0.045 0 0" size="0.009" mass="0.03"/>
        <site name="s2" pos="0.02 0 -0.011"/>
        <site name="tip" pos="0.045 0 0"/>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="coupled"><joint joint="mcp" coef="1"/><joint joint="pip" coef="0.5"/></fixed>
    <spatial name="flexor"><site site="s1"/><site site="s2"/></spatial>
  </tendon>
  <actuator>
    <motor name="drive" tendon="coupled" gear="1" ctrlrange="-0.3 0.3"/>
    <position name="servo" joint="pip" kp="0.5"/>
    <cylinder name="flex" tendon="flexor" timeconst="0.05" area="0.001" ctrlrange="0 100"/>
  </actuator>
</mujoco>
