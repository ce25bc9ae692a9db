"""MJX's Warp backend (``sim.impl: warp``) against its JAX implementation: the same episode.

Warp runs its kernels on the CPU too (LLVM), so the same check runs here and in CI: one CTC
step of the quick config from the same state, stepped by each implementation, must give the
same trajectory, sole forces and ZMP error to float32 accuracy over the 333 control steps (the
controller reads the same public fields from both; Warp's velocity stage is
``controller.com_velocity``)."""
import jax
import numpy as np
import pytest

from enac_jax import config
from enac_jax.config import ConfigError
from enac_jax.run.trainer import Trainer


def _ctc_traj(cfg):
    tr = Trainer(cfg)
    st, fell, traj = tr.evaluate(tr.theta0, jax.random.PRNGKey(0), mode="ctc", record=True, n=1)
    return tr, np.asarray(fell), jax.tree_util.tree_map(lambda x: np.asarray(x)[0], traj)


def test_warp_episode_equals_jax_episode():
    # the JAX side is the quick config's own σ = 0 / CTC program (shared with the other modules)
    _, fell_j, a = _ctc_traj(config.load("quick"))
    tr, fell_w, b = _ctc_traj(config.load("quick", ["sim.impl=warp", "sim.warp_worlds=64"]))
    assert tr.ep.warp and tr.ep.mx_sim is not tr.ep.mx
    assert not fell_j.any() and not fell_w.any()
    np.testing.assert_allclose(b["qpos"], a["qpos"], rtol=0, atol=2e-5)
    W = tr.ep.spec.mass * 9.81
    np.testing.assert_allclose(b["F"], a["F"], rtol=0, atol=1e-3 * W)
    np.testing.assert_allclose(b["dzmp"], a["dzmp"], rtol=0, atol=1e-4)      # m
    # the sole forces are not trivially equal: they carry the weight and move over the step
    total = a["F"].sum(axis=(1, 2))
    assert abs(np.median(total) / W - 1) < 0.1 and np.ptp(a["F"][:, 0, 0]) > 0.1 * W

    # the contact buffer is sized for sim.warp_worlds episodes: a larger batch is refused
    with pytest.raises(ConfigError, match="sim.warp_worlds"):
        Trainer(config.load("quick", ["sim.impl=warp", "sim.warp_worlds=32",
                                      "enac.batch_size=64"]))
