# One GPU: large batches, the same episode.
sim:
  solver_iterations: 1
enac:
  mode: batched
  batch_size: 4096
  step: trust_region
  eps_kl: 0.05
  ridge: 1.0e-6
train:
  updates: 30
  checkpoint_every: 10
