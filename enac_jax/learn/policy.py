"""SAM -- the Stochastic Action Modifier of §3.2, eq. (4), and the score ∇θ log π of eq. (6)-(7).

Paper: D. Katić, "Episodic Reinforcement Learning Control Approach for Biped Walking",
Serbian J. Electrical Engineering 9(2), 2012.

The commanded compensation torque is P2 = u ~ N(μ_θ(x), σ² I): the mean μ_θ(x) is the ACTOR's
recommended torque (:class:`enac_jax.learn.fuzzy.FuzzyActor`), the standard deviation follows the
reinforcement r̂ (eq. (4)), σ = σ_scale · (1 − exp(−|r̂|)), floored at σ_min so the Gaussian stays
proper and the score stays bounded when r̂ → 0 (the paper's σ → 0 "once the system has learned").

σ depends on the reward, not on θ, so it is a constant in ∇θ log π (no gradient flows into it).
All functions are pure, jit- and vmap-able.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["sam_sigma", "sample", "sample_with_score", "log_prob", "grad_log_prob", "time_basis",
           "episode_score"]

_LOG_2PI = float(np.log(2.0 * np.pi))


def sam_sigma(r_hat, sigma_scale=1.0, sigma_min=1e-3):
    """Eq. (4): σ = max(σ_scale · (1 − exp(−|r̂|)), σ_min), elementwise.

    r̂ is the (fuzzy) reinforcement, r̂ ∈ [−1, 0] for :func:`enac_jax.learn.fuzzy.zmp_reinforcement`, so
    with σ_scale = 1 this is the paper's eq. (4) exactly (σ ≤ 1 − e⁻¹ ≈ 0.632 in the action units).
    A scalar σ is shared by all action dimensions; the result broadcasts against the action.
    Uses −expm1(−|r̂|) for accuracy at small |r̂|.
    """
    r_hat = jnp.asarray(r_hat)
    if not jnp.issubdtype(r_hat.dtype, jnp.floating):
        r_hat = r_hat.astype(jnp.result_type(float))
    sigma = jnp.asarray(sigma_scale, r_hat.dtype) * (-jnp.expm1(-jnp.abs(r_hat)))
    return jnp.maximum(sigma, jnp.asarray(sigma_min, r_hat.dtype))


def sample(key, mean, sigma):
    """Draw u ~ N(mean, σ² I) (the SAM's Gaussian generator); shape = broadcast(mean, σ)."""
    mean = jnp.asarray(mean)
    sigma = jnp.asarray(sigma, mean.dtype)
    shape = jnp.broadcast_shapes(mean.shape, sigma.shape)
    return mean + sigma * jax.random.normal(key, shape, mean.dtype)


def sample_with_score(apply_fn: Callable, theta, x, sigma, eps, noise=None):
    """The SAM's action and its score in one ACTOR pass, as the rollouts use them.

    u = μ_θ(x) + σ·``noise`` (``noise`` defaults to ``eps``, the standard-normal draw) and
    ∇θ log π(u | x) at u = μ_θ(x) + σ·eps, which is J_μᵀ (u − μ)/σ² = J_μᵀ ε/σ: one ``jax.vjp``,
    and no cancellation in u − μ. The same score as :func:`grad_log_prob` (tested against it).
    ``noise`` ≠ ``eps`` scales the exploration (e.g. 0: the mean action) without changing ψ's
    formula. Returns (u, g) with g of θ's shape.
    """
    mean, vjp = jax.vjp(lambda th: apply_fn(th, x), theta)
    sigma = jax.lax.stop_gradient(jnp.asarray(sigma, mean.dtype))
    (g,) = vjp(eps / sigma)
    return mean + sigma * (eps if noise is None else noise), g


def log_prob(u, mean, sigma):
    """log N(u; mean, σ² I) summed over the last (action) axis.

    log π(u | x) = Σ_m [ −½ ((u_m − μ_m)/σ_m)² − log σ_m − ½ log 2π ].

    ``sigma`` broadcasts against ``u`` with numpy rules (a scalar σ is shared by all action
    dimensions; for a per-rollout σ of a batch (N, M) pass shape (N, 1)).  Returns shape
    ``broadcast(u, mean, sigma).shape[:-1]`` (a scalar for a single action).
    """
    u, mean, sigma = jnp.broadcast_arrays(jnp.asarray(u), jnp.asarray(mean), jnp.asarray(sigma))
    z = (u - mean) / sigma
    return jnp.sum(-0.5 * z * z - jnp.log(sigma) - 0.5 * _LOG_2PI, axis=-1)


def grad_log_prob(apply_fn: Callable, theta, x, u, sigma):
    """∇θ log π(u | x) ∈ R^K (the score inside eq. (6)-(7)) with one ``jax.vjp`` of the ACTOR mean.

    For π = N(μ_θ(x), σ² I):  ∇θ log π = J_μᵀ (u − μ_θ(x)) / σ²,  J_μ = ∂μ/∂θ.

    ``apply_fn(theta, x) -> mean`` takes the flat θ (K,) (e.g.
    :func:`enac_jax.learn.fuzzy.make_apply_fn`).  σ is treated as a constant (``stop_gradient``): it
    depends on the reward, not on θ.  x may be a single input (2,) or a batch (T, 2) of one
    episode, in which case the result is the *sum* of the per-step scores (one vjp for all).
    Use ``jax.vmap`` over rollouts.
    """
    mean, vjp = jax.vjp(lambda th: apply_fn(th, x), theta)
    sigma = jax.lax.stop_gradient(jnp.asarray(sigma, mean.dtype))
    cot = (jnp.asarray(u, mean.dtype) - mean) / (sigma * sigma)
    (g,) = vjp(jnp.broadcast_to(cot, mean.shape).astype(mean.dtype))
    return g


def episode_score(apply_fn: Callable, theta, xs, us, sigmas, gamma=1.0, mask=None):
    """Eq. (7): ψ = Σ_{k=0}^{H} γᵏ ∇θ log π(u_k | x_k) for one episode, with a single vjp.

    xs (T, 2), us (T, M); ``sigmas`` broadcasts against us (e.g. (T, 1) or a scalar); ``mask``
    (T,) of 0/1 drops steps (e.g. after a fall); masked steps never contribute, even if they hold
    NaN (``jnp.where``, not multiplication).  Returns (K,).
    """
    xs = jnp.asarray(xs)
    us = jnp.asarray(us)
    T = xs.shape[0]
    if mask is not None:
        # Sanitise inputs too: a NaN input would make the Jacobian rows NaN and 0 · NaN = NaN.
        keep = jnp.asarray(mask).astype(bool)
        xs = jnp.where(keep.reshape((T,) + (1,) * (xs.ndim - 1)), xs, 0.0)
        us = jnp.where(keep.reshape((T,) + (1,) * (us.ndim - 1)), us, 0.0)
    means, vjp = jax.vjp(lambda th: apply_fn(th, xs), theta)
    sig = jax.lax.stop_gradient(jnp.broadcast_to(jnp.asarray(sigmas, means.dtype), means.shape))
    if mask is not None:
        sig = jnp.where(keep.reshape((T,) + (1,) * (means.ndim - 1)), sig, 1.0)
    disc = jnp.asarray(gamma, means.dtype) ** jnp.arange(T, dtype=means.dtype)
    cot = disc.reshape((T,) + (1,) * (means.ndim - 1)) * (us.astype(means.dtype) - means) / (sig * sig)
    if mask is not None:
        cot = jnp.where(keep.reshape((T,) + (1,) * (means.ndim - 1)), cot, 0.0)
    (g,) = vjp(cot)
    return g


def time_basis(k, horizon: int, n: int):
    """(n,) triangular functions of the control step k (hat functions centred at n evenly spaced
    steps from 0 to horizon − 1, each reaching zero at its neighbours' centres): a partition of
    unity on [0, horizon − 1], so Σ_j φ_j(k) W_j interpolates the rows W_j linearly between
    their centres (the feedforward of ``actor.time_basis``). ``horizon`` may be traced (the
    length of the current step of a multi-step window); n is static."""
    c = jnp.linspace(0.0, horizon - 1.0, n)
    h = (horizon - 1.0) / (n - 1)
    return jnp.clip(1.0 - jnp.abs(jnp.asarray(k, jnp.float32) - c) / h, 0.0, 1.0)
