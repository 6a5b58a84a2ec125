<!-- Written by make_soft_arm.py (4 hinge pairs per continuum joint); edit the script, not this file. -->
<mujoco model="soft_arm">
  <compiler angle="degree"/>
  <option timestep="0.002" integrator="implicitfast" solver="Newton" iterations="50"/>
  <default>
    <joint type="hinge" limited="true" range="-23.75 23.75" stiffness="286.316" damping="8"/>
    <default class="disk"><geom type="cylinder" size="0.07 0.0125" contype="0" conaffinity="0"/></default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 1.2">
      <geom type="cylinder" size="0.091 0.02" contype="0" conaffinity="0"/>
      <body name="j0_d0" pos="0 0 0">
        <joint name="j0_x0" axis="1 0 0"/>
        <joint name="j0_y0" axis="0 1 0"/>
        <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
        <body name="j0_d1" pos="0 0 -0.05">
          <joint name="j0_x1" axis="1 0 0"/>
          <joint name="j0_y1" axis="0 1 0"/>
          <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
          <body name="j0_d2" pos="0 0 -0.05">
            <joint name="j0_x2" axis="1 0 0"/>
            <joint name="j0_y2" axis="0 1 0"/>
            <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
            <body name="j0_d3" pos="0 0 -0.05">
              <joint name="j0_x3" axis="1 0 0"/>
              <joint name="j0_y3" axis="0 1 0"/>
              <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
              <body name="j0_link" pos="0 0 -0.05">
                <geom type="capsule" fromto="0 0 0 0 0 -0.08" size="0.042" mass="0.3" contype="0" conaffinity="0"/>
                <body name="j1_d0" pos="0 0 -0.08">
                  <joint name="j1_x0" axis="1 0 0"/>
                  <joint name="j1_y0" axis="0 1 0"/>
                  <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
                  <body name="j1_d1" pos="0 0 -0.05">
                    <joint name="j1_x1" axis="1 0 0"/>
                    <joint name="j1_y1" axis="0 1 0"/>
                    <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
                    <body name="j1_d2" pos="0 0 -0.05">
                      <joint name="j1_x2" axis="1 0 0"/>
                      <joint name="j1_y2" axis="0 1 0"/>
                      <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
                      <body name="j1_d3" pos="0 0 -0.05">
                        <joint name="j1_x3" axis="1 0 0"/>
                        <joint name="j1_y3" axis="0 1 0"/>
                        <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
                        <body name="j1_link" pos="0 0 -0.05">
                          <geom type="capsule" fromto="0 0 0 0 0 -0.08" size="0.042" mass="0.3" contype="0" conaffinity="0"/>
                          <body name="j2_d0" pos="0 0 -0.08">
                            <joint name="j2_x0" axis="1 0 0"/>
                            <joint name="j2_y0" axis="0 1 0"/>
                            <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
                            <body name="j2_d1" pos="0 0 -0.05">
                              <joint name="j2_x1" axis="1 0 0"/>
                              <joint name="j2_y1" axis="0 1 0"/>
                              <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
                              <body name="j2_d2" pos="0 0 -0.05">
                                <joint name="j2_x2" axis="1 0 0"/>
                                <joint name="j2_y2" axis="0 1 0"/>
                                <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
                                <body name="j2_d3" pos="0 0 -0.05">
                                  <joint name="j2_x3" axis="1 0 0"/>
                                  <joint name="j2_y3" axis="0 1 0"/>
                                  <geom class="disk" pos="0 0 -0.025" mass="0.15"/>
                                  <body name="j2_link" pos="0 0 -0.05">
                                    <geom type="capsule" fromto="0 0 0 0 0 -0.08" size="0.042" mass="0.3" contype="0" conaffinity="0"/>
                                    <site name="tip" pos="0 0 -0.08"/>
                                  </body>
                                </body>
                              </body>
                            </body>
                          </body>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="j0_u">
      <joint joint="j0_x0" coef="1"/>
      <joint joint="j0_x1" coef="1"/>
      <joint joint="j0_x2" coef="1"/>
      <joint joint="j0_x3" coef="1"/>
    </fixed>
    <fixed name="j0_v">
      <joint joint="j0_y0" coef="1"/>
      <joint joint="j0_y1" coef="1"/>
      <joint joint="j0_y2" coef="1"/>
      <joint joint="j0_y3" coef="1"/>
    </fixed>
    <fixed name="j1_u">
      <joint joint="j1_x0" coef="1"/>
      <joint joint="j1_x1" coef="1"/>
      <joint joint="j1_x2" coef="1"/>
      <joint joint="j1_x3" coef="1"/>
    </fixed>
    <fixed name="j1_v">
      <joint joint="j1_y0" coef="1"/>
      <joint joint="j1_y1" coef="1"/>
      <joint joint="j1_y2" coef="1"/>
      <joint joint="j1_y3" coef="1"/>
    </fixed>
    <fixed name="j2_u">
      <joint joint="j2_x0" coef="1"/>
      <joint joint="j2_x1" coef="1"/>
      <joint joint="j2_x2" coef="1"/>
      <joint joint="j2_x3" coef="1"/>
    </fixed>
    <fixed name="j2_v">
      <joint joint="j2_y0" coef="1"/>
      <joint joint="j2_y1" coef="1"/>
      <joint joint="j2_y2" coef="1"/>
      <joint joint="j2_y3" coef="1"/>
    </fixed>
  </tendon>
  <actuator>
    <cylinder name="j0_p0" tendon="j0_u" gear="1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
    <cylinder name="j0_p1" tendon="j0_u" gear="-1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
    <cylinder name="j0_p2" tendon="j0_v" gear="1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
    <cylinder name="j0_p3" tendon="j0_v" gear="-1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
    <cylinder name="j1_p0" tendon="j1_u" gear="1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
    <cylinder name="j1_p1" tendon="j1_u" gear="-1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
    <cylinder name="j1_p2" tendon="j1_v" gear="1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
    <cylinder name="j1_p3" tendon="j1_v" gear="-1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
    <cylinder name="j2_p0" tendon="j2_u" gear="1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
    <cylinder name="j2_p1" tendon="j2_u" gear="-1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
    <cylinder name="j2_p2" tendon="j2_v" gear="1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
    <cylinder name="j2_p3" tendon="j2_v" gear="-1" timeconst="0.1" area="0.27" ctrlrange="0 400"/>
  </actuator>
  <sensor>
    <framepos name="tip_pos" objtype="site" objname="tip"/>
  </sensor>
</mujoco>
