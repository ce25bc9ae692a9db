<mujoco model="mexone">
  <!-- MEXONE 36-DOF humanoid (1.026 m, 8.36 kg). Numbers and sources: README.md in this folder. -->
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" solver="Newton" iterations="2" ls_iterations="4" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>
  <default>
    <default class="mexone">
      <joint type="hinge" limited="true" armature="0.002" damping="0.02"/>
      <motor gear="1" ctrllimited="true"/>
      <geom contype="0" conaffinity="0" group="1" rgba="0.75 0.75 0.78 1"/>
      <site group="3" rgba="1 0 0 1" size="0.004"/>
      <default class="leg"><joint armature="0.01" damping="0.05"/><motor ctrlrange="-20 20"/></default>
      <default class="waist"><joint armature="0.005" damping="0.05"/><motor ctrlrange="-10 10"/></default>
      <default class="arm"><joint armature="0.002" damping="0.02"/><motor ctrlrange="-5 5"/></default>
      <default class="head"><joint armature="0.0001" damping="0.002"/><motor ctrlrange="-1 1"/></default>
      <default class="eye"><joint armature="0.0001" damping="0.002"/><motor ctrlrange="-0.2 0.2"/></default>
      <default class="hand"><joint armature="0.0001" damping="0.001"/><motor ctrlrange="-0.5 0.5"/></default>
      <default class="sole"><geom type="sphere" size="0.005" contype="1" conaffinity="0" condim="3" friction="1 0.005 0.0001" group="2" rgba="0.9 0.2 0.2 1"/></default>
      <!-- touch-sensor zone of a sole sphere: same centre, twice its radius (holds the contact point) -->
      <default class="sole_zone"><site type="sphere" size="0.01" group="4" rgba="0.2 0.9 0.2 0.3"/></default>
    </default>
  </default>
  <worldbody>
    <body name="pelvis" childclass="mexone" pos="0 0 0.5446">
      <freejoint name="root"/>
      <inertial pos="0 0 0.0317405" mass="0.933812" diaginertia="0.00235751 0.00189237 0.00214773"/>
      <geom name="pelvis_geom" type="box" size="0.045 0.085 0.0408" pos="0 0 0.0408"/>
      <site name="imu" pos="0 0 0.0408"/>
      <body name="torso" pos="0 0 0.0817">
        <joint name="waist_roll" class="waist" axis="1 0 0" range="-0.5 0.5"/>
        <joint name="waist_pitch" class="waist" axis="0 1 0" range="-0.5 1.2"/>
        <inertial pos="0 0 0.126437" mass="2.699444" diaginertia="0.0208452 0.0153849 0.00968348"/>
        <geom name="torso_geom" type="box" size="0.055 0.085 0.1283" pos="0 0 0.1283"/>
        <body name="head" pos="0 0 0.2566">
          <joint name="neck_yaw" class="head" axis="0 0 1" range="-1.2 1.2"/>
          <joint name="neck_pitch" class="head" axis="0 1 0" range="-0.6 0.8"/>
          <inertial pos="0 0 0.0715214" mass="0.570184" diaginertia="0.00107196 0.00115855 0.000795381"/>
          <geom name="neck_geom" type="capsule" size="0.018" fromto="0 0 0 0 0 0.0271"/>
          <geom name="head_geom" type="sphere" size="0.058" pos="0 0 0.0851"/>
          <body name="eye_left" pos="0.048 0.03 0.0851">
            <joint name="eye_left_yaw" class="eye" axis="0 0 1" range="-0.6 0.6"/>
            <inertial pos="0 0 0" mass="0.005000" diaginertia="2.88e-07 2.88e-07 2.88e-07"/>
            <geom name="eye_left_geom" type="sphere" size="0.012" rgba="0.1 0.1 0.1 1"/>
            <site name="eye_left_cam" pos="0.012 0 0"/>
          </body>
          <body name="eye_right" pos="0.048 -0.03 0.0851">
            <joint name="eye_right_yaw" class="eye" axis="0 0 1" range="-0.6 0.6"/>
            <inertial pos="0 0 0" mass="0.005000" diaginertia="2.88e-07 2.88e-07 2.88e-07"/>
            <geom name="eye_right_geom" type="sphere" size="0.012" rgba="0.1 0.1 0.1 1"/>
            <site name="eye_right_cam" pos="0.012 0 0"/>
          </body>
        </body>
        <body name="left_upper_arm" pos="0 0.105 0.2266">
          <joint name="left_shoulder_pitch" class="arm" axis="0 1 0" range="-3 1"/>
          <joint name="left_shoulder_roll" class="arm" axis="1 0 0" range="-0.3 3"/>
          <joint name="left_shoulder_yaw" class="arm" axis="0 0 1" range="-1.5 1.5"/>
          <inertial pos="0 0 -0.0958152" mass="0.226556" diaginertia="0.000507086 0.000451748 0.00015585"/>
          <geom name="left_upper_arm_geom" type="capsule" size="0.02" fromto="0 0 -0.01 0 0 -0.1560"/>
          <body name="left_forearm" pos="0 0 -0.1660">
            <joint name="left_elbow" class="arm" axis="0 1 0" range="-2.5 0"/>
            <inertial pos="0 0 -0.0724979" mass="0.135432" diaginertia="0.000259178 0.00023893 4.98139e-05"/>
            <geom name="left_forearm_geom" type="capsule" size="0.017" fromto="0 0 -0.01 0 0 -0.1485"/>
            <body name="left_hand" pos="0 0 -0.1585">
              <joint name="left_wrist_yaw" class="arm" axis="0 0 1" range="-1.5 1.5"/>
              <inertial pos="0 0 -0.040132" mass="0.038996" diaginertia="3.96887e-05 2.64839e-05 1.61822e-05"/>
              <geom name="left_palm_geom" type="box" size="0.02 0.01 0.0254" pos="0 0 -0.0254"/>
              <site name="left_palm" pos="0 -0.01 -0.0254"/>
              <body name="left_thumb_link" pos="0.022 0 -0.015">
                <joint name="left_thumb" class="hand" axis="-1 0 0" range="0 1.2"/>
                <inertial pos="0 0 -0.0175" mass="0.003000" diaginertia="3.43e-07 3.43e-07 1.2e-07"/>
                <geom name="left_thumb_geom" type="capsule" size="0.005" fromto="0 0 0 0 0 -0.035"/>
              </body>
              <body name="left_index_link" pos="0.014 0 -0.0508">
                <joint name="left_index" class="hand" axis="-1 0 0" range="0 1.5"/>
                <inertial pos="0 0 -0.0175" mass="0.003000" diaginertia="3.43e-07 3.43e-07 1.2e-07"/>
                <geom name="left_index_geom" type="capsule" size="0.005" fromto="0 0 0 0 0 -0.035"/>
              </body>
              <body name="left_middle_link" pos="0 0 -0.0508">
                <joint name="left_middle" class="hand" axis="-1 0 0" range="0 1.5"/>
                <inertial pos="0 0 -0.0175" mass="0.003000" diaginertia="3.43e-07 3.43e-07 1.2e-07"/>
                <geom name="left_middle_geom" type="capsule" size="0.005" fromto="0 0 0 0 0 -0.035"/>
              </body>
              <body name="left_ring_link" pos="-0.014 0 -0.0508">
                <joint name="left_ring" class="hand" axis="-1 0 0" range="0 1.5"/>
                <inertial pos="0 0 -0.0175" mass="0.003000" diaginertia="3.43e-07 3.43e-07 1.2e-07"/>
                <geom name="left_ring_geom" type="capsule" size="0.005" fromto="0 0 0 0 0 -0.035"/>
              </body>
            </body>
          </body>
        </body>
        <body name="right_upper_arm" pos="0 -0.105 0.2266">
          <joint name="right_shoulder_pitch" class="arm" axis="0 1 0" range="-3 1"/>
          <joint name="right_shoulder_roll" class="arm" axis="1 0 0" range="-3 0.3"/>
          <joint name="right_shoulder_yaw" class="arm" axis="0 0 1" range="-1.5 1.5"/>
          <inertial pos="0 0 -0.0958152" mass="0.226556" diaginertia="0.000507086 0.000451748 0.00015585"/>
          <geom name="right_upper_arm_geom" type="capsule" size="0.02" fromto="0 0 -0.01 0 0 -0.1560"/>
          <body name="right_forearm" pos="0 0 -0.1660">
            <joint name="right_elbow" class="arm" axis="0 1 0" range="-2.5 0"/>
            <inertial pos="0 0 -0.0724979" mass="0.135432" diaginertia="0.000259178 0.00023893 4.98139e-05"/>
            <geom name="right_forearm_geom" type="capsule" size="0.017" fromto="0 0 -0.01 0 0 -0.1485"/>
            <body name="right_hand" pos="0 0 -0.1585">
              <joint name="right_wrist_yaw" class="arm" axis="0 0 1" range="-1.5 1.5"/>
              <inertial pos="0 0 -0.040132" mass="0.038996" diaginertia="3.96887e-05 2.64839e-05 1.61822e-05"/>
              <geom name="right_palm_geom" type="box" size="0.02 0.01 0.0254" pos="0 0 -0.0254"/>
              <site name="right_palm" pos="0 0.01 -0.0254"/>
              <body name="right_thumb_link" pos="0.022 0 -0.015">
                <joint name="right_thumb" class="hand" axis="1 0 0" range="0 1.2"/>
                <inertial pos="0 0 -0.0175" mass="0.003000" diaginertia="3.43e-07 3.43e-07 1.2e-07"/>
                <geom name="right_thumb_geom" type="capsule" size="0.005" fromto="0 0 0 0 0 -0.035"/>
              </body>
              <body name="right_index_link" pos="0.014 0 -0.0508">
                <joint name="right_index" class="hand" axis="1 0 0" range="0 1.5"/>
                <inertial pos="0 0 -0.0175" mass="0.003000" diaginertia="3.43e-07 3.43e-07 1.2e-07"/>
                <geom name="right_index_geom" type="capsule" size="0.005" fromto="0 0 0 0 0 -0.035"/>
              </body>
              <body name="right_middle_link" pos="0 0 -0.0508">
                <joint name="right_middle" class="hand" axis="1 0 0" range="0 1.5"/>
                <inertial pos="0 0 -0.0175" mass="0.003000" diaginertia="3.43e-07 3.43e-07 1.2e-07"/>
                <geom name="right_middle_geom" type="capsule" size="0.005" fromto="0 0 0 0 0 -0.035"/>
              </body>
              <body name="right_ring_link" pos="-0.014 0 -0.0508">
                <joint name="right_ring" class="hand" axis="1 0 0" range="0 1.5"/>
                <inertial pos="0 0 -0.0175" mass="0.003000" diaginertia="3.43e-07 3.43e-07 1.2e-07"/>
                <geom name="right_ring_geom" type="capsule" size="0.005" fromto="0 0 0 0 0 -0.035"/>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="left_thigh" pos="0 0.05 0">
        <joint name="left_hip_yaw" class="leg" axis="0 0 1" range="-0.8 0.8"/>
        <joint name="left_hip_roll" class="leg" axis="1 0 0" range="-0.4 0.8"/>
        <joint name="left_hip_pitch" class="leg" axis="0 1 0" range="-1.8 0.6"/>
        <inertial pos="0 0 -0.101884" mass="1.183776" diaginertia="0.00793162 0.00793162 0.00162683"/>
        <site name="left_hip" pos="0 0 0"/>
        <geom name="left_thigh_geom" type="capsule" size="0.03" fromto="0 0 -0.02 0 0 -0.2288"/>
        <body name="left_shank" pos="0 0 -0.2488">
          <joint name="left_knee" class="leg" axis="0 1 0" range="0 2.4"/>
          <inertial pos="0 0 -0.114061" mass="0.361988" diaginertia="0.00154019 0.00146857 0.000251287"/>
          <site name="left_knee_site" pos="0 0 0"/>
          <geom name="left_shank_geom" type="capsule" size="0.025" fromto="0 0 -0.015 0 0 -0.2358"/>
          <body name="left_foot" pos="0 0 -0.2558">
            <joint name="left_ankle_pitch" class="leg" axis="0 1 0" range="-1.4 1.0"/>
            <joint name="left_ankle_roll" class="leg" axis="1 0 0" range="-0.5 0.5"/>
            <inertial pos="-0.00784785 0 -0.02" mass="0.114532" diaginertia="4.07407e-05 0.000159044 0.000175005"/>
            <site name="left_ankle" pos="0 0 0"/>
            <site name="left_sole" pos="0 0 -0.04"/>
            <geom name="left_ankle_geom" type="box" size="0.03 0.025 0.015" pos="0 0 -0.015"/>
            <geom name="left_sole_geom" type="box" size="0.075 0.04 0.004" pos="0 0 -0.034"/>
            <geom name="left_F1" class="sole" pos="0.06 -0.03 -0.035"/>
            <geom name="left_F2" class="sole" pos="0.06 0.03 -0.035"/>
            <geom name="left_F3" class="sole" pos="-0.05 -0.03 -0.035"/>
            <geom name="left_F4" class="sole" pos="-0.05 0.03 -0.035"/>
            <site name="left_F1_zone" class="sole_zone" pos="0.06 -0.03 -0.035"/>
            <site name="left_F2_zone" class="sole_zone" pos="0.06 0.03 -0.035"/>
            <site name="left_F3_zone" class="sole_zone" pos="-0.05 -0.03 -0.035"/>
            <site name="left_F4_zone" class="sole_zone" pos="-0.05 0.03 -0.035"/>
          </body>
        </body>
      </body>
      <body name="right_thigh" pos="0 -0.05 0">
        <joint name="right_hip_yaw" class="leg" axis="0 0 1" range="-0.8 0.8"/>
        <joint name="right_hip_roll" class="leg" axis="1 0 0" range="-0.8 0.4"/>
        <joint name="right_hip_pitch" class="leg" axis="0 1 0" range="-1.8 0.6"/>
        <inertial pos="0 0 -0.101884" mass="1.183776" diaginertia="0.00793162 0.00793162 0.00162683"/>
        <site name="right_hip" pos="0 0 0"/>
        <geom name="right_thigh_geom" type="capsule" size="0.03" fromto="0 0 -0.02 0 0 -0.2288"/>
        <body name="right_shank" pos="0 0 -0.2488">
          <joint name="right_knee" class="leg" axis="0 1 0" range="0 2.4"/>
          <inertial pos="0 0 -0.114061" mass="0.361988" diaginertia="0.00154019 0.00146857 0.000251287"/>
          <site name="right_knee_site" pos="0 0 0"/>
          <geom name="right_shank_geom" type="capsule" size="0.025" fromto="0 0 -0.015 0 0 -0.2358"/>
          <body name="right_foot" pos="0 0 -0.2558">
            <joint name="right_ankle_pitch" class="leg" axis="0 1 0" range="-1.4 1.0"/>
            <joint name="right_ankle_roll" class="leg" axis="1 0 0" range="-0.5 0.5"/>
            <inertial pos="-0.00784785 0 -0.02" mass="0.114532" diaginertia="4.07407e-05 0.000159044 0.000175005"/>
            <site name="right_ankle" pos="0 0 0"/>
            <site name="right_sole" pos="0 0 -0.04"/>
            <geom name="right_ankle_geom" type="box" size="0.03 0.025 0.015" pos="0 0 -0.015"/>
            <geom name="right_sole_geom" type="box" size="0.075 0.04 0.004" pos="0 0 -0.034"/>
            <geom name="right_F1" class="sole" pos="0.06 -0.03 -0.035"/>
            <geom name="right_F2" class="sole" pos="0.06 0.03 -0.035"/>
            <geom name="right_F3" class="sole" pos="-0.05 -0.03 -0.035"/>
            <geom name="right_F4" class="sole" pos="-0.05 0.03 -0.035"/>
            <site name="right_F1_zone" class="sole_zone" pos="0.06 -0.03 -0.035"/>
            <site name="right_F2_zone" class="sole_zone" pos="0.06 0.03 -0.035"/>
            <site name="right_F3_zone" class="sole_zone" pos="-0.05 -0.03 -0.035"/>
            <site name="right_F4_zone" class="sole_zone" pos="-0.05 0.03 -0.035"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="waist_roll" joint="waist_roll" class="waist"/>
    <motor name="waist_pitch" joint="waist_pitch" class="waist"/>
    <motor name="neck_yaw" joint="neck_yaw" class="head"/>
    <motor name="neck_pitch" joint="neck_pitch" class="head"/>
    <motor name="eye_left_yaw" joint="eye_left_yaw" class="eye"/>
    <motor name="eye_right_yaw" joint="eye_right_yaw" class="eye"/>
    <motor name="left_shoulder_pitch" joint="left_shoulder_pitch" class="arm"/>
    <motor name="left_shoulder_roll" joint="left_shoulder_roll" class="arm"/>
    <motor name="left_shoulder_yaw" joint="left_shoulder_yaw" class="arm"/>
    <motor name="left_elbow" joint="left_elbow" class="arm"/>
    <motor name="left_wrist_yaw" joint="left_wrist_yaw" class="arm"/>
    <motor name="left_thumb" joint="left_thumb" class="hand"/>
    <motor name="left_index" joint="left_index" class="hand"/>
    <motor name="left_middle" joint="left_middle" class="hand"/>
    <motor name="left_ring" joint="left_ring" class="hand"/>
    <motor name="right_shoulder_pitch" joint="right_shoulder_pitch" class="arm"/>
    <motor name="right_shoulder_roll" joint="right_shoulder_roll" class="arm"/>
    <motor name="right_shoulder_yaw" joint="right_shoulder_yaw" class="arm"/>
    <motor name="right_elbow" joint="right_elbow" class="arm"/>
    <motor name="right_wrist_yaw" joint="right_wrist_yaw" class="arm"/>
    <motor name="right_thumb" joint="right_thumb" class="hand"/>
    <motor name="right_index" joint="right_index" class="hand"/>
    <motor name="right_middle" joint="right_middle" class="hand"/>
    <motor name="right_ring" joint="right_ring" class="hand"/>
    <motor name="left_hip_yaw" joint="left_hip_yaw" class="leg"/>
    <motor name="left_hip_roll" joint="left_hip_roll" class="leg"/>
    <motor name="left_hip_pitch" joint="left_hip_pitch" class="leg"/>
    <motor name="left_knee" joint="left_knee" class="leg"/>
    <motor name="left_ankle_pitch" joint="left_ankle_pitch" class="leg"/>
    <motor name="left_ankle_roll" joint="left_ankle_roll" class="leg"/>
    <motor name="right_hip_yaw" joint="right_hip_yaw" class="leg"/>
    <motor name="right_hip_roll" joint="right_hip_roll" class="leg"/>
    <motor name="right_hip_pitch" joint="right_hip_pitch" class="leg"/>
    <motor name="right_knee" joint="right_knee" class="leg"/>
    <motor name="right_ankle_pitch" joint="right_ankle_pitch" class="leg"/>
    <motor name="right_ankle_roll" joint="right_ankle_roll" class="leg"/>
  </actuator>
</mujoco>
