# The paper's setting (Katić 2012, §4): MEXONE, sagittal walking at 0.60 m/s, 0.40 m steps,
# 0.075 m swing height; one two-phase step per episode; the same initial deviations in every
# episode; the 62-parameter fuzzy ACTOR; ENAC in sequential mode (one episode per critic
# evaluation, statistics accumulated, the angle gate deciding when to step), > 100 episodes.
gait:
  speed: 0.60
  step_length: 0.40
  clearance: 0.075
actor:
  layout: paper
init:
  mode: fixed
enac:
  mode: sequential
  batch_size: 1
  forgetting: 0.98
  post_step_decay: 0.5
  gate_eps: 0.5
  ridge: 1.0e-4
  step: trust_region
  eps_kl: 0.02
train:
  updates: 200
  checkpoint_every: 20
