<!-- A stack of three hinged disks bent together: the fixed tendon `bend` sums the three hinge angles, and a motor
     pulls on it. Each hinge has stiffness and damping, as a continuum joint's disks do. -->
<mujoco model="stack">
  <option timestep="0.001"/>
  <default>
    <joint type="hinge" axis="1 0 0" stiffness="2" damping="0.05"/>
    <geom type="cylinder" size="0.05 0.01" mass="0.05"/>
  </default>
  <worldbody>
    <body name="d0">
      <joint name="h0"/>
      <geom/>
      <body name="d1" pos="0 0 0.03">
        <joint name="h1"/>
        <geom/>
        <body name="d2" pos="0 0 0.03">
          <joint name="h2"/>
          <geom/>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="bend">
      <joint joint="h0" coef="1"/>
      <joint joint="h1" coef="1"/>
      <joint joint="h2" coef="1"/>
    </fixed>
  </tendon>
  <actuator>
    <motor name="bend_motor" tendon="bend" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
