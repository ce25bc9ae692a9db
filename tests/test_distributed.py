"""Rollouts sharded over devices (enac_jax.distributed, Trainer.rollouts): 1 device vs 4 CPU fake
devices vs two jax.distributed processes give the same ENAC statistics and natural gradient.

XLA flags are per process, so each case runs this file as a worker SUBPROCESS
(``python tests/test_distributed.py WORKER OUT``) with ``XLA_FLAGS=--xla_force_host_platform_
device_count=D``.  The rollout is a cheap stand-in episode (:class:`FakeEpisode`: ψ, R, episode
stats and falls from the key and θ, a data-dependent while loop like MJX's solver), run through
the real ``Trainer.rollouts`` / ``Trainer.update`` (ENAC update, ΦᵀΦ and ΦᵀR over the sharded
batch in the same jit).  The MJX episode itself is not run here (~60–100 s of compile per device
count and process on a 2-core CPU): RELIABILITY.md says what that leaves unguarded.

Also here: seeds as a mesh axis (``compare.vmapped_seeds`` on the 2-D mesh ("seeds", "batch")
against the seed-by-seed run) and the whole ``enac_jax.run.loop.train`` in two jax.distributed
processes against one process (run folder written by process 0 only, checkpoints once, same θ).
"""
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from overrides import STAND_IN

HERE = Path(__file__).resolve()
ROOT = HERE.parent.parent
# quick's own learner is one of PARAM_SEARCHES
OVR = STAND_IN
# the learners whose rollouts run perturbed θ at the mean action (Trainer.param_rollouts)
PARAM_SEARCHES = {
    "theta_noise": ["enac.exploration=parameter", "enac.param_sigma=0.1", "enac.antithetic=true",
                    "enac.ridge_rel=0.3", "enac.post_step_decay=0", "enac.eps_kl=200"],
    "cmaes": ["train.learner=cmaes"],
}


# --------------------------------------------------------------------------- worker side
def _fake_episode_cls():
    import jax
    import jax.numpy as jnp
    from flax import struct

    from enac_jax.biped.episode import EpisodeStats

    @struct.dataclass
    class FakeParams:
        """The stand-in's condition (a pytree like ``EnvParams``): the initial deviation
        ``init_dev`` = (Δq, Δq̇) of the 12 leg joints, with EnvParams' ``at_deviation`` and
        ``nominal``."""
        init_dev: tuple
        init_random: object

        def at_deviation(self, deviation):
            dq, dv = deviation
            return self.replace(init_dev=(jnp.asarray(dq, jnp.float32), jnp.asarray(dv, jnp.float32)),
                                init_random=np.zeros((), bool))

        def nominal(self):
            return self.replace(init_random=np.zeros((), bool))

    class FakeEpisode:
        """Stand-in for ``enac_jax.biped.episode.Episode`` with the same ``rollout`` signature
        (the condition ``params`` first) and outputs."""
        horizon = 7
        params = FakeParams(init_dev=(np.zeros(12, np.float32), np.zeros(12, np.float32)),
                            init_random=np.zeros((), bool))

        def rollout(self, params, key, reward_fn, actor_apply=None, theta=None, sigma_fn=None,
                    score_fn=None, mode="stochastic", gamma=1.0, record=False, explore=None,
                    zero_action=None):
            K = theta.shape[0]
            k1, k2, k3 = jax.random.split(key, 3)
            eps = jax.random.normal(k1, (K,), jnp.float32)
            x = 0.02 * jax.random.normal(k2, (2,), jnp.float32)
            x = x + 0.001 * jnp.sum(params.init_dev[0])     # the condition reaches the rollout
            u = actor_apply(theta, x)
            if zero_action is not None:               # Trainer.evaluate's 'ctc' flag
                u = jnp.where(zero_action, 0.0, u)
            # a vjp in θ through jnp.where, like Episode.rollout's ∇θ log π (with θ closed over
            # instead of passed to shard_map this raised "Context mesh ... should match")
            (g,) = jax.vjp(lambda th: 2.0 * jnp.tanh(th), theta)[1](eps)
            g = jnp.where(eps[1] > -5.0, g, 0.0)
            psi = eps * (1.0 + 0.1 * jnp.tanh(theta)) + 1e-3 * g
            psi = psi if mode == "stochastic" else 0.0 * eps

            def cond(c):                      # a key-dependent trip count (MJX solver-like)
                i, z = c
                return (jnp.abs(z) > 1e-3) & (i < 50)

            _, z = jax.lax.while_loop(cond, lambda c: (c[0] + 1, 0.7 * c[1]),
                                      (0, jax.random.uniform(k3, (), jnp.float32, 0.1, 1.0)))
            r = reward_fn(x[0], x[1])
            R = (jnp.dot(psi[:16], jnp.linspace(-1.0, 1.0, 16)) + r - jnp.sum(u ** 2) + z
                 + gamma * 0.0)
            fell = eps[0] > 1.8
            o = jnp.ones((), jnp.float32)
            st = EpisodeStats(n=7.0 * o, sx2=x[0] ** 2 * o, sy2=x[1] ** 2 * o, max_x=jnp.abs(x[0]),
                              max_y=jnp.abs(x[1]), inside=o, qerr2=jnp.sum(u ** 2), verr2=z,
                              ret=R, sig=o)
            traj = {"dzmp": jnp.tile(x, (self.horizon, 1))} if record else None
            return psi, R, st, fell, traj

    return FakeEpisode


