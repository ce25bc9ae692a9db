"""Deterministic evaluation (σ = 0) of a trained ACTOR against CTC alone.

The paper's initial condition, then held-out initial deviations (drawn from another seed) and,
optionally, a held-out model error (another estimated model); each is an ``EnvParams`` value, so
the compiled rollout is reused.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..biped.episode import summarize


def _summary(tr, theta, mode, conditions):
    """Mean-or-CTC rollouts over a list of conditions (EnvParams), one episode each."""
    sts, fells = [], []
    key = jax.random.PRNGKey(0)
    for params in conditions:
        # record=True although the records are dropped: the same compiled programs as train()'s
        # final traces (mean) and ctc_summary (ctc), so `eval` after `train` loads them from the
        # persistent cache instead of compiling two more (the records cost ~100 floats a step)
        st, fell, _ = tr.evaluate(theta, key, mode=mode, record=True, n=1, params=params)
        sts.append(jax.device_get(st))
        fells.append(np.asarray(fell))
    st = jax.tree_util.tree_map(lambda *x: np.concatenate(x), *sts)
    return summarize(st, np.concatenate(fells), tr.ep.horizon)


def heldout_deviations(init_cfg, n_legs: int, n: int, seed: int):
    """``n`` initial deviations (Δq, Δq̇) of the ``n_legs`` leg joints of the size of
    ``init_cfg`` (``init.joint_dev``, ``init.vel_dev``), drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    return [(jnp.asarray(rng.uniform(-1, 1, n_legs) * init_cfg.joint_dev, jnp.float32),
             jnp.asarray(rng.uniform(-1, 1, n_legs) * init_cfg.vel_dev, jnp.float32))
            for _ in range(n)]


def evaluate_run(cfg, tr, ts, n_heldout: int = 4, heldout_model: bool = True) -> dict:
    """σ = 0 learned policy vs CTC alone: the config's condition, ``n_heldout`` held-out initial
    deviations, and a held-out model error (another draw: ``model_error.seed + 17``). Every
    condition is an EnvParams value of the same episode: one compiled program per mode."""
    ep = tr.ep
    nominal = [ep.params.nominal()]
    out = _summary(tr, ts.theta, "mean", nominal)
    out["ctc_only"] = _summary(tr, ts.theta, "ctc", nominal)
    out["reduction_vs_ctc"] = 1.0 - out["zmp_rms_mm"] / max(out["ctc_only"]["zmp_rms_mm"], 1e-9)
    held = [ep.condition(deviation=d) for d in
            heldout_deviations(cfg.init, len(ep.leg_q), n_heldout, cfg.init.seed + 101)]
    out["heldout_init"] = {"learned": _summary(tr, ts.theta, "mean", held),
                           "ctc_only": _summary(tr, ts.theta, "ctc", held)}
    if heldout_model:
        me = dataclasses.replace(cfg.model_error, seed=cfg.model_error.seed + 17)
        other = [ep.condition(nominal[0], model_error=me)]
        out["heldout_model_error"] = {"learned": _summary(tr, ts.theta, "mean", other),
                                      "ctc_only": _summary(tr, ts.theta, "ctc", other)}
    return out


def ctc_summary(cfg, tr=None):
    """CTC alone on the config's episode (its initial deviation): summary and per-step records."""
    from .trainer import Trainer
    tr = tr or Trainer(cfg)
    st, fell, traj = tr.evaluate(tr.theta0, jax.random.PRNGKey(0), mode="ctc", record=True, n=1,
                                 params=tr.ep.params.nominal())
    s = summarize(jax.device_get(st), jax.device_get(fell), tr.ep.horizon)
    return s, jax.tree_util.tree_map(lambda x: np.asarray(x)[0], traj), tr


__all__ = ["evaluate_run", "ctc_summary", "heldout_deviations"]
