#!/usr/bin/env python
"""Time-to-learn: wall-clock and rollouts until the learned compensator halves CTC-alone's error.

    python benchmarks/learning.py [--config gpu] [--set k=v ...] [--target-frac 0.5]
        [--max-updates N] [--eval-every 1] [--out FILE.json]

Target: the deterministic (σ = 0) RMS ZMP error of the paper's initial condition (the config's
fixed deviation) at or below ``target_frac`` × CTC alone's on the same condition.

CTC alone's error is a constant of the task (like the paper's CTC curve): it is computed first,
outside the clock (``--ctc-last``: after the updates, so that what its program shares with the
update, e.g. MuJoCo Warp's kernel compile with ``sim.impl: warp``, is inside the clock). The
clock then starts before the Trainer is built, so model loading, the
reference gait, the JIT compile of the update and every update are inside the reported time.
The deterministic error is measured without a second compiled program: with ``train.probe``
(set here) rollout 0 of every batch runs the ACTOR mean and is left out of the statistics, so
update u reports the σ = 0 error of θ after u − 1 steps (one update late: conservative).
The run stops at the first hit or after ``max_updates``.

The paper's sequential loop would run the same rollouts one after another: its time is
estimated as rollouts-to-target × the wall time of one single-episode rollout (batch 1, compiled,
median of 3), which is what one episode costs in our own simulator on this device.

The JSON (``--out``) is rewritten after every update (``"complete": false`` until the end).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

T_IMPORT = time.perf_counter()


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="gpu")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--target-frac", type=float, default=0.5)
    p.add_argument("--max-updates", type=int, default=None, help="default: train.updates")
    p.add_argument("--ctc-last", action="store_true",
                   help="CTC alone after the updates instead of before (the clock then also "
                        "covers what the two share, e.g. MuJoCo Warp's kernel compile; every "
                        "update runs, the target is found afterwards)")
    p.add_argument("--out", default=None)
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="persistent compile cache (default none: the cold time, compile included)")
    p.add_argument("--no-sequential", action="store_true",
                   help="leave out the batch-1 episode that estimates the sequential loop (its "
                        "compile comes after the clock, but takes as long as the update's)")
    p.add_argument("--no-exported", action="store_true",
                   help="trace the update in every process (no exported program beside the "
                        "cache: enac_jax.run.programs), the baseline of a warm run")
    a = p.parse_args(argv)
    if not 0 < a.target_frac < 1:
        p.error("--target-frac: must be in (0, 1)")
    return a


def _hit(row, target) -> bool:
    return row["eval_rms_mm"] is not None and row["eval_rms_mm"] <= target and not row["eval_fell"]


def _write(path, data):
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def main(argv=None) -> int:
    a = parse_args(argv)
    # the compile cache only where asked for (cold compile times by default)
    from enac_jax.runtime import configure
    configure(cache=a.cache or False)
    from enac_jax.run import programs
    programs.ENABLED = not a.no_exported
    import jax

    from enac_jax.config import ConfigError, load
    from enac_jax.run.loop import host_metrics
    from enac_jax.run.trainer import Trainer

    try:
        cfg = load(a.config, a.overrides + ["train.probe=true"])
    except ConfigError as e:
        print(f"learning.py: error: {e}", file=sys.stderr)
        return 2
    if cfg.init.mode != "fixed":
        print("learning.py: error: init.mode: must be fixed (the target is the paper's single "
              "initial condition)", file=sys.stderr)
        return 2
    max_updates = a.max_updates or cfg.train.updates
    from enac_jax.run.evaluate import ctc_summary

    def ctc_alone() -> dict:
        """CTC alone's error, its seconds and the target: the JSON's ctc_* and target_mm."""
        tc = time.perf_counter()
        s, _, _ = ctc_summary(cfg)
        return dict(ctc_s=round(time.perf_counter() - tc, 2), ctc_rms_mm=s["zmp_rms_mm"],
                    ctc_fell=int(s["fell"]), target_mm=a.target_frac * s["zmp_rms_mm"])
    t_ready = time.perf_counter()
    ctc = None if a.ctc_last else ctc_alone()
    t0 = time.perf_counter()
    tr = Trainer(cfg)
    ts = tr.init_state()
    nominal = tr.ep.params.nominal()
    k0 = jax.random.PRNGKey(0)
    t_setup = time.perf_counter() - t0
    res = dict(complete=False, config=a.config, overrides=a.overrides, device=str(jax.devices()[0]),
               device_count=jax.device_count(), platform=jax.default_backend(),
               host=platform.node(), jax=jax.__version__, date=time.strftime("%Y-%m-%dT%H:%M:%S"),
               xla_flags=os.environ.get("XLA_FLAGS", ""), cache=a.cache,
               exported=programs.folder() is not None,
               batch=tr.batch, K=tr.K, horizon=tr.ep.horizon, learner=cfg.train.learner,
               import_s=round(t_ready - T_IMPORT, 2), setup_s=round(t_setup, 2),
               ctc_last=a.ctc_last, target_frac=a.target_frac, **(ctc or {}),
               rows=[], reached=False, time_to_target_s=None, rollouts_to_target=None)
    if ctc:
        print(f"CTC alone {ctc['ctc_rms_mm']:.1f} mm ({ctc['ctc_s']:.1f} s, outside the clock); "
              f"target {ctc['target_mm']:.1f} mm; batch {tr.batch}; setup {t_setup:.1f} s",
              file=sys.stderr)
    for u in range(max_updates):
        tu = time.perf_counter()
        ts, m = tr.update(ts)
        m = host_metrics(jax.device_get(m))
        t_upd = time.perf_counter() - tu
        # the probe of update u measured θ after u steps, i.e. u·batch rollouts of learning
        row = dict(update=u, rollouts=u * tr.batch, update_s=round(t_upd, 3),
                   stochastic_rms_mm=m["zmp_rms_mm"], fell=m["fell"], skipped=m["skipped"],
                   eval_rms_mm=m["probe_rms_mm"], eval_fell=m["probe_fell"],
                   elapsed_s=round(time.perf_counter() - t0, 3))
        res["rows"].append(row)
        print(f"update {u}: {row['update_s']:.2f} s, stochastic {row['stochastic_rms_mm']:.1f} mm"
              + f", σ=0 {row['eval_rms_mm']:.1f} mm"
              + f", elapsed {row['elapsed_s']:.1f} s", file=sys.stderr, flush=True)
        _write(a.out, res)
        if ctc and _hit(row, ctc["target_mm"]):
            res.update(reached=True, time_to_target_s=row["elapsed_s"],
                       rollouts_to_target=row["rollouts"], updates_to_target=u)
            break
    if a.ctc_last:      # CTC alone now, and the first update that was at the target
        ctc = ctc_alone()
        res.update(ctc)
        print(f"CTC alone {ctc['ctc_rms_mm']:.1f} mm ({ctc['ctc_s']:.1f} s, after the clock); "
              f"target {ctc['target_mm']:.1f} mm", file=sys.stderr)
        hit = next((r for r in res["rows"] if _hit(r, ctc["target_mm"])), None)
        if hit is not None:
            res.update(reached=True, time_to_target_s=hit["elapsed_s"],
                       rollouts_to_target=hit["rollouts"], updates_to_target=hit["update"])
    # one SAM episode at batch 1, as the sequential loop runs it (compiled once here, outside
    # the measured time-to-target)
    if not a.no_sequential:
        from enac_jax.run.trainer import compiler_options
        single = jax.jit(lambda th, k, p: tr.rollouts(th, k, 1, params=p),
                         compiler_options=compiler_options(tr.cfg))
        one = lambda: jax.block_until_ready(single(ts.theta, k0, nominal))
        one()
        times = []
        for _ in range(3):
            t = time.perf_counter()
            one()
            times.append(time.perf_counter() - t)
        res["single_episode_s"] = statistics.median(times)
        n = res["rollouts_to_target"] if res["reached"] else len(res["rows"]) * tr.batch
        res["sequential_estimate_s"] = n * res["single_episode_s"]
    upd = [r["update_s"] for r in res["rows"][1:]] or [res["rows"][0]["update_s"]]
    res["update_s_median_warm"] = statistics.median(upd)
    res["first_update_s"] = res["rows"][0]["update_s"]
    # whether the update ran through its exported program (false: traced, e.g. not exportable)
    res["update_exported"] = tr.update.exported
    res["complete"] = True
    _write(a.out, res)
    print(json.dumps({k: v for k, v in res.items() if k != "rows"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