def _trainer(overrides):
    from enac_jax import config
    from enac_jax.run.trainer import Trainer
    cfg = config.load("quick", overrides)
    return Trainer(cfg, _fake_episode_cls()())


def _run_updates(tr, n_updates=3, with_rollouts=True):
    """θ, statistics, w and psi/R of a few ENAC updates (plain numpy, gathered)."""
    import jax
    from jax.experimental import multihost_utils as mh

    from enac_jax import distributed

    ts = tr.init_state()
    out = {}
    roll = distributed.on_mesh(
        jax.jit(lambda th, k: tr.rollouts(th, jax.random.split(k)[1], tr.batch)[:2]), tr.mesh)
    g = lambda x: np.asarray(mh.process_allgather(x, tiled=True))
    for u in range(n_updates):
        if with_rollouts:
            psi, R = roll(ts.theta, ts.key)    # the rollouts of this update (same key split)
            out.update({f"psi{u}": g(psi), f"R{u}": g(R)})
        ts, m = tr.update(ts)
        ls = ts.lstate                          # the ENAC learner's state
        out.update({f"theta{u}": g(ts.theta),
                    f"A{u}": g(ls.stats.A), f"b{u}": g(ls.stats.b), f"n{u}": g(ls.stats.n),
                    f"w{u}": g(ls.w_ref), f"ret{u}": g(m["ret"]), f"fell{u}": g(m["fell"]),
                    f"stepped{u}": g(m["stepped"])})
    if with_rollouts:
        out["psi_spec"] = str(psi.sharding.spec)
        out["psi_ndev"] = len(psi.sharding.device_set)
    return ts, out


def _synthetic_stats(mesh, n=16, K=12):
    """The helpers alone: batch_map of a ψ, R function over keys, stats_update in one jit."""
    import jax
    import jax.numpy as jnp

    from enac_jax import distributed
    from enac_jax.learn import enac

    def one(k, theta):
        psi = jax.random.normal(k, (K,)) * (1.0 + theta)
        return psi, jnp.sum(psi[:3]) + 0.5

    @jax.jit
    def f(keys, theta):
        psi, R = distributed.batch_map(one, mesh, keys, replicated=(theta,))
        st = enac.stats_update(enac.stats_init(K), psi, R)
        return st.A, st.b, st.n, jnp.sum(R)

    keys = distributed.shard_batch(jax.random.split(jax.random.PRNGKey(7), n), mesh)
    theta = distributed.replicate(jnp.linspace(0.0, 1.0, K), mesh)
    comp = f.lower(keys, theta).compile().as_text()
    return f(keys, theta), ("all-reduce" in comp)


def _replica_groups(hlo):
    """Device groups of every all-reduce / all-gather / reduce-scatter of a compiled HLO text, as
    sorted tuples of logical device ids (the mesh's flat order).  Reads the three printings of
    XLA: explicit ``{{0,1},{2,3}}``, iota ``[2,2]<=[4]`` (optionally ``T(perm)``) and the mesh
    form ``mesh['axis_0'=2,'axis_1'=2] {'axis_1'}`` (the named axes are the ones reduced)."""
    import re
    out = []
    for line in hlo.splitlines():
        if not re.search(r"\b(all-reduce|all-gather|reduce-scatter)(-start)?\(", line):
            continue
        if "replica_groups=" not in line:
            raise AssertionError(f"collective without replica_groups: {line.strip()[:300]}")
        g = line.split("replica_groups=", 1)[1]
        m = re.match(r"mesh\[([^\]]*)\] \{([^}]*)\}", g)
        if m:
            sizes = [(a.strip().strip("'"), int(n)) for a, n in
                     (x.split("=") for x in m.group(1).split(","))]
            red = [a.strip().strip("'") for a in m.group(2).split(",") if a.strip()]
            names = [a for a, _ in sizes]
            ids = np.arange(int(np.prod([n for _, n in sizes]))).reshape([n for _, n in sizes])
            keep = [i for i, a in enumerate(names) if a not in red]
            perm = keep + [names.index(a) for a in red]
            size = int(np.prod([sizes[names.index(a)][1] for a in red])) if red else 1
            groups = ids.transpose(perm).reshape(-1, size)
        elif (m := re.match(r"\[(\d+),(\d+)\]<=\[([\d,]+)\](T\(([\d,]+)\))?", g)):
            dims = [int(x) for x in m.group(3).split(",")]
            ids = np.arange(int(np.prod(dims))).reshape(dims)
            if m.group(5):
                ids = ids.transpose([int(x) for x in m.group(5).split(",")])
            groups = ids.reshape(int(m.group(1)), int(m.group(2)))
        elif (m := re.match(r"\{((\{[\d,]*\},?)*)\}", g)):
            groups = [[int(x) for x in grp.split(",") if x]
                      for grp in re.findall(r"\{([\d,]*)\}", m.group(1))]
        else:
            raise AssertionError(f"unread replica_groups: {g[:200]}")
        out.append(sorted(tuple(sorted(int(x) for x in grp)) for grp in groups))
    return out


