"""The learner of a config and its update: one jitted, pure function of the TrainState.

``Trainer(cfg)`` builds the episode (:class:`enac_jax.biped.episode.Episode`), the ACTOR, the
SAM and the learner of ``train.learner`` from the one registry
(:data:`enac_jax.learn.baselines.LEARNERS`: ENAC, REINFORCE, PI^BB, PI²-CMA, CMA-ES) once.
``update(state) -> (state, metrics)`` (``make_update``): N rollouts (``jax.vmap`` over keys,
sharded over the mesh) of the condition ``Episode.params`` → falls and NaNs masked → the
learner's update. Action-space learners (ENAC, REINFORCE) learn from ψ, R of SAM rollouts;
parameter-space learners run one θ_n per rollout with σ = 0 and use only R_n. Batched mode uses
N = ``enac.batch_size``; sequential mode (the paper's) is one episode per update with the ENAC
statistics accumulated across episodes. The loop around it is :mod:`enac_jax.run.loop`.
"""
from __future__ import annotations

import collections
import copy
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from .. import distributed
from ..biped.episode import Episode, EpisodeStats
from ..config import CompareConfig, Config, ModelErrorConfig
from ..learn import enac as _enac, fuzzy, policy
from ..learn.baselines import get_learner


@struct.dataclass
class TrainState:
    theta: jax.Array          # the policy's parameters (the mean of the search distribution)
    lstate: object            # the learner's state (registry: EnacLearnerState, Pi2State, …)
    key: jax.Array
    update: jax.Array
    hp: "Hyper" = None        # the config's numbers (Trainer.hp); not checkpointed: from the config


def sequential_pair(update, key, key_next):
    """Mirrored pairs of one-episode updates (``enac.antithetic`` with ``enac.batch_size`` 1):
    ``(key_out, first)``. The first update of a pair (even ``update``) keeps ``key`` as the next
    state's key, so the second draws the same δ and condition from it (and runs −δ); the second
    passes ``key_next`` on."""
    first = update % 2 == 0
    return jnp.where(first, key, key_next), first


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
    """The policy mean of ``cfg.actor``: ``(module, theta0, unravel, apply)``, apply(θ, x) -> (n,)
    with n = len(model.compensation_joints) (6 by default; layout "paper" needs 6).

    ``actor.kind`` "fuzzy": the paper's fuzzy ACTOR (:func:`fuzzy.actor_init`, layout "full" 170
    or "paper" 62 parameters).  "rbf": the normalised Gaussian RBF network
    (:class:`baselines.rbf.RbfActor`) over the same inputs with the same input scaling: layout
    "full" 170 parameters (25 × 6 consequents, learnable centres and widths), layout "paper"
    70 (25 × 2 synergy amplitudes mapped to the 6 joints by the fuzzy "paper" layout's fixed
    synergy matrix).  Both start as "no compensation" (zero output).  ``actor.time_basis``
    B > 0 appends B × n feedforward weights (zeros) to θ: apply then evaluates the ACTOR on its
    own part, and :meth:`Episode.policy` adds Σ_j φ_j(k) W_j. ``actor.double_support`` "own"
    puts a second copy of the ACTOR's parameters (double support's) before the feedforward.
    """
    module, theta0, unravel, apply = _build_actor(cfg)
    B = cfg.actor.time_basis
    own = cfg.actor.double_support == "own"
    if B == 0 and not own:
        return module, theta0, unravel, apply
    # actor.double_support own: the double-support ACTOR's parameters after single support's;
    # actor.time_basis: B × n feedforward weights after those. apply sees the (first) ACTOR's
    # part; Episode.policy picks the phase's part and adds the feedforward
    ka = int(theta0.shape[0])
    n_comp = len(cfg.model.compensation_joints)
    theta0 = jnp.concatenate([theta0] * (2 if own else 1) + [jnp.zeros(B * n_comp, theta0.dtype)])
    return module, theta0, unravel, lambda th, x: apply(th[:ka], x)


