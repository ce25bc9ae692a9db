"""The training loop: one jitted ENAC update of (state, key), metrics, Orbax checkpoints, resume.

``Trainer(cfg)`` builds the episode, the ACTOR, the SAM and the optimizer once; ``update(state)``
is a pure, jitted function: N rollouts (``jax.vmap`` over keys) → ψ, R per rollout → falls and
NaNs masked out of the statistics → ``enac.enac_update`` (critic, gate, natural-gradient step).
Batched mode uses N = ``enac.batch_size`` rollouts per update; sequential mode (the paper's) is
the same function with one episode per update and statistics accumulated across episodes.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from .. import distributed
from ..learn import enac, fuzzy, policy
from ..config import Config, ConfigError, diff, dump, load, to_dict
from ..biped.episode import Episode, EpisodeStats

MARKER = "enac_run.json"


@struct.dataclass
class TrainState:
    theta: jax.Array
    opt_state: optax.OptState
    stats: enac.EnacStats
    w_ref: jax.Array
    key: jax.Array
    update: jax.Array
    lstate: object = None     # state of a baseline learner (train.learner != "enac"); 0 for ENAC
    hp: "Hyper" = None        # the config's numbers (Trainer.hp); not checkpointed: from the config


def reward_params(cfg: Config) -> fuzzy.RewardParams:
    r = cfg.reward
    return fuzzy.RewardParams(x_small_end=r.x_small, x_medium_peak=r.x_medium, x_huge_start=r.x_huge,
                              y_small_end=r.y_small, y_medium_peak=r.y_medium, y_huge_start=r.y_huge,
                              good=r.good)


# scalar numbers of Hyper: the field is the name after the dot
_HYPER_SCALARS = ("policy.sigma_scale", "policy.sigma_min", "enac.alpha", "enac.eps_kl",
                  "enac.gamma", "enac.ridge", "enac.gate_eps", "enac.forgetting",
                  "enac.post_step_decay", "enac.max_fall_fraction")
# the config keys a sweep member may change without changing the compiled program (compare --grid);
# the reward ones are those reward_params reads
HYPER_KEYS = _HYPER_SCALARS + tuple(f"reward.{k}" for k in ("x_small", "x_medium", "x_huge",
                                                             "y_small", "y_medium", "y_huge", "good"))


@struct.dataclass
class Hyper:
    """The numbers of a config (``HYPER_KEYS``) that the ENAC update and the rollouts take as
    values, not as constants baked into the program: the fuzzy reward's breakpoints, the SAM's
    σ(r̂) scale and floor, the step size (α or ε_KL), γ, the ridge, the gate, forgetting, the
    post-step decay and the fall threshold.  They travel in ``TrainState.hp``, so the members of
    a sweep (seeds × configs, ``compare --grid``) that differ only in these numbers run as one
    vmapped program.  The baseline learners' own settings (``baselines.*``) stay constants."""
    reward: fuzzy.RewardParams
    sigma_scale: jax.Array
    sigma_min: jax.Array
    alpha: jax.Array
    eps_kl: jax.Array
    gamma: jax.Array
    ridge: jax.Array
    gate_eps: jax.Array
    forgetting: jax.Array
    post_step_decay: jax.Array
    max_fall_fraction: jax.Array


def hyper(cfg: Config) -> Hyper:
    f = lambda x: jnp.asarray(0.0 if x is None else x, jnp.float32)
    scalars = {}
    for key in _HYPER_SCALARS:
        section, name = key.split(".")
        scalars[name] = f(getattr(getattr(cfg, section), name))
    return Hyper(reward=jax.tree_util.tree_map(f, reward_params(cfg)), **scalars)


