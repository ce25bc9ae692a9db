<!-- Free-floating torso with a ball-joint limb ending in a hinge chain, and a hinge/slide branch. -->
<mujoco model="floating_ball">
  <option gravity="0.5 -0.3 -9.81"/>
  <worldbody>
    <body name="torso" pos="0 0 1">
      <freejoint name="root"/>
      <inertial pos="0.03 -0.02 0.05" quat="0.9510565 0.1 0.2 0.2090569" mass="8.0" diaginertia="0.4 0.3 0.2"/>
      <body name="upper" pos="0.1 0.15 -0.1" quat="0.9848078 0.1736482 0 0">
        <joint name="shoulder" type="ball" pos="0 0 0.05" armature="0.02"/>
        <inertial pos="0 0.01 -0.15" quat="0.9659258 0 0 0.2588190" mass="1.5" diaginertia="0.02 0.018 0.003"/>
        <body name="lower" pos="0 0 -0.3">
          <joint name="elbow" type="hinge" axis="1 0 0" pos="0 0.01 0.02" armature="0.01"/>
          <inertial pos="0.01 0 -0.12" quat="0.9238795 0 0.3826834 0" mass="1.0" diaginertia="0.01 0.009 0.0015"/>
          <body name="hand" pos="0 0 -0.25" euler="0 15 -20">
            <joint name="wrist" type="hinge" axis="0 1 0.2" armature="0.005"/>
            <inertial pos="0 0 -0.05" quat="0.8 0.36 0.48 0" mass="0.3" diaginertia="0.001 0.0008 0.0004"/>
          </body>
        </body>
      </body>
      <body name="leg" pos="-0.05 -0.1 -0.2">
        <joint name="hip" type="hinge" axis="0 1 0" armature="0.1"/>
        <inertial pos="0 0 -0.2" mass="2.0" diaginertia="0.05 0.05 0.004"/>
        <body name="shin" pos="0 0 -0.4">
          <joint name="knee" type="slide" axis="0 0 1" armature="0.2"/>
          <inertial pos="0.01 0.02 -0.15" quat="0.7071068 0.7071068 0 0" mass="1.2" diaginertia="0.03 0.028 0.002"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
