<mujoco model="mexone_scene">
  <include file="mexone.xml"/>
  <visual>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.6 0.6 0.6"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.3 0.4 0.5" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="0" conaffinity="1" condim="3" friction="1 0.005 0.0001"/>
  </worldbody>
  <sensor>
    <!-- sole force sensors of eq. (2), sensordata order right F1..F4, left F1..F4: the normal
         force of the contacts inside each sphere's zone (site of mexone.xml). Here, with the
         floor, not in mexone.xml: MJX's touch-sensor stage needs at least one contact in the
         model (mujoco-mjx 3.17 fails on mexone.xml alone in mjx.forward otherwise) -->
    <touch name="right_F1_touch" site="right_F1_zone"/>
    <touch name="right_F2_touch" site="right_F2_zone"/>
    <touch name="right_F3_touch" site="right_F3_zone"/>
    <touch name="right_F4_touch" site="right_F4_zone"/>
    <touch name="left_F1_touch" site="left_F1_zone"/>
    <touch name="left_F2_touch" site="left_F2_zone"/>
    <touch name="left_F3_touch" site="left_F3_zone"/>
    <touch name="left_F4_touch" site="left_F4_zone"/>
  </sensor>
  <keyframe>
    <!-- all 36 joints 0 (upright, straight legs, arms hanging); sole spheres just touch the floor -->
    <key name="stand" qpos="0 0 0.5446 1 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0" qvel="0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