SWEEP_SEEDS = {"s2": [0, 5], "s4": [0, 3, 7, 9]}     # run: one seed per device on 4 devices
SWEEP_COMPILE_ONLY = {"s3": [0, 3, 7]}                # 3 seeds per device on 4: compiled only


def _sweep(tr):
    """compare.vmapped_seeds (seeds as the mesh axis "seeds"), 2 updates; on one device also the
    seed-by-seed reference (tr.update per seed).

    Several seeds per *fake* CPU device are compiled but not run on 4 devices: their per-device
    batched ``eigh`` (the critic solve of each seed) goes through jaxlib's LAPACK
    ``ParallelBatchMap``, which schedules onto XLA's CPU intra-op pool and blocks its thread until
    the pieces are done; the pool has max(cores, devices) threads, so when every fake device is
    in that eigh at once no thread is left to run the pieces (seen here: 4 ``tf_XLAEigen``
    threads all in ``BlockingCounter::Wait``).  One device (the real CPU case) and GPUs are not
    affected."""
    import jax
    from jax.sharding import PartitionSpec as P

    from enac_jax.studies import compare
    res = {}
    one = jax.device_count() == 1
    for name, seeds in {**SWEEP_SEEDS, **({} if one else SWEEP_COMPILE_ONLY)}.items():
        update, evaluate, ts = compare.vmapped_seeds(tr, seeds)
        mesh = update.mesh
        res[f"{name}_mesh"] = [int(mesh.shape["seeds"]), int(mesh.shape["batch"])]
        hlo = update.lower(ts).compile().as_text()
        res[f"{name}_groups"] = json.dumps(_replica_groups(hlo))
        leaves = jax.tree_util.tree_leaves(ts)
        res[f"{name}_specs_ok"] = all(x.sharding.spec == P("seeds") and x.sharding.mesh == mesh
                                      for x in leaves)
        res[f"{name}_shard_rows"] = sorted({int(sh.data.shape[0])
                                            for sh in ts.theta.addressable_shards})
        if name in SWEEP_COMPILE_ONLY:
            continue
        for u in range(2):
            ts, m = update(ts)
            res.update({f"{name}_theta{u}": np.asarray(ts.theta),
                        f"{name}_A{u}": np.asarray(ts.lstate.stats.A),
                        f"{name}_ret{u}": np.asarray(m["ret"]),
                        f"{name}_key{u}": np.asarray(ts.key)})
        leaves = jax.tree_util.tree_leaves(ts)       # the updated state keeps the sweep sharding
        res[f"{name}_specs_ok"] &= all(x.sharding.spec == P("seeds") and x.sharding.mesh == mesh
                                       for x in leaves)
        if name == "s2":            # the σ = 0 evaluation sweep (one more compile: once)
            st, fell = evaluate(ts.theta, ts.hp)
            res[f"{name}_eval_ret"] = np.asarray(st.ret)
        if one:                     # the seed-by-seed reference
            for i, seed in enumerate(seeds):
                s = tr.init_state().replace(key=jax.random.PRNGKey(seed))
                for u in range(2):
                    s, mi = tr.update(s)
                    res[f"{name}_ref_theta{u}_{i}"] = np.asarray(s.theta)
                    res[f"{name}_ref_A{u}_{i}"] = np.asarray(s.lstate.stats.A)
                    res[f"{name}_ref_ret{u}_{i}"] = np.asarray(mi["ret"])
                    res[f"{name}_ref_key{u}_{i}"] = np.asarray(s.key)
                if name == "s2":
                    est, _, _ = tr.evaluate(s.theta, jax.random.PRNGKey(0), mode="mean",
                                            record=False, n=1, params=tr.ep.params.nominal())
                    res[f"{name}_ref_eval_ret_{i}"] = np.asarray(est.ret)
    return res


