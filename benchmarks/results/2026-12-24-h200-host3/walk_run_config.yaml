model:
  path: models/mexone/scene.xml
  compensation_joints:
  - right_hip_pitch
  - right_knee
  - right_ankle_pitch
  - left_hip_pitch
  - left_knee
  - left_ankle_pitch
sim:
  timestep: 0.002
  substeps: 1
  solver_iterations: 2
  ls_iterations: 4
  solver: newton
  warmstart: true
  jacobian: auto
  impl: jax
  warp_worlds: 16384
  warp_kinematics: warp
  kinematics: tree
  velocity: tree
  joint_limits: false
gait:
  speed: 0.6
  step_length: 0.4
  clearance: 0.075
  dsp_fraction: 0.2
  com_height: 0.48
  zmp_iterations: 3
  foot_spread: 0.1
  preview_time: 1.6
  control_dt: 0.002
  n_steps: 13
  window_step: 3
  window_steps: 8
  arm_swing: 0.0
controller:
  form: hybrid
  gains:
    legs_wn: 30.0
    waist_wn: 30.0
    arms_wn: 20.0
    head_wn: 20.0
    hands_wn: 20.0
    base_wn: 10.0
    zeta: 1.0
  torque_limit_scale: 1.0
  contacts: stance
  blend_gain: 3.0
  contact_eps: 1.0e-09
  closed_form: true
  stabiliser: dcm
  dcm:
    dcm_kp: 20.0
    dcm_ki: 1.0
    integral_max: 0.05
    integral_leak: 0.2
    zmp_max: 0.2
    base_wn: 14.0
    base_rot_wn: 15.0
    swing_level_wn: 30.0
    cop_limit: 0.7
    yaw_limit: 0.0
    step_gain: 1.0
    step_keep: 0.5
    step_max_x: 0.0
    step_max_out: 0.06
    step_max_in: 0.01
    ds_split: planned
model_error:
  mass_rel: 0.1
  com_rel: 0.1
  inertia_rel: 0.1
  seed: 0
  random: true
  per_rollout: true
init:
  joint_dev: 0.03
  vel_dev: 0.1
  mode: random
  seed: 1
  sole_penetration: 0.0006
fall:
  min_base_height: 0.25
  max_tilt: 0.6
  min_body_height: 0.015
actor:
  kind: fuzzy
  layout: full
  input_scale_x: 50.0
  input_scale_y: 100.0
  torque_scale: 1.0
  synergy: []
  mirror: true
  time_basis: 0
  double_support: own
  double_support_input: mean
reward:
  x_small: 0.01
  x_medium: 0.025
  x_huge: 0.05
  y_small: 0.005
  y_medium: 0.012
  y_huge: 0.025
  good: -0.5
  zmp: sole
  fall_penalty: true
policy:
  sigma_scale: 1.0
  sigma_min: 0.1
  action_hold: 10
enac:
  mode: batched
  batch_size: 2048
  gamma: 1.0
  ridge: 0.0001
  forgetting: 1.0
  post_step_decay: 0.0
  gate_eps: 3.141592653589793
  step: trust_region
  alpha: 0.1
  eps_kl: 200.0
  max_norm: 0.0
  max_fall_fraction: 0.5
  exploration: parameter
  param_sigma: 0.1
  common_condition: false
  antithetic: true
  recenter: false
  min_episodes: 0.0
  ridge_rel: 0.3
  eps_kl_decay: 0.85
train:
  updates: 30
  seed: 0
  checkpoint_every: 10
  learner: enac
  probe: false
  xla_triton_gemm: true
baselines:
  alpha: 0.05
  sigma0: 0.3
  h: 10.0
  decay: 0.98
  cov_max: 1.0
push:
  force:
  - 0.0
  - 0.0
  start: 0.15
  duration: 0.0
compare:
  learners:
  - enac
  - reinforce
  - pi2
  - cmaes
  policies:
  - fuzzy
  - rbf
  seeds: 5
  eval_every: 5
  grid: []