def build_actor(cfg: Config):
    """The policy mean of ``cfg.actor``: ``(module, theta0, unravel, apply)``, apply(θ, x) -> (6,).

    ``actor.kind`` "fuzzy": the paper's fuzzy ACTOR (:func:`fuzzy.actor_init`, layout "full" 170
    or "paper" 62 parameters).  "rbf": the normalised Gaussian RBF network
    (:class:`baselines.rbf.RbfActor`) over the same inputs with the same input scaling: layout
    "full" 170 parameters (25 × 6 consequents, learnable centres and widths), layout "paper"
    70 (25 × 2 synergy amplitudes mapped to the 6 joints by the fuzzy "paper" layout's fixed
    synergy matrix).  Both start as "no compensation" (zero output).
    """
    a = cfg.actor
    key = jax.random.PRNGKey(cfg.train.seed)
    kw = dict(input_scale=(a.input_scale_x, a.input_scale_y), torque_scale=a.torque_scale)
    if a.kind == "fuzzy":
        module, params0 = fuzzy.actor_init(key, layout=a.layout, **kw)
        theta0, unravel = fuzzy.flatten_params(params0)
        return module, theta0, unravel, fuzzy.make_apply_fn(module, unravel)
    from ..learn.baselines.rbf import rbf_init
    n_out = 6 if a.layout == "full" else len(fuzzy.DEFAULT_SYNERGY[0])
    module, params0 = rbf_init(key, n_out=n_out, **kw)
    theta0, unravel = fuzzy.flatten_params(params0)
    if a.layout == "full":
        return module, theta0, unravel, fuzzy.make_apply_fn(module, unravel)
    synergy = jnp.asarray(fuzzy.DEFAULT_SYNERGY, theta0.dtype)        # (6, 2)

    def apply(theta, x):
        return module.apply(unravel(theta), x) @ synergy.T
    return module, theta0, unravel, apply