def worker_devices(out_path):
    """One process, jax.devices() = D CPU devices (D from XLA_FLAGS)."""
    import jax

    from enac_jax import distributed
    from enac_jax.config import ConfigError

    D = jax.device_count()
    tr = _trainer(OVR)
    ts, res = _run_updates(tr)
    res["D"] = D
    res["update_all_reduce"] = "all-reduce" in tr.update.lower(ts).compile().as_text()
    res.update(_sweep(tr))
    (A, b, n, sR), ar = _synthetic_stats(tr.mesh)
    res.update(synA=np.asarray(A), synb=np.asarray(b), synn=np.asarray(n), synR=np.asarray(sR),
               syn_all_reduce=ar)
    # an evaluation batch that does not divide (n = 3; the traces use n = 1) is padded
    dev = (np.ones(12, np.float32), np.zeros(12, np.float32))
    st, fell, traj = tr.evaluate(ts.theta, jax.random.PRNGKey(3), mode="mean", record=True, n=3,
                                 params=tr.ep.params.at_deviation(dev))
    res.update(ev_ret=np.asarray(st.ret), ev_dzmp=np.asarray(traj["dzmp"]))
    # the parameter-space searches (ENAC's noise in θ, CMA-ES) shard their rollouts the same way
    for name, ov in PARAM_SEARCHES.items():
        trp = _trainer(OVR + ov)
        tsp = trp.init_state()
        keys = jax.random.split(jax.random.PRNGKey(5), trp.batch)
        thetas = tsp.theta + 0.1 * jax.random.normal(jax.random.PRNGKey(6), (trp.batch, trp.K))
        R = distributed.on_mesh(jax.jit(lambda th, k: trp.param_rollouts(
            th, k, trp.ep.params, trp.hp)[1]), trp.mesh)(thetas, keys)
        res[f"{name}_spec"] = str(R.sharding.spec)
        res[f"{name}_ndev"] = len(R.sharding.device_set)
        hlo = trp.update.lower(tsp).compile().as_text()
        res[f"{name}_collective"] = any(c in hlo for c in ("all-reduce", "all-gather"))
        res[f"{name}_theta_init"] = np.asarray(tsp.theta)
        tsp, m = trp.update(tsp)
        res.update({f"{name}_theta": np.asarray(tsp.theta), f"{name}_ret": np.asarray(m["ret"])})
    # sequential mode (one rollout per update) runs on any device count
    trs = _trainer(["enac.mode=sequential", "enac.batch_size=1"])
    _, rs = _run_updates(trs, 1, with_rollouts=False)
    res.update(seq_A=rs["A0"], seq_theta=rs["theta0"])
    # a training batch that does not divide over the devices: ConfigError (D > 1 only)
    try:
        _trainer(["enac.batch_size=6"])
        res["indivisible"] = "no error"
    except ConfigError as e:
        res["indivisible"] = str(e)
    assert distributed.is_main_process()
    np.savez(out_path, **{k: np.asarray(v) for k, v in res.items()})


def worker_multiprocess(out_path):
    """One of two jax.distributed processes on localhost (env JAX_COORDINATOR_ADDRESS, ...)."""
    from enac_jax import distributed
    assert distributed.maybe_initialize(initialization_timeout=60)
    import jax
    from jax.sharding import PartitionSpec as P

    mesh = distributed.make_mesh()
    # psum over the batch axis: every device contributes its global index
    nd = jax.device_count()
    x = jax.make_array_from_callback((nd,), distributed.batch_sharding(mesh),
                                     lambda idx: np.arange(nd, dtype=np.float32)[idx])
    s = jax.jit(jax.shard_map(lambda v: jax.lax.psum(v, "batch"), mesh=mesh,
                              in_specs=P("batch"), out_specs=P()))(x)
    res = {"process": jax.process_index(), "count": jax.process_count(), "ndev": nd,
           "local": jax.local_device_count(), "psum": float(np.asarray(s.addressable_data(0))[0]),
           "main": distributed.is_main_process()}
    (A, b, n, sR), _ = _synthetic_stats(mesh)
    rep = lambda a: np.asarray(a.addressable_data(0))
    res.update(synA=rep(A), synb=rep(b), synn=rep(n), synR=rep(sR))
    tr = _trainer(OVR)
    _, r = _run_updates(tr)
    res.update(r)
    # compare's vmapped sweep over both processes, read as its study driver reads it: 4 seeds on
    # the (4 × 1) sweep mesh, each process holds 2 seeds' rows of every metric, gathered by
    # distributed.to_host; the σ = 0 evaluation before the first and after the last of 2 updates
    from enac_jax.biped.episode import summarize
    from enac_jax.studies import compare
    seeds = SWEEP_SEEDS["s4"]
    update, evaluate, sts = compare.vmapped_seeds(tr, seeds)

    def eval_rms():
        st, fell = distributed.to_host(evaluate(sts.theta, sts.hp))
        return [summarize(jax.tree_util.tree_map(lambda x: x[i], st), fell[i],
                          tr.ep.horizon)["zmp_rms_mm"] for i in range(len(seeds))]

    evals, rets = [eval_rms()], []
    for _ in range(2):
        sts, m = update(sts)
        rets.append(np.asarray(distributed.to_host(m)["ret"]))
    evals.append(eval_rms())
    res.update(cmp_ret=np.stack(rets, axis=1), cmp_eval=np.array(evals).T)
    np.savez(out_path, **{k: np.asarray(v) for k, v in res.items()})
    jax.distributed.shutdown()


TRAIN_OVR = OVR + ["train.updates=2", "train.checkpoint_every=1"]
_WRITE_EVENTS = {"os.rename": (0, 1), "os.remove": (0,), "os.mkdir": (0,), "os.rmdir": (0,),
                 "shutil.rmtree": (0,), "os.truncate": (0,), "os.symlink": (1,), "os.link": (1,),
                 "shutil.copyfile": (1,), "os.chmod": (0,), "os.utime": (0,)}


def _watch_writes(root):
    """Python audit hook: every file-system write of this process under ``root`` (opens for
    writing, renames / replaces, removals, mkdir, ...) as [event, path relative to root].  What
    C++ code writes (Orbax's TensorStore) is not seen; the test checks the checkpoints by layout."""
    root = os.path.abspath(root)
    seen = []
    wflags = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND

    def rec(event, path):
        if isinstance(path, int) or path is None:
            return
        p = os.path.abspath(os.fsdecode(path))
        if p == root or p.startswith(root + os.sep):
            seen.append([event, os.path.relpath(p, root)])

    def hook(event, args):
        try:
            if event == "open":
                path, mode, flags = args
                if (any(c in mode for c in "wax+") if isinstance(mode, str)
                        else bool((flags or 0) & wflags)):
                    rec(event, path)
            elif event in _WRITE_EVENTS:
                for i in _WRITE_EVENTS[event]:
                    rec(event, args[i])
        except Exception:       # an audit hook must not raise into the code it watches
            pass

    sys.addaudithook(hook)
    return seen


