# CPU default (make train): about 5 minutes on 2 cores, compile included.
# 64 rollouts per update and ENAC statistics carried over between updates (post_step_decay 0.9:
# about 640 effective rollouts for the 171 unknowns of the critic), trust-region steps.
policy:
  sigma_scale: 1.0
enac:
  mode: batched
  batch_size: 64
  step: trust_region
  eps_kl: 0.5
  ridge: 1.0e-4
  post_step_decay: 0.9
train:
  updates: 30
  checkpoint_every: 10
