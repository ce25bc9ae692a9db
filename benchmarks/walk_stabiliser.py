"""Multi-step walking window under CTC with ``controller.stabiliser`` none vs dcm.

    python benchmarks/walk_stabiliser.py --steps 20 --stabiliser none dcm [--seeds 0 1 2]
        [--init fixed|random] [--set K=V ...] [--variant K=V,K=V ...] [--dump DIR]

For each stabiliser (and each ``--variant``: a dcm config with its overrides, unless they set
``controller.stabiliser``) and model-error seed (``model_error.seed``): one ``gait.window_steps =
N`` episode (CTC alone, u = 0) from the config's initial deviation (``--init random``: drawn per
seed, ±init.joint_dev / ±init.vel_dev); one compiled program per config. Prints one JSON line
per episode: fell, the steps completed (the steps whose end the episode reached), the base roll /
pitch error (max |.| [rad], overall and per step), the combined-CoP ZMP RMS over the steps walked
(the episode metric of :func:`enac_jax.biped.episode.summarize`).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

from enac_jax import config
from enac_jax.biped import episode as env


def program(cfg, reference=None):
    """The episode of ``cfg`` and its jitted CTC rollout (the condition an argument: one compile
    for all seeds)."""
    ep = env.Episode(cfg, reference=reference)
    f = jax.jit(lambda p, key: ep.rollout(p, key, lambda dx, dy: -(dx ** 2 + dy ** 2),
                                          mode="ctc", record=True))
    return ep, f


def run(cfg, seed, ep, f, dump=None, init="fixed", tag=""):
    R = dataclasses.replace
    cfg = R(cfg, model_error=R(cfg.model_error, seed=seed))
    p = ep.condition(model_error=cfg.model_error).nominal()
    if init == "random":       # the seed's own draw of the initial deviation (±init.joint_dev)
        p = p.replace(init_random=jax.numpy.ones((), bool))
    t0 = time.time()
    psi, R_, st, fell, traj = jax.device_get(f(p, jax.random.PRNGKey(seed)))
    wall = time.time() - t0
    if dump:
        keys = [k for k in ("com", "com_vel", "dcm_dz", "cop", "zmp_ref", "base_err", "live", "F")
                if k in traj]
        np.savez(f"{dump}/{cfg.controller.stabiliser}{tag}_{seed}.npz", com_ref=np.asarray(ep.ref.com),
                 phase=ep.ref.phase, stance=ep.ref.stance, **{k: np.asarray(traj[k]) for k in keys})
    s = env.summarize(st, np.asarray(fell), ep.horizon)
    live = np.asarray(traj["live"])
    n_live = int(live.sum())
    starts = np.concatenate([[0], np.flatnonzero(np.diff(ep.ref.stance) != 0) + 1, [ep.horizon]])
    done_steps = int(np.sum(starts[1:] <= n_live))
    be = np.asarray(traj["base_err"])[live]
    return dict(seed=seed, init=init, stabiliser=cfg.controller.stabiliser, steps=len(starts) - 1,
                    fell=bool(fell), steps_completed=done_steps,
                    fell_at_s=round(n_live * cfg.gait.control_dt, 3) if bool(fell) else None,
                    roll_max=float(np.abs(be[:, 3]).max()), pitch_max=float(np.abs(be[:, 4]).max()),
                    pos_xy_max_mm=float(np.abs(be[:, :2]).max() * 1e3),
                    roll_by_step=[round(float(np.abs(np.asarray(traj["base_err"])[a:min(b, n_live), 3]).max()), 3)
                                  for a, b in zip(starts[:-1], starts[1:]) if a < n_live],
                    zmp_rms_mm=round(s["zmp_rms_mm"], 1), zmp_rms_x_mm=round(s["zmp_rms_x_mm"], 1),
                    zmp_rms_y_mm=round(s["zmp_rms_y_mm"], 1), wall_s=round(wall, 1))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="quick")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--stabiliser", nargs="*", default=["none", "dcm"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--variant", action="append", default=[],
                    help="comma-separated KEY=V overrides, one variant per flag (dcm unless it "
                         "sets controller.stabiliser)")
    ap.add_argument("--init", choices=["fixed", "random"], default="fixed",
                    help="fixed: the config's initial deviation; random: drawn per seed")
    ap.add_argument("--dump", default=None, help="folder for per-step records (.npz)")
    a = ap.parse_args()
    ref = None
    # a variant is dcm unless its overrides say otherwise
    runs = ([[f"controller.stabiliser={stab}"] for stab in a.stabiliser]
            + [["controller.stabiliser=dcm"] + v.split(",") for v in a.variant])
    for i, ov in enumerate(runs):
        cfg = config.load(a.config, a.set + ov + [f"gait.window_steps={a.steps}",
                                                  f"gait.n_steps={3 + a.steps + 2}"])
        ep, f = program(cfg, ref)
        ref = ep.ref
        for seed in a.seeds:
            row = run(cfg, seed, ep, f, a.dump, a.init, tag=f"_v{i}")
            row["overrides"] = ov
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
