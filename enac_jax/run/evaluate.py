"""Deterministic evaluation (σ = 0) of a trained ACTOR against CTC alone.

The paper's initial condition, then held-out initial deviations (drawn from another seed, passed
as arrays so the compiled rollout is reused) and, optionally, a held-out model error (another
estimated model: one more compile).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..biped.episode import summarize


def _summary(tr, theta, mode, deviations):
    """Mean-or-CTC rollouts over a list of explicit initial deviations."""
    sts, fells = [], []
    key = jax.random.PRNGKey(0)
    for dev in deviations:
        # record=True although the records are dropped: the same compiled programs as train()'s
        # final traces (mean) and ctc_summary (ctc), so `eval` after `train` loads them from the
        # persistent cache instead of compiling two more (the records cost ~100 floats a step)
        st, fell, _ = tr.evaluate(theta, key, mode=mode, record=True, n=1, deviation=dev)
        sts.append(jax.device_get(st))
        fells.append(np.asarray(fell))
    st = jax.tree_util.tree_map(lambda *x: np.concatenate(x), *sts)
    return summarize(st, np.concatenate(fells), tr.ep.horizon)


def heldout_deviations(tr, n: int, seed: int):
    c = tr.cfg.init
    rng = np.random.default_rng(seed)
    m = int(tr.ep._leg_q.shape[0])
    return [(jnp.asarray(rng.uniform(-1, 1, m) * c.joint_dev, jnp.float32),
             jnp.asarray(rng.uniform(-1, 1, m) * c.vel_dev, jnp.float32)) for _ in range(n)]


def evaluate_run(cfg, tr, ts, n_heldout: int = 4, heldout_model: bool = True) -> dict:
    nominal = [tr.ep._fixed_dev]
    out = _summary(tr, ts.theta, "mean", nominal)
    out["ctc_only"] = _summary(tr, ts.theta, "ctc", nominal)
    out["reduction_vs_ctc"] = 1.0 - out["zmp_rms_mm"] / max(out["ctc_only"]["zmp_rms_mm"], 1e-9)
    devs = heldout_deviations(tr, n_heldout, cfg.init.seed + 101)
    out["heldout_init"] = {"learned": _summary(tr, ts.theta, "mean", devs),
                           "ctc_only": _summary(tr, ts.theta, "ctc", devs)}
    if heldout_model:
        from ..biped.episode import Episode
        from .trainer import Trainer
        c2 = dataclasses.replace(cfg, model_error=dataclasses.replace(
            cfg.model_error, seed=cfg.model_error.seed + 17))
        tr2 = Trainer(c2, Episode(c2, reference=tr.ep.ref))
        out["heldout_model_error"] = {"learned": _summary(tr2, ts.theta, "mean", nominal),
                                      "ctc_only": _summary(tr2, ts.theta, "ctc", nominal)}
    return out


def ctc_summary(cfg, tr=None):
    """CTC alone on the config's episode (its initial deviation): summary and per-step records."""
    from .trainer import Trainer
    tr = tr or Trainer(cfg)
    st, fell, traj = tr.evaluate(tr.theta0, jax.random.PRNGKey(0), mode="ctc", record=True, n=1,
                                 deviation=tr.ep._fixed_dev)
    s = summarize(jax.device_get(st), jax.device_get(fell), tr.ep.horizon)
    return s, jax.tree_util.tree_map(lambda x: np.asarray(x)[0], traj), tr


__all__ = ["evaluate_run", "ctc_summary", "heldout_deviations"]
