#!/usr/bin/env python
"""Where a control step's time goes on the device: a ``jax.profiler`` trace, summarised.

    python benchmarks/profile_step.py [--config gpu] [--batch 16384] [--steps 20]
        [--variants bare,full] [--set k=v ...] [--out DIR]

For each variant (the same jitted functions as ``benchmarks/throughput.py``: ``bare`` = MJX step,
``full`` = the training rollout window) it compiles, warms up, then traces one call of ``steps``
control steps with ``jax.profiler.trace(create_perfetto_trace=True)`` and reads the trace back:

* kernels launched per control step, their mean duration, and the device-busy fraction
  (union of kernel intervals over the wall time of the call): a step made of many short
  kernels with idle gaps between them is launch/latency-bound, not bandwidth- or FLOP-bound;
* the kernels that take the most GPU time, by name (XLA fusion names);
* GPU time per stage of the control step (``by_stage``: the stage each kernel's HLO
  instruction was traced in, as ``benchmarks/compile_time.py`` names them; ``warp``: MuJoCo
  Warp's own kernels, launched from its FFI calls; ``library``: cuBLAS and other kernels that
  no instruction of the program names).

The trace folder stays in ``DIR/<variant>/`` (open ``perfetto_trace.json.gz`` in ui.perfetto.dev);
the summary is ``DIR/profile.json`` and a table on stdout. On the CPU the trace holds host
events only, so the kernel columns are empty there.
"""
from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="gpu")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--batch", type=int, default=16384)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--variants", default="bare,full")
    p.add_argument("--top", type=int, default=12)
    p.add_argument("--out", default="runs/profile")
    a = p.parse_args(argv)
    a.variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    bad = [v for v in a.variants if v not in ("bare", "full")]
    if bad or not a.variants:
        p.error(f"--variants: {','.join(bad) or '(empty)'} not in bare,full")
    if a.batch < 1 or a.steps < 1:
        p.error("--batch and --steps: must be >= 1")
    return a


def _union(intervals):
    total, end = 0.0, -float("inf")
    for s, e in sorted(intervals):
        if e <= end:
            continue
        total += e - max(s, end)
        end = e
    return total


def _sanitize(name: str) -> str:
    """An HLO instruction's name as XLA names its GPU kernel (``.`` and ``-`` become ``_``)."""
    return name.replace(".", "_").replace("-", "_")


def kernel_stages(hlo_text: str) -> dict:
    """Kernel name -> stage of the control step, for every instruction of the optimised HLO
    that carries ``op_name`` metadata (the first of :data:`compile_time.STAGES` in it, else
    ``other``)."""
    import re

    from compile_time import STAGES, _unwrap
    out = {}
    for line in hlo_text.splitlines():
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = ", line)
        if not m:
            continue
        on = re.search(r'op_name="([^"]*)"', line)
        parts = [_unwrap(x) for x in on.group(1).split("/")] if on else []
        out[_sanitize(m.group(1))] = next((x for x in parts if x in STAGES), "other")
    return out


def _stage_of(e: dict, stages: dict) -> str:
    args = e.get("args") or {}
    names = [args.get(key) for key in ("hlo_op", "long_name", "name")] + [e["name"]]
    for v in names:
        n = _sanitize(v.split(" ")[0].lstrip("%")) if isinstance(v, str) else None
        if n in stages:
            return stages[n]
    return "warp" if "cuda_kernel" in e["name"] else "library"


