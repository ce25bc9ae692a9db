"""CMA-ES on the flat policy parameters, through evosax's ``CMA_ES`` (Hansen's tutorial, 2016).

Hansen, "The CMA Evolution Strategy: A Tutorial", arXiv:1604.00772 (2016): (μ/μ_w, λ)-CMA-ES
with rank-one and rank-μ covariance updates (with the tutorial's negative "active" weights) and
cumulative step-size adaptation.  We do not re-implement it: evosax (a maintained JAX library,
tested here with evosax 0.3.2 on jax 0.10.2) provides it; this module only adapts it to the
ask/tell interface of the parameter-space learners (see :mod:`enac_jax.learn.baselines.pi2`) and adds
the masking / NaN rules of :func:`enac_jax.learn.enac.enac_update`.

Interface (maximising R; pure, jit-able)::

    state  = cmaes_init(theta0, sigma0=0.1, population_size=None)  # λ default 4 + ⌊3 ln K⌋
    thetas = cmaes_sample(state, key, n)                 # (n, K), n must equal λ (static)
    state  = cmaes_update(state, thetas, returns, mask)  # thetas as sampled from *this* state
    state.theta, state.sigma                             # mean m and step size σ

Masking: evosax minimises a fitness; we pass f = −R for unmasked rollouts and NaN for masked
ones.  evosax ranks NaN last; our fitness shaping then gives masked rollouts weight 0, so a
masked rollout influences neither the mean nor the covariance ("not observed", as in ENAC,
REINFORCE and PI²) and its row may hold NaN.  The recombination weights of the unmasked
rollouts are those of ranks 1…N' (N' = #unmasked).  An unmasked non-finite return, no unmasked
rollout, or a non-finite new state leaves the state unchanged (``stepped = False``).

``import evosax`` happens on first use (``cmaes_init``), so the rest of the package imports
without it.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from ..enac import all_finite as _finite

__all__ = ["CmaesState", "cmaes_init", "cmaes_sample", "cmaes_update", "default_population_size",
           "evosax_version"]

def _key0():
    """evosax's CMA_ES ignores the key in init / tell (and ask's state does not depend on it)."""
    return jax.random.PRNGKey(0)


def evosax_version() -> str | None:
    """Installed evosax version, or None."""
    import importlib.metadata as md
    try:
        return md.version("evosax")
    except md.PackageNotFoundError:
        return None


def default_population_size(K: int) -> int:
    """Hansen's default λ = 4 + ⌊3 ln K⌋."""
    return 4 + int(math.floor(3 * math.log(max(K, 1))))


def _masked_weights_shaping():
    from evosax.core.fitness_shaping import weights_fitness_shaping_fn

    def shaping(population, fitness, state, params):
        w = weights_fitness_shaping_fn(population, fitness, state, params)
        return jnp.where(jnp.isnan(fitness), 0.0, w)

    return shaping


@functools.lru_cache(maxsize=None)
def _strategy(population_size: int, K: int, dtype: str):
    """One evosax ``CMA_ES`` object (and its default parameters) per (λ, K, dtype): states of
    equal configuration then have equal tree structures (the object is a static field), so they
    can be stacked and vmapped."""
    try:
        from evosax.algorithms import CMA_ES
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("learner 'cmaes' needs evosax (pip install evosax)") from e
    es = CMA_ES(population_size=population_size, solution=jnp.zeros((K,), dtype),
                fitness_shaping_fn=_masked_weights_shaping())
    # evosax computes the default parameters with a few dozen eager ops; one jitted program is
    # several times cheaper to build (same values)
    return es, jax.jit(lambda: es.default_params)()


@struct.dataclass
class CmaesState:
    """evosax CMA-ES state and parameters (pytrees) plus the static evosax strategy object."""

    es_state: Any
    params: Any
    stepped: jax.Array
    update: jax.Array
    es: Any = struct.field(pytree_node=False, default=None)

    @property
    def theta(self):
        return self.es_state.mean

    @property
    def sigma(self):
        return self.es_state.std

    @property
    def population_size(self) -> int:
        return int(self.es.population_size)


def cmaes_init(theta0, sigma0=0.1, population_size=None, std_min=0.0, std_max=1e8) -> CmaesState:
    """CMA-ES state with mean θ0, step size σ0, C = I and λ = ``population_size`` samples per update."""
    theta0 = jnp.asarray(theta0)
    if theta0.ndim != 1:
        raise ValueError(f"cmaes_init: theta0 must be a flat vector (K,), got shape {theta0.shape}")
    K = int(theta0.shape[0])
    lam = default_population_size(K) if population_size is None else int(population_size)
    if lam < 2:
        raise ValueError(f"cmaes_init: population_size must be ≥ 2, got {lam}")
    es, params = _strategy(lam, K, jnp.dtype(theta0.dtype).name)
    params = params.replace(std_init=jnp.asarray(sigma0, theta0.dtype), std_min=std_min,
                                       std_max=std_max)
    es_state = es.init(_key0(), theta0, params)
    return CmaesState(es_state=es_state, params=params, stepped=jnp.asarray(False),
                      update=jnp.zeros((), jnp.int32), es=es)


def cmaes_sample(state: CmaesState, key, n: int):
    """λ samples m + σ B D z of the current search distribution: (λ, K); ``n`` must equal λ."""
    if n != state.es.population_size:
        raise ValueError(f"cmaes_sample: this CMA-ES has population_size={state.es.population_size}, "
                         f"asked for n={n} (set population_size to the rollouts per update)")
    thetas, _ = state.es.ask(key, state.es_state, state.params)
    return thetas




def cmaes_update(state: CmaesState, thetas, returns, mask=None) -> CmaesState:
    """One CMA-ES generation (evosax ``tell``) from the sampled ``thetas`` (λ, K) and returns (λ,)."""
    es = state.es
    thetas = jnp.asarray(thetas, state.theta.dtype)
    R = jnp.asarray(returns)
    N, K = thetas.shape[0], state.theta.shape[0]
    if thetas.shape != (es.population_size, K) or R.shape != (N,):
        raise ValueError(f"cmaes_update: thetas must be ({es.population_size}, {K}) and returns "
                         f"({es.population_size},), got {thetas.shape} and {R.shape}")
    keep = jnp.ones((N,), bool) if mask is None else jnp.asarray(mask).astype(bool).reshape((N,))
    bad = jnp.any(keep & ~jnp.isfinite(R)) | jnp.any(keep[:, None] & ~jnp.isfinite(thetas))
    fitness = jnp.where(keep, -R.astype(thetas.dtype), jnp.nan)
    pop = jnp.where(keep[:, None] & jnp.isfinite(thetas), thetas, state.theta[None, :])
    # evosax's tell uses the eigendecomposition (B, D) of C that ask computed: redo it (the
    # population it draws with this fixed key is discarded; the returned state does not depend
    # on the key).
    _, st = es.ask(_key0(), state.es_state, state.params)
    new, _metrics = es.tell(_key0(), pop, fitness, st, state.params)
    ok = (~bad) & jnp.any(keep) & _finite(new)
    es_state = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, state.es_state)
    return state.replace(es_state=es_state, stepped=ok, update=state.update + ok.astype(jnp.int32))