def _train_episode_cls():
    """The stand-in episode with what train() needs besides the rollout: ``ref.dt``, the nominal
    condition (``params.nominal()``) and the recorded traces of the σ = 0 evaluation
    (traces_*.npz, figures)."""
    import types

    import jax.numpy as jnp
    base = _fake_episode_cls()

    class TrainFakeEpisode(base):
        ref = types.SimpleNamespace(dt=0.004)

        def rollout(self, params, key, reward_fn, actor_apply=None, theta=None, sigma_fn=None,
                    score_fn=None, mode="stochastic", gamma=1.0, record=False, explore=None,
                    zero_action=None):
            psi, R, st, fell, traj = super().rollout(params, key, reward_fn, actor_apply, theta,
                                                     sigma_fn, score_fn, mode, gamma, record,
                                                     explore, zero_action)
            if record:
                H = self.horizon
                u = actor_apply(theta, traj["dzmp"][0])
                j = jnp.tile(u, (H, 1))
                traj.update(qerr_pos=j, qerr_comp=j, verr_comp=j, tau_comp=j,
                            phase=jnp.zeros(H, jnp.int32), live=jnp.ones(H, bool),
                            F=jnp.zeros((H, 2), jnp.float32))
            return psi, R, st, fell, traj

    return TrainFakeEpisode


def worker_train(out_path):
    """``loop.train(cfg, $ENAC_DIST_RUN)`` as the CLI calls it (nothing initialised before; with
    JAX_COORDINATOR_ADDRESS set it is one of the jax.distributed processes).  train() has no
    argument for the episode: the physics is replaced by the stand-in through the ``Trainer``
    name that train() calls, a factory ``Trainer(cfg, <stand-in>)`` (this process only).  Writes
    under the run folder are logged."""
    run = Path(os.environ["ENAC_DIST_RUN"])
    writes = _watch_writes(run)
    from enac_jax import config
    from enac_jax.run import loop
    from enac_jax.run.trainer import Trainer
    fake = _train_episode_cls()()
    loop.Trainer = lambda cfg: Trainer(cfg, fake)
    cfg = config.load("quick", TRAIN_OVR)
    loop.train(cfg, run, progress=False)
    import jax
    res = {"process": jax.process_index(), "count": jax.process_count(),
           "ndev": jax.device_count(), "writes": writes}
    Path(out_path).write_text(json.dumps(res))
    if jax.distributed.is_initialized():
        jax.distributed.shutdown()


