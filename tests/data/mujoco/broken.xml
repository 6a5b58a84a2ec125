<mujoco model="broken">
  <worldbody>
    <body name="b">
      <joint name="j" type="hinge"/>
      <geom type="sphere" size="0.1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="m" joint="nonexistent"/>
  </actuator>
</mujoco>
