# CPU default (make train): minutes on 2 cores, compile included.
enac:
  mode: batched
  batch_size: 16
  step: trust_region
  eps_kl: 20.0
  ridge: 1.0e-4
train:
  updates: 40
  checkpoint_every: 10
