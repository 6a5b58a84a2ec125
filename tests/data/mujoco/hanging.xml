<!-- A point mass m = 0.5 kg hanging l = 0.8 m below a frictionless hinge: the small-angle period is 2 pi sqrt(l / g).
     Also a rotor without gravity's pull (its mass on the axis) with inertia 0.04 kg m^2 and damping 0.02 N m s/rad,
     whose kinetic energy decays as exp(-2 b t / I). -->
<mujoco model="hanging">
  <option timestep="0.0005" integrator="RK4" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="bob">
      <joint name="swing" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 -0.8" mass="0.5" diaginertia="1e-12 1e-12 1e-12"/>
    </body>
    <body name="rotor" pos="2 0 0">
      <joint name="spin" type="hinge" axis="0 0 1" damping="0.02"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.04 0.04 0.04"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="swing" ctrlrange="-1 1"/>
    <motor name="twist" joint="spin" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
