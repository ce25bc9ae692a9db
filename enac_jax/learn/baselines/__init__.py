"""Other learners in the same harness as ENAC, and a second policy representation.

Registry :data:`LEARNERS` (name → :class:`Learner`).  Two kinds:

* ``"action"`` -- exploration in ACTION space (the SAM Gaussian on the torques per time step),
  learning from the per-rollout score ψ_n = Σγᵏ∇θ log π, return R_n and mask, like
  :func:`enac_jax.learn.enac.enac_update`::

      state = L.init(theta0, cfg)                        # cfg: dict of hyper-parameters (or None)
      state = L.update(state, psi, returns, mask)        # psi (N, K), returns (N,), mask (N,)
      state.theta                                        # policy parameters for the next rollouts

  ``"enac"`` (the paper's learner) and ``"reinforce"`` (episodic REINFORCE, optimal baseline).

* ``"parameter"`` -- exploration in PARAMETER space (each rollout runs its own θ_n with the
  deterministic policy mean); only θ_n and R_n are used::

      state  = L.init(theta0, cfg)
      thetas = L.sample(state, key, n)                   # (n, K)
      state  = L.update(state, thetas, returns, mask)    # thetas from sample() of this state
      state.theta                                        # mean of the search distribution

  ``"pi2"`` (PI^BB), ``"pi2cma"`` (PI²-CMA) and ``"cmaes"`` (CMA-ES through evosax).

Common rules: all states are ``flax.struct.dataclass`` pytrees with a ``theta`` (current mean
parameters) and a ``stepped`` flag; ``update`` / ``sample`` are pure and jit-able (hyper-
parameters that change the program -- optimizer kind, covariance mode, population size -- are
static fields derived from ``cfg``, equal for equal ``cfg``, so states of several seeds can be
stacked and vmapped); masked rollouts are ignored whatever they hold; an unmasked non-finite
row, or a batch with no unmasked rollout, leaves the state unchanged.  ``cfg`` keys not in
``Learner.defaults`` are errors.

Policy representation: :mod:`enac_jax.learn.baselines.rbf` (:class:`RbfActor`, :func:`rbf_init`).
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from .. import enac as _enac
from . import cmaes, pi2, rbf, reinforce
from .cmaes import CmaesState, cmaes_init, cmaes_sample, cmaes_update
from .pi2 import Pi2State, pi2_init, pi2_sample, pi2_update, pi2_weights
from .rbf import RbfActor, rbf_init
from .reinforce import optimal_baseline, reinforce_gradient, reinforce_update

__all__ = [
    "Learner", "LEARNERS", "get_learner", "resolve_cfg",
    "EnacLearnerState", "ReinforceState", "Pi2State", "CmaesState",
    "enac_learner_init", "enac_learner_update", "enac_with_numbers", "reinforce_init", "reinforce_learner_update",
    "pi2_init", "pi2_sample", "pi2_update", "pi2_weights",
    "cmaes_init", "cmaes_sample", "cmaes_update",
    "optimal_baseline", "reinforce_gradient", "reinforce_update",
    "RbfActor", "rbf_init",
    "cmaes", "pi2", "rbf", "reinforce",
]


class Learner(NamedTuple):
    """A registry entry: ``kind`` ("action" | "parameter"), ``init(theta0, cfg) -> state``,
    ``update`` (see the module docstring for its arguments), ``sample`` (parameter kind only),
    ``defaults`` (the accepted cfg keys and their default values), a one-line ``doc``, and
    ``with_numbers(state, hp) -> state`` (or None): the numbers of the update rule that a run
    passes as values each update (a sweep over them is one compiled program)."""

    name: str
    kind: str
    init: Callable[..., Any]
    update: Callable[..., Any]
    sample: Callable[..., Any] | None
    defaults: Mapping[str, Any]
    doc: str
    with_numbers: Callable[..., Any] | None = None


def resolve_cfg(name: str, defaults: Mapping[str, Any], cfg: Mapping[str, Any] | None) -> dict:
    """``defaults`` overridden by ``cfg``; unknown keys raise ValueError naming them."""
    cfg = {} if cfg is None else dict(cfg)
    unknown = sorted(set(cfg) - set(defaults))
    if unknown:
        raise ValueError(f"learner {name!r}: unknown config key(s) {unknown}; "
                         f"accepted: {sorted(defaults)}")
    out = dict(defaults)
    out.update(cfg)
    return out


def _select(pred, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


# --------------------------------------------------------------------------------------------
# ENAC (the paper's learner) in registry form
# --------------------------------------------------------------------------------------------
ENAC_DEFAULTS = dict(step="trust_region", alpha=0.1, eps_kl=0.05, max_norm=0.0, ridge=1e-6,
                     forgetting=1.0, gate_eps=math.pi, post_step_decay=0.0)
"""Defaults of :class:`enac_jax.config.EnacConfig` (update-rule keys only)."""


def _enac_optimizer(step, max_norm, alpha, eps_kl):
    return _enac.make_optimizer(
        mode=step, alpha=alpha, eps_kl=eps_kl,
        schedule={"kind": "exponential", "decay": 0.98} if step == "schedule" else None,
        max_norm=max_norm or None)


@struct.dataclass
class EnacLearnerState:
    """ENAC learner state: θ, optax state, critic statistics, gate reference, diagnostics, and
    the update rule's numbers as values (α, ε_KL, ridge, forgetting, gate, post-step decay: a
    sweep over them is one program); the step kind and the norm clip are static."""

    theta: jax.Array
    opt_state: Any
    stats: _enac.EnacStats
    w_ref: jax.Array
    w: jax.Array
    J: jax.Array
    angle: jax.Array
    stepped: jax.Array
    alpha: jax.Array
    eps_kl: jax.Array
    ridge: jax.Array
    forgetting: jax.Array
    gate_eps: jax.Array
    post_step_decay: jax.Array
    opt_spec: tuple = struct.field(pytree_node=False, default=())

    def optimizer(self):
        return _enac_optimizer(*self.opt_spec, self.alpha, self.eps_kl)


_ENAC_VALUES = ("alpha", "eps_kl", "ridge", "forgetting", "gate_eps", "post_step_decay")


def enac_learner_init(theta0, cfg=None) -> EnacLearnerState:
    c = resolve_cfg("enac", ENAC_DEFAULTS, cfg)
    theta0 = jnp.asarray(theta0)
    dt = theta0.dtype
    values = {k: jnp.asarray(c[k], dt) for k in _ENAC_VALUES}
    spec = (c["step"], c["max_norm"])
    opt = _enac_optimizer(*spec, values["alpha"], values["eps_kl"])
    return EnacLearnerState(
        theta=theta0, opt_state=opt.init(theta0), stats=_enac.stats_init(theta0.shape[0], dt),
        w_ref=jnp.zeros_like(theta0), w=jnp.zeros_like(theta0), J=jnp.zeros((), dt),
        angle=jnp.asarray(_enac.ZERO_ANGLE, dt), stepped=jnp.asarray(False), opt_spec=spec,
        **values)


def enac_learner_update(state: EnacLearnerState, psi, returns, mask=None) -> EnacLearnerState:
    """:func:`enac_jax.learn.enac.enac_update` on the state's θ, statistics and numbers."""
    res = _enac.enac_update(state.theta, state.opt_state, state.stats, psi, returns, mask,
                            ridge=state.ridge, forgetting=state.forgetting, gate_eps=state.gate_eps,
                            w_ref=state.w_ref, optimizer=state.optimizer(),
                            post_step_decay=state.post_step_decay)
    return state.replace(theta=res.theta, opt_state=res.opt_state, stats=res.stats, w_ref=res.w_ref,
                         w=res.w, J=res.J, angle=res.angle, stepped=res.stepped)


