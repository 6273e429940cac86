<!-- neuroanimator lunar lander: a rigid body in lunar gravity (1.62 m/s^2).
     A main thruster pushes along the body's +z axis (ctrl in [0, 1] times 2430 N, 2.5 times
     the lander's weight); three attitude jets each give a torque about one body axis, both
     ways (ctrl in [-1, 1] times 300 N m). Four legs with round feet touch down on the ground;
     the contacts are compliant (solref 0.04), standing in for the legs' shock absorbers. -->
<mujoco model="lander">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0025" integrator="implicitfast" cone="elliptic" gravity="0 0 -1.62"/>
  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>
  <default>
    <geom friction="0.8 0.005 0.0001" solref="0.04 1" contype="1" conaffinity="0"/>
    <default class="leg">
      <geom type="capsule" size="0.05" mass="10" rgba="0.7 0.7 0.75 1"/>
    </default>
    <default class="foot">
      <geom type="sphere" size="0.12" mass="5" rgba="0.5 0.5 0.55 1"/>
    </default>
  </default>
  <asset>
    <texture name="regolith" type="2d" builtin="checker" rgb1="0.55 0.55 0.55"
             rgb2="0.45 0.45 0.45" width="512" height="512"/>
    <material name="regolith" texture="regolith" texrepeat="150 150" reflectance="0"/>
  </asset>
  <worldbody>
    <light pos="0 0 60" dir="0 0 -1" directional="true"/>
    <geom name="ground" type="plane" size="300 300 0.1" material="regolith" contype="1"
          conaffinity="1"/>
    <body name="hull" pos="0 0 5">
      <freejoint name="root"/>
      <geom name="hull" type="box" size="0.6 0.6 0.5" mass="480" rgba="0.85 0.7 0.3 1"/>
      <geom name="nozzle" type="cylinder" size="0.25 0.15" pos="0 0 -0.6" mass="20"
            contype="0" rgba="0.3 0.3 0.3 1"/>
      <geom class="leg" fromto=" 0.5  0.5 -0.4  1.1  1.1 -1.1"/>
      <geom class="leg" fromto="-0.5  0.5 -0.4 -1.1  1.1 -1.1"/>
      <geom class="leg" fromto=" 0.5 -0.5 -0.4  1.1 -1.1 -1.1"/>
      <geom class="leg" fromto="-0.5 -0.5 -0.4 -1.1 -1.1 -1.1"/>
      <geom class="foot" pos=" 1.1  1.1 -1.1"/>
      <geom class="foot" pos="-1.1  1.1 -1.1"/>
      <geom class="foot" pos=" 1.1 -1.1 -1.1"/>
      <geom class="foot" pos="-1.1 -1.1 -1.1"/>
      <site name="engine" pos="0 0 -0.6"/>
      <site name="jets" pos="0 0 0"/>
    </body>
  </worldbody>
  <actuator>
    <general name="main" site="engine" gear="0 0 2430 0 0 0" ctrlrange="0 1"/>
    <general name="jet_roll" site="jets" gear="0 0 0 300 0 0" ctrlrange="-1 1"/>
    <general name="jet_pitch" site="jets" gear="0 0 0 0 300 0" ctrlrange="-1 1"/>
    <general name="jet_yaw" site="jets" gear="0 0 0 0 0 300" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
