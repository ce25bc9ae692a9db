<!-- Branching tree: two free bodies, welded (joint-less) bodies, mixed joints, tilted gravity. -->
<mujoco model="random_tree">
  <option gravity="1.2 0.4 -9.5"/>
  <worldbody>
    <body name="fixed_mount" pos="0.3 0.2 0.1" euler="0 0 40">
      <inertial pos="0 0 0" mass="3" diaginertia="0.1 0.1 0.1"/>
      <body name="t1" pos="0.1 0 0.2">
        <joint name="t1_h" type="hinge" axis="0 0 1" armature="0.02"/>
        <inertial pos="0.1 0.02 0.01" quat="0.9 0.1 0.3 0.3" mass="1.1" diaginertia="0.02 0.015 0.006"/>
        <body name="t1a" pos="0.2 0.05 0">
          <joint name="t1a_s" type="slide" axis="0 1 0" armature="0.05"/>
          <inertial pos="0 0.05 0" quat="0.7 0.1 0.7 0.1" mass="0.5" diaginertia="0.004 0.003 0.002"/>
          <body name="t1a_weld" pos="0 0.1 0.05" euler="20 30 40">
            <inertial pos="0.01 0.01 0.01" quat="0.5 0.5 -0.5 0.5" mass="0.2" diaginertia="0.001 0.0008 0.0005"/>
            <body name="t1a_tip" pos="0.05 0 0">
              <joint name="t1a_tip_h" type="hinge" axis="0.2 0.3 0.9" pos="0.01 0 0" armature="0.003"/>
              <inertial pos="0.04 0 0" quat="1 0.2 0 0" mass="0.15" diaginertia="0.0005 0.0004 0.0002"/>
            </body>
          </body>
        </body>
        <body name="t1b" pos="0.2 -0.05 0" euler="0 90 0">
          <joint name="t1b_b" type="ball" pos="0 0.02 0" armature="0.01"/>
          <inertial pos="0.05 -0.01 0.02" quat="0.6 0.8 0 0" mass="0.7" diaginertia="0.006 0.004 0.003"/>
          <body name="t1b_c" pos="0.15 0 0">
            <joint name="t1b_c_h" type="hinge" axis="0 1 0" armature="0.01" ref="0.7"/>
            <inertial pos="0.06 0 0.01" quat="0.9 0 0 0.43589" mass="0.3" diaginertia="0.002 0.0015 0.0006"/>
          </body>
        </body>
      </body>
    </body>
    <body name="float2" pos="-0.5 0.4 0.8">
      <freejoint name="float2_root"/>
      <inertial pos="-0.02 0.04 0.01" quat="0.8 0.2 0.4 0.4" mass="2.5" diaginertia="0.06 0.05 0.03"/>
      <body name="f2a" pos="0 0.2 0">
        <joint name="f2a_h1" type="hinge" axis="1 0 0" armature="0.02"/>
        <inertial pos="0 0.1 0" quat="0.95 0.31225 0 0" mass="0.6" diaginertia="0.005 0.004 0.001"/>
        <body name="f2a_w" pos="0 0.2 0">
          <inertial pos="0 0.02 0" mass="0.1" diaginertia="0.0002 0.0002 0.0002"/>
        </body>
      </body>
      <body name="f2b" pos="0 -0.2 0" euler="45 0 0">
        <joint name="f2b_b" type="ball" armature="0.03"/>
        <inertial pos="0 -0.08 0.02" quat="0.3 0.4 0.5 0.7071" mass="0.8" diaginertia="0.007 0.006 0.002"/>
        <body name="f2b_c" pos="0 -0.2 0">
          <joint name="f2b_c_s" type="slide" axis="0 1 0.3" armature="0.02"/>
          <joint name="f2b_c_h" type="hinge" axis="0 0 1" pos="0 0.02 0" armature="0.01"/>
          <inertial pos="0 -0.05 0" quat="0.7 0 0 0.7" mass="0.4" diaginertia="0.002 0.0015 0.0008"/>
        </body>
      </body>
    </body>
    <body name="pend" pos="1 0 1">
      <joint name="pend_b" type="ball" armature="0.0"/>
      <inertial pos="0 0 -0.3" quat="0.9 0.3 0.1 0.3" mass="1.0" diaginertia="0.01 0.008 0.002"/>
    </body>
  </worldbody>
</mujoco>
