<!-- The point-mass robot shared by the formation and evacuation scenes.
     Planar: two slide joints (x, y) with viscous damping, two motors with
     ctrlrange [-1, 1]. The builder sets mass, damping, gear and radius from the
     task config and adds N in-plane range sites `range_k` (default 8). -->
<mujoco model="point_mass">
  <default>
    <default class="agent">
      <joint type="slide" damping="2.88" limited="false" armature="0" frictionloss="0"/>
      <motor ctrlrange="-1 1" ctrllimited="true" gear="1"/>
    </default>
  </default>
  <worldbody>
    <body name="agent" pos="0 0 0.1" childclass="agent">
      <joint name="slide_x" axis="1 0 0"/>
      <joint name="slide_y" axis="0 1 0"/>
      <geom name="sphere" type="sphere" size="0.05" mass="1" rgba="0.2 0.5 0.9 1"
            contype="1" conaffinity="1" group="1" friction="0 0 0" condim="1"/>
      <site name="heading" type="sphere" size="0.01" pos="0 0 0.05" rgba="1 1 1 1" group="4"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="motor_x" joint="slide_x" class="agent"/>
    <motor name="motor_y" joint="slide_y" class="agent"/>
  </actuator>
</mujoco>
