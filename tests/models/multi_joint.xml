<!-- Chain whose bodies carry several joints each (hinge+hinge, slide+hinge, hinge+ball, ball+slide, hinge+slide+hinge). -->
<mujoco model="multi_joint">
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="b1" pos="0 0 0.5" euler="5 -10 15">
      <joint name="b1_x" type="hinge" axis="1 0 0" pos="0 0 0.05" armature="0.03"/>
      <joint name="b1_y" type="hinge" axis="0 1 0" pos="0.02 -0.01 0" armature="0.02" ref="-0.4"/>
      <inertial pos="0.05 0.02 -0.1" quat="0.9238795 0.2209424 0.2209424 0.2209424" mass="1.4" diaginertia="0.03 0.02 0.01"/>
      <body name="b2" pos="0 0.1 -0.3">
        <joint name="b2_s" type="slide" axis="0 0.6 0.8" pos="0.1 0 0" armature="0.5" ref="0.05"/>
        <joint name="b2_h" type="hinge" axis="0 0 1" pos="0.03 0.02 0.01" armature="0.04"/>
        <inertial pos="0.0 -0.03 -0.12" quat="0.7071068 0 0 0.7071068" mass="0.9" diaginertia="0.015 0.011 0.004"/>
        <body name="b3" pos="0.05 0 -0.25" euler="30 0 -45">
          <joint name="b3_h" type="hinge" axis="0 1 1" pos="0 0.01 0.03" armature="0.01"/>
          <joint name="b3_b" type="ball" pos="0.01 -0.02 0.02" armature="0.015"/>
          <inertial pos="0.02 0.02 -0.08" quat="0.6 0 0.8 0" mass="0.6" diaginertia="0.006 0.005 0.002"/>
          <body name="b4" pos="0 0 -0.2">
            <joint name="b4_b" type="ball" pos="0 0 0.02" armature="0.01"/>
            <joint name="b4_s" type="slide" axis="1 0 0" armature="0.1"/>
            <inertial pos="0.01 0 -0.05" quat="0.9659258 0.2588190 0 0" mass="0.4" diaginertia="0.002 0.0018 0.0007"/>
          </body>
        </body>
        <body name="b5" pos="0 -0.1 -0.1">
          <joint name="b5_h1" type="hinge" axis="0 1 0" armature="0.02"/>
          <joint name="b5_s" type="slide" axis="0 0 1" pos="0 0.01 0" armature="0.03"/>
          <joint name="b5_h2" type="hinge" axis="1 1 0" pos="0 0.02 0" armature="0.01"/>
          <inertial pos="0 0.03 -0.07" quat="0.8660254 0 0.5 0" mass="0.5" diaginertia="0.003 0.0025 0.001"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
