# CPU default (make train): about 3 minutes on 2 cores, compile included.
# The fuzzy ACTOR (170 parameters) plus a learned feedforward of 8 triangular functions over the
# step with one torque per joint each (actor.time_basis: 48 more), trained by ENAC with its
# search noise in θ:
# 64 rollouts per update in 32 mirrored pairs (δ, −δ), on-policy statistics, the relative ridge
# for N = 64 < K + 1 unknowns and a trust region shrinking by 0.9 per update.
# benchmarks/RESULTS.md §2 has this against the paper's action-space form (enac.exploration:
# action, eps_kl 0.5, post_step_decay 0.9, actor.time_basis 0).
policy:
  sigma_scale: 1.0
actor:
  time_basis: 8
enac:
  mode: batched
  batch_size: 64
  exploration: parameter
  param_sigma: 0.1
  antithetic: true
  step: trust_region
  eps_kl: 100.0
  eps_kl_decay: 0.9
  ridge: 1.0e-4
  ridge_rel: 0.3
  post_step_decay: 0.0
train:
  updates: 30
  checkpoint_every: 10
