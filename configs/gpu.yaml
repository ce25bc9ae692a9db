# One GPU: large batches (N ≫ K: the ENAC least squares is well posed every update).
enac:
  mode: batched
  batch_size: 4096
  step: trust_region
  eps_kl: 5.0
  ridge: 1.0e-6
train:
  updates: 30
  checkpoint_every: 10