def _build_actor(cfg: Config):
    a = cfg.actor
    key = jax.random.PRNGKey(cfg.train.seed)
    kw = dict(input_scale=(a.input_scale_x, a.input_scale_y), torque_scale=a.torque_scale)
    synergy = a.synergy or fuzzy.DEFAULT_SYNERGY
    n_comp = len(cfg.model.compensation_joints)
    if a.kind == "fuzzy":
        if a.layout == "full":
            kw["n_out"] = n_comp
        else:
            kw.update(n_out=n_comp, synergy=synergy)
        module, params0 = fuzzy.actor_init(key, layout=a.layout, **kw)
        theta0, unravel = fuzzy.flatten_params(params0)
        return module, theta0, unravel, fuzzy.make_apply_fn(module, unravel)
    from ..learn.baselines.rbf import rbf_init
    n_out = n_comp if a.layout == "full" else len(synergy[0])
    module, params0 = rbf_init(key, n_out=n_out, **kw)
    theta0, unravel = fuzzy.flatten_params(params0)
    if a.layout == "full":
        return module, theta0, unravel, fuzzy.make_apply_fn(module, unravel)
    synergy = jnp.asarray(synergy, theta0.dtype)        # (n, synergies)

    def apply(theta, x):
        return module.apply(unravel(theta), x) @ synergy.T
    return module, theta0, unravel, apply


# The Episode and the jitted programs of the Trainers of this process, by program_key: a second
# Trainer of a config that differs only in what the loop reads (train.updates, train.seed,
# train.checkpoint_every, compare.*) or in the model error it draws (model_error.seed, the
# relative errors: values of the condition, arguments of every program) shares them, so resume,
# --init-from, eval after train, the seeds of train --seeds or a notebook re-run neither re-build
# the episode nor re-compile the update (about 70 s on a 2-core CPU).
_PROGRAMS: "collections.OrderedDict[tuple, tuple]" = collections.OrderedDict()
_PROGRAMS_MAX = 8


def program_key(cfg: Config) -> tuple:
    """What fixes a Trainer's episode and its compiled programs: the config less the keys only
    the loop and the studies read (θ0 and the first key come from ``train.seed`` as values),
    less the model error's values (the estimated model is an array of the condition; only
    ``model_error.per_rollout`` changes the program), and the devices of the mesh."""
    t = dataclasses.replace(cfg.train, updates=1, seed=0, checkpoint_every=1)
    me = ModelErrorConfig(per_rollout=cfg.model_error.per_rollout)
    base = dataclasses.replace(cfg, train=t, compare=CompareConfig(), model_error=me)
    return base, tuple((d.process_index, d.id) for d in jax.devices())


def compiler_options(cfg: Config) -> dict | None:
    """XLA options of the Trainer's compiled programs (``jax.jit(..., compiler_options=)``):
    ``train.xla_triton_gemm`` false turns off XLA's Triton GEMM fusions (a GPU option; the CPU
    compiler ignores it). JAX takes compiler options on the outermost jit only: with them, the
    Trainer's update and evaluation are called as they are, not inside another ``jax.jit``,
    ``jax.vmap`` or ``jax.grad`` (build those from ``make_update`` / ``make_evaluate``)."""
    return None if cfg.train.xla_triton_gemm else {"xla_gpu_enable_triton_gemm": False}


