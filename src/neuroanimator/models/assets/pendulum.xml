<!-- neuroanimator pendulum: three links hinged in the vertical x-z plane.
     Viscous joint friction (damping), a bounded motor at each joint (ctrl in [-1, 1] times the
     gear, in N m), external planar forces applied to each link's centre of mass by the
     simulator through xfrc_applied. RK4 at 12.5 ms is the converged default (see tests). -->
<mujoco model="pendulum">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0125" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" axis="0 1 0" damping="0.2" armature="0.01"/>
    <geom type="capsule" size="0.04" contype="0" conaffinity="0" rgba="0.3 0.5 0.8 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1"/>
  </default>
  <worldbody>
    <light pos="0 -3 3" dir="0 1 -1"/>
    <body name="link1" pos="0 0 0">
      <joint name="joint1"/>
      <geom name="link1" fromto="0 0 0 0 0 -0.5" mass="1.0"/>
      <body name="link2" pos="0 0 -0.5">
        <joint name="joint2"/>
        <geom name="link2" fromto="0 0 0 0 0 -0.5" mass="1.0"/>
        <body name="link3" pos="0 0 -0.5">
          <joint name="joint3"/>
          <geom name="link3" fromto="0 0 0 0 0 -0.5" mass="1.0"/>
          <site name="tip3" pos="0 0 -0.5"/>
        </body>
        <site name="tip2" pos="0 0 -0.5"/>
      </body>
      <site name="tip1" pos="0 0 -0.5"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="motor1" joint="joint1" gear="15"/>
    <motor name="motor2" joint="joint2" gear="8"/>
    <motor name="motor3" joint="joint3" gear="3"/>
  </actuator>
</mujoco>
