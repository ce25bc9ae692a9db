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
  # The search noise is one perturbation of θ per episode (state-dependent exploration): with
  # the SAM's per-decision noise the return of this deterministic episode varies with 198
  # action dimensions that ψ's 62 cannot explain (return sd 1.4 at σ = 0.03 N·m against a
  # gradient signal of ~0.06 along the best direction: ~10⁴ episodes for one estimate), with δ
  # of θ the linear critic explains about half of it (held-out R² 0.5 from 100 episodes)
  exploration: parameter
  param_sigma: 0.1
  # on-policy: the statistics are reset after a step (the Algorithm's critic evaluation at
  # the new θ); accumulated without forgetting until the next step
  forgetting: 1.0
  post_step_decay: 0.0
  gate_eps: 0.5
  # the critic with N < K + 1: a ridge of 0.3 × the mean diagonal, and the gate shut until 24
  # episodes (measured: the direction from 32 episodes with this ridge improves as much as
  # OLS from 100; OLS at N ≈ K + 1 = 63 is the worst). 24 rather than 32 gives 8 steps in
  # 200 episodes instead of 6: learned / CTC-alone σ=0 RMS ZMP over seeds 0..4 = 0.410,
  # 0.724, 0.613, 0.657, 0.706 (mean 0.622) against 0.407, 0.773, 0.677, 0.705, 0.664
  # (mean 0.645) with 32; eps_kl_decay 0.98 or param_sigma 0.15 did not help (seeds 1, 2:
  # 0.744, 0.688 and 0.781, 0.752)
  ridge: 1.0e-4
  ridge_rel: 0.3
  min_episodes: 24
  # trust region with the exact Fisher I / σ_p² of the search Gaussian: ‖Δθ‖ = σ_p √ε_KL =
  # 1.0 at the start, × 0.99^(e/2) (0.37 after 200 episodes): steps of 1 overshoot near the
  # optimum
  step: trust_region
  eps_kl: 100.0
  eps_kl_decay: 0.99
train:
  updates: 200
  checkpoint_every: 20
