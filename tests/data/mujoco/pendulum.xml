<!-- moldy's inverted pendulum as MJCF: a point mass m = 0.2 kg at l = 1 m above a hinge (theta = 0 upright), viscous
     damping b = 0.1 N m s/rad, torque motor of gear 1 within +-2 N m. RK4 at 1 ms, so that it matches moldy's own
     RK4 pendulum plant step for step. -->
<mujoco model="pendulum">
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="rod">
      <joint name="theta" type="hinge" axis="0 1 0" damping="0.1"/>
      <inertial pos="0 0 1" mass="0.2" diaginertia="1e-12 1e-12 1e-12"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="theta" gear="1" ctrlrange="-2 2"/>
  </actuator>
  <sensor>
    <jointpos name="theta_sensor" joint="theta"/>
  </sensor>
</mujoco>
