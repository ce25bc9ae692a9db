<!-- 3-link hinge arm on a slide base; armature, joint refs, offset inertial frames. -->
<mujoco model="arm_slide">
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="cart" pos="0.1 -0.2 0.3" quat="0.9659258 0 0.2588190 0">
      <joint name="rail" type="slide" axis="1 0.2 0" armature="0.3" damping="1"/>
      <inertial pos="0.02 -0.01 0.03" quat="0.9238795 0.3826834 0 0" mass="2.0" diaginertia="0.05 0.04 0.03"/>
      <body name="l1" pos="0 0 0.1">
        <joint name="j1" type="hinge" axis="0 1 0" pos="0 0 0.02" armature="0.05" ref="0.3"/>
        <inertial pos="0.0 0.01 0.25" quat="0.8660254 0.2 0.3 0.3464102" mass="1.2" diaginertia="0.03 0.028 0.004"/>
        <body name="l2" pos="0.01 0 0.5" euler="10 20 30">
          <joint name="j2" type="hinge" axis="0.3 1 0.1" pos="0.01 0.02 -0.03" armature="0.02"/>
          <inertial pos="0.03 0 0.2" quat="0.7071068 0 0.7071068 0" mass="0.8" diaginertia="0.012 0.01 0.002"/>
          <body name="l3" pos="0 0.05 0.4">
            <joint name="j3" type="hinge" axis="1 0 0" armature="0.01" damping="0.5"/>
            <inertial pos="-0.01 0.02 0.1" quat="0.5 0.5 0.5 0.5" mass="0.4" diaginertia="0.004 0.003 0.001"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
