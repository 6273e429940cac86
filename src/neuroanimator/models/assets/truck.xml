<!-- neuroanimator truck: a rigid chassis on flat ground with four wheels.
     Rear-wheel drive through one motor on a fixed tendon over both rear spin joints (equal
     torque on each wheel, forward and reverse); turntable steering: the front axle turns about
     the vertical under a position servo (target = ctrl * 0.5 rad). Tire-ground contact is
     MuJoCo's Coulomb friction (elliptic cones, so it is the same in every direction) between
     ellipsoid wheels (one smooth contact point each) and the ground plane, with compliant
     contacts (solref 0.04) standing in for tire and suspension compliance; rolling resistance
     is viscous damping on the spin joints. Contact groups: wheels and chassis
     collide with the ground only. -->
<mujoco model="truck">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0025" integrator="implicitfast" cone="elliptic" gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>
  <default>
    <geom friction="0.9 0.005 0.0001" solref="0.04 1"/>
    <default class="wheel">
      <geom type="ellipsoid" size="0.38 0.14 0.38" mass="40" contype="2"
            conaffinity="0" rgba="0.15 0.15 0.15 1"/>
      <joint type="hinge" axis="0 1 0" damping="11" armature="0.05"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.6 0.55" rgb2="0.45 0.5 0.45"
             width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="100 100" reflectance="0"/>
  </asset>
  <worldbody>
    <light pos="0 0 30" dir="0 0 -1" directional="true"/>
    <geom name="ground" type="plane" size="200 200 0.1" material="grid" contype="1"
          conaffinity="3"/>
    <body name="chassis" pos="0 0 0.4">
      <freejoint name="root"/>
      <geom name="frame" type="box" size="2.0 0.75 0.2" pos="0 0 0.2" mass="1100" contype="1"
            conaffinity="0" rgba="0.8 0.3 0.2 1"/>
      <geom name="cab" type="box" size="0.6 0.72 0.45" pos="1.2 0 0.85" mass="250" contype="1"
            conaffinity="0" rgba="0.85 0.35 0.25 1"/>
      <body name="front_axle" pos="1.35 0 0">
        <joint name="steer" type="hinge" axis="0 0 1" range="-0.6 0.6" damping="4000"
               armature="5"/>
        <geom type="box" size="0.1 0.7 0.06" mass="60" contype="0" conaffinity="0"
              rgba="0.3 0.3 0.3 1"/>
        <body name="wheel_fl" pos="0 0.92 0">
          <joint name="spin_fl" class="wheel"/>
          <geom class="wheel"/>
        </body>
        <body name="wheel_fr" pos="0 -0.92 0">
          <joint name="spin_fr" class="wheel"/>
          <geom class="wheel"/>
        </body>
      </body>
      <body name="wheel_rl" pos="-1.35 0.92 0">
        <joint name="spin_rl" class="wheel"/>
        <geom class="wheel"/>
      </body>
      <body name="wheel_rr" pos="-1.35 -0.92 0">
        <joint name="spin_rr" class="wheel"/>
        <geom class="wheel"/>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="rear_axle">
      <joint joint="spin_rl" coef="1"/>
      <joint joint="spin_rr" coef="1"/>
    </fixed>
  </tendon>
  <actuator>
    <motor name="drive" tendon="rear_axle" gear="600" ctrlrange="-1 1"/>
    <position name="steering" joint="steer" kp="20000" gear="2" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
