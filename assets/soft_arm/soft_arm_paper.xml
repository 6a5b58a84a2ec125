<!-- Written by make_soft_arm.py (19 hinge pairs per continuum joint); edit the script, not this file. -->
<mujoco model="soft_arm_paper">
  <compiler angle="degree"/>
  <option timestep="0.001" integrator="implicitfast" solver="Newton" iterations="50"/>
  <default>
    <joint type="hinge" limited="true" range="-5 5" stiffness="1360" damping="38"/>
    <default class="disk"><geom type="cylinder" size="0.07 0.00263158" contype="0" conaffinity="0"/></default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 1.2">
      <geom type="cylinder" size="0.091 0.02" contype="0" conaffinity="0"/>
      <body name="j0_d0" pos="0 0 0">
        <joint name="j0_x0" axis="1 0 0"/>
        <joint name="j0_y0" axis="0 1 0"/>
        <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
        <body name="j0_d1" pos="0 0 -0.0105263">
          <joint name="j0_x1" axis="1 0 0"/>
          <joint name="j0_y1" axis="0 1 0"/>
          <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
          <body name="j0_d2" pos="0 0 -0.0105263">
            <joint name="j0_x2" axis="1 0 0"/>
            <joint name="j0_y2" axis="0 1 0"/>
            <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
            <body name="j0_d3" pos="0 0 -0.0105263">
              <joint name="j0_x3" axis="1 0 0"/>
              <joint name="j0_y3" axis="0 1 0"/>
              <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
              <body name="j0_d4" pos="0 0 -0.0105263">
                <joint name="j0_x4" axis="1 0 0"/>
                <joint name="j0_y4" axis="0 1 0"/>
                <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                <body name="j0_d5" pos="0 0 -0.0105263">
                  <joint name="j0_x5" axis="1 0 0"/>
                  <joint name="j0_y5" axis="0 1 0"/>
                  <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                  <body name="j0_d6" pos="0 0 -0.0105263">
                    <joint name="j0_x6" axis="1 0 0"/>
                    <joint name="j0_y6" axis="0 1 0"/>
                    <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                    <body name="j0_d7" pos="0 0 -0.0105263">
                      <joint name="j0_x7" axis="1 0 0"/>
                      <joint name="j0_y7" axis="0 1 0"/>
                      <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                      <body name="j0_d8" pos="0 0 -0.0105263">
                        <joint name="j0_x8" axis="1 0 0"/>
                        <joint name="j0_y8" axis="0 1 0"/>
                        <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                        <body name="j0_d9" pos="0 0 -0.0105263">
                          <joint name="j0_x9" axis="1 0 0"/>
                          <joint name="j0_y9" axis="0 1 0"/>
                          <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                          <body name="j0_d10" pos="0 0 -0.0105263">
                            <joint name="j0_x10" axis="1 0 0"/>
                            <joint name="j0_y10" axis="0 1 0"/>
                            <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                            <body name="j0_d11" pos="0 0 -0.0105263">
                              <joint name="j0_x11" axis="1 0 0"/>
                              <joint name="j0_y11" axis="0 1 0"/>
                              <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                              <body name="j0_d12" pos="0 0 -0.0105263">
                                <joint name="j0_x12" axis="1 0 0"/>
                                <joint name="j0_y12" axis="0 1 0"/>
                                <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                <body name="j0_d13" pos="0 0 -0.0105263">
                                  <joint name="j0_x13" axis="1 0 0"/>
                                  <joint name="j0_y13" axis="0 1 0"/>
                                  <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                  <body name="j0_d14" pos="0 0 -0.0105263">
                                    <joint name="j0_x14" axis="1 0 0"/>
                                    <joint name="j0_y14" axis="0 1 0"/>
                                    <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                    <body name="j0_d15" pos="0 0 -0.0105263">
                                      <joint name="j0_x15" axis="1 0 0"/>
                                      <joint name="j0_y15" axis="0 1 0"/>
                                      <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                      <body name="j0_d16" pos="0 0 -0.0105263">
                                        <joint name="j0_x16" axis="1 0 0"/>
                                        <joint name="j0_y16" axis="0 1 0"/>
                                        <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                        <body name="j0_d17" pos="0 0 -0.0105263">
                                          <joint name="j0_x17" axis="1 0 0"/>
                                          <joint name="j0_y17" axis="0 1 0"/>
                                          <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                          <body name="j0_d18" pos="0 0 -0.0105263">
                                            <joint name="j0_x18" axis="1 0 0"/>
                                            <joint name="j0_y18" axis="0 1 0"/>
                                            <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                            <body name="j0_link" pos="0 0 -0.0105263">
                                              <geom type="capsule" fromto="0 0 0 0 0 -0.08" size="0.042" mass="0.3" contype="0" conaffinity="0"/>
                                              <body name="j1_d0" pos="0 0 -0.08">
                                                <joint name="j1_x0" axis="1 0 0"/>
                                                <joint name="j1_y0" axis="0 1 0"/>
                                                <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                <body name="j1_d1" pos="0 0 -0.0105263">
                                                  <joint name="j1_x1" axis="1 0 0"/>
                                                  <joint name="j1_y1" axis="0 1 0"/>
                                                  <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                  <body name="j1_d2" pos="0 0 -0.0105263">
                                                    <joint name="j1_x2" axis="1 0 0"/>
                                                    <joint name="j1_y2" axis="0 1 0"/>
                                                    <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                    <body name="j1_d3" pos="0 0 -0.0105263">
                                                      <joint name="j1_x3" axis="1 0 0"/>
                                                      <joint name="j1_y3" axis="0 1 0"/>
                                                      <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                      <body name="j1_d4" pos="0 0 -0.0105263">
                                                        <joint name="j1_x4" axis="1 0 0"/>
                                                        <joint name="j1_y4" axis="0 1 0"/>
                                                        <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                        <body name="j1_d5" pos="0 0 -0.0105263">
                                                          <joint name="j1_x5" axis="1 0 0"/>
                                                          <joint name="j1_y5" axis="0 1 0"/>
                                                          <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                          <body name="j1_d6" pos="0 0 -0.0105263">
                                                            <joint name="j1_x6" axis="1 0 0"/>
                                                            <joint name="j1_y6" axis="0 1 0"/>
                                                            <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                            <body name="j1_d7" pos="0 0 -0.0105263">
                                                              <joint name="j1_x7" axis="1 0 0"/>
                                                              <joint name="j1_y7" axis="0 1 0"/>
                                                              <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                              <body name="j1_d8" pos="0 0 -0.0105263">
                                                                <joint name="j1_x8" axis="1 0 0"/>
                                                                <joint name="j1_y8" axis="0 1 0"/>
                                                                <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                <body name="j1_d9" pos="0 0 -0.0105263">
                                                                  <joint name="j1_x9" axis="1 0 0"/>
                                                                  <joint name="j1_y9" axis="0 1 0"/>
                                                                  <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                  <body name="j1_d10" pos="0 0 -0.0105263">
                                                                    <joint name="j1_x10" axis="1 0 0"/>
                                                                    <joint name="j1_y10" axis="0 1 0"/>
                                                                    <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                    <body name="j1_d11" pos="0 0 -0.0105263">
                                                                      <joint name="j1_x11" axis="1 0 0"/>
                                                                      <joint name="j1_y11" axis="0 1 0"/>
                                                                      <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                      <body name="j1_d12" pos="0 0 -0.0105263">
                                                                        <joint name="j1_x12" axis="1 0 0"/>
                                                                        <joint name="j1_y12" axis="0 1 0"/>
                                                                        <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                        <body name="j1_d13" pos="0 0 -0.0105263">
                                                                          <joint name="j1_x13" axis="1 0 0"/>
                                                                          <joint name="j1_y13" axis="0 1 0"/>
                                                                          <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                          <body name="j1_d14" pos="0 0 -0.0105263">
                                                                            <joint name="j1_x14" axis="1 0 0"/>
                                                                            <joint name="j1_y14" axis="0 1 0"/>
                                                                            <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                            <body name="j1_d15" pos="0 0 -0.0105263">
                                                                              <joint name="j1_x15" axis="1 0 0"/>
                                                                              <joint name="j1_y15" axis="0 1 0"/>
                                                                              <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                              <body name="j1_d16" pos="0 0 -0.0105263">
                                                                                <joint name="j1_x16" axis="1 0 0"/>
                                                                                <joint name="j1_y16" axis="0 1 0"/>
                                                                                <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                <body name="j1_d17" pos="0 0 -0.0105263">
                                                                                  <joint name="j1_x17" axis="1 0 0"/>
                                                                                  <joint name="j1_y17" axis="0 1 0"/>
                                                                                  <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                  <body name="j1_d18" pos="0 0 -0.0105263">
                                                                                    <joint name="j1_x18" axis="1 0 0"/>
                                                                                    <joint name="j1_y18" axis="0 1 0"/>
                                                                                    <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                    <body name="j1_link" pos="0 0 -0.0105263">
                                                                                      <geom type="capsule" fromto="0 0 0 0 0 -0.08" size="0.042" mass="0.3" contype="0" conaffinity="0"/>
                                                                                      <body name="j2_d0" pos="0 0 -0.08">
                                                                                        <joint name="j2_x0" axis="1 0 0"/>
                                                                                        <joint name="j2_y0" axis="0 1 0"/>
                                                                                        <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                        <body name="j2_d1" pos="0 0 -0.0105263">
                                                                                          <joint name="j2_x1" axis="1 0 0"/>
                                                                                          <joint name="j2_y1" axis="0 1 0"/>
                                                                                          <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                          <body name="j2_d2" pos="0 0 -0.0105263">
                                                                                            <joint name="j2_x2" axis="1 0 0"/>
                                                                                            <joint name="j2_y2" axis="0 1 0"/>
                                                                                            <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                            <body name="j2_d3" pos="0 0 -0.0105263">
                                                                                              <joint name="j2_x3" axis="1 0 0"/>
                                                                                              <joint name="j2_y3" axis="0 1 0"/>
                                                                                              <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                              <body name="j2_d4" pos="0 0 -0.0105263">
                                                                                                <joint name="j2_x4" axis="1 0 0"/>
                                                                                                <joint name="j2_y4" axis="0 1 0"/>
                                                                                                <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                <body name="j2_d5" pos="0 0 -0.0105263">
                                                                                                  <joint name="j2_x5" axis="1 0 0"/>
                                                                                                  <joint name="j2_y5" axis="0 1 0"/>
                                                                                                  <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                  <body name="j2_d6" pos="0 0 -0.0105263">
                                                                                                    <joint name="j2_x6" axis="1 0 0"/>
                                                                                                    <joint name="j2_y6" axis="0 1 0"/>
                                                                                                    <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                    <body name="j2_d7" pos="0 0 -0.0105263">
                                                                                                      <joint name="j2_x7" axis="1 0 0"/>
                                                                                                      <joint name="j2_y7" axis="0 1 0"/>
                                                                                                      <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                      <body name="j2_d8" pos="0 0 -0.0105263">
                                                                                                        <joint name="j2_x8" axis="1 0 0"/>
                                                                                                        <joint name="j2_y8" axis="0 1 0"/>
                                                                                                        <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                        <body name="j2_d9" pos="0 0 -0.0105263">
                                                                                                          <joint name="j2_x9" axis="1 0 0"/>
                                                                                                          <joint name="j2_y9" axis="0 1 0"/>
                                                                                                          <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                          <body name="j2_d10" pos="0 0 -0.0105263">
                                                                                                            <joint name="j2_x10" axis="1 0 0"/>
                                                                                                            <joint name="j2_y10" axis="0 1 0"/>
                                                                                                            <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                            <body name="j2_d11" pos="0 0 -0.0105263">
                                                                                                              <joint name="j2_x11" axis="1 0 0"/>
                                                                                                              <joint name="j2_y11" axis="0 1 0"/>
                                                                                                              <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                              <body name="j2_d12" pos="0 0 -0.0105263">
                                                                                                                <joint name="j2_x12" axis="1 0 0"/>
                                                                                                                <joint name="j2_y12" axis="0 1 0"/>
                                                                                                                <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                                <body name="j2_d13" pos="0 0 -0.0105263">
                                                                                                                  <joint name="j2_x13" axis="1 0 0"/>
                                                                                                                  <joint name="j2_y13" axis="0 1 0"/>
                                                                                                                  <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                                  <body name="j2_d14" pos="0 0 -0.0105263">
                                                                                                                    <joint name="j2_x14" axis="1 0 0"/>
                                                                                                                    <joint name="j2_y14" axis="0 1 0"/>
                                                                                                                    <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                                    <body name="j2_d15" pos="0 0 -0.0105263">
                                                                                                                      <joint name="j2_x15" axis="1 0 0"/>
                                                                                                                      <joint name="j2_y15" axis="0 1 0"/>
                                                                                                                      <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                                      <body name="j2_d16" pos="0 0 -0.0105263">
                                                                                                                        <joint name="j2_x16" axis="1 0 0"/>
                                                                                                                        <joint name="j2_y16" axis="0 1 0"/>
                                                                                                                        <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                                        <body name="j2_d17" pos="0 0 -0.0105263">
                                                                                                                          <joint name="j2_x17" axis="1 0 0"/>
                                                                                                                          <joint name="j2_y17" axis="0 1 0"/>
                                                                                                                          <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                                          <body name="j2_d18" pos="0 0 -0.0105263">
                                                                                                                            <joint name="j2_x18" axis="1 0 0"/>
                                                                                                                            <joint name="j2_y18" axis="0 1 0"/>
                                                                                                                            <geom class="disk" pos="0 0 -0.00526316" mass="0.0315789"/>
                                                                                                                            <body name="j2_link" pos="0 0 -0.0105263">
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
      <joint joint="j0_x4" coef="1"/>
      <joint joint="j0_x5" coef="1"/>
      <joint joint="j0_x6" coef="1"/>
      <joint joint="j0_x7" coef="1"/>
      <joint joint="j0_x8" coef="1"/>
      <joint joint="j0_x9" coef="1"/>
      <joint joint="j0_x10" coef="1"/>
      <joint joint="j0_x11" coef="1"/>
      <joint joint="j0_x12" coef="1"/>
      <joint joint="j0_x13" coef="1"/>
      <joint joint="j0_x14" coef="1"/>
      <joint joint="j0_x15" coef="1"/>
      <joint joint="j0_x16" coef="1"/>
      <joint joint="j0_x17" coef="1"/>
      <joint joint="j0_x18" coef="1"/>
    </fixed>
    <fixed name="j0_v">
      <joint joint="j0_y0" coef="1"/>
      <joint joint="j0_y1" coef="1"/>
      <joint joint="j0_y2" coef="1"/>
      <joint joint="j0_y3" coef="1"/>
      <joint joint="j0_y4" coef="1"/>
      <joint joint="j0_y5" coef="1"/>
      <joint joint="j0_y6" coef="1"/>
      <joint joint="j0_y7" coef="1"/>
      <joint joint="j0_y8" coef="1"/>
      <joint joint="j0_y9" coef="1"/>
      <joint joint="j0_y10" coef="1"/>
      <joint joint="j0_y11" coef="1"/>
      <joint joint="j0_y12" coef="1"/>
      <joint joint="j0_y13" coef="1"/>
      <joint joint="j0_y14" coef="1"/>
      <joint joint="j0_y15" coef="1"/>
      <joint joint="j0_y16" coef="1"/>
      <joint joint="j0_y17" coef="1"/>
      <joint joint="j0_y18" coef="1"/>
    </fixed>
    <fixed name="j1_u">
      <joint joint="j1_x0" coef="1"/>
      <joint joint="j1_x1" coef="1"/>
      <joint joint="j1_x2" coef="1"/>
      <joint joint="j1_x3" coef="1"/>
      <joint joint="j1_x4" coef="1"/>
      <joint joint="j1_x5" coef="1"/>
      <joint joint="j1_x6" coef="1"/>
      <joint joint="j1_x7" coef="1"/>
      <joint joint="j1_x8" coef="1"/>
      <joint joint="j1_x9" coef="1"/>
      <joint joint="j1_x10" coef="1"/>
      <joint joint="j1_x11" coef="1"/>
      <joint joint="j1_x12" coef="1"/>
      <joint joint="j1_x13" coef="1"/>
      <joint joint="j1_x14" coef="1"/>
      <joint joint="j1_x15" coef="1"/>
      <joint joint="j1_x16" coef="1"/>
      <joint joint="j1_x17" coef="1"/>
      <joint joint="j1_x18" coef="1"/>
    </fixed>
    <fixed name="j1_v">
      <joint joint="j1_y0" coef="1"/>
      <joint joint="j1_y1" coef="1"/>
      <joint joint="j1_y2" coef="1"/>
      <joint joint="j1_y3" coef="1"/>
      <joint joint="j1_y4" coef="1"/>
      <joint joint="j1_y5" coef="1"/>
      <joint joint="j1_y6" coef="1"/>
      <joint joint="j1_y7" coef="1"/>
      <joint joint="j1_y8" coef="1"/>
      <joint joint="j1_y9" coef="1"/>
      <joint joint="j1_y10" coef="1"/>
      <joint joint="j1_y11" coef="1"/>
      <joint joint="j1_y12" coef="1"/>
      <joint joint="j1_y13" coef="1"/>
      <joint joint="j1_y14" coef="1"/>
      <joint joint="j1_y15" coef="1"/>
      <joint joint="j1_y16" coef="1"/>
      <joint joint="j1_y17" coef="1"/>
      <joint joint="j1_y18" coef="1"/>
    </fixed>
    <fixed name="j2_u">
      <joint joint="j2_x0" coef="1"/>
      <joint joint="j2_x1" coef="1"/>
      <joint joint="j2_x2" coef="1"/>
      <joint joint="j2_x3" coef="1"/>
      <joint joint="j2_x4" coef="1"/>
      <joint joint="j2_x5" coef="1"/>
      <joint joint="j2_x6" coef="1"/>
      <joint joint="j2_x7" coef="1"/>
      <joint joint="j2_x8" coef="1"/>
      <joint joint="j2_x9" coef="1"/>
      <joint joint="j2_x10" coef="1"/>
      <joint joint="j2_x11" coef="1"/>
      <joint joint="j2_x12" coef="1"/>
      <joint joint="j2_x13" coef="1"/>
      <joint joint="j2_x14" coef="1"/>
      <joint joint="j2_x15" coef="1"/>
      <joint joint="j2_x16" coef="1"/>
      <joint joint="j2_x17" coef="1"/>
      <joint joint="j2_x18" coef="1"/>
    </fixed>
    <fixed name="j2_v">
      <joint joint="j2_y0" coef="1"/>
      <joint joint="j2_y1" coef="1"/>
      <joint joint="j2_y2" coef="1"/>
      <joint joint="j2_y3" coef="1"/>
      <joint joint="j2_y4" coef="1"/>
      <joint joint="j2_y5" coef="1"/>
      <joint joint="j2_y6" coef="1"/>
      <joint joint="j2_y7" coef="1"/>
      <joint joint="j2_y8" coef="1"/>
      <joint joint="j2_y9" coef="1"/>
      <joint joint="j2_y10" coef="1"/>
      <joint joint="j2_y11" coef="1"/>
      <joint joint="j2_y12" coef="1"/>
      <joint joint="j2_y13" coef="1"/>
      <joint joint="j2_y14" coef="1"/>
      <joint joint="j2_y15" coef="1"/>
      <joint joint="j2_y16" coef="1"/>
      <joint joint="j2_y17" coef="1"/>
      <joint joint="j2_y18" coef="1"/>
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
