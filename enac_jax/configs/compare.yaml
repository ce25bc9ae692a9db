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
enac:
  mode: batched
  batch_size: 32
  step: trust_region
  eps_kl: 0.5
  ridge: 1.0e-4
  post_step_decay: 0.9
train:
  updates: 20
  checkpoint_every: 10
compare:
  # grid: ["enac.eps_kl=0.1,0.5", "policy.sigma_scale=0.5,1"]   # config variants (as --grid)
  learners: [enac, reinforce, pi2, pi2cma, cmaes]
  policies: [fuzzy, rbf]
  seeds: 5
  eval_every: 5