def summarize_trace(trace_dir: Path, steps: int, top: int = 12, stages: dict | None = None) -> dict:
    """Kernel statistics of a perfetto trace: device X-events on stream threads."""
    files = glob.glob(str(trace_dir / "**" / "perfetto_trace.json.gz"), recursive=True)
    if not files:
        return dict(kernels=None, note="no perfetto trace written")
    d = json.load(gzip.open(sorted(files)[-1]))
    ev = d["traceEvents"] if isinstance(d, dict) else d
    pname, tname = {}, {}
    for e in ev:
        if e.get("ph") == "M" and e.get("name") == "process_name":
            pname[e["pid"]] = e["args"]["name"]
        if e.get("ph") == "M" and e.get("name") == "thread_name":
            tname[(e["pid"], e["tid"])] = e["args"]["name"]
    dev = {p for p, n in pname.items() if "/device:" in n and "CPU" not in n}
    threads = collections.Counter()
    kern = []
    for e in ev:
        if e.get("ph") != "X" or e.get("pid") not in dev:
            continue
        t = tname.get((e["pid"], e.get("tid")), "")
        threads[t] += 1
        if "stream" in t.lower():
            kern.append(e)
    if not kern:
        return dict(kernels=0, device_threads=dict(threads))
    t0 = min(e["ts"] for e in kern)
    t1 = max(e["ts"] + e["dur"] for e in kern)
    busy = _union([(e["ts"], e["ts"] + e["dur"]) for e in kern])
    by = collections.defaultdict(lambda: [0, 0.0])
    name_st = collections.defaultdict(collections.Counter)    # per kernel name, µs per stage
    for e in kern:
        by[e["name"]][0] += 1
        by[e["name"]][1] += e["dur"]
        name_st[e["name"]][_stage_of(e, stages or {})] += e["dur"]
    tot = sum(v[1] for v in by.values())
    tops = sorted(by.items(), key=lambda kv: -kv[1][1])[:top]
    st = sum(name_st.values(), collections.Counter())
    by_stage = {k: dict(us_per_step=round(v / steps, 2), share=round(v / tot, 4))
                for k, v in sorted(st.items(), key=lambda kv: -kv[1])}
    return dict(by_stage=by_stage, kernels=len(kern), kernels_per_step=len(kern) / steps,
                mean_kernel_us=tot / len(kern), span_us=t1 - t0, busy_us=busy,
                busy_fraction=busy / (t1 - t0), device_threads=dict(threads),
                top=[dict(name=n[:120], stage="+".join(k for k, _ in name_st[n].most_common()),
                          calls=c, us=round(us, 1), share=round(us / tot, 4))
                     for n, (c, us) in tops])


def main(argv=None) -> int:
    a = parse_args(argv)
    from enac_jax.runtime import configure
    configure(cache=False)
    import jax
    import throughput as tp
    from enac_jax.config import ConfigError
    try:
        cfg, ep, tr = tp.build(a.config, a.overrides)
        tp.check_steps(ep, a.steps)
    except (ConfigError, tp.BenchError) as e:
        print(f"profile_step.py: error: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res = dict(config=a.config, overrides=a.overrides, batch=a.batch, steps=a.steps,
               device=str(jax.devices()[0]), jax=jax.__version__,
               xla_flags=os.environ.get("XLA_FLAGS", ""), date=time.strftime("%Y-%m-%dT%H:%M:%S"),
               variants={})
    s0 = tp.reset_state(ep)
    for v in a.variants:
        if v == "bare":
            fn, args = tp.make_bare(ep, a.steps, s0), tp.bare_inputs(ep, s0, a.batch)
        else:
            fn, args = tp.make_rollout(ep, tr, a.steps, "stochastic"), tp.rollout_inputs(ep, tr, a.batch)
        c = fn.lower(*args).compile()
        jax.block_until_ready(c(*args))
        t = time.perf_counter()
        jax.block_until_ready(c(*args))
        wall = time.perf_counter() - t
        tdir = out / v
        with jax.profiler.trace(str(tdir), create_perfetto_trace=True):
            jax.block_until_ready(c(*args))
        hlo = c.as_text()
        (tdir / "optimised_hlo.txt").write_text(hlo)
        r = dict(wall_s=wall, env_steps_per_s=a.batch * a.steps / wall,
                 **summarize_trace(tdir, a.steps, a.top, kernel_stages(hlo)))
        res["variants"][v] = r
        (out / "profile.json").write_text(json.dumps(res, indent=1))
        print(f"{v}: {a.batch * a.steps / wall / 1e6:.3f} M env-steps/s; kernels/step "
              f"{r.get('kernels_per_step') or 0:.0f}, mean {r.get('mean_kernel_us') or 0:.1f} µs, "
              f"device busy {100 * (r.get('busy_fraction') or 0):.0f} %", flush=True)
        for k, x in (r.get("by_stage") or {}).items():
            print(f"   stage {k:20s} {x['us_per_step']:9.1f} µs/step  {100 * x['share']:5.1f} %")
        for k in r.get("top", [])[:a.top]:
            print(f"   {k['share'] * 100:5.1f} %  {k['calls']:6d} × {k['us'] / k['calls']:7.1f} µs  {k['stage']:17s} {k['name'][:80]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