class Trainer:
    def __init__(self, cfg: Config, episode: Episode | None = None):
        self.cfg = cfg
        distributed.maybe_initialize()    # multi-host (JAX_COORDINATOR_ADDRESS, …), if set
        key = program_key(cfg) if episode is None else None
        shared = _PROGRAMS.get(key) if key is not None else None
        if shared is not None:
            _PROGRAMS.move_to_end(key)
            episode = shared[0]
            if episode.cfg.model_error != cfg.model_error:
                # the shared episode's programs with this config's condition (its estimated
                # model): a shallow copy whose params (and cfg) are this config's
                params = episode.condition(model_error=cfg.model_error)
                episode = copy.copy(episode)
                episode.cfg, episode.params = cfg, params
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
        self.learner = get_learner(cfg.train.learner)
        self.learner_cfg = learner_config(cfg, self.batch)
        one_device = key is not None and self.mesh.devices.size == 1
        if shared is not None:
            self.update, ev = shared[1:]
            if self.update.params is not self.ep.params:
                self.update = self.update.with_params(self.ep.params)
        else:
            # the condition an argument of the compiled update, not a constant of it
            opts = compiler_options(cfg)
            fn = self.make_update()
            program = distributed.on_mesh(jax.jit(fn, compiler_options=opts), self.mesh)
            self.update = _Bound(program, self.ep.params, key if one_device else None,
                                 self.ep, distributed.replicated_sharding(self.mesh), opts, fn)
            # array arguments replicated over the mesh before the call: a fresh state (single-device
            # arrays) and the outputs of an update (on the mesh) then hit the same compiled program
            # the mode ('mean' or 'ctc') a traced flag: one compiled program for both
            jev = distributed.on_mesh(jax.jit(self.make_evaluate(), static_argnames=("record", "n"),
                                              compiler_options=opts),
                                      self.mesh, static_argnames=("record", "n"))

            def ev(theta, key, mode="mean", record=False, n=1, params=None, hp=None):
                return jev(theta, key, _ctc_flag(mode), record=record, n=n, params=params, hp=hp)

            ev.lower = lambda theta, key, mode="mean", record=False, n=1, params=None, hp=None: \
                jev.lower(theta, key, _ctc_flag(mode), record=record, n=n, params=params, hp=hp)
            if key is not None:
                _PROGRAMS[key] = (self.ep, self.update, ev)
                while len(_PROGRAMS) > _PROGRAMS_MAX:
                    _PROGRAMS.popitem(last=False)
        # params and hp always arguments (defaults: the config's): one compiled evaluation for
        # every condition and every grid variant
        self._ev = ev
        self.evaluate = lambda theta, key, params=None, hp=None, **kw: ev(
            theta, key, params=self.ep.params if params is None else params,
            hp=self.hp if hp is None else hp, **kw)

    def compile(self, ts: TrainState, traces: bool = True, tick=None) -> float:
        """Compile the update for ``ts`` (and, with ``traces``, the σ = 0 recorded rollout of
        the nominal condition that ``train()`` writes as traces_first/last) before the first
        call, the two side by side. Tracing and lowering are Python (they hold the GIL); XLA's
        compile of one program uses one CPU core and releases it. So the update is traced
        first, and the trace rollout is traced while the update compiles, then compiled beside
        it: on two cores the whole takes about the update's tracing plus its compile. The calls
        that follow run the compiled programs (or load them from the persistent cache).
        ``tick(seconds)`` is called about once a second while waiting (progress), tracing
        included. Returns the seconds taken."""
        import threading
        import time
        t0 = time.time()
        errors = []
        traced = threading.Event()

        def update():
            try:
                low = self.update.lower(ts)
                traced.set()
                low.compile()
            except BaseException as e:      # re-raised in the calling thread
                errors.append(e)
            finally:
                traced.set()

        def trace_program():
            traced.wait()
            try:
                if not errors:
                    self._trace_rollout(self._ev.lower, ts.theta).compile()
            except BaseException as e:
                errors.append(e)
        # daemon threads: a Ctrl-C while compiling does not wait for XLA to finish
        threads = [threading.Thread(target=update, daemon=True)]
        if traces:
            threads.append(threading.Thread(target=trace_program, daemon=True))
        for t in threads:
            t.start()
        for t in threads:
            while t.is_alive():
                t.join(1.0)
                if tick is not None:
                    tick(time.time() - t0)
        if errors:
            raise errors[0]
        return time.time() - t0

    def trace_rollout(self, theta, params=None):
        """(stats, fell, traj) of the σ = 0 recorded rollout of the nominal condition: the
        traces_first/last of a run (the program :meth:`compile` prepares); ``params``: another
        condition in the same program (default: the config's, from its fixed deviation)."""
        return self._trace_rollout(self._ev, theta, params)

    def _trace_rollout(self, fn, theta, params=None):
        params = self.ep.params.nominal() if params is None else params
        return fn(theta, jax.random.PRNGKey(0), params=params, hp=self.hp,
                  mode="mean", record=True, n=1)

    @staticmethod
    def reward_sigma(hp: Hyper):
        """(reward_fn(Δx, Δy), sigma_fn(r̂)) of these numbers."""
        return (lambda dx, dy: fuzzy.zmp_reinforcement(dx, dy, hp.reward),
                lambda r: policy.sam_sigma(r, hp.sigma_scale, hp.sigma_min))

    # ------------------------------------------------------------------ state
    def init_state(self, theta=None) -> TrainState:
        """The state before the first update (from θ0, or from ``theta``: ``--init-from``)."""
        theta = self.theta0 if theta is None else theta
        return TrainState(theta=theta, lstate=self.learner.init(theta, self.learner_cfg),
                          key=jax.random.PRNGKey(self.cfg.train.seed),
                          update=jnp.zeros((), jnp.int32), hp=self.hp)

    # ------------------------------------------------------------------ rollouts
    def rollouts(self, theta, key, n, mode="stochastic", record=False, params=None,
                 explore=None, hp=None, mesh=None):
        """n rollouts of θ in the condition ``params`` (default ``ep.params``) with the numbers
        ``hp`` (default ``self.hp``), sharded over ``mesh``'s batch axis (default
        ``self.mesh``); explore: (n,) noise scale per rollout (train.probe: 0 for rollout 0) or
        None."""
        zero = None
        if not isinstance(mode, str):      # a traced 'ctc' flag (make_evaluate): mean or u = 0
            mode, zero = "mean", mode
        keys = jax.random.split(key, n)
        mesh = self.mesh if mesh is None else mesh
        hp = self.hp if hp is None else hp
        params = self.ep.params if params is None else params

        def fn(k, x, theta, params, hp):
            reward_fn, sigma_fn = self.reward_sigma(hp)
            return self.ep.rollout(params, k, reward_fn, self.apply, theta, sigma_fn,
                                   policy.sample_with_score, mode=mode, gamma=hp.gamma,
                                   record=record, zero_action=zero,
                                   **({} if x is None else {"explore": x}))
        # vmap over the keys, batch sharded over the mesh; θ, the condition and hp replicated
        if explore is None:
            return distributed.batch_map(lambda k, *r: fn(k, None, *r), mesh, keys,
                                         replicated=(theta, params, hp))
        return distributed.batch_map(fn, mesh, keys, explore, replicated=(theta, params, hp))

    def param_rollouts(self, thetas, keys, params, hp, mesh=None):
        """One σ = 0 rollout (the mean action) of each θ of ``thetas`` (n, K) with its key, in the
        condition ``params``: the parameter-space searches (ENAC's noise in θ, PI², CMA-ES).
        Sharded over ``mesh``'s batch axis (default ``self.mesh``) like :meth:`rollouts`; the
        condition and ``hp`` are replicated."""
        def fn(th, k, params, hp):
            reward_fn, sigma_fn = self.reward_sigma(hp)
            return self.ep.rollout(params, k, reward_fn, self.apply, th, sigma_fn,
                                   mode="mean", gamma=hp.gamma)
        return distributed.batch_map(fn, self.mesh if mesh is None else mesh, thetas, keys,
                                     replicated=(params, hp))

    def make_update(self, mesh=None):
        """The update of this learner: a pure function ``update(state, params=None) -> (state,
        metrics)`` (the rollout keys come from ``state.key``; ``params`` the condition, default
        ``ep.params``), its rollouts sharded over ``mesh`` (default ``self.mesh``; a sweep passes
        its ``("seeds", "batch")`` mesh). ``Trainer.update(state)`` is its jitted form with the
        condition passed as an argument. A batch whose fall fraction exceeds
        ``enac.max_fall_fraction`` is skipped: θ and the learner's state are kept, the key and
        the counter advance."""
        L, n = self.learner, self.batch
        probe = self.cfg.train.probe and L.kind == "action"
        e = self.cfg.enac
        # enac.exploration "parameter": one δ ~ N(0, σ_p² I) per episode, the mean action of θ + δ
        param_explore = L.name == "enac" and e.exploration == "parameter"
        sig_p = float(e.param_sigma)
        # enac.antithetic: mirrored pairs within the batch, or of consecutive one-episode updates
        pairs_in_batch = param_explore and e.antithetic and n > 1
        pairs_in_time = param_explore and e.antithetic and n == 1
        enac_direct = L.name == "enac" and (param_explore or e.ridge_rel > 0 or e.min_episodes > 0
                                            or e.eps_kl_decay < 1.0)

        def update(ts: TrainState, params=None):
            params = self.ep.params if params is None else params
            hp = ts.hp
            key, k_roll, k_samp = jax.random.split(ts.key, 3)
            ls0 = ts.lstate if L.with_numbers is None else L.with_numbers(ts.lstate, hp)
            learn = jnp.arange(n) > 0          # train.probe: rollout 0 is not learned from
            # enac.antithetic with one episode per update: the pair is two consecutive updates,
            # the first leaves the key where it was, so the second draws the same δ and
            # condition and runs −δ; the gate is consulted after the pair only
            pair_first = jnp.asarray(False)
            if pairs_in_time:
                key, pair_first = sequential_pair(ts.update, ts.key, key)
            if param_explore:
                k_delta, k_run = jax.random.split(k_roll)
                delta = _enac.perturbations(k_delta, n, ls0.theta.shape, sig_p, ls0.theta.dtype,
                                            pairs_in_batch)
                if pairs_in_time:
                    delta = jnp.where(pair_first, delta, -delta)
                m_draw = n // 2 if pairs_in_batch else n
                keys = (jnp.broadcast_to(k_run, (m_draw,) + k_run.shape) if e.common_condition
                        else jax.random.split(k_run, m_draw))
                if pairs_in_batch:   # rollouts i and i + n/2, (δ_i, −δ_i): one condition
                    keys = jnp.concatenate([keys, keys])
                if probe:      # rollout 0 runs θ itself
                    delta = jnp.where(learn[:, None], delta, 0.0)
                _, R, st, fell, _ = self.param_rollouts(ls0.theta + delta, keys, params, hp, mesh)
                psi = delta / sig_p ** 2       # ∇θ log N(θ + δ; θ, σ_p² I)
                finite = jnp.all(jnp.isfinite(psi), axis=1) & jnp.isfinite(R)
            elif L.kind == "action":
                explore = learn.astype(jnp.float32) if probe else None
                psi, R, st, fell, _ = self.rollouts(ls0.theta, k_roll, n, explore=explore, hp=hp,
                                                    params=params, mesh=mesh)
                finite = jnp.all(jnp.isfinite(psi), axis=1) & jnp.isfinite(R)
            else:
                thetas = L.sample(ls0, k_samp, n)
                psi, R, st, fell, _ = self.param_rollouts(thetas, jax.random.split(k_roll, n),
                                                          params, hp, mesh)
                finite = jnp.isfinite(R)
            # reward.fall_penalty: a fall is scored (the steps left are BAD) and learned from
            ok = finite if self.cfg.reward.fall_penalty else finite & ~fell
            if probe:   # rollout 0 is the σ = 0 probe: reported, never learned from
                probe_m = episode_metrics(jax.tree_util.tree_map(lambda x: x[:1], st), fell[:1],
                                          ~fell[:1])
                ok = ok & learn
                fall_frac = 1.0 - jnp.sum(ok.astype(jnp.float32)) / max(n - 1, 1)
            else:
                fall_frac = 1.0 - jnp.mean(ok.astype(jnp.float32))
            skip = fall_frac > hp.max_fall_fraction
            mask = (ok & ~skip).astype(jnp.float32)
            if enac_direct:
                # the registry's ENAC update with the settings it does not take: the ridge rule,
                # the gate's minimum of episodes and, for parameter exploration, the exact
                # Fisher matrix I / σ_p² of the search Gaussian in the trust region
                fisher = jnp.eye(self.K, dtype=ls0.theta.dtype) / sig_p ** 2 if param_explore else None
                eps_e = ls0.eps_kl * jnp.asarray(e.eps_kl_decay, ls0.eps_kl.dtype) ** ts.update
                res = _enac.enac_update(
                    ls0.theta, ls0.opt_state, ls0.stats, psi, R, mask, ridge=ls0.ridge,
                    forgetting=ls0.forgetting, gate_eps=ls0.gate_eps, w_ref=ls0.w_ref,
                    optimizer=ls0.replace(eps_kl=eps_e).optimizer(),
                    post_step_decay=ls0.post_step_decay,
                    ridge_rel=e.ridge_rel, min_n=e.min_episodes, fisher=fisher,
                    allow=~pair_first)
                ls = ls0.replace(theta=res.theta, opt_state=res.opt_state, stats=res.stats,
                                 w_ref=res.w_ref, w=res.w, J=res.J, angle=res.angle,
                                 stepped=res.stepped)
            else:
                ls = L.update(ls0, psi if L.kind == "action" else thetas, R, mask)
            if param_explore and e.recenter:
                # the kept rollouts, seen from the new θ: ψ_i − Δθ / σ_p² (Δθ = 0 without a step)
                ls = ls.replace(stats=_enac.stats_recenter(ls.stats, (ls.theta - ls0.theta) / sig_p ** 2))
            kept = jax.tree_util.tree_map(lambda a, b: jnp.where(skip, a, b), ls0, ls)
            theta = jnp.where(skip, ts.theta, ls.theta)
            new = ts.replace(theta=theta, lstate=kept, key=key, update=ts.update + 1)
            m = episode_metrics(st, fell, ok & ~skip)
            z = jnp.zeros((), jnp.float32)
            w = getattr(ls, "w", None)
            m.update(w_norm=z if w is None else jnp.linalg.norm(jnp.where(jnp.isfinite(w), w, 0.0)),
                     gate_angle=getattr(ls, "angle", z), stepped=ls.stepped & ~skip,
                     fall_fraction=fall_frac, skipped=skip, theta_norm=jnp.linalg.norm(theta),
                     J=getattr(ls, "J", z))
            if probe:
                m.update(probe_rms_mm=probe_m["zmp_rms_mm"], probe_fell=probe_m["fell"])
            return new, m
        return update

    def make_evaluate(self, mesh=None):
        """``evaluate(theta, key, mode, record, n, params, hp) -> (stats, fell, traj)``: n
        rollouts of θ without learning (mode 'mean': σ = 0, 'ctc': no compensation, or a bool
        array, true for 'ctc': then one program serves both, as ``Trainer.evaluate`` runs it),
        pure."""
        def evaluate(theta, key, mode="mean", record=False, n=1, params=None, hp=None):
            psi, R, st, fell, traj = self.rollouts(theta, key, n, mode=mode, record=record,
                                                   params=params, hp=hp, mesh=mesh)
            return st, fell, traj
        return evaluate


