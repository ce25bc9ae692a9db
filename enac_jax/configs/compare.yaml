# `enac-jax compare --config compare --out runs/compare`: every learner ×
# policy representation × seed with the same rollout budget.
#
# Budget (CPU-sized): 20 updates × 32 rollouts = 640 rollouts per run, for every learner (the
# parameter-space learners pi2 / pi2cma / cmaes run 32 perturbed θ per update, CMA-ES population
# = 32). On 2 CPU cores one learner × policy × seed run takes about 1-2 min (about 3 s per update
# of 32 rollouts) plus one compile (30-90 s) per learner × policy; the full default study
# (5 learners × 2 policies × 5 seeds = 50 runs) is about 1.5 h on CPU. On a GPU raise the budget
# with e.g. --set enac.batch_size=256 --set train.updates=100.
# The σ = 0 evaluation (policy mean at the nominal initial deviation) every 5 updates is one more
# rollout, not counted in the budget.
policy:
  sigma_scale: 1.0
# ENAC with its search noise in θ (one perturbation δ per rollout, the mean action of θ + δ), the
# δ in mirrored pairs, the relative ridge for N = 32 < K + 1 = 171 unknowns, on-policy statistics
# and a trust region shrinking by 0.85 per update (steps of ‖Δθ‖ = σ_p √ε_KL: 1.41 → 0.28);
# benchmarks/RESULTS.md §6 has the settings this was chosen among and the SAM form of the paper
# (enac.exploration: action, eps_kl 0.5, post_step_decay 0.9)
enac:
  mode: batched
  batch_size: 32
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
  checkpoint_every: 10
compare:
  # grid: ["enac.eps_kl=0.1,0.5", "policy.sigma_scale=0.5,1"]   # config variants (as --grid)
  learners: [enac, reinforce, pi2, pi2cma, cmaes]
  policies: [fuzzy, rbf]
  seeds: 5
  eval_every: 5
