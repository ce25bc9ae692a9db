"""Episodic REINFORCE with the optimal per-parameter baseline: the "vanilla" gradient ENAC improves on.

Williams (1992); the episodic form with the variance-minimising baseline of Peters & Schaal,
"Reinforcement learning of motor skills with policy gradients", Neural Networks 21 (2008),
eq. (13)-(14) ("episodic REINFORCE with optimal baseline").

Inputs are exactly those of :func:`enac_jax.learn.enac.enac_update`: per rollout n the score
ψ_n = Σ_k γᵏ ∇θ log π(u_k | x_k) ∈ R^K, the return R_n and a 0/1 mask (fallen / NaN rollouts
excluded).  Over the N' unmasked rollouts::

    b_k = Σ_n ψ_nk² R_n / Σ_n ψ_nk²                 (optimal baseline, one per parameter)
    g_k = (1/N') Σ_n ψ_nk (R_n − b_k)                (unbiased estimate of ∂J/∂θ_k)

and the actor step θ ← θ + α g goes through optax (fed −g, optax minimises):

* ``"fixed"``       -- θ ← θ + α g            (``optax.sgd(alpha)``);
* ``"normalized"``  -- θ ← θ + α g / ‖g‖      (a step of length α; g = 0 gives no step).

NaN safety as in ``enac_update``: masked rows are replaced by zeros (``jnp.where``) before any
arithmetic, so they may hold NaN/inf; if an *unmasked* row, g, or the candidate θ is not finite,
the step is skipped and θ / opt_state are returned unchanged (``stepped = False``).  Everything
is pure and jit-able.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from ..enac import all_finite

__all__ = [
    "optimal_baseline",
    "reinforce_gradient",
    "scale_by_inverse_norm",
    "make_optimizer",
    "ReinforceUpdate",
    "reinforce_update",
]

_HI = jax.lax.Precision.HIGHEST


def _masked(psi, returns, mask):
    psi = jnp.asarray(psi)
    dtype = jnp.result_type(psi.dtype, jnp.asarray(returns).dtype, float)
    psi = psi.astype(dtype)
    returns = jnp.asarray(returns, dtype)
    if psi.ndim != 2 or returns.shape != psi.shape[:1]:
        raise ValueError(f"psi must be (N, K) and returns (N,), got {psi.shape} and {returns.shape}")
    N = psi.shape[0]
    keep = jnp.ones((N,), bool) if mask is None else jnp.asarray(mask).astype(bool).reshape((N,))
    psi = jnp.where(keep[:, None], psi, 0.0)
    returns = jnp.where(keep, returns, 0.0)
    return psi, returns, keep


def optimal_baseline(psi, returns, mask=None):
    """Per-parameter optimal baseline b_k = Σ ψ_k² R / Σ ψ_k² over unmasked rollouts, (K,).

    Parameters whose scores are all zero (Σ ψ_k² = 0) get b_k = 0.
    """
    psi, R, _ = _masked(psi, returns, mask)
    sq = psi * psi
    num = jnp.matmul(sq.T, R, precision=_HI)
    den = jnp.sum(sq, axis=0)
    ok = den > 0
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def reinforce_gradient(psi, returns, mask=None):
    """Episodic REINFORCE gradient with optimal baseline: ``(g, b)``, each (K,).

    g_k = mean over unmasked rollouts of ψ_nk (R_n − b_k); no unmasked rollout gives g = 0.
    """
    psi, R, keep = _masked(psi, returns, mask)
    b = optimal_baseline(psi, R, keep)
    n = jnp.sum(keep.astype(psi.dtype))
    # Σ_n ψ_nk (R_n − b_k) = Σ_n ψ_nk R_n − b_k Σ_n ψ_nk   (masked rows are zero)
    s = jnp.matmul(psi.T, R, precision=_HI) - b * jnp.sum(psi, axis=0)
    g = jnp.where(n > 0, s / jnp.maximum(n, 1.0), 0.0)
    return g, b


def scale_by_inverse_norm(eps: float = 0.0) -> optax.GradientTransformation:
    """Scale the update to unit global norm, u / ‖u‖ (zero where ‖u‖ ≤ eps or ‖u‖ = 0)."""

    def init_fn(params):
        del params
        return optax.EmptyState()

    def update_fn(updates, state, params=None):
        del params
        norm = optax.global_norm(updates)
        ok = norm > jnp.maximum(jnp.asarray(eps, norm.dtype), 0.0)
        inv = jnp.where(ok, 1.0 / jnp.where(ok, norm, 1.0), 0.0)
        return jax.tree_util.tree_map(lambda u: u * inv.astype(u.dtype), updates), state

    return optax.GradientTransformation(init_fn, update_fn)


def make_optimizer(mode: str = "fixed", alpha: float = 0.1, max_norm: float | None = None):
    """Optax transformation for θ ← θ + α g (feed ``-g``): ``"fixed"`` or ``"normalized"``.

    ``max_norm`` (None or ≤ 0: off) clips the global norm of the final parameter change.
    """
    if mode == "fixed":
        parts = [optax.sgd(alpha)]
    elif mode in ("normalized", "normalised"):
        parts = [scale_by_inverse_norm(), optax.sgd(alpha)]
    else:
        raise ValueError(f"reinforce.make_optimizer: mode must be 'fixed' or 'normalized', got {mode!r}")
    if max_norm is not None and max_norm > 0:
        parts.append(optax.clip_by_global_norm(max_norm))
    return optax.chain(*parts)


class ReinforceUpdate(NamedTuple):
    theta: jax.Array
    opt_state: Any
    g: jax.Array
    b: jax.Array
    stepped: jax.Array




def reinforce_update(theta, opt_state, psi, returns, mask=None, *,
                     optimizer: optax.GradientTransformation) -> ReinforceUpdate:
    """One episodic-REINFORCE actor step from a batch (ψ (N, K), R (N,), mask (N,)).

    Returns :class:`ReinforceUpdate` ``(theta, opt_state, g, b, stepped)``; ``g``/``b`` are the raw
    estimates (NaN visible for logging when an unmasked row was non-finite).  The step is taken
    iff there is at least one unmasked rollout and g and the new θ are finite.
    """
    theta = jnp.asarray(theta)
    psi_m, R_m, keep = _masked(psi, returns, mask)
    g, b = reinforce_gradient(psi_m, R_m, keep)
    g = g.astype(theta.dtype)
    finite = all_finite(g) & all_finite(b)
    have = jnp.any(keep)
    g_safe = jnp.where(finite, g, 0.0)
    updates, cand_opt = optimizer.update(-g_safe, opt_state, theta)
    cand_theta = optax.apply_updates(theta, updates)
    stepped = finite & have & all_finite(cand_theta) & all_finite(cand_opt)
    theta_out = jnp.where(stepped, cand_theta, theta)
    opt_out = jax.tree_util.tree_map(lambda a, c: jnp.where(stepped, a, c), cand_opt, opt_state)
    return ReinforceUpdate(theta_out, opt_out, g, b, stepped)