class _Bound:
    """``update(state)``: the jitted ``program(state, params)`` with this Trainer's condition;
    ``.lower(state)`` lowers it with the same arguments. With ``key`` (the program_key of a
    one-device Trainer) the program runs through its exported form where the compilation cache
    is on (:mod:`enac_jax.run.programs`: a warm process skips the tracing)."""

    def __init__(self, program, params, key=None, episode=None, sharding=None, options=None,
                 fn=None):
        self.program, self.params, self.key = program, params, key
        self.episode, self.sharding = episode, sharding     # the episode: its MuJoCo model
        self.options, self.fn = options, fn     # XLA compiler options; the program unjitted
        self._run = None

    def with_params(self, params) -> "_Bound":
        """The same program (and its exported form, which takes the condition as an argument)
        with another condition."""
        new = copy.copy(self)
        new.params = params
        return new

    @property
    def exported(self) -> bool:
        """Whether the calls so far ran through the exported program."""
        return self._run is not None and self._run is not self.program

    def _program(self, ts):
        if self._run is None:
            run = None
            if self.key is not None:
                from . import programs
                run = programs.update_program(self.program.jitted, "update", self.key,
                                              programs.model_digest(self.episode.mj_model), ts,
                                              self.params, self.sharding, self.options,
                                              self.fn)
            self._run = run if run is not None else self.program
        return self._run

    def __call__(self, ts):
        return self._program(ts)(ts, self.params)

    def lower(self, ts):
        return self._program(ts).lower(ts, self.params)


