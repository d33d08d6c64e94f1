<!--
  7-DoF arm with the kinematics of the KUKA LBR iiwa 14 R820 (SPEC §7), primitive geoms only.

  Frames: the base sits at the world origin, z up. Joint frames follow the iiwa's zero
  configuration (arm straight up); consecutive joint origins are offset along z by
  0.1575, 0.2025, 0.2045, 0.2155, 0.1845, 0.2155, 0.081 m and the joint axes alternate
  z, y, z, y, z, y, z. The site `tool` is the media flange, 0.045 m above joint 7
  (total height 1.306 m, as the real robot); tasks attach their tools there with MjSpec.

  Limits: joint ranges ±170, ±120, ±170, ±120, ±170, ±120, ±175 deg (stored in radians);
  velocity limits 85, 85, 100, 75, 130, 135, 135 deg/s are the ctrlrange of the velocity
  actuators (and are checked by torchreps.envs.execution before simulating); joint torques are
  bounded by the iiwa 14's 320, 320, 176, 176, 110, 40, 40 N m (actuatorfrcrange).

  Actuation: ctrl = [q_des (7), qd_des (7)]: one position actuator (kp) and one velocity actuator
  (kv) per joint, i.e. a PD law tau = kp (q_des - q) + kv (qd_des - qd) on top of gravity
  compensation (gravcomp="1" on every arm body). implicitfast integrates the velocity gains
  implicitly, so high kv is stable at dt = 0.002 s.

  Collisions: arm geoms have contype=2 / conaffinity=1, so the arm never collides with itself but
  does collide with scene geoms of the default contype=1 / conaffinity=1.
-->
<mujoco model="iiwa14_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <default class="arm">
      <joint damping="0.5" limited="true"/>
      <geom type="capsule" contype="2" conaffinity="1" group="1" rgba="0.9 0.5 0.1 1"/>
      <default class="big">
        <joint armature="0.2"/>
      </default>
      <default class="wrist">
        <joint armature="0.05"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <body name="base" childclass="arm">
      <geom name="base_geom" type="cylinder" size="0.11 0.07875" pos="0 0 0.07875" mass="5"
            rgba="0.3 0.3 0.3 1"/>
      <body name="link1" pos="0 0 0.1575" gravcomp="1">
        <joint name="joint1" class="big" axis="0 0 1" range="-2.96706 2.96706"
               actuatorfrcrange="-320 320"/>
        <geom name="link1_geom" size="0.08" fromto="0 0 0.03 0 0 0.17" mass="4"/>
        <body name="link2" pos="0 0 0.2025" gravcomp="1">
          <joint name="joint2" class="big" axis="0 1 0" range="-2.09440 2.09440"
                 actuatorfrcrange="-320 320"/>
          <geom name="link2_geom" size="0.075" fromto="0 0 0 0 0 0.17" mass="4"/>
          <body name="link3" pos="0 0 0.2045" gravcomp="1">
            <joint name="joint3" class="big" axis="0 0 1" range="-2.96706 2.96706"
                   actuatorfrcrange="-176 176"/>
            <geom name="link3_geom" size="0.07" fromto="0 0 0.03 0 0 0.18" mass="3"/>
            <body name="link4" pos="0 0 0.2155" gravcomp="1">
              <joint name="joint4" class="big" axis="0 1 0" range="-2.09440 2.09440"
                     actuatorfrcrange="-176 176"/>
              <geom name="link4_geom" size="0.065" fromto="0 0 0 0 0 0.15" mass="2.7"/>
              <body name="link5" pos="0 0 0.1845" gravcomp="1">
                <joint name="joint5" class="wrist" axis="0 0 1" range="-2.96706 2.96706"
                       actuatorfrcrange="-110 110"/>
                <geom name="link5_geom" size="0.06" fromto="0 0 0.03 0 0 0.18" mass="1.7"/>
                <body name="link6" pos="0 0 0.2155" gravcomp="1">
                  <joint name="joint6" class="wrist" axis="0 1 0" range="-2.09440 2.09440"
                         actuatorfrcrange="-40 40"/>
                  <geom name="link6_geom" size="0.06" fromto="0 0 0 0 0 0.05" mass="1.8"/>
                  <body name="link7" pos="0 0 0.081" gravcomp="1">
                    <joint name="joint7" class="wrist" axis="0 0 1" range="-3.05433 3.05433"
                           actuatorfrcrange="-40 40"/>
                    <geom name="link7_geom" type="cylinder" size="0.045 0.0225"
                          pos="0 0 0.0225" mass="0.3" rgba="0.3 0.3 0.3 1"/>
                    <site name="tool" pos="0 0 0.045" size="0.01" rgba="0 1 0 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- ctrl[0:7]: desired joint positions (ctrlrange inherited from the joint ranges) -->
    <position name="pos1" joint="joint1" kp="3000" inheritrange="1"/>
    <position name="pos2" joint="joint2" kp="3000" inheritrange="1"/>
    <position name="pos3" joint="joint3" kp="1500" inheritrange="1"/>
    <position name="pos4" joint="joint4" kp="1500" inheritrange="1"/>
    <position name="pos5" joint="joint5" kp="500" inheritrange="1"/>
    <position name="pos6" joint="joint6" kp="400" inheritrange="1"/>
    <position name="pos7" joint="joint7" kp="200" inheritrange="1"/>
    <!-- ctrl[7:14]: desired joint velocities, bounded by the velocity limits (rad/s) -->
    <velocity name="vel1" joint="joint1" kv="150" ctrlrange="-1.48353 1.48353"/>
    <velocity name="vel2" joint="joint2" kv="150" ctrlrange="-1.48353 1.48353"/>
    <velocity name="vel3" joint="joint3" kv="60" ctrlrange="-1.74533 1.74533"/>
    <velocity name="vel4" joint="joint4" kv="60" ctrlrange="-1.30900 1.30900"/>
    <velocity name="vel5" joint="joint5" kv="15" ctrlrange="-2.26893 2.26893"/>
    <velocity name="vel6" joint="joint6" kv="12" ctrlrange="-2.35619 2.35619"/>
    <velocity name="vel7" joint="joint7" kv="5" ctrlrange="-2.35619 2.35619"/>
  </actuator>

  <sensor>
    <framepos name="tool_pos" objtype="site" objname="tool"/>
    <framequat name="tool_quat" objtype="site" objname="tool"/>
    <framelinvel name="tool_linvel" objtype="site" objname="tool"/>
    <frameangvel name="tool_angvel" objtype="site" objname="tool"/>
  </sensor>
</mujoco>
