#!/usr/bin/env python
"""Scaling of the sharded ENAC update over devices: correctness on CPU fake devices, and an
estimate of the efficiency on N GPUs.

    python benchmarks/scaling.py [--devices 1,2,4] [--batch 8] [--updates 3] [--seeds S]
        [--episode synthetic|mjx] [--platform cpu|gpu] [--config NAME|FILE] [--set k=v ...]
        [--t1 SECONDS] [--t-serial SECONDS] [--gpus 2,4,8,16,32]
        [--bw-gbs 300] [--latency-us 10] [--rates B:STEPS_PER_S,...] [--out FILE.json]
    python benchmarks/scaling.py --estimate-only --t1 1.31 --batch 4096 \
        --rates 1024:0.473e6,4096:1.048e6,16384:1.228e6      # one H100, benchmarks/RESULTS.md

1. **Correctness** (not speed): for every D in ``--devices`` one SUBPROCESS with
   ``XLA_FLAGS=--xla_force_host_platform_device_count=D`` (XLA flags are per process) runs
   ``--updates`` ENAC updates of ``Trainer.update`` (rollouts sharded over a mesh of D devices,
   ΦᵀΦ and ΦᵀR reduced across them in the same jit) from the same seed, and the statistics A, b,
   the natural gradient w and θ are compared with D = 1.  ``--episode synthetic`` (default) is a
   cheap stand-in rollout (ψ, R from the key and θ); ``--episode mjx`` the real MEXONE episode
   (one MJX compile of 60–100 s per D on a 2-core CPU).  Fake CPU devices share the same cores,
   so their timings say nothing about speed.  On a GPU host, ``--platform gpu --episode mjx
   --devices 1,2,4,8 --batch 4096`` gives the real scaling (CUDA_VISIBLE_DEVICES = the first D).
   ``--seeds S`` also runs ``compare.vmapped_seeds`` (S seeds of the config as one program on
   the 2-D mesh ``("seeds", "batch")``, seeds axis gcd(D, S)) for ``--updates`` updates and
   compares each seed's θ with D = 1 (there: = the seed-by-seed run, tests/test_compare.py).  On
   CPU fake devices a D > 1 sweep with more than one seed per device is skipped: jaxlib's batched
   LAPACK eigh deadlocks XLA's CPU intra-op pool when every fake device runs it at once
   (``distributed.sweep_map``).
2. **Estimate on N GPUs** from a measured one-device time per update T1 (``--t1``; default the
   D = 1 run's own median time per update, which is only meaningful on the target device with
   ``--episode mjx``) and the size of what is reduced per update: the statistics
   (K+1)² + (K+1) floats (A and b; K = 170 → 29 412 floats, 117.6 kB in float32), plus a few
   scalars.  Per update, with T_serial the replicated part (critic solve eigh (K+1)×(K+1), gate,
   optimizer: measured here on device 0 unless ``--t-serial``) and a ring all-reduce of S bytes,
   T_ar(N) = 2(N−1)/N · S/BW + 2(N−1)·α:

   * weak scaling (B rollouts per device, N·B per update): T_N = T1 + T_ar(N), E = T1 / T_N;
   * strong scaling (B per update split N ways): T_N = (T1 − T_serial)/N + T_serial + T_ar(N),
     E = T1 / (N · T_N) -- an upper bound: a GPU's rollout time does not fall linearly once B/N
     is too small to fill it (MJX needs thousands of environments per GPU).

   BW and α default to NVLink-class intra-node figures (300 GB/s, 10 µs per ring step); use
   ``--bw-gbs 25 --latency-us 30`` for an InfiniBand multi-host estimate (the ring latency term
   2(N−1)α is pessimistic for large N: NCCL switches to trees for small messages).  With
   ``--rates`` (a measured one-GPU env-steps/s per batch, e.g. ``benchmarks/throughput.py``) the
   strong-scaling rollout time at B/N per GPU follows that curve.  ``--estimate-only`` skips the
   device runs.  Nothing multi-GPU is measured by this estimate.

Keep it small on the CPU; large batches belong on the GPU machine.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


# --------------------------------------------------------------------------- child side
def _synthetic_episode():
    import jax
    import jax.numpy as jnp
    from flax import struct

    from enac_jax.biped.episode import EpisodeStats

    @struct.dataclass
    class SyntheticParams:
        """The condition of the stand-in: only an initial deviation (Δq, Δq̇), unused by it."""
        init_dev: tuple

        def nominal(self):          # the σ = 0 evaluation of compare.vmapped_seeds
            return self

    class SyntheticEpisode:
        """The rollout signature of ``enac_jax.biped.episode.Episode``; ψ, R from the key and θ
        (no physics)."""
        horizon = 1
        params = SyntheticParams(init_dev=(jnp.zeros(12, jnp.float32), jnp.zeros(12, jnp.float32)))

        def rollout(self, params, key, reward_fn, actor_apply=None, theta=None, sigma_fn=None,
                    score_fn=None, mode="stochastic", gamma=1.0, record=False, explore=None):
            k1, k2 = jax.random.split(key)
            eps = jax.random.normal(k1, theta.shape, jnp.float32)
            x = 0.02 * jax.random.normal(k2, (2,), jnp.float32)
            u = actor_apply(theta, x)
            psi = eps * (1.0 + 0.1 * jnp.tanh(theta))
            R = jnp.dot(psi[:16], jnp.linspace(-1.0, 1.0, 16)) + reward_fn(x[0], x[1]) - jnp.sum(u ** 2)
            o = jnp.ones((), jnp.float32)
            st = EpisodeStats(n=o, sx2=x[0] ** 2, sy2=x[1] ** 2, max_x=jnp.abs(x[0]),
                              max_y=jnp.abs(x[1]), inside=o, qerr2=o, verr2=o, ret=R, sig=o)
            return psi, R, st, eps[0] > 2.5, None

    return SyntheticEpisode()


def _serial_time(K, batch, cfg, reps=20):
    """Time of the replicated part of an update (critic solve, gate, optimizer) on device 0."""
    import jax
    import jax.numpy as jnp

    from enac_jax.learn import enac
    e = cfg.enac
    opt = enac.make_optimizer(mode=e.step, alpha=e.alpha, eps_kl=e.eps_kl, max_norm=e.max_norm or None,
                              schedule={"kind": "exponential", "decay": 0.98} if e.step == "schedule" else None)
    theta = jnp.zeros((K,), jnp.float32)
    psi = jax.random.normal(jax.random.PRNGKey(0), (batch, K))
    R = jnp.sum(psi[:, :4], axis=1)
    st0 = enac.stats_update(enac.stats_init(K), psi, R)

    @jax.jit
    def f(stats):
        r = enac.enac_update(theta, opt.init(theta), stats, psi[:1] * 0.0, R[:1] * 0.0,
                             jnp.zeros((1,)), ridge=e.ridge, w_ref=theta, optimizer=opt)
        return r.theta, r.w

    jax.block_until_ready(f(st0))
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f(st0))
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def child(args):
    import jax
    import numpy as np

    from enac_jax import config
    from enac_jax.run.trainer import Trainer
    over = list(args.set) + [f"enac.batch_size={args.batch}", "enac.mode=batched"]
    cfg = config.load(args.config, over)
    ep = _synthetic_episode() if args.episode == "synthetic" else None
    t0 = time.perf_counter()
    tr = Trainer(cfg, ep)
    t_init = time.perf_counter() - t0
    ts = tr.init_state()
    rows, times, t_compile = [], [], None
    # update 0 compiles (a second compile, e.g. a pytree change of the state, would show in 1)
    for u in range(args.updates + 1):
        t0 = time.perf_counter()
        ts, m = tr.update(ts)
        jax.block_until_ready(ts.theta)
        dt = time.perf_counter() - t0
        if u == 0:
            t_compile = dt
        elif u >= 2 or args.updates < 2:
            times.append(dt)                     # update 1 not timed (see above)
        ls = ts.lstate                           # the ENAC learner's state
        rows.append({"A": np.asarray(ls.stats.A).tolist(), "b": np.asarray(ls.stats.b).tolist(),
                     "w": np.asarray(ls.w_ref).tolist(), "theta": np.asarray(ts.theta).tolist(),
                     "n": float(ls.stats.n), "ret": float(m["ret"])})
    sweep = _sweep(tr, args) if args.seeds else None
    out = {"devices": jax.device_count(), "platform": jax.default_backend(), "sweep": sweep,
           "device": str(jax.devices()[0]), "K": tr.K, "batch": tr.batch, "init_s": t_init,
           "first_update_s": t_compile, "update_s": statistics.median(times) if times else None,
           "serial_s": _serial_time(tr.K, tr.batch, cfg) if jax.device_count() == 1 else None,
           "rows": rows}
    Path(args.child_out).write_text(json.dumps(out))


def _sweep(tr, args):
    """compare.vmapped_seeds with seeds 0..S-1: mesh, per-update θ of every seed, timings; None
    where it would deadlock (several seeds per CPU fake device, see the module docstring)."""
    import jax
    import numpy as np

    from enac_jax.studies import compare
    from enac_jax import distributed
    D = jax.device_count()
    g = distributed.sweep_axis_size(args.seeds, D)
    if jax.default_backend() == "cpu" and D > 1 and args.seeds // g > 1:
        return {"skipped": f"{args.seeds // g} seeds per CPU fake device"}
    update, _, ts = compare.vmapped_seeds(tr, range(args.seeds))
    rows, times, first = [], [], None
    for u in range(args.updates + 1):
        t0 = time.perf_counter()
        ts, _ = update(ts)
        jax.block_until_ready(ts.theta)
        dt = time.perf_counter() - t0
        first = dt if u == 0 else first
        if u >= 2 or (u >= 1 and args.updates < 2):
            times.append(dt)
        rows.append(np.asarray(ts.theta).tolist())
    return {"mesh": [int(update.mesh.shape["seeds"]), int(update.mesh.shape["batch"])],
            "spec": str(ts.theta.sharding.spec), "theta": rows, "first_update_s": first,
            "update_s": statistics.median(times) if times else None}


# --------------------------------------------------------------------------- parent side
def allreduce_s(n, nbytes, bw_gbs, latency_us):
    if n <= 1:
        return 0.0
    return 2 * (n - 1) / n * nbytes / (bw_gbs * 1e9) + 2 * (n - 1) * latency_us * 1e-6


def _rate_at(rates, b):
    """Env-steps/s at batch b, log-log interpolated in a measured {batch: rate} curve."""
    import numpy as np
    bs = np.array(sorted(rates), float)
    rs = np.array([rates[k] for k in sorted(rates)], float)
    return float(np.exp(np.interp(np.log(b), np.log(bs), np.log(rs))))


def estimate(t1, t_serial, K, gpus, bw_gbs, latency_us, batch=None, rates=None):
    """Per N: all-reduce time, weak- and strong-scaling efficiency (see the module docstring).

    With ``rates`` (a measured {batch: env-steps/s} curve of one GPU) the strong-scaling rollout
    time at B/N per GPU is (T1 − T_serial) · (B/N) / B · rate(B) / rate(B/N) instead of the
    linear (T1 − T_serial)/N: a GPU that is not full runs slower per environment.  Outside the
    measured batches the end value is used (optimistic below the smallest one).
    """
    floats = (K + 1) ** 2 + (K + 1) + 8          # A, b, and a few scalars (n, fall counts, metrics)
    nbytes = 4 * floats
    rows = []
    for n in gpus:
        ar = allreduce_s(n, nbytes, bw_gbs, latency_us)
        weak = t1 / (t1 + ar)
        slow = 1.0 if not rates else _rate_at(rates, batch) / _rate_at(rates, batch / n)
        tn = (t1 - t_serial) / n * slow + t_serial + ar
        strong = t1 / (n * tn)
        rows.append({"gpus": n, "allreduce_us": ar * 1e6, "weak_eff": weak, "strong_eff": strong,
                     "strong_speedup": t1 / tn, "per_gpu_batch": None if batch is None else batch / n})
    return floats, nbytes, rows


def print_estimate(args, t1, t_serial, K, src):
    gpus = [int(g) for g in args.gpus.split(",")]
    rates = None
    if args.rates:
        rates = {float(b): float(r) for b, r in (x.split(":") for x in args.rates.split(","))}
    floats, nbytes, est = estimate(t1, t_serial, K, gpus, args.bw_gbs, args.latency_us,
                                   batch=args.batch, rates=rates)
    print(f"\n# estimate on N GPUs: T1 = {t1 * 1e3:.2f} ms/update ({src}), batch {args.batch}, "
          f"T_serial = {t_serial * 1e3:.2f} ms, reduced per update {floats} floats = "
          f"{nbytes / 1e3:.1f} kB, ring all-reduce BW {args.bw_gbs:g} GB/s, "
          f"α {args.latency_us:g} µs/step")
    kind = ("measured one-GPU throughput curve" if rates else
            "linear rollout time: an upper bound")
    print(f"| GPUs | all-reduce [µs] | weak-scaling efficiency | strong-scaling efficiency "
          f"({kind}) | strong speed-up | rollouts per GPU (strong) |")
    print("|---:|---:|---:|---:|---:|---:|")
    for e in est:
        print(f"| {e['gpus']} | {e['allreduce_us']:.0f} | {e['weak_eff']:.4f} | "
              f"{e['strong_eff']:.3f} | {e['strong_speedup']:.2f} | {e['per_gpu_batch']:g} |")
    return floats, nbytes, est


def main(argv=None):
    p = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    p.add_argument("--devices", default="1,2,4")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--updates", type=int, default=3)
    p.add_argument("--episode", choices=["synthetic", "mjx"], default="synthetic")
    p.add_argument("--seeds", type=int, default=0,
                   help="also run S seeds as one program on the (seeds, batch) mesh")
    p.add_argument("--config", default="quick")
    p.add_argument("--platform", choices=["cpu", "gpu"], default="cpu",
                   help="cpu: D fake host devices; gpu: the first D GPUs (real timings)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--t1", type=float, default=None, help="one-GPU seconds per update")
    p.add_argument("--t-serial", type=float, default=None, help="replicated part of T1 [s]")
    p.add_argument("--gpus", default="2,4,8,16,32")
    p.add_argument("--bw-gbs", type=float, default=300.0)
    p.add_argument("--latency-us", type=float, default=10.0)
    p.add_argument("--estimate-only", action="store_true",
                   help="no device runs: the estimate from --t1 (and --K, --batch)")
    p.add_argument("--K", type=int, default=170, help="ACTOR parameters (--estimate-only)")
    p.add_argument("--rates", default=None, metavar="B:STEPS_PER_S,...",
                   help="measured one-GPU env-steps/s per batch, for the strong-scaling estimate")
    p.add_argument("--out", default=None)
    p.add_argument("--child-out", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child_out:
        return child(args)
    if args.estimate_only:
        if args.t1 is None:
            p.error("--estimate-only needs --t1 (a measured one-GPU time per update)")
        t_serial = args.t_serial
        if t_serial is None:
            from enac_jax import config
            cfg = config.load(args.config, list(args.set))
            import jax
            t_serial = _serial_time(args.K, args.batch, cfg)
            src_s = f"measured here on {jax.devices()[0]}"
            if jax.default_backend() == "cpu":
                src_s += "; not a GPU's: pass --t-serial for the target"
        else:
            src_s = "--t-serial"
        print(f"# T_serial {t_serial * 1e3:.2f} ms ({src_s})")
        print_estimate(args, args.t1, min(t_serial, args.t1), args.K, "--t1")
        return 0

    import numpy as np
    devs = [int(d) for d in args.devices.split(",")]
    if 1 not in devs:
        devs = [1] + devs
    bad = [d for d in devs if args.batch % d]
    if bad:
        p.error(f"--batch {args.batch} does not divide over {bad} devices")
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for d in devs:
            env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COORDINATOR")}
            env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
            if args.platform == "cpu":
                env.update(XLA_FLAGS=f"--xla_force_host_platform_device_count={d}",
                           JAX_PLATFORMS="cpu")
            else:                                  # the first d GPUs of this host
                env.update(CUDA_VISIBLE_DEVICES=",".join(map(str, range(d))), JAX_PLATFORMS="cuda")
            out = Path(tmp) / f"d{d}.json"
            cmd = [sys.executable, __file__, "--child-out", str(out), "--batch", str(args.batch),
                   "--updates", str(args.updates), "--episode", args.episode,
                   "--seeds", str(args.seeds),
                   "--config", args.config] + sum((["--set", s] for s in args.set), [])
            t0 = time.perf_counter()
            r = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True)
            if r.returncode:
                sys.stderr.write(r.stdout[-3000:] + r.stderr[-3000:])
                raise SystemExit(f"scaling: child with {d} devices failed")
            res[d] = json.loads(out.read_text())
            res[d]["wall_s"] = time.perf_counter() - t0
    ref = res[1]
    where = ("CPU fake devices (times are NOT speed)" if args.platform == "cpu"
             else f"GPUs ({ref['device']})")
    print(f"# correctness: {args.episode} episode, batch {args.batch}, {args.updates + 1} updates, "
          f"K = {ref['K']}, {where}")
    print("| devices | max |ΔA| / max|A| | max |Δb| / max|b| | max |Δw| / max|w| | max |Δθ| | "
          "first update [s] | update [s] | process wall [s] |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    summary = []
    for d in devs:
        r = res[d]
        diff = {}
        for k in ("A", "b", "w", "theta"):
            x = np.array([row[k] for row in r["rows"]])
            y = np.array([row[k] for row in ref["rows"]])
            diff[k] = float(np.max(np.abs(x - y)) / (1.0 if k == "theta" else max(np.max(np.abs(y)), 1e-30)))
        summary.append({"devices": d, **diff, "first_update_s": r["first_update_s"],
                        "update_s": r["update_s"], "wall_s": r["wall_s"]})
        print(f"| {d} | {diff['A']:.1e} | {diff['b']:.1e} | {diff['w']:.1e} | {diff['theta']:.1e} | "
              f"{r['first_update_s']:.1f} | {r['update_s'] or float('nan'):.3f} | {r['wall_s']:.0f} |")
    if args.seeds:
        print(f"\n# seeds as a mesh axis: {args.seeds} seeds (compare.vmapped_seeds), batch "
              f"{args.batch} each, {args.updates + 1} updates; θ of every seed against D = 1")
        print("| devices | mesh seeds × batch | θ sharding | max |Δθ| | first update [s] | "
              "update [s] |")
        print("|---:|---:|---|---:|---:|---:|")
        base = ref["sweep"]
        for d in devs:
            sw = res[d]["sweep"]
            if "skipped" in sw:
                print(f"| {d} | skipped: {sw['skipped']} | | | | |")
                continue
            dth = float(np.max(np.abs(np.array(sw["theta"]) - np.array(base["theta"]))))
            print(f"| {d} | {sw['mesh'][0]} × {sw['mesh'][1]} | {sw['spec']} | {dth:.1e} | "
                  f"{sw['first_update_s']:.1f} | {sw['update_s'] or float('nan'):.3f} |")
            for row in summary:
                if row["devices"] == d:
                    row["sweep"] = {"mesh": sw["mesh"], "theta": dth,
                                    "first_update_s": sw["first_update_s"],
                                    "update_s": sw["update_s"]}
    t1 = args.t1 if args.t1 is not None else ref["update_s"]
    t_serial = args.t_serial if args.t_serial is not None else ref["serial_s"]
    t_serial = min(t_serial, t1)
    src = "--t1" if args.t1 is not None else f"measured here ({ref['device']}, {args.episode})"
    floats, nbytes, est = print_estimate(args, t1, t_serial, ref["K"], src)
    if args.out:
        Path(args.out).write_text(json.dumps({"args": vars(args), "correctness": summary,
                                              "t1_s": t1, "t_serial_s": t_serial,
                                              "reduced_floats": floats, "reduced_bytes": nbytes,
                                              "estimate": est}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