def _ctc_flag(mode) -> np.ndarray:
    """The evaluation mode as the traced flag of ``Trainer.evaluate``'s one program."""
    if mode not in ("mean", "ctc"):
        raise ValueError(f"evaluate: mode must be 'mean' or 'ctc', got {mode!r}")
    return np.asarray(mode == "ctc")


def learner_config(cfg: Config, batch: int) -> dict:
    """The registry learner's settings from the config (``enac.*`` for ENAC, ``baselines.*``
    for the others)."""
    e, b = cfg.enac, cfg.baselines
    return {"enac": {"step": e.step, "alpha": e.alpha, "eps_kl": e.eps_kl,
                     "max_norm": e.max_norm, "ridge": e.ridge, "forgetting": e.forgetting,
                     "gate_eps": e.gate_eps, "post_step_decay": e.post_step_decay},
            "reinforce": {"alpha": b.alpha, "step": "normalized"},
            "pi2": {"sigma0": b.sigma0, "h": b.h, "decay": b.decay},
            "pi2cma": {"sigma0": b.sigma0, "h": b.h, "lambda_max": b.cov_max * b.sigma0 ** 2},
            "cmaes": {"sigma0": b.sigma0, "population_size": batch}}[cfg.train.learner]


def episode_metrics(st: EpisodeStats, fell, mask):
    """Means over the rollouts in ``mask`` of the episode statistics, in the metrics' units."""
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


__all__ = ["Trainer", "TrainState", "Hyper", "HYPER_KEYS", "hyper", "build_actor",
           "learner_config", "episode_metrics", "reward_params"]
