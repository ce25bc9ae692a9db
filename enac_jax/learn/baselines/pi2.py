"""PI² in its episodic black-box form (PI^BB), with optional covariance adaptation (PI²-CMA).

Stulp & Sigaud, "Path Integral Policy Improvement with Covariance Matrix Adaptation", ICML 2012;
Stulp & Sigaud, "Robot Skill Learning: From Reinforcement Learning to Evolution Strategies",
Paladyn J. Behav. Robotics 4(1), 2013 (PI^BB).

Exploration is in PARAMETER space (unlike ENAC / REINFORCE, which explore in action space).
One update of the search distribution N(θ, Σ) from N rollouts of the same episode::

    θ_n = θ + ε_n,  ε_n ~ N(0, Σ)                                    (sample)
    S_n = −R_n                                                        (cost of rollout n)
    P_n = exp(−h (S_n − min S) / (max S − min S)),  P ← P / Σ P       (eliteness h, default 10)
    θ ← θ + Σ_n P_n ε_n                                               (reward-weighted averaging)

Exploration:

* ``covariance_adaptation=False`` (PI^BB): Σ is kept, optionally decayed Σ ← ``decay``·Σ per
  update (Stulp & Sigaud's "exploration decay"; default 1 = constant exploration; with constant
  exploration θ only converges to within ~σ/√N_eff of the optimum);
* ``covariance_adaptation=True`` (PI²-CMA): Σ ← (1 − c) Σ + c Σ_n P_n ε_n ε_nᵀ with the ε of
  the *old* mean (c = ``cov_lr``, default 1 as in the paper), then the eigenvalues are clipped to
  [max(``lambda_min``, ``lambda_min_rel``·λ_max(Σ)), ``lambda_max``].  The absolute floor λ_min I
  keeps Σ positive definite; the *relative* floor (Stulp & Sigaud's reference implementation:
  ``covar_bounds = 0.1``, "a lower bound on the eigenvalues is recommended to avoid premature
  convergence") matters for the full matrix: with eliteness h = 10 only N_eff ≈ 2-3 rollouts
  carry weight, so Σ_n P_n ε_n ε_nᵀ has rank ≈ 3 and without it Σ collapses onto that subspace
  within a few updates (measured on a 10-D sphere, N = 10, σ0 = 0.5: the distance to the optimum
  falls 5× in 300 updates without the relative floor, 10⁴× with it).
  ``lambda_max`` None: no ceiling; the absolute bounds also hold in PI^BB mode.
  ``diagonal=True`` keeps only diag(Σ) (K variances, O(K) memory and sampling; for large K),
  updated with Σ_n P_n ε_n² (and floored the same way).

min/max of S run over the unmasked rollouts only; if all unmasked costs are equal, all unmasked
rollouts get the same weight.  Masked rollouts get P_n = 0 and their rows (θ_n, R_n) may hold
NaN/inf (replaced by ``jnp.where`` before any arithmetic).  An *unmasked* non-finite return, no
unmasked rollout at all, or a non-finite candidate state leaves the state unchanged
(``stepped = False``), as :func:`enac_jax.learn.enac.enac_update` does.

Interface (ask / tell, maximising R; all pure and jit-able)::

    state  = pi2_init(theta0, sigma0=0.1, h=10.0, covariance_adaptation=False, ...)
    thetas = pi2_sample(state, key, n)                # (n, K): θ + ε_n
    state  = pi2_update(state, thetas, returns, mask) # thetas as sampled from *this* state
    state.theta                                       # the current mean
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

__all__ = ["Pi2State", "pi2_init", "pi2_weights", "pi2_sample", "pi2_update"]

_HI = jax.lax.Precision.HIGHEST


@struct.dataclass
class Pi2State:
    """Search distribution N(theta, Σ) of PI^BB / PI²-CMA.

    ``cov`` is (K, K) (full) or (K,) (``diagonal=True``: the variances).  ``h``, ``decay``,
    ``cov_lr``, ``lambda_min``, ``lambda_max`` are array leaves (so states can be vmapped over
    hyper-parameters); ``covariance_adaptation`` / ``diagonal`` are static.  ``stepped`` says
    whether the last update changed the state; ``update`` counts steps taken.
    """

    theta: jax.Array
    cov: jax.Array
    h: jax.Array
    decay: jax.Array
    cov_lr: jax.Array
    lambda_min: jax.Array
    lambda_min_rel: jax.Array
    lambda_max: jax.Array
    stepped: jax.Array
    update: jax.Array
    covariance_adaptation: bool = struct.field(pytree_node=False, default=False)
    diagonal: bool = struct.field(pytree_node=False, default=False)


def pi2_init(theta0, sigma0=0.1, h=10.0, covariance_adaptation=False, diagonal=False, decay=1.0,
             cov_lr=1.0, lambda_min=1e-12, lambda_min_rel=0.1, lambda_max=None) -> Pi2State:
    """Initial state: mean θ0, Σ = diag(sigma0²) (``sigma0`` scalar or (K,)).

    ``lambda_min`` / ``lambda_max`` bound the eigenvalues (variances) of Σ after each update,
    ``lambda_min_rel`` (PI²-CMA only) bounds them below by that fraction of the largest one;
    ``lambda_max=None`` means no upper bound.  ``decay`` multiplies Σ each step when
    covariance adaptation is off.
    """
    theta0 = jnp.asarray(theta0)
    if theta0.ndim != 1:
        raise ValueError(f"pi2_init: theta0 must be a flat vector (K,), got shape {theta0.shape}")
    dtype = theta0.dtype if jnp.issubdtype(theta0.dtype, jnp.floating) else jnp.result_type(float)
    theta0 = theta0.astype(dtype)
    K = theta0.shape[0]
    var = jnp.broadcast_to(jnp.asarray(sigma0, dtype) ** 2, (K,))
    cov = var if diagonal else jnp.diag(var)
    as_ = lambda v: jnp.asarray(v, dtype)
    return Pi2State(theta=theta0, cov=cov, h=as_(h), decay=as_(decay), cov_lr=as_(cov_lr),
                    lambda_min=as_(lambda_min), lambda_min_rel=as_(lambda_min_rel),
                    lambda_max=as_(jnp.inf if lambda_max is None else lambda_max),
                    stepped=jnp.asarray(False), update=jnp.zeros((), jnp.int32),
                    covariance_adaptation=bool(covariance_adaptation), diagonal=bool(diagonal))


def pi2_weights(returns, mask=None, h=10.0):
    """Probability weights P_n (N,) of PI^BB from returns (costs S = −R), summing to 1.

    P_n = exp(−h (S_n − min S)/(max S − min S)) over the unmasked rollouts, normalised; masked
    rollouts get 0 (and may hold NaN); equal costs give uniform weights; no unmasked rollout
    gives all zeros.
    """
    R = jnp.asarray(returns)
    R = R.astype(jnp.result_type(R.dtype, float))
    N = R.shape[0]
    keep = jnp.ones((N,), bool) if mask is None else jnp.asarray(mask).astype(bool).reshape((N,))
    S = jnp.where(keep, -R, 0.0)
    big = jnp.finfo(S.dtype).max
    s_min = jnp.min(jnp.where(keep, S, big))
    s_max = jnp.max(jnp.where(keep, S, -big))
    rng = s_max - s_min
    ok = rng > 0
    z = jnp.where(ok & keep, (S - s_min) / jnp.where(ok, rng, 1.0), 0.0)
    P = jnp.where(keep, jnp.exp(-jnp.asarray(h, S.dtype) * z), 0.0)
    tot = jnp.sum(P)
    return jnp.where(tot > 0, P / jnp.where(tot > 0, tot, 1.0), 0.0)


def _sqrt_cov(state: Pi2State):
    """A factor L with L Lᵀ = Σ (eigh; eigenvalues clipped to ≥ 0) -- or sqrt of the variances."""
    if state.diagonal:
        return jnp.sqrt(jnp.maximum(state.cov, 0.0))
    lam, V = jnp.linalg.eigh(0.5 * (state.cov + state.cov.T))
    return V * jnp.sqrt(jnp.maximum(lam, 0.0))[None, :]


def pi2_sample(state: Pi2State, key, n: int):
    """n parameter vectors θ_n = θ + ε_n, ε_n ~ N(0, Σ): (n, K)."""
    K = state.theta.shape[0]
    z = jax.random.normal(key, (n, K), state.theta.dtype)
    L = _sqrt_cov(state)
    eps = z * L[None, :] if state.diagonal else jnp.matmul(z, L.T, precision=_HI)
    return state.theta[None, :] + eps


def _clip_eigs(cov, lo, hi, rel=0.0):
    lam, V = jnp.linalg.eigh(0.5 * (cov + cov.T))
    lam = jnp.clip(lam, jnp.maximum(lo, rel * jnp.max(lam)), hi)
    return jnp.matmul(V * lam[None, :], V.T, precision=_HI)


def pi2_update(state: Pi2State, thetas, returns, mask=None) -> Pi2State:
    """One PI^BB (or PI²-CMA) update from the sampled ``thetas`` (N, K) and their ``returns`` (N,).

    ``thetas`` must come from :func:`pi2_sample` of this ``state`` (ε_n = θ_n − θ).
    """
    thetas = jnp.asarray(thetas, state.theta.dtype)
    R = jnp.asarray(returns)
    N, K = thetas.shape[0], state.theta.shape[0]
    if thetas.shape != (N, K) or R.shape != (N,):
        raise ValueError(f"pi2_update: thetas must be (N, {K}) and returns (N,), "
                         f"got {thetas.shape} and {R.shape}")
    keep = jnp.ones((N,), bool) if mask is None else jnp.asarray(mask).astype(bool).reshape((N,))
    bad_unmasked = jnp.any(keep & ~jnp.isfinite(R)) | jnp.any(keep[:, None] & ~jnp.isfinite(thetas))
    R_safe = jnp.where(keep & jnp.isfinite(R), R, 0.0)
    P = pi2_weights(R_safe, keep, state.h).astype(thetas.dtype)
    eps = jnp.where(keep[:, None], thetas - state.theta[None, :], 0.0)
    eps = jnp.where(jnp.isfinite(eps), eps, 0.0)
    theta_new = state.theta + jnp.matmul(P, eps, precision=_HI)
    if state.covariance_adaptation:
        c = state.cov_lr
        if state.diagonal:
            est = jnp.matmul(P, eps * eps, precision=_HI)
            v = (1.0 - c) * state.cov + c * est
            lo = jnp.maximum(state.lambda_min, state.lambda_min_rel * jnp.max(v))
            cov_new = jnp.clip(v, lo, state.lambda_max)
        else:
            est = jnp.matmul((P[:, None] * eps).T, eps, precision=_HI)
            cov_new = _clip_eigs((1.0 - c) * state.cov + c * est, state.lambda_min,
                                 state.lambda_max, state.lambda_min_rel)
    elif state.diagonal:
        cov_new = jnp.clip(state.decay * state.cov, state.lambda_min, state.lambda_max)
    else:
        cov_new = _clip_eigs(state.decay * state.cov, state.lambda_min, state.lambda_max)
    ok = (~bad_unmasked) & jnp.any(keep) & jnp.all(jnp.isfinite(theta_new)) \
        & jnp.all(jnp.isfinite(cov_new))
    return state.replace(theta=jnp.where(ok, theta_new, state.theta),
                         cov=jnp.where(ok, cov_new, state.cov), stepped=ok,
                         update=state.update + ok.astype(jnp.int32))
