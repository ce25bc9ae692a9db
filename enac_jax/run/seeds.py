"""``enac-jax train --seeds N [--first-seed K]``: one training run per seed and their summary.

Seed k sets both the learner's seed and the model error's (``train.seed = model_error.seed = k``):
every run learns its own estimated model from its own random numbers. Run k goes to
``OUT/seed-k`` (an ordinary run folder: ``eval``, ``plot``, ``render`` take it), and
``OUT/seeds.json`` holds, per seed, the σ = 0 RMS ZMP error of the learned compensator and of
CTC alone on that run's training condition, their ratio and the falls, then the mean ± sd over
the seeds and how many reach the target (ratio ≤ 0.5). It is rewritten after every seed, so an
interrupted loop keeps the seeds it finished.

The runs are a loop, one run folder each: the condition (the seed's estimated model) is an
argument of the compiled programs, not a constant, so the seeds after the first reuse its
programs. On one GPU ``enac-jax compare --learners enac --vmap-seeds`` runs the seeds as one
vmapped program instead (curves, no run folders).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..config import ConfigError, load

TARGET = 0.5        # learned / CTC alone at σ = 0: the learning target of README and RESULTS


def seed_overrides(k: int) -> list[str]:
    """The overrides of seed ``k``: the learner's and the model error's seed."""
    return [f"train.seed={k}", f"model_error.seed={k}"]


def summarize_seeds(rows: list[dict]) -> dict:
    """Mean ± sd (ddof 1) of the per-seed rows and how many are at the target."""
    r = np.asarray([x["ratio"] for x in rows], float)
    out = dict(seeds=[x["seed"] for x in rows], n=len(rows), target_ratio=TARGET,
               at_target=int(np.sum(r <= TARGET)), fell=int(sum(x["fell"] for x in rows)))
    for key in ("ratio", "learned_mm", "ctc_mm"):
        v = np.asarray([x[key] for x in rows], float)
        out[f"{key}_mean"] = float(v.mean())
        out[f"{key}_sd"] = float(v.std(ddof=1)) if len(v) > 1 else None
    return out


def train_seeds(cfg_path, overrides: list[str], out: Path, seeds: list[int],
                overwrite: bool = False, progress: bool = True) -> dict:
    """Train every seed of ``seeds`` into ``out/seed-k`` and write ``out/seeds.json``; returns
    the summary (also the file's ``summary``). Every config and folder is checked before the
    first run starts."""
    from .evaluate import evaluate_run
    from .loop import MARKER, check_out_dir, load_run, train
    out = Path(out)
    cfgs = [load(cfg_path, list(overrides) + seed_overrides(k)) for k in seeds]
    if out.exists():
        if not out.is_dir():
            raise ConfigError(f"{out}: output path exists and is not a folder")
        foreign = [p.name for p in out.iterdir()
                   if p.name != "seeds.json" and not (p.is_dir() and p.name.startswith("seed-")
                                                     and ((p / MARKER).exists()
                                                          or not any(p.iterdir())))]
        if foreign:
            raise ConfigError(f"{out}: folder holds {foreign[0]}, not a seeds folder of "
                              f"enac-jax train --seeds")
    for k in seeds:
        check_out_dir(out / f"seed-{k}", overwrite)
    rows: list[dict] = []
    result: dict = {}
    for k, cfg in zip(seeds, cfgs):
        run = train(cfg, out / f"seed-{k}", overwrite=overwrite, progress=progress)
        rcfg, tr, ts = load_run(run)
        ev = evaluate_run(rcfg, tr, ts, heldout_model=False)
        learned, ctc = ev["zmp_rms_mm"], ev["ctc_only"]["zmp_rms_mm"]
        rows.append(dict(seed=k, run=str(run), learned_mm=learned, ctc_mm=ctc,
                         ratio=learned / max(ctc, 1e-9), fell=int(ev["fell"]),
                         heldout_init_learned_mm=ev["heldout_init"]["learned"]["zmp_rms_mm"],
                         heldout_init_ctc_mm=ev["heldout_init"]["ctc_only"]["zmp_rms_mm"]))
        result = dict(summary=summarize_seeds(rows), runs=rows)
        tmp = out / "seeds.json.tmp"
        tmp.write_text(json.dumps(result, indent=1))
        os.replace(tmp, out / "seeds.json")
    return result["summary"]


__all__ = ["seed_overrides", "summarize_seeds", "train_seeds", "TARGET"]