def enac_with_numbers(state: EnacLearnerState, numbers) -> EnacLearnerState:
    """The state with the update rule's numbers taken from ``numbers`` (any object with the
    attributes α, ε_KL, ridge, forgetting, gate_eps, post_step_decay: ``run.trainer.Hyper``)."""
    return state.replace(**{k: jnp.asarray(getattr(numbers, k), state.alpha.dtype)
                            for k in _ENAC_VALUES})


# --------------------------------------------------------------------------------------------
# REINFORCE
# --------------------------------------------------------------------------------------------
REINFORCE_DEFAULTS = dict(step="fixed", alpha=0.1, max_norm=0.0)


@functools.lru_cache(maxsize=None)
def _reinforce_optimizer(spec):
    d = dict(spec)
    return reinforce.make_optimizer(d["step"], d["alpha"], d["max_norm"] or None)


@struct.dataclass
class ReinforceState:
    """REINFORCE learner state: θ, optax state, last gradient estimate g and baseline b."""

    theta: jax.Array
    opt_state: Any
    g: jax.Array
    b: jax.Array
    stepped: jax.Array
    opt_spec: tuple = struct.field(pytree_node=False, default=())


def reinforce_init(theta0, cfg=None) -> ReinforceState:
    c = resolve_cfg("reinforce", REINFORCE_DEFAULTS, cfg)
    theta0 = jnp.asarray(theta0)
    spec = tuple((k, c[k]) for k in ("step", "alpha", "max_norm"))
    return ReinforceState(theta=theta0, opt_state=_reinforce_optimizer(spec).init(theta0),
                          g=jnp.zeros_like(theta0), b=jnp.zeros_like(theta0),
                          stepped=jnp.asarray(False), opt_spec=spec)