# --------------------------------------------------------------------------- test side
def _env(devices, **extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    # the suite's own XLA flags (tests/conftest.py) plus the fake device count
    flags = " ".join(filter(None, [os.environ.get("XLA_FLAGS", ""),
                                   f"--xla_force_host_platform_device_count={devices}"]))
    env.update(XLA_FLAGS=flags, JAX_PLATFORMS="cpu",
               PYTHONPATH=str(ROOT) + os.pathsep + env.get("PYTHONPATH", ""), **extra)
    return env


def _spawn(worker, out, env):
    """Start ``worker`` writing ``out``. Each worker process gets its own persistent compile cache
    under the suite's (tests/conftest.py): a program it compiles twice (a jitted call and its
    ``lower().compile()`` for the HLO text) is built once, and no two processes write one entry
    at the same time (the two jax.distributed processes compile the same programs at once)."""
    import jax
    cache = jax.config.jax_compilation_cache_dir
    if cache:
        env = dict(env, JAX_COMPILATION_CACHE_DIR=str(Path(cache) / f"dist-{worker}-{Path(out).stem}"),
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5",
                   JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    return subprocess.Popen([sys.executable, str(HERE), worker, str(out)], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait(p, timeout=600):
    # generous: the workers compile at once on 2 CPU cores that other jobs share (the 1-device
    # worker of ``runs`` alone takes ~80 s of CPU)
    try:
        log, _ = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        log, _ = p.communicate()
        raise AssertionError(f"worker timed out:\n{log[-4000:]}")
    assert p.returncode == 0, log[-4000:]
    return log


def _load(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """All four worker processes at once (1 device, 4 devices, two jax.distributed processes of
    2 devices each): on 2 cores they share the CPU better than one after the other."""
    d = tmp_path_factory.mktemp("dist")
    port = _free_port()
    procs = {f"d{D}": _spawn("devices", d / f"d{D}.npz", _env(D)) for D in (1, 4)}
    for i in range(2):
        procs[f"p{i}"] = _spawn("multiprocess", d / f"p{i}.npz",
                                _env(2, JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
                                     JAX_NUM_PROCESSES="2", JAX_PROCESS_ID=str(i)))
    try:
        for p in procs.values():
            _wait(p)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    return {k: _load(d / f"{k}.npz") for k in procs}


def _close(a, b, rtol=2e-5, atol=1e-5):
    np.testing.assert_allclose(a, b, rtol=rtol, atol=atol * max(1.0, float(np.max(np.abs(b)))))


def test_one_vs_four_devices_same_enac_statistics(runs):
    r1, r4 = runs["d1"], runs["d4"]
    assert int(r1["D"]) == 1 and int(r4["D"]) == 4
    assert int(r4["psi_ndev"]) == 4 and str(r4["psi_spec"]) == "P('batch',)"
    assert bool(r4["update_all_reduce"]) and bool(r4["syn_all_reduce"])
    for u in range(3):
        np.testing.assert_array_equal(r1[f"fell{u}"], r4[f"fell{u}"])
        np.testing.assert_array_equal(r1[f"stepped{u}"], r4[f"stepped{u}"])
        np.testing.assert_array_equal(r1[f"n{u}"], r4[f"n{u}"])
        for k in ("psi", "R", "A", "b", "w", "theta", "ret"):
            _close(r4[f"{k}{u}"], r1[f"{k}{u}"])
    assert bool(np.any(r1["stepped0"])) and float(np.linalg.norm(r1["w0"])) > 0
    for k in ("synA", "synb", "synn", "synR", "ev_ret", "ev_dzmp", "seq_A", "seq_theta"):
        _close(r4[k], r1[k])


def test_parameter_space_rollouts_sharded_same_numbers(runs):
    """ENAC with its noise in θ and CMA-ES: the perturbed-θ rollouts are split over the 4
    devices (not computed whole on each), and an update gives the one-device θ.

    ENAC's step with mirrored δ is the critic's fit to R(θ + δ) − R(θ − δ): in the stand-in
    episode these differences are ~1e-3 of R, so the float32 reassociation of the sums over
    devices reaches the step at ~1e-3 of its length; it is compared to 1e-2 of its length (a
    mis-paired or mis-gathered batch changes it by its whole length). One update only: CMA-ES
    samples its next population through the eigenvectors of C, which after one update is the
    identity plus a low-rank term, so its degenerate eigenspace (and the population drawn in
    it) turns on differences of 1e-10 in C."""
    r1, r4 = runs["d1"], runs["d4"]
    for name in PARAM_SEARCHES:
        assert str(r4[f"{name}_spec"]) == "P('batch',)" and int(r4[f"{name}_ndev"]) == 4, name
        assert bool(r4[f"{name}_collective"]), name
        _close(r4[f"{name}_ret"], r1[f"{name}_ret"])
        t0, t1, t4 = r1[f"{name}_theta_init"], r1[f"{name}_theta"], r4[f"{name}_theta"]
        step = float(np.linalg.norm(t1 - t0))
        assert step > 0, name
        assert float(np.linalg.norm(t4 - t1)) <= 1e-2 * step, (name, step)


def test_indivisible_training_batch_is_a_config_error(runs):
    assert str(runs["d1"]["indivisible"]) == "no error"
    msg = str(runs["d4"]["indivisible"])
    assert "enac.batch_size" in msg and "4 devices" in msg and "8" in msg, msg


def test_seeds_mesh_axis_sweep_equals_seed_by_seed(runs):
    """compare.vmapped_seeds on a 2-D mesh ("seeds", "batch"), batch 8: on 4 devices 2 seeds make a
    (2 seeds × 2 batch) mesh and 4 seeds a (4 × 1) one, the stacked state (θ, optimizer state,
    statistics, keys) sharded over "seeds" (one seed's rows per device), the ENAC statistics
    all-reduced within each seed's batch devices only; 3 seeds share no factor with 4: (1 × 4), all
    3 on every device, reduced over all 4 (compiled, not run: see _sweep).  θ, A, keys, returns
    (and for 2 seeds the σ = 0 evaluation) after 2 updates = each seed run on its own on 1 device
    (on 1 device 3 seeds: tests/test_compare.py)."""
    r1, r4 = runs["d1"], runs["d4"]
    for name in ("s2", "s4"):
        assert list(r1[f"{name}_mesh"]) == [1, 1]
        assert bool(r1[f"{name}_specs_ok"]) and bool(r4[f"{name}_specs_ok"])
        assert json.loads(str(r1[f"{name}_groups"])) == []            # one device: no collective
    assert bool(r4["s3_specs_ok"])
    assert list(r4["s2_mesh"]) == [2, 2] and list(r4["s4_mesh"]) == [4, 1]
    assert list(r4["s3_mesh"]) == [1, 4]
    assert list(r4["s2_shard_rows"]) == [1] and list(r4["s4_shard_rows"]) == [1]
    assert list(r4["s3_shard_rows"]) == [3]
    # per-seed reductions: every collective of the 2 × 2 update groups devices {0,1} / {2,3}
    # (the batch devices of seed group 0 and 1), and there is at least one (ΦᵀΦ, ΦᵀR); on 4 × 1
    # each seed is on one device: no collective at all; on 1 × 4 all four reduce together
    groups = json.loads(str(r4["s2_groups"]))
    assert groups and all(g == [[0, 1], [2, 3]] for g in groups), groups
    assert json.loads(str(r4["s4_groups"])) == []
    g3 = json.loads(str(r4["s3_groups"]))
    assert g3 and all(g == [[0, 1, 2, 3]] for g in g3), g3
    for name, seeds in SWEEP_SEEDS.items():
        for r in (r1, r4):
            for u in range(2):
                for i in range(len(seeds)):
                    for k in ("theta", "A", "ret"):
                        _close(r[f"{name}_{k}{u}"][i], r1[f"{name}_ref_{k}{u}_{i}"])
                    np.testing.assert_array_equal(r[f"{name}_key{u}"][i],
                                                  r1[f"{name}_ref_key{u}_{i}"])
            for i in range(len(seeds) if name == "s2" else 0):
                _close(r[f"{name}_eval_ret"][i], r1[f"{name}_ref_eval_ret_{i}"])
        # the seeds learned different θ, and θ moved (the test can tell a seed from another)
        th = r1[f"{name}_ref_theta1_0"], r1[f"{name}_ref_theta1_1"]
        assert float(np.max(np.abs(th[0] - th[1]))) > 1e-3 and float(np.max(np.abs(th[0]))) > 1e-3


def test_compare_sweep_driver_across_two_processes(runs):
    """compare.vmapped_seeds's update and σ = 0 evaluation in two jax.distributed processes, their
    metrics read through distributed.to_host as compare's vmapped study driver reads them (4
    seeds over 2 × 2 devices, the metrics of seeds 0-1 on process 0 and 2-3 on process 1): both
    processes get every seed's curve, and the returns equal the 4-device one-process sweep's."""
    p0, p1, r4 = runs["p0"], runs["p1"], runs["d4"]
    assert p0["cmp_ret"].shape == (len(SWEEP_SEEDS["s4"]), 2)
    np.testing.assert_array_equal(p0["cmp_ret"], p1["cmp_ret"])
    np.testing.assert_array_equal(p0["cmp_eval"], p1["cmp_eval"])
    assert p0["cmp_eval"].shape == (4, 2) and np.all(np.isfinite(p0["cmp_eval"]))
    for u in range(2):
        _close(p0["cmp_ret"][:, u], r4[f"s4_ret{u}"])


def test_sweep_mesh_sizes():
    import jax

    from enac_jax import distributed
    assert [distributed.sweep_axis_size(s, 8) for s in (1, 2, 3, 4, 6, 8, 12, 16)] == \
        [1, 2, 1, 4, 2, 8, 4, 8]
    assert distributed.sweep_axis_size(5, 1) == 1
    m = distributed.make_sweep_mesh(3)
    assert m.axis_names == ("seeds", "batch") and m.shape["seeds"] == 1
    assert m.shape["batch"] == jax.device_count()
    with pytest.raises(ValueError, match="does not cover"):
        distributed.make_mesh(("seeds", "batch"), shape=(2, jax.device_count() + 1))


def test_make_mesh_and_params_single_process():
    import jax

    from enac_jax import distributed
    mesh = distributed.make_mesh(("batch", "seed"))
    assert mesh.shape == {"batch": jax.device_count(), "seed": 1}
    assert distributed.is_main_process()
    assert distributed.distributed_params({}) is None
    assert distributed.distributed_params({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2",
                                           "JAX_PROCESS_ID": "1"}) == dict(
        coordinator_address="h:1", num_processes=2, process_id=1)
    assert distributed.maybe_initialize({}) is False


def test_two_process_jax_distributed_on_localhost(runs):
    p0, p1 = runs["p0"], runs["p1"]
    assert [int(p0["process"]), int(p1["process"])] == [0, 1]
    assert bool(p0["main"]) and not bool(p1["main"])
    for p in (p0, p1):
        assert int(p["count"]) == 2 and int(p["ndev"]) == 4 and int(p["local"]) == 2
        assert float(p["psum"]) == 0 + 1 + 2 + 3
        assert int(p["psi_ndev"]) == 4
    for k in ("synA", "synb", "synn", "synR", "A2", "b2", "w2", "theta2"):
        np.testing.assert_array_equal(p0[k], p1[k])
    # and the same as one process on one device (the full Trainer.update path)
    r1 = runs["d1"]
    for u in range(3):
        for k in ("psi", "R", "A", "b", "w", "theta"):
            _close(p0[f"{k}{u}"], r1[f"{k}{u}"])
    # the synthetic batch of the one-device run used n=16 keys on a 1-device mesh
    for k in ("synA", "synb", "synn", "synR"):
        _close(p0[k], r1[k])


def _files(root):
    return sorted(str(p.relative_to(root)) for p in Path(root).rglob("*") if p.is_file())


def _layout(files):
    """The set of files with Orbax's content-hash data files (32 hex digits; how many there are
    depends on its write chunking) counted as one."""
    import re
    return sorted({re.sub(r"/[0-9a-f]{32}$", "/<hash>", f) for f in files})


def _train_three(d, timeout=600):
    """train() of one tiny config (batch 8, 2 updates, a checkpoint after each) three times at
    once: two jax.distributed processes of 2 CPU devices each into one run folder, and one process
    of 1 device into another."""
    port = _free_port()
    procs = {f"p{i}": _spawn("train", d / f"p{i}.json",
                             _env(2, ENAC_DIST_RUN=str(d / "run2"),
                                  JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
                                  JAX_NUM_PROCESSES="2", JAX_PROCESS_ID=str(i)))
             for i in range(2)}
    procs["one"] = _spawn("train", d / "one.json", _env(1, ENAC_DIST_RUN=str(d / "run1")))
    logs = {}
    try:
        for k, p in procs.items():
            logs[k] = _wait(p, timeout=timeout)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    res = {k: json.loads((d / f"{k}.json").read_text()) for k in procs}
    return res, logs, d / "run2", d / "run1"


@pytest.fixture(scope="module")
def train_runs(tmp_path_factory):
    return _train_three(tmp_path_factory.mktemp("train"))


def _check_train_runs(train_runs, episode=None, rtol=2e-5, atol=1e-5):
    """The 2-process run folder against the 1-process one (see the tests below); ``episode``
    None: the stand-in one.  Returns (restored 2-process state, trainer, restored template)."""
    from enac_jax import config
    from enac_jax.run.checkpoint import restore_state
    from enac_jax.run.trainer import Trainer
    res, logs, run2, run1 = train_runs
    p0, p1 = res["p0"], res["p1"]
    assert (p0["process"], p1["process"], p0["count"], p0["ndev"]) == (0, 1, 2, 4)
    assert (res["one"]["process"], res["one"]["count"], res["one"]["ndev"]) == (0, 1, 1)

    # only process 0 writes; process 1 makes sure the folder exists (out.mkdir(exist_ok=True))
    # and writes nothing of its own, and prints nothing
    assert [w for w in p1["writes"] if w != ["os.mkdir", "."]] == [], p1["writes"]
    assert "done: 2 updates" in logs["p0"] and "done:" not in logs["p1"]
    assert "ACTOR" not in logs["p1"]
    written0 = {w[-1] for w in p0["writes"]}
    files2, files1 = _files(run2), _files(run1)
    # the layout of the 1-process run (Orbax's hashed data-file names aside): one OCDBT
    # process_0 store per step, nothing that process 1 wrote (no ocdbt.process_1)
    assert _layout(files2) == _layout(files1), (files2, files1)
    top = [f for f in files2 if not f.startswith("checkpoints")]
    for f in ("config.yaml", "enac_run.json", "metrics.jsonl", "traces_first.npz",
              "traces_last.npz", "fig5_return.png"):
        assert f in top
    # every file outside checkpoints/ was written (opened for writing or renamed into place)
    # by process 0's Python code
    assert all(f in written0 for f in top), sorted(set(top) - written0)

    # metrics: one row per update, and the same numbers as the 1-process run
    rows2 = [json.loads(l) for l in (run2 / "metrics.jsonl").read_text().splitlines()]
    rows1 = [json.loads(l) for l in (run1 / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows2] == [0, 1] and [r["episodes"] for r in rows2] == [8, 16]
    for a, b in zip(rows2, rows1):
        for k in ("ret", "zmp_rms_mm", "theta_norm", "w_norm"):
            np.testing.assert_allclose(a[k], b[k], rtol=rtol, atol=1e-6)
        assert a["fell"] == b["fell"] and a["stepped"] == b["stepped"]

    # checkpoints: one step folder per save (1 and 2) with its checksum, nothing per process
    ck2 = sorted(p.name for p in (run2 / "checkpoints").iterdir())
    assert ck2 == ["1", "1.sha256", "2", "2.sha256"], ck2
    assert not [f for f in files2 if "process_1" in f or f.endswith(".tmp")]
    cfg = config.load("quick", TRAIN_OVR)
    tr = Trainer(cfg, _train_episode_cls()() if episode is None else episode)
    tmpl = tr.init_state()
    ts2, step2 = restore_state(run2, tmpl)               # checksum-verified
    ts1, step1 = restore_state(run1, tmpl)
    assert step2 == step1 == 2 and int(ts2.update) == 2
    _close(np.asarray(ts2.theta), np.asarray(ts1.theta), rtol=rtol, atol=atol)
    _close(np.asarray(ts2.lstate.stats.A), np.asarray(ts1.lstate.stats.A), rtol=rtol, atol=atol)
    np.testing.assert_array_equal(np.asarray(ts2.key), np.asarray(ts1.key))
    assert float(np.max(np.abs(np.asarray(ts2.theta) - np.asarray(tr.theta0)))) > 1e-3
    return ts2, tr, tmpl


def test_train_in_two_jax_distributed_processes(train_runs):
    """The whole train() in 2 processes × 2 devices (stand-in episode): process 0 alone writes the
    run folder, the metrics have one row per update, the checkpoints are written once and
    restore, and θ is the 1-process, 1-device run's θ (same total batch, same seed) -- and the
    state two Trainer.update calls give in this process."""
    import jax
    ts2, tr, s = _check_train_runs(train_runs)
    for _ in range(2):
        s, _ = tr.update(s)
    _close(np.asarray(ts2.theta), np.asarray(jax.device_get(s.theta)))


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    {"devices": worker_devices, "multiprocess": worker_multiprocess,
     "train": worker_train}[sys.argv[1]](sys.argv[2])
