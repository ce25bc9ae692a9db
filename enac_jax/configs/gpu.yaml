# One GPU: large batches (N ≫ K: the ENAC least squares is well posed every update).
sim:
  solver_iterations: 1   # RESULTS §1: CTC ZMP moves ≤ 3 mm; H100 full step 1.56 → 2.31 M env-steps/s at 16384 (§4)
enac:
  mode: batched
  batch_size: 4096
  step: trust_region
  eps_kl: 5.0
  ridge: 1.0e-6
train:
  updates: 30
  checkpoint_every: 10
  # cuBLAS for the small batched matrix products instead of Triton's GEMM fusions: the update's
  # cold XLA compile 26.0 → 17.8 s, each update 0.78 → 0.81 s, +3.5 % (H200, RESULTS §5)
  xla_triton_gemm: false