def reinforce_learner_update(state: ReinforceState, psi, returns, mask=None) -> ReinforceState:
    """:func:`enac_jax.learn.baselines.reinforce.reinforce_update` on the state."""
    res = reinforce_update(state.theta, state.opt_state, psi, returns, mask,
                           optimizer=_reinforce_optimizer(state.opt_spec))
    return state.replace(theta=res.theta, opt_state=res.opt_state, g=res.g, b=res.b,
                         stepped=res.stepped)


# --------------------------------------------------------------------------------------------
# PI^BB, PI²-CMA, CMA-ES
# --------------------------------------------------------------------------------------------
PI2_DEFAULTS = dict(sigma0=0.1, h=10.0, decay=1.0, diagonal=False, lambda_min=1e-12, lambda_max=None)
PI2CMA_DEFAULTS = dict(sigma0=0.1, h=10.0, cov_lr=1.0, diagonal=False, lambda_min=1e-8,
                       lambda_min_rel=0.1, lambda_max=None)
CMAES_DEFAULTS = dict(sigma0=0.1, population_size=None, std_min=0.0, std_max=1e8)


def _pi2_learner_init(theta0, cfg=None) -> Pi2State:
    return pi2_init(theta0, covariance_adaptation=False, **resolve_cfg("pi2", PI2_DEFAULTS, cfg))


def _pi2cma_learner_init(theta0, cfg=None) -> Pi2State:
    return pi2_init(theta0, covariance_adaptation=True,
                    **resolve_cfg("pi2cma", PI2CMA_DEFAULTS, cfg))


def _cmaes_learner_init(theta0, cfg=None) -> CmaesState:
    return cmaes_init(theta0, **resolve_cfg("cmaes", CMAES_DEFAULTS, cfg))


LEARNERS: dict[str, Learner] = {
    "enac": Learner("enac", "action", enac_learner_init, enac_learner_update, None, ENAC_DEFAULTS,
                    "Episodic Natural Actor-Critic (the paper; Peters & Schaal 2008)",
                    enac_with_numbers),
    "reinforce": Learner("reinforce", "action", reinforce_init, reinforce_learner_update, None,
                         REINFORCE_DEFAULTS,
                         "episodic REINFORCE with the optimal per-parameter baseline"),
    "pi2": Learner("pi2", "parameter", _pi2_learner_init, pi2_update, pi2_sample, PI2_DEFAULTS,
                   "PI^BB: reward-weighted averaging in parameter space (Stulp & Sigaud 2012)"),
    "pi2cma": Learner("pi2cma", "parameter", _pi2cma_learner_init, pi2_update, pi2_sample,
                      PI2CMA_DEFAULTS, "PI²-CMA: PI^BB with covariance adaptation"),
    "cmaes": Learner("cmaes", "parameter", _cmaes_learner_init, cmaes_update, cmaes_sample,
                     CMAES_DEFAULTS, "(μ/μ_w, λ)-CMA-ES (Hansen 2016) through evosax"),
}


def get_learner(name: str) -> Learner:
    """The registry entry ``name``; unknown names raise ValueError listing the known ones."""
    try:
        return LEARNERS[name]
    except KeyError:
        raise ValueError(f"unknown learner {name!r}; known: {sorted(LEARNERS)}") from None