class Trainer:
    def __init__(self, cfg: Config, episode: Episode | None = None):
        self.cfg = cfg
        distributed.maybe_initialize()    # multi-host (JAX_COORDINATOR_ADDRESS, …), if set
        self.ep = episode if episode is not None else Episode(cfg)
        self.module, self.theta0, self.unravel, self.apply = build_actor(cfg)
        self.K = int(self.theta0.shape[0])
        self.hp = hyper(cfg)
        self.reward_fn, self.sigma_fn = self.reward_sigma(self.hp)
        e = cfg.enac
        self.batch = 1 if e.mode == "sequential" else e.batch_size
        self.mesh = distributed.make_mesh()    # every device of every process, axis "batch"
        if e.mode != "sequential":
            distributed.check_batch(self.batch, self.mesh, "enac.batch_size")
        self.optimizer = self.make_optimizer(self.hp)
        self.learner = None
        if cfg.train.learner != "enac":
            from ..learn.baselines import get_learner
            self.learner = get_learner(cfg.train.learner)
            b = cfg.baselines
            lcfg = {"reinforce": {"alpha": b.alpha, "step": "normalized"},
                    "pi2": {"sigma0": b.sigma0, "h": b.h, "decay": b.decay},
                    "pi2cma": {"sigma0": b.sigma0, "h": b.h,
                               "lambda_max": b.cov_max * b.sigma0 ** 2},
                    "cmaes": {"sigma0": b.sigma0, "population_size": self.batch}}[cfg.train.learner]
            self.learner_cfg = lcfg
        self.update = jax.jit(self._update if self.learner is None else self._update_baseline)
        self.evaluate = jax.jit(self._evaluate, static_argnames=("mode", "record", "n"))
        # array arguments replicated over the mesh before the call: a fresh state (single-device
        # arrays) and the outputs of an update (on the mesh) then hit the same compiled program
        self.update = distributed.on_mesh(self.update, self.mesh)
        ev = distributed.on_mesh(self.evaluate, self.mesh, static_argnames=("mode", "record", "n"))
        # hp always an argument (default self.hp): one compiled evaluation for every grid variant
        self.evaluate = lambda theta, key, hp=None, **kw: ev(
            theta, key, hp=self.hp if hp is None else hp, **kw)

    @staticmethod
    def reward_sigma(hp: Hyper):
        """(reward_fn(Δx, Δy), sigma_fn(r̂)) of these numbers."""
        return (lambda dx, dy: fuzzy.zmp_reinforcement(dx, dy, hp.reward),
                lambda r: policy.sam_sigma(r, hp.sigma_scale, hp.sigma_min))

    def make_optimizer(self, hp: Hyper):
        """The actor step of ``enac.step`` with α / ε_KL from ``hp`` (values inside the update;
        the optimizer state's structure does not depend on them)."""
        e = self.cfg.enac
        return enac.make_optimizer(
            mode=e.step, alpha=hp.alpha, eps_kl=hp.eps_kl,
            schedule={"kind": "exponential", "decay": 0.98} if e.step == "schedule" else None,
            max_norm=e.max_norm or None)

    # ------------------------------------------------------------------ state
    def init_state(self) -> TrainState:
        key = jax.random.PRNGKey(self.cfg.train.seed)
        lstate = (jnp.zeros((), jnp.float32) if self.learner is None
                  else self.learner.init(self.theta0, self.learner_cfg))
        return TrainState(theta=self.theta0, opt_state=self.optimizer.init(self.theta0),
                          stats=enac.stats_init(self.K, self.theta0.dtype),
                          w_ref=jnp.zeros_like(self.theta0), key=key,
                          update=jnp.zeros((), jnp.int32), lstate=lstate, hp=self.hp)

    # ------------------------------------------------------------------ rollouts
    def rollouts(self, theta, key, n, mode="stochastic", record=False, deviation=None,
                 explore=None, hp=None):
        """n rollouts of θ (numbers ``hp``, default ``self.hp``); explore: (n,) noise scale per
        rollout (train.probe: 0 for rollout 0) or None."""
        keys = jax.random.split(key, n)
        hp = self.hp if hp is None else hp

        def fn(k, x, theta, deviation, hp):
            reward_fn, sigma_fn = self.reward_sigma(hp)
            return self.ep.rollout(k, reward_fn, self.apply, theta, sigma_fn, mode=mode,
                                   gamma=hp.gamma, record=record, deviation=deviation,
                                   **({} if x is None else {"explore": x}))
        # vmap over the keys, batch sharded over the mesh; θ, the deviation and hp replicated
        if explore is None:
            return distributed.batch_map(lambda k, *r: fn(k, None, *r), self.mesh, keys,
                                         replicated=(theta, deviation, hp))
        return distributed.batch_map(fn, self.mesh, keys, explore, replicated=(theta, deviation, hp))

    def _update(self, ts: TrainState):
        hp = ts.hp
        key, k_roll = jax.random.split(ts.key)
        probe = self.cfg.train.probe
        learn = jnp.arange(self.batch) > 0          # train.probe: rollout 0 is not learned from
        explore = learn.astype(jnp.float32) if probe else None
        psi, R, st, fell, _ = self.rollouts(ts.theta, k_roll, self.batch, explore=explore, hp=hp)
        finite = jnp.all(jnp.isfinite(psi), axis=1) & jnp.isfinite(R)
        ok = finite & ~fell
        if probe:   # rollout 0 is the σ = 0 probe: reported, never learned from
            probe_st = jax.tree_util.tree_map(lambda x: x[:1], st)
            probe_m = _episode_metrics(probe_st, fell[:1], ~fell[:1])
            ok = ok & learn
            fall_frac = 1.0 - jnp.sum(ok.astype(jnp.float32)) / max(self.batch - 1, 1)
        else:
            fall_frac = 1.0 - jnp.mean(ok.astype(jnp.float32))
        skip = fall_frac > hp.max_fall_fraction
        mask = ok & ~skip
        res = enac.enac_update(ts.theta, ts.opt_state, ts.stats, psi, R, mask.astype(psi.dtype),
                               ridge=hp.ridge, forgetting=hp.forgetting, gate_eps=hp.gate_eps,
                               w_ref=ts.w_ref, optimizer=self.make_optimizer(hp),
                               post_step_decay=hp.post_step_decay)
        # a skipped update keeps θ, the optimizer state, the statistics and w_ref as they were
        # (enac_update with an all-zero mask would still step on the carried statistics); the
        # key and the update counter advance
        keep = lambda old, upd: jax.tree_util.tree_map(lambda a, b: jnp.where(skip, a, b), old, upd)
        theta, opt_state, stats, w_ref = keep((ts.theta, ts.opt_state, ts.stats, ts.w_ref),
                                              (res.theta, res.opt_state, res.stats, res.w_ref))
        new = ts.replace(theta=theta, opt_state=opt_state, stats=stats, w_ref=w_ref,
                         key=key, update=ts.update + 1)
        m = _episode_metrics(st, fell, mask)
        m.update(w_norm=jnp.linalg.norm(jnp.where(jnp.isfinite(res.w), res.w, 0.0)),
                 gate_angle=res.angle, stepped=res.stepped & ~skip, fall_fraction=fall_frac,
                 skipped=skip, theta_norm=jnp.linalg.norm(theta), J=res.J)
        if probe:
            m.update(probe_rms_mm=probe_m["zmp_rms_mm"], probe_fell=probe_m["fell"])
        return new, m

    def _update_baseline(self, ts: TrainState):
        """The same harness for the other learners (enac_jax.learn.baselines): action-space learners
        use ψ and R of SAM rollouts like ENAC; parameter-space learners run one θ_n per rollout
        with the deterministic ACTOR (σ = 0) and use only R_n."""
        hp = ts.hp
        key, k_roll, k_samp = jax.random.split(ts.key, 3)
        L = self.learner
        if L.kind == "action":
            psi, R, st, fell, _ = self.rollouts(ts.lstate.theta, k_roll, self.batch, hp=hp)
            finite = jnp.all(jnp.isfinite(psi), axis=1) & jnp.isfinite(R)
        else:
            thetas = L.sample(ts.lstate, k_samp, self.batch)
            keys = jax.random.split(k_roll, self.batch)
            reward_fn, sigma_fn = self.reward_sigma(hp)
            fn = lambda th, k: self.ep.rollout(k, reward_fn, self.apply, th, sigma_fn,
                                               mode="mean", gamma=hp.gamma)
            psi, R, st, fell, _ = jax.vmap(fn)(thetas, keys)
            finite = jnp.isfinite(R)
        ok = finite & ~fell
        fall_frac = 1.0 - jnp.mean(ok.astype(jnp.float32))
        skip = fall_frac > hp.max_fall_fraction
        mask = ok & ~skip
        if L.kind == "action":
            ls = L.update(ts.lstate, psi, R, mask.astype(jnp.float32))
        else:
            ls = L.update(ts.lstate, thetas, R, mask.astype(jnp.float32))
        # a skipped update keeps the learner's state (and θ); the key and the counter advance
        ls = jax.tree_util.tree_map(lambda a, b: jnp.where(skip, a, b), ts.lstate, ls)
        theta = jnp.where(skip, ts.theta, ls.theta)
        new = ts.replace(theta=theta, lstate=ls, key=key, update=ts.update + 1)
        m = _episode_metrics(st, fell, mask)
        z = jnp.zeros((), jnp.float32)
        m.update(w_norm=z, gate_angle=z, stepped=ls.stepped & ~skip, fall_fraction=fall_frac,
                 skipped=skip, theta_norm=jnp.linalg.norm(theta), J=z)
        return new, m

    def _evaluate(self, theta, key, mode="mean", record=False, n=1, deviation=None, hp=None):
        psi, R, st, fell, traj = self.rollouts(theta, key, n, mode=mode, record=record,
                                               deviation=deviation, hp=hp)
        return st, fell, traj


