"""Config overrides the tests share (imported by the test modules and their worker
subprocesses, which do not load conftest.py)."""

# `quick` with the paper's ENAC instead of its own: the SAM's action noise, statistics carried
# over between updates, a fixed trust region of ε_KL 0.5 and no feedforward (`actor.time_basis`
# 0). The train-loop, checkpoint and comparison tests run this form (their properties are the
# loop's, not the estimator's, and they share its compiled programs); `quick`'s own estimator is
# tested in test_paper_mode.py and test_distributed.py (PARAM_SEARCHES), its feedforward in
# test_policy.py.
SAM = ["enac.exploration=action", "enac.antithetic=false", "enac.param_sigma=0.05",
       "enac.ridge_rel=0", "enac.eps_kl=0.5", "enac.eps_kl_decay=1", "enac.post_step_decay=0.9",
       "actor.time_basis=0"]

# the small runs of test_train.py, test_reliability.py and test_compare.py: one list, so that
# their compiled programs are one persistent-cache entry
SMALL_RUN = SAM + ["enac.batch_size=2", "train.updates=3", "train.checkpoint_every=1",
                   "enac.eps_kl=2.0"]

# the stand-in episode's trainers of test_distributed.py and test_compare.py (the SAM over 8
# rollouts with half the statistics carried over)
STAND_IN = SAM + ["enac.batch_size=8", "enac.eps_kl=0.5", "enac.post_step_decay=0.5"]
