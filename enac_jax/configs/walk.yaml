# Walking: the DCM-stabilised CTC (controller.stabiliser: dcm) plus a compensator trained on
# walking episodes. Every rollout is a window of consecutive steps from its own random start
# (±init.joint_dev, ±init.vel_dev) with its own estimated model (±10 % per link, drawn from its
# key); the reward and the ACTOR's input are the paper's eq. (2) per sole; a fall makes every
# step left BAD and is learned from. Evaluate with `enac-jax walk --run RUN --controller learned`
# against `--controller stabilised` (held-out seeds).
#
# This is the short CPU form: 4-step windows, 96 rollouts per update, 20 updates (below the
# stabilised CTC over five seeds, RESULTS §10: 96 rollouts 30.1 %, 64: 29.6 %; before the tree
# kinematics 64: 30.5 %, 32: 29.3 %). The full form
# on one GPU: --set gait.window_steps=20 --set gait.n_steps=25 --set enac.batch_size=4096
controller:
  stabiliser: dcm
gait:
  window_steps: 4
  n_steps: 9
init:
  mode: random
model_error:
  per_rollout: true
reward:
  zmp: sole
  fall_penalty: true
  # Fig. 4 breakpoints on the sole's own scale (sensing points 0.06 m ahead of and 0.05 m behind
  # the sole centre, 0.03 m to each side): HUGE starts near the sole edge
  x_small: 0.010
  x_medium: 0.025
  x_huge: 0.050
  y_small: 0.005
  y_medium: 0.012
  y_huge: 0.025
actor:
  # the sets' ±1 at ±20 mm (x) and ±10 mm (y): the per-sole errors the stabilised CTC left
  # before the planned double-support split (RMS ≈ 22 mm x, 10 mm y over 4-step walks); on that
  # split (13.5 / 6.9 mm over 20 steps) ±13 / ±7 mm (75 / 150) learned no better (RESULTS §10)
  input_scale_x: 50.0
  input_scale_y: 100.0
  # double support with its own ACTOR parameters (340 in all): the shared ACTOR's torques,
  # learned for single support, made double support worse (the landed foot takes the swing
  # leg's torques); its own set lowers the walk's per-sole error by 29 % against 22 %, over five
  # training seeds (RESULTS §10)
  double_support: own
# ENAC with its search noise in θ, the δ in mirrored pairs on one drawn start and model (the
# pair's difference holds the condition fixed), the relative ridge, on-policy statistics and a
# shrinking trust region: configs/compare.yaml's estimator. The SAM (exploration: action,
# eps_kl 0.5, post_step_decay 0.9) did not learn on walking (RESULTS §10)
enac:
  mode: batched
  batch_size: 96
  exploration: parameter
  param_sigma: 0.1
  antithetic: true
  step: trust_region
  eps_kl: 200.0
  eps_kl_decay: 0.85
  ridge: 1.0e-4
  ridge_rel: 0.3
  post_step_decay: 0.0
train:
  updates: 20
  checkpoint_every: 5
