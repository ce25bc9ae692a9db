"""Where the cold start of the learning update goes, per XLA flag setting.

    python benchmarks/compile_time.py [--config gpu] [--set K=V ...]
        [--flags="SETTING;SETTING;..."] [--out FILE.json]

Each SETTING (``;``-separated; ``-`` for XLA's defaults) is a space-separated list of XLA flags
that a fresh process runs with (``XLA_FLAGS`` set before JAX starts, no persistent compile
cache, so every figure is a cold one). The child times, for the Trainer's update program:

* ``build_s``: the Episode and Trainer (model, reference gait, estimated model);
* ``lower_s``: tracing and lowering of the update to StableHLO (Python);
* ``compile_s``: XLA's compile of that program (autotuning included);
* ``first_call_s`` and ``call_s`` (the median of three more): running it;
* ``hlo_ops`` and ``hlo_fusions``: the instructions of the optimised HLO, and the fusions among
  them (about the kernels that LLVM and ptxas compile), a size for the compile;
  ``hlo_fusions_by_stage`` the fusions per stage of the control step (:data:`STAGES`, as the
  episode names them in the HLO's metadata).

The time to the learning target on a cold start is about ``build_s + lower_s + compile_s`` plus
a few update calls; ``benchmarks/learning.py`` measures the whole. A flag that makes the step
slower shows in ``call_s`` (the update at the config's batch).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


# the stages of the control step as Episode.step / Episode.rollout name them (jax.named_scope):
# the optimised HLO's op_name metadata says which one each fusion comes from
STAGES = ("reset", "position_velocity", "stabiliser", "computed_torque", "physics", "readout")


def _unwrap(name: str) -> str:
    """A scope's name without the transformations around it (``vmap(reset)`` -> ``reset``)."""
    while (m := re.fullmatch(r"[\w.]+\((.*)\)", name)):
        name = m.group(1)
    return name


def fusions_by_stage(lines: list[str]) -> dict:
    """Fusions of the optimised HLO per stage of the step (the first stage named in a fusion's
    op_name; ``other``: the rest of the step, the policy, the learner)."""
    out = dict.fromkeys(STAGES + ("other",), 0)
    for x in lines:
        if " fusion(" not in x:
            continue
        m = re.search(r'op_name="([^"]*)"', x)
        parts = [_unwrap(p) for p in m.group(1).split("/")] if m else []
        out[next((p for p in parts if p in STAGES), "other")] += 1
    return out


def child(config: str, overrides: list[str]) -> dict:
    t0 = time.perf_counter()
    from enac_jax.runtime import configure
    configure(cache=False)    # no compile cache, hence no exported program either
    import jax

    from enac_jax.config import load
    from enac_jax.run.trainer import Trainer
    t_import = time.perf_counter() - t0
    cfg = load(config, overrides + ["train.probe=true"])
    t = time.perf_counter()
    tr = Trainer(cfg)
    ts = tr.init_state()
    build = time.perf_counter() - t
    t = time.perf_counter()
    low = tr.update.lower(ts)
    lower = time.perf_counter() - t
    t = time.perf_counter()
    comp = low.compile()
    compile_s = time.perf_counter() - t
    try:
        text = comp.as_text()
        lines = [x for x in text.splitlines() if " = " in x and not x.lstrip().startswith(("//", "#"))]
        ops, fusions = len(lines), sum(1 for x in lines if " fusion(" in x)
        by_stage = fusions_by_stage(lines)
    except Exception:       # as_text is not offered for every backend
        ops = fusions = by_stage = None
    params = tr.update.params
    t = time.perf_counter()
    out = jax.block_until_ready(comp(ts, params))
    first = time.perf_counter() - t
    calls = []
    for _ in range(3):
        t = time.perf_counter()
        out = jax.block_until_ready(comp(out[0], params))
        calls.append(time.perf_counter() - t)
    return dict(import_s=round(t_import, 2), build_s=round(build, 2), lower_s=round(lower, 2),
                compile_s=round(compile_s, 2), first_call_s=round(first, 3),
                call_s=round(statistics.median(calls), 3), hlo_ops=ops, hlo_fusions=fusions,
                hlo_fusions_by_stage=by_stage,
                batch=tr.batch, horizon=tr.ep.horizon, device=str(jax.devices()[0]),
                jax=jax.__version__)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="gpu")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V")
    ap.add_argument("--flags", default="-", help="';'-separated XLA flag settings ('-': defaults)")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--logs", type=Path, help="folder for each child's stderr (flagsN.log)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(child(a.config, a.overrides)))
        return 0
    base = os.environ.get("XLA_FLAGS", "")
    rows = []
    for i, setting in enumerate(s.strip() for s in a.flags.split(";") if s.strip()):
        flags = "" if setting == "-" else setting
        env = dict(os.environ, XLA_FLAGS=" ".join(x for x in (base, flags) if x))
        env["PYTHONPATH"] = os.pathsep.join(x for x in (str(ROOT), env.get("PYTHONPATH", "")) if x)
        cmd = [sys.executable, __file__, "--child", "--config", a.config]
        for o in a.overrides:
            cmd += ["--set", o]
        t = time.perf_counter()
        p = subprocess.run(cmd, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t
        if a.logs:
            a.logs.mkdir(parents=True, exist_ok=True)
            (a.logs / f"flags{i}.log").write_text(f"XLA_FLAGS={env['XLA_FLAGS']}\n" + p.stderr)
        if p.returncode != 0:
            row = dict(flags=flags or "(defaults)", error=p.stderr.strip().splitlines()[-1:])
        else:
            row = dict(flags=flags or "(defaults)", wall_s=round(wall, 2),
                       **json.loads(p.stdout.strip().splitlines()[-1]))
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
        if a.out:
            a.out.parent.mkdir(parents=True, exist_ok=True)
            a.out.write_text(json.dumps(dict(config=a.config, overrides=a.overrides, rows=rows), indent=1))
    for r in rows:
        if r.get("hlo_fusions_by_stage"):
            print(f"fusions by stage ({r['flags']}): {r['hlo_fusions_by_stage']}")
    print("| XLA flags | build s | lower s | compile s | first call s | call s | HLO ops | fusions |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        if "error" in r:
            print(f"| {r['flags']} | failed: {r['error']} ||||||| ")
        else:
            print(f"| {r['flags']} | {r['build_s']} | {r['lower_s']} | {r['compile_s']} | "
                  f"{r['first_call_s']} | {r['call_s']} | {r['hlo_ops']} | {r['hlo_fusions']} |")
    return 0 if all("error" not in r for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
