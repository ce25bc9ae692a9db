"""`enac-jax compare`: every learner × policy over several seeds, the same rollout budget.

Writes ``compare.json`` (curves: RMS ZMP error and return against rollouts used, per learner,
policy and seed; the CTC-alone line) and ``compare.png`` (mean ± spread over seeds).
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from .config import Config


def run_compare(cfg: Config, out: Path, learners=("enac", "reinforce", "pi2", "cmaes"),
                policies=("fuzzy",), seeds=5, progress=True) -> dict:
    from .env import Episode
    from .evaluate import ctc_summary
    from .train import Trainer
    out.mkdir(parents=True, exist_ok=True)
    ep = Episode(cfg)
    ctc, _, _ = ctc_summary(cfg, Trainer(cfg, ep))
    result = {"config": dataclasses.asdict(cfg), "ctc_only": ctc, "curves": []}
    for learner in learners:
        for pol in policies:
            for seed in range(seeds):
                c = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, learner=learner, seed=seed))
                tr = Trainer(c, ep)
                ts = tr.init_state()
                rms, ret = [], []
                t0 = time.time()
                for u in range(c.train.updates):
                    ts, m = tr.update(ts)
                    m = jax.device_get(m)
                    rms.append(float(m["zmp_rms_mm"]))
                    ret.append(float(m["ret"]))
                result["curves"].append({"learner": learner, "policy": pol, "seed": seed,
                                         "rollouts": [(u + 1) * tr.batch for u in range(len(rms))],
                                         "zmp_rms_mm": rms, "return": ret,
                                         "seconds": time.time() - t0})
                if progress:
                    print(f"{learner}/{pol}/seed {seed}: {rms[0]:.1f} -> {rms[-1]:.1f} mm",
                          file=sys.stderr)
    (out / "compare.json").write_text(json.dumps(result, indent=1))
    _figure(result, out / "compare.png")
    return result


def rollouts_to_target(curve, target):
    for n, v in zip(curve["rollouts"], curve["zmp_rms_mm"]):
        if v <= target:
            return n
    return None


def _figure(result, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.6))
    groups = {}
    for c in result["curves"]:
        groups.setdefault((c["learner"], c["policy"]), []).append(c)
    for (l, p), cs in groups.items():
        x = np.array(cs[0]["rollouts"])
        y = np.array([c["zmp_rms_mm"] for c in cs])
        ax.plot(x, y.mean(0), label=f"{l} / {p}")
        ax.fill_between(x, y.min(0), y.max(0), alpha=0.2)
    ax.axhline(result["ctc_only"]["zmp_rms_mm"], color="k", ls="--", lw=1, label="CTC alone")
    ax.set_xlabel("rollouts used")
    ax.set_ylabel("RMS ZMP error [mm]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