def _episode_metrics(st: EpisodeStats, fell, mask):
    w = mask.astype(jnp.float32)
    nw = jnp.maximum(jnp.sum(w), 1.0)
    n = jnp.maximum(st.n, 1.0)
    mean = lambda x: jnp.sum(w * x) / nw
    rx, ry = jnp.sqrt(st.sx2 / n), jnp.sqrt(st.sy2 / n)
    return dict(
        ret=mean(st.ret), zmp_rms_x_mm=1e3 * mean(rx), zmp_rms_y_mm=1e3 * mean(ry),
        zmp_rms_mm=1e3 * mean(jnp.sqrt(rx ** 2 + ry ** 2)),
        zmp_max_x_mm=1e3 * jnp.max(jnp.where(mask, st.max_x, 0.0)),
        zmp_max_y_mm=1e3 * jnp.max(jnp.where(mask, st.max_y, 0.0)),
        joint_pos_rms_rad=mean(jnp.sqrt(st.qerr2 / n)), joint_vel_rms_rad_s=mean(jnp.sqrt(st.verr2 / n)),
        sigma=mean(st.sig / n), fell=jnp.sum(fell.astype(jnp.int32)))


# --------------------------------------------------------------------------- run folders
def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse folders that exist and are not ours, or are not writable (before touching them)."""
    if out.exists():
        if not out.is_dir():
            raise ConfigError(f"{out}: output path exists and is not a folder")
        contents = list(out.iterdir())
        if contents and not (out / MARKER).exists():
            raise ConfigError(f"{out}: output folder exists and is not an enac-jax run")
        if contents and not overwrite:
            raise ConfigError(f"{out}: run folder exists (use --resume {out} or --overwrite)")
        if not os.access(out, os.W_OK):
            raise ConfigError(f"{out}: output folder is not writable")
    else:
        parent = out.parent if str(out.parent) else Path(".")
        p = parent
        while not p.exists():
            p = p.parent
        if not os.access(p, os.W_OK):
            raise ConfigError(f"{out}: cannot create output folder (parent not writable)")


def _env_info(cfg: Config) -> dict:
    import importlib.metadata as md
    vers = {}
    for p in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "optax", "orbax-checkpoint", "numpy"):
        try:
            vers[p] = md.version(p)
        except md.PackageNotFoundError:
            pass
    return {"seed": cfg.train.seed, "versions": vers, "python": platform.python_version(),
            "device": str(jax.devices()[0]), "platform": jax.default_backend(),
            "host": platform.node(), "started": time.strftime("%Y-%m-%dT%H:%M:%S")}


def _ckpt_manager(out: Path):
    import orbax.checkpoint as ocp
    opts = ocp.CheckpointManagerOptions(max_to_keep=3, create=True)
    return ocp.CheckpointManager((out / "checkpoints").absolute(), options=opts)


def _save(mgr, ts: TrainState, step: int) -> bool:
    """Orbax save of ``step``, then its checksum file ``checkpoints/<step>.sha256`` (written
    atomically once the save has finished); checksum files of steps Orbax has deleted
    (``max_to_keep``) are removed.  Returns whether Orbax saved the step."""
    import orbax.checkpoint as ocp
    host = jax.device_get(ts.replace(hp=None))    # hp comes from the run's config, not the file
    saved = bool(mgr.save(step, args=ocp.args.StandardSave(host)))
    mgr.wait_until_finished()
    if jax.process_index() != 0:      # Orbax writes from the primary process; so do we
        return saved
    d = Path(mgr.directory)
    if saved:
        tmp = d / f"{step}.sha256.tmp"
        with open(tmp, "w") as fh:
            fh.write(_checksum(host) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, d / f"{step}.sha256")
    else:
        print(f"warning: checkpoint {step} not saved (Orbax skipped it: a step >= {step} exists "
              f"in {d})", file=sys.stderr)
    for f in d.glob("*.sha256*"):     # stale: the step folder is gone (or a leftover tmp file)
        if f.name.endswith(".tmp") or not (d / f.name.split(".")[0]).is_dir():
            f.unlink(missing_ok=True)
    return saved


def _checksum(ts) -> str:
    """sha256 over every leaf of a (host) TrainState, in pytree leaf order: index, dtype, shape
    and the raw bytes of each leaf; ``hp`` (not checkpointed) is left out."""
    import hashlib
    if isinstance(ts, TrainState):
        ts = ts.replace(hp=None)
    h = hashlib.sha256()
    for i, x in enumerate(jax.tree_util.tree_leaves(ts)):
        x = np.ascontiguousarray(np.asarray(x))
        h.update(f"{i}:{x.dtype.str}:{x.shape};".encode())
        h.update(x.tobytes())
    return h.hexdigest()


def restore_state(out: Path, template: TrainState, step=None):
    """Latest (or given) complete checkpoint of a run; falls back to older ones if one is bad.

    A step is bad when Orbax cannot restore it or when the restored state does not match the
    step's checksum file (``checkpoints/<step>.sha256``, written by :func:`_save`).  A step without
    a checksum file (a run saved before checksums existed, or a kill between the finished Orbax
    save and the checksum write) is accepted with a warning that it was not verified.  Each step
    is tried with a fresh CheckpointManager: a failed restore can leave a manager unusable for
    every other step."""
    import orbax.checkpoint as ocp
    d = (Path(out) / "checkpoints").absolute()
    if step is None:
        mgr = _ckpt_manager(out)
        steps = sorted(mgr.all_steps(), reverse=True)
        mgr.close()
    else:
        steps = [step]
    tmpl = jax.device_get(template.replace(hp=None))
    for s in steps:
        mgr = _ckpt_manager(out)
        try:
            ts = mgr.restore(s, args=ocp.args.StandardRestore(tmpl))
            why = None
        except Exception as e:  # a truncated or corrupted checkpoint: try the previous one
            why = type(e).__name__
        finally:
            mgr.close()
        if why is None:
            f = d / f"{s}.sha256"
            if not f.exists():
                print(f"warning: checkpoint {s} has no checksum file ({f.name}); restored "
                      "unverified", file=sys.stderr)
                return ts.replace(hp=template.hp), int(s)
            try:
                if f.read_text().strip() == _checksum(ts):
                    return ts.replace(hp=template.hp), int(s)
                why = "checksum mismatch"
            except (OSError, UnicodeDecodeError) as e:
                why = f"checksum file: {type(e).__name__}"
        print(f"warning: checkpoint {s} unreadable ({why}); trying an older one", file=sys.stderr)
    return None, None


def _to_py(m: dict) -> dict:
    out = {}
    for k, v in m.items():
        v = np.asarray(v)
        out[k] = v.item() if v.ndim == 0 else v.tolist()
        if isinstance(out[k], float) and not np.isfinite(out[k]):
            out[k] = None
    return out


def train(cfg: Config, out: str | Path, resume: bool = False, init_from: str | None = None,
          overwrite: bool = False, progress: bool = True, stop_after: int | None = None) -> Path:
    """Run (or resume) training into ``out``; returns the run folder.

    Multi-process (``jax.distributed``): every process runs this function (the rollouts and
    evaluations are collective); only process 0 writes the run folder's files (config, marker,
    metrics, traces, figures) and prints progress; checkpoints go through Orbax, which every
    process calls and which writes once.
    """
    out = Path(out)
    distributed.maybe_initialize()    # before is_main_process(), which starts the XLA backend
    main = distributed.is_main_process()
    if resume:
        if not (out / MARKER).exists():
            raise ConfigError(f"{out}: not an enac-jax run folder (nothing to resume)")
    else:
        check_out_dir(out, overwrite)
        if out.exists() and overwrite:
            shutil.rmtree(out)
    tr = Trainer(cfg)
    ts = tr.init_state()
    if init_from is not None:
        src = Path(init_from)
        if not (src / MARKER).exists():
            raise ConfigError(f"{src}: --init-from is not an enac-jax run folder")
        src_ts, _ = restore_state(src, ts)
        if src_ts is None:
            raise ConfigError(f"{src}: --init-from has no readable checkpoint")
        if src_ts.theta.shape != ts.theta.shape:
            raise ConfigError(f"{src}: --init-from θ has {src_ts.theta.shape[0]} parameters, "
                              f"this config's ACTOR has {ts.theta.shape[0]}")
        ts = ts.replace(theta=jnp.asarray(src_ts.theta), opt_state=tr.optimizer.init(src_ts.theta))
    out.mkdir(parents=True, exist_ok=True)
    metrics_path = out / "metrics.jsonl"
    start = 0
    if resume:
        got, step = restore_state(out, ts)
        if got is not None:
            ts, start = jax.tree_util.tree_map(jnp.asarray, got), step
        rows = [json.loads(l) for l in metrics_path.read_text().splitlines() if l.strip()] \
            if metrics_path.exists() else []
        rows = [r for r in rows if r["update"] < start]
        if main:
            metrics_path.write_text("".join(json.dumps(r) + "\n" for r in rows))
        # step folders newer than the restored step are unreadable (restore_state fell back past
        # them); Orbax would skip every save until a newer step than those exists, so move them
        # out of checkpoints/ (kept for inspection) before training continues
        ck = out / "checkpoints"
        bad = sorted((p for p in ck.iterdir() if p.name.isdigit() and int(p.name) > start),
                     key=lambda p: int(p.name)) if ck.is_dir() else []
        if bad and main:
            aside = out / "checkpoints_unreadable"
            aside.mkdir(exist_ok=True)
            for p in bad:
                dst = aside / p.name
                if dst.exists():
                    shutil.rmtree(dst) if dst.is_dir() else dst.unlink()
                os.replace(p, dst)
                (ck / f"{p.name}.sha256").unlink(missing_ok=True)
            print(f"warning: unreadable checkpoints {', '.join(p.name for p in bad)} moved to "
                  f"{aside}; resuming from update {start}", file=sys.stderr)
    else:
        if main:
            dump(cfg, out / "config.yaml")
            (out / MARKER).write_text(json.dumps(_env_info(cfg), indent=1))
            metrics_path.write_text("")
        _save_traces(tr, ts.theta, out / "traces_first.npz", write=main)
    if main:
        print(f"ACTOR '{cfg.actor.kind}/{cfg.actor.layout}': {tr.K} parameters; {tr.batch} "
              f"rollouts/update, {tr.ep.horizon} steps/rollout", file=sys.stderr)
    mgr = _ckpt_manager(out)
    total = cfg.train.updates
    bar = None
    if progress and main:
        from tqdm import tqdm
        bar = tqdm(total=total, initial=start, desc="ENAC", unit="upd", file=sys.stderr)
    t_start = time.time()
    u = start
    try:
        with (open(metrics_path, "a") if main else open(os.devnull, "w")) as fh:
            for u in range(start, total):
                t0 = time.time()
                new_ts, m = tr.update(ts)
                m = _to_py(jax.device_get(m))
                m["update"] = u
                m["episodes"] = (u + 1) * tr.batch
                m["wall_s"] = time.time() - t0
                fh.write(json.dumps(m) + "\n")
                fh.flush()
                # only now, with row u on disk: a SIGINT before this line saves update u's input
                # state (row u is dropped and recomputed on resume), never a state without its row
                ts = new_ts
                if m.get("skipped") and main:
                    print(f"warning: update {u}: {m['fall_fraction']:.0%} of rollouts fell; θ kept",
                          file=sys.stderr)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(zmp=f"{m['zmp_rms_mm']:.1f}mm", ret=f"{m['ret']:.1f}")
                if (u + 1) % cfg.train.checkpoint_every == 0 or u + 1 == total:
                    _save(mgr, ts, u + 1)
                if stop_after is not None and u + 1 >= stop_after:
                    break
    except KeyboardInterrupt:  # SIGINT: keep what is done, resumable with --resume
        done = int(ts.update)
        if done > 0 and done not in mgr.all_steps():
            _save(mgr, ts, done)
        if main:
            print(f"interrupted: checkpoint at update {done}; continue with --resume {out}",
                  file=sys.stderr)
        raise
    if bar is not None:
        bar.close()
    if int(ts.update) >= total:
        _save_traces(tr, ts.theta, out / "traces_last.npz", write=main)
        if main:
            try:
                from ..report import figures
            except ImportError as e:  # e.g. a GPU image without matplotlib: `enac-jax plot` later
                print(f"warning: no figures ({e}); run `enac-jax plot --run {out}`", file=sys.stderr)
            else:
                figures.plot_run(out)
    if main:
        print(f"done: {int(ts.update)} updates in {time.time() - t_start:.1f} s -> {out}",
              file=sys.stderr)
    return out


def _save_traces(tr: Trainer, theta, path: Path, write: bool = True):
    st, fell, traj = tr.evaluate(theta, jax.random.PRNGKey(0), mode="mean", record=True, n=1,
                                 deviation=tr.ep._fixed_dev)   # collective: every process runs it
    if not write:
        return
    keep = ("dzmp", "qerr_pos", "qerr_comp", "verr_comp", "tau_comp", "phase", "live", "F")
    np.savez(path, dt=tr.ep.ref.dt, **{k: np.asarray(traj[k])[0] for k in keep})


def load_run(run: str | Path):
    """(cfg, trainer, state) of a finished or partial run folder."""
    run = Path(run)
    if not (run / MARKER).exists():
        raise ConfigError(f"{run}: not an enac-jax run folder")
    cfg = load(run / "config.yaml")
    tr = Trainer(cfg)
    ts, _ = restore_state(run, tr.init_state())
    if ts is None:
        raise ConfigError(f"{run}: no readable checkpoint")
    return cfg, tr, jax.tree_util.tree_map(jnp.asarray, ts)


def resume_config_check(run: Path, cfg: Config, force: bool) -> Config:
    """Refuse to resume ``run`` with a config that differs from its ``config.yaml`` (but in
    ``train.updates``) unless ``force``.  When it proceeds with any difference, ``config.yaml`` is
    rewritten (atomically) with ``cfg`` and the changed keys are printed, so that ``load_run`` and
    ``eval`` rebuild the run from the config it is trained on from now on."""
    run = Path(run)
    saved = load(run / "config.yaml")
    keys = diff(saved, cfg)
    changed = [k for k in keys if k != "train.updates"]
    if changed and not force:
        raise ConfigError(f"{run}: config differs from the run's ({', '.join(changed)}); use --force")
    if keys:
        def value(c, k):
            for part in k.split("."):
                c = getattr(c, part)
            return c
        tmp = run / "config.yaml.tmp"
        dump(cfg, tmp)
        os.replace(tmp, run / "config.yaml")
        print("resume: config.yaml updated: " + ", ".join(
            f"{k} {value(saved, k)!r} -> {value(cfg, k)!r}" for k in keys), file=sys.stderr)
    return cfg


__all__ = ["Trainer", "TrainState", "Hyper", "HYPER_KEYS", "hyper", "train", "load_run",
           "restore_state", "to_dict"]
