"""Episodic Natural Actor-Critic: critic least squares, convergence gate and actor step.

Paper: D. Katić, "Episodic Reinforcement Learning Control Approach for Biped Walking",
Serbian J. Electrical Engineering 9(2), 2012, eq. (5)-(10) and "Algorithm ENAC"
(after Peters & Schaal, "Natural Actor-Critic", Neurocomputing 71, 2008).

Per rollout (episode) e the environment provides (eq. (7), (8))::

    ψ_e = Σ_k γᵏ ∇θ log π(u_k | x_k)  ∈ R^K        R_e = Σ_k γᵏ r(x_k, u_k)

The critic (eq. (6), (9), (10)) fits R_e ≈ ψ_eᵀ w + J by least squares over the rollouts, with
φ_e = [ψ_e; 1] and the matrix P of the paper the pseudo-inverse of Φ = [Ψ 1]::

    [w; J] = argmin ‖Φ [w; J] − R‖² + ridge ‖w‖²  =  (ΦᵀΦ + ridge·D)⁺ ΦᵀR,   D = diag(1,…,1, 0)

w is the natural gradient F⁻¹∇J(θ) (F = E[ψψᵀ] the Fisher matrix) and J the baseline /
performance estimate.  The actor (Algorithm, "Actor-Update") takes θ ← θ + α w once the gradient
estimate has converged, i.e. ∠(w_e, w_{e−τ}) ≤ ε.

Design: everything goes through sufficient statistics (:class:`EnacStats`: A = Σ φφᵀ, b = Σ φR,
n), so batched mode (N rollouts per update) and sequential mode (N = 1 with accumulation and
forgetting) are the same code path (:func:`enac_update`).  All functions are pure and jit-able.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

__all__ = [
    "EnacStats",
    "all_finite",
    "stats_init",
    "stats_update",
    "stats_recenter",
    "stats_solve",
    "enac_estimate",
    "discounted_return",
    "gate_angle",
    "gate_open",
    "ZERO_ANGLE",
    "NONFINITE_ANGLE",
    "make_optimizer",
    "make_schedule",
    "scale_by_trust_region",
    "fisher_from_stats",
    "enac_update",
]

ZERO_ANGLE = float(np.pi / 2)
"""Angle :func:`gate_angle` reports when either vector is zero (no direction: "orthogonal")."""
NONFINITE_ANGLE = float(np.pi)
"""Angle :func:`gate_angle` reports when either vector has a NaN/inf entry (the gate stays shut)."""


# --------------------------------------------------------------------------------------------
# Sufficient statistics of the critic regression
# --------------------------------------------------------------------------------------------
@struct.dataclass
class EnacStats:
    """Sufficient statistics of the ENAC critic regression over rollouts (φ = [ψ; 1]).

    A = Σ λ^age φφᵀ  (K+1, K+1),  b = Σ λ^age φ R  (K+1,),  n = Σ λ^age  (effective rollout count).
    A[:K, :K] / n is the Fisher estimate F = Ψᵀ Ψ / N used by the trust-region step.
    """

    A: jax.Array
    b: jax.Array
    n: jax.Array

    @property
    def K(self) -> int:
        return self.b.shape[-1] - 1


def stats_init(K: int, dtype=None) -> EnacStats:
    """Empty statistics for K policy parameters (``dtype`` default: the default float dtype)."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    return EnacStats(
        A=jnp.zeros((K + 1, K + 1), dtype), b=jnp.zeros((K + 1,), dtype), n=jnp.zeros((), dtype)
    )


def _features(psi, returns, mask, dtype):
    """φ = [ψ, 1] (N, K+1) and R (N,), with masked rows replaced by zeros via ``jnp.where``."""
    psi = jnp.asarray(psi, dtype)
    returns = jnp.asarray(returns, dtype)
    if psi.ndim != 2 or returns.shape != psi.shape[:1]:
        raise ValueError(f"psi must be (N, K) and returns (N,), got {psi.shape} and {returns.shape}")
    N = psi.shape[0]
    phi = jnp.concatenate([psi, jnp.ones((N, 1), dtype)], axis=1)
    if mask is None:
        keep = jnp.ones((N,), bool)
    else:
        keep = jnp.asarray(mask).astype(bool).reshape((N,))
    phi = jnp.where(keep[:, None], phi, 0.0)
    returns = jnp.where(keep, returns, 0.0)
    return phi, returns, keep


def stats_update(stats: EnacStats, psi, returns, mask=None, forgetting=1.0) -> EnacStats:
    """Accumulate a batch: A ← λA + Σ φφᵀ, b ← λb + Σ φR, n ← λn + #unmasked (λ = forgetting).

    psi (N, K), returns (N,), mask (N,) of 0/1 (or bool): rows with mask 0 are excluded and can
    hold NaN/inf without effect (they are replaced by zeros with ``jnp.where`` before any
    arithmetic).  Unmasked non-finite rows *do* propagate (then :func:`enac_update` skips the step
    and keeps its previous statistics).  Eq. (7)-(9) in sufficient-statistics form.
    """
    dtype = stats.A.dtype
    phi, R, keep = _features(psi, returns, mask, dtype)
    lam = jnp.asarray(forgetting, dtype)
    hi = jax.lax.Precision.HIGHEST
    return EnacStats(
        A=lam * stats.A + jnp.matmul(phi.T, phi, precision=hi),
        b=lam * stats.b + jnp.matmul(phi.T, R, precision=hi),
        n=lam * stats.n + jnp.sum(keep.astype(dtype)),
    )


def stats_recenter(stats: EnacStats, shift) -> EnacStats:
    """The statistics of the same rollouts with every ψ_i replaced by ψ_i − ``shift``.

    With φ̃ = [shift; 0]: Σ λ (φ − φ̃)(φ − φ̃)ᵀ = A − s φ̃ᵀ − φ̃ sᵀ + n φ̃ φ̃ᵀ and Σ λ (φ − φ̃) R =
    b − φ̃ Σ λ R, where s = Σ λ φ = A[:, K] (the last entry of φ is 1), n = A[K, K] and
    Σ λ R = b[K]: exact, no rollout has to be kept.  Used with parameter-space exploration
    (ψ = δ / σ_p², δ = θ' − θ): after a step Δθ the rollouts of the old θ are rollouts at
    δ − Δθ from the new one, ``shift`` = Δθ / σ_p².  The critic's slope w is unchanged by it (an
    intercept absorbs any shift); what changes is the Fisher estimate A[:K, :K] / n, which
    then measures the spread of the samples about the current θ.
    """
    dtype = stats.A.dtype
    K = stats.K
    d = jnp.concatenate([jnp.asarray(shift, dtype).reshape((K,)), jnp.zeros((1,), dtype)])
    s = stats.A[:, K]
    n = stats.A[K, K]
    A = stats.A - jnp.outer(s, d) - jnp.outer(d, s) + n * jnp.outer(d, d)
    b = stats.b - d * stats.b[K]
    return EnacStats(A=0.5 * (A + A.T), b=b, n=stats.n)


def _default_rcond(K1: int, dtype) -> float:
    return 10.0 * K1 * float(jnp.finfo(dtype).eps)


def _psd_pinv_solve(M, b, rcond):
    """Minimum-norm solution of M x = b for symmetric PSD M via eigh (eigenvalues ≤ rcond·λ_max → 0)."""
    M = 0.5 * (M + M.T)
    lam, V = jnp.linalg.eigh(M)
    cutoff = rcond * jnp.maximum(jnp.max(jnp.abs(lam)), jnp.finfo(M.dtype).tiny)
    big = lam > cutoff
    inv = jnp.where(big, 1.0 / jnp.where(big, lam, 1.0), 0.0)
    hi = jax.lax.Precision.HIGHEST
    return jnp.matmul(V, inv * jnp.matmul(V.T, b, precision=hi), precision=hi)


def stats_solve(stats: EnacStats, ridge=0.0, rcond=None, equilibrate=False):
    """Critic solution (eq. (9), (10)) from statistics: ``(w, J)``.

    Solves the (ridge-regularised) normal equations (A + ridge·D) [w; J] = b, D = diag(1,…,1,0)
    (the baseline J is not regularised), with the eigendecomposition pseudo-inverse: eigenvalues
    below ``rcond`` · λ_max are treated as zero (default rcond = 10 (K+1) ε_dtype, the cutoff
    ``jnp.linalg.pinv`` uses).  This returns the **minimum-norm** least-squares solution, finite
    also when N < K+1 or Ψ is rank-deficient, and A = 0 gives w = 0, J = 0.

    Normal equations square the condition number of Φ; in float32 directions of Ψ weaker than
    ~1e-2 of the strongest are lost.  ``equilibrate=True`` rescales A symmetrically to unit
    diagonal before the pseudo-inverse (scale-invariant in the parameters; then the solution is
    minimum-norm in the rescaled coordinates, identical to the plain one whenever the system is
    well posed).  For exact float64 results enable x64.
    """
    A, b = stats.A, stats.b
    K1 = b.shape[-1]
    dtype = A.dtype
    rc = _default_rcond(K1, dtype) if rcond is None else rcond
    D = jnp.concatenate([jnp.ones((K1 - 1,), dtype), jnp.zeros((1,), dtype)])
    M = A + jnp.asarray(ridge, dtype) * jnp.diag(D)
    if equilibrate:
        d = jnp.diagonal(M)
        s = jnp.where(d > 0, 1.0 / jnp.sqrt(jnp.where(d > 0, d, 1.0)), 1.0)
        x = s * _psd_pinv_solve(s[:, None] * M * s[None, :], s * b, rc)
    else:
        x = _psd_pinv_solve(M, b, rc)
    return x[:-1], x[-1]


def enac_estimate(psi, returns, ridge=0.0, mask=None, *, rcond=None, method="normal"):
    """ENAC critic of one batch (eq. (6)-(10)): least squares of R on [ψ, 1] → ``(w, J)``.

    [w; J] = argmin ‖[Ψ 1][w; J] − R‖² + ridge ‖w‖² (baseline J unregularised), minimum-norm when
    N < K+1 or Ψ is rank-deficient.  ``mask`` (N,) of 0/1 excludes rollouts (fallen / NaN): their
    rows never influence the result even if they contain NaN/inf (``jnp.where``).

    ``method``:

    * ``"normal"`` (default) -- exactly ``stats_solve(stats_update(stats_init(K), ψ, R, mask),
      ridge)``, the path :func:`enac_update` uses (normal equations + eigh pseudo-inverse);
    * ``"lstsq"`` -- SVD least squares (``jnp.linalg.lstsq``) of the ridge-augmented system
      [Φ; √ridge·[I 0]] x ≈ [R; 0]: better conditioned (no squaring), also minimum-norm.
    """
    psi = jnp.asarray(psi)
    dtype = jnp.result_type(psi.dtype, jnp.asarray(returns).dtype, float)
    K = psi.shape[-1]
    if method == "normal":
        stats = stats_update(stats_init(K, dtype), psi, returns, mask)
        return stats_solve(stats, ridge, rcond=rcond)
    if method == "lstsq":
        phi, R, _ = _features(psi, returns, mask, dtype)
        aug = jnp.sqrt(jnp.asarray(ridge, dtype)) * jnp.concatenate(
            [jnp.eye(K, dtype=dtype), jnp.zeros((K, 1), dtype)], axis=1
        )
        M = jnp.concatenate([phi, aug], axis=0)
        y = jnp.concatenate([R, jnp.zeros((K,), dtype)])
        x = jnp.linalg.lstsq(M, y, rcond=rcond)[0]
        return x[:-1], x[-1]
    raise ValueError(f"enac_estimate: method must be 'normal' or 'lstsq', got {method!r}")


def perturbations(key, n: int, shape, sigma, dtype=None, antithetic: bool = False):
    """The search perturbations δ ~ N(0, σ² I) of parameter-space exploration, ``(n,) + shape``.
    ``antithetic``: n/2 draws and their mirror images, δ_{i + n/2} = −δ_i (symmetric sampling;
    n even). Then Σ ψ_i = 0 and ψ is orthogonal to every even function of δ over the batch, so
    the critic's least squares (with or without the ridge rule) fits the slope w to the odd part
    of the return alone and the baseline J to its mean."""
    m = n // 2 if antithetic else n
    d = sigma * jax.random.normal(key, (m,) + tuple(shape), dtype or jnp.float32)
    return jnp.concatenate([d, -d]) if antithetic else d


def discounted_return(rewards, gamma=1.0, mask=None):
    """Eq. (8): R = Σ_{k=0}^{H} γᵏ r_k over the last axis (masked steps contribute nothing)."""
    rewards = jnp.asarray(rewards)
    T = rewards.shape[-1]
    disc = jnp.asarray(gamma, rewards.dtype) ** jnp.arange(T, dtype=rewards.dtype)
    terms = disc * rewards
    if mask is not None:
        terms = jnp.where(jnp.asarray(mask).astype(bool), terms, 0.0)
    return jnp.sum(terms, axis=-1)


# --------------------------------------------------------------------------------------------
# Convergence gate of the Algorithm
# --------------------------------------------------------------------------------------------
def gate_angle(w_new, w_old):
    """∠(w_new, w_old) ∈ [0, π] in radians -- the Algorithm's "(w_{e+1}, w_{e−τ}) ≤ ε" test.

    Computed as 2·atan2(‖â − b̂‖, ‖â + b̂‖) with â, b̂ the unit vectors (accurate also for tiny
    angles, unlike arccos of the cosine).  Never NaN: returns :data:`ZERO_ANGLE` = π/2 when
    either vector is zero, and :data:`NONFINITE_ANGLE` = π when either has a NaN/inf entry.
    """
    a = jnp.ravel(jnp.asarray(w_new))
    b = jnp.ravel(jnp.asarray(w_old))
    dtype = jnp.result_type(a.dtype, b.dtype, float)
    a, b = a.astype(dtype), b.astype(dtype)
    finite = jnp.all(jnp.isfinite(a)) & jnp.all(jnp.isfinite(b))
    a = jnp.where(finite, a, 0.0)
    b = jnp.where(finite, b, 0.0)
    # scale first so the norms neither overflow nor underflow
    a = a / jnp.maximum(jnp.max(jnp.abs(a)), jnp.finfo(dtype).tiny)
    b = b / jnp.maximum(jnp.max(jnp.abs(b)), jnp.finfo(dtype).tiny)
    na, nb = jnp.linalg.norm(a), jnp.linalg.norm(b)
    nonzero = (na > 0) & (nb > 0)
    ua = a / jnp.where(nonzero, na, 1.0)
    ub = b / jnp.where(nonzero, nb, 1.0)
    ang = 2.0 * jnp.arctan2(jnp.linalg.norm(ua - ub), jnp.linalg.norm(ua + ub))
    ang = jnp.where(nonzero, ang, jnp.asarray(ZERO_ANGLE, dtype))
    return jnp.where(finite, ang, jnp.asarray(NONFINITE_ANGLE, dtype))


def gate_open(angle, eps):
    """The gate is open (gradient "converged") when angle ≤ ε.  ε ≥ π disables the gate."""
    return jnp.asarray(angle) <= eps


# --------------------------------------------------------------------------------------------
# Actor step via optax
# --------------------------------------------------------------------------------------------
_SCHEDULES: Mapping[str, Callable[..., optax.Schedule]] = {
    "constant": optax.constant_schedule,
    "exponential_decay": optax.exponential_decay,
    "linear": optax.linear_schedule,
    "linear_schedule": optax.linear_schedule,
    "cosine_decay": optax.cosine_decay_schedule,
    "polynomial": optax.polynomial_schedule,
    "piecewise_constant": optax.piecewise_constant_schedule,
}


_SCHEDULE_ALIASES = {"exponential": "exponential_decay", "cosine": "cosine_decay"}


def make_schedule(spec, alpha=None) -> optax.Schedule:
    """An optax schedule of the step size α_e from a small dict spec (or a callable, returned as is).

    ``{"type": "exponential_decay", "transition_steps": 50, "decay_rate": 0.5}`` →
    ``optax.exponential_decay(init_value=alpha, ...)``.  Types: constant, exponential_decay
    (alias exponential), linear (= linear_schedule), cosine_decay (alias cosine), polynomial,
    piecewise_constant; the remaining keys are that optax function's keyword arguments.
    ``init_value`` (or ``value`` for constant) defaults to ``alpha``.  ``kind`` is accepted for
    ``type``; for exponential decay ``decay`` is accepted for ``decay_rate`` and
    ``transition_steps`` defaults to 1 (α_e = α · decay^e).  The schedule counts actor *steps
    taken* (closed gates do not advance it).
    """
    if callable(spec):
        return spec
    if not isinstance(spec, Mapping) or not ("type" in spec or "kind" in spec):
        raise ValueError(f"schedule must be a callable or a dict with a 'type' key, got {spec!r}")
    kwargs = dict(spec)
    kind = kwargs.pop("type", None) or kwargs.pop("kind")
    kwargs.pop("kind", None)
    kind = _SCHEDULE_ALIASES.get(kind, kind)
    if kind not in _SCHEDULES:
        raise ValueError(f"schedule.type must be one of {sorted(_SCHEDULES)}, got {kind!r}")
    if kind == "exponential_decay":
        if "decay" in kwargs:
            kwargs["decay_rate"] = kwargs.pop("decay")
        kwargs.setdefault("transition_steps", 1)
    kwargs.setdefault("value" if kind == "constant" else "init_value", alpha)
    return _SCHEDULES[kind](**kwargs)


def fisher_from_stats(stats: EnacStats):
    """Fisher estimate F = Ψᵀ Ψ / N = A[:K, :K] / n (zero matrix while n = 0)."""
    K = stats.K
    n = jnp.maximum(stats.n, jnp.finfo(stats.A.dtype).tiny)
    return stats.A[:K, :K] / n


def scale_by_trust_region(eps_kl, max_alpha=None) -> optax.GradientTransformationExtraArgs:
    """Scale the update g by α = sqrt(ε_KL / (gᵀ F g)), F passed as the extra argument ``fisher``.

    ``update(updates, state, params=None, *, fisher)``: the step α g has (second-order) KL
    divergence ½ α² gᵀ F g = ε_KL / 2 between old and new policy, i.e. a natural-gradient trust
    region (Peters & Schaal 2008; Kakade 2002).  gᵀ F g ≤ tiny (no curvature information) gives
    α = 0; ``max_alpha`` caps α.  Works on any pytree of updates whose flattened size matches F.
    """

    def init_fn(params):
        del params
        return optax.EmptyState()

    def update_fn(updates, state, params=None, *, fisher=None, **extra):
        del params, extra
        if fisher is None:
            raise ValueError("trust-region step needs the Fisher matrix: update(..., fisher=F)")
        flat, unravel = ravel_pytree(updates)
        F = jnp.asarray(fisher, flat.dtype)
        quad = jnp.dot(flat, jnp.matmul(F, flat, precision=jax.lax.Precision.HIGHEST))
        ok = quad > jnp.finfo(flat.dtype).tiny
        alpha = jnp.where(ok, jnp.sqrt(jnp.asarray(eps_kl, flat.dtype) / jnp.where(ok, quad, 1.0)), 0.0)
        if max_alpha is not None:
            alpha = jnp.minimum(alpha, jnp.asarray(max_alpha, flat.dtype))
        return unravel(alpha * flat), state

    return optax.GradientTransformationExtraArgs(init_fn, update_fn)


def make_optimizer(mode="fixed", alpha=0.1, eps_kl=None, schedule=None, max_norm=None, max_alpha=None):
    """Optax transformation for the Algorithm's actor step θ_{e+1} = θ_e + α_e w_{e+1}.

    Convention: feed ``updates = −w`` (optax minimises), e.g.
    ``upd, s = opt.update(-w, s, theta, fisher=F); theta = optax.apply_updates(theta, upd)``
    which gives θ + α w.  :func:`enac_update` does this.  Modes:

    * ``"fixed"`` -- α constant (``optax.sgd(alpha)``);
    * ``"schedule"`` -- α_e from ``schedule`` (an optax schedule or a dict spec, see
      :func:`make_schedule`; ``alpha`` is its default initial value); the schedule counts steps
      actually taken;
    * ``"trust_region"`` -- α_e = sqrt(ε_KL / (wᵀ F w)), F = Fisher estimate A[:K,:K]/n passed
      as the optax *extra argument* ``fisher=`` (see :func:`scale_by_trust_region`).  ``alpha`` is
      not used in this mode; ``max_alpha`` (optional) caps α_e.

    Design: F enters through optax's extra-args mechanism rather than by pre-scaling w, so the
    step-size rule stays an optax transformation (composable with clipping, inspectable state).

    ``max_norm`` (None or ≤ 0: off) clips the global norm of the final parameter change ‖Δθ‖.
    All modes accept (the first two ignore) the ``fisher`` extra argument, so callers can pass it
    always.
    """
    if mode == "fixed":
        parts = [optax.sgd(alpha)]
    elif mode == "schedule":
        if schedule is None:
            raise ValueError("make_optimizer: mode 'schedule' needs schedule=")
        parts = [optax.sgd(make_schedule(schedule, alpha))]
    elif mode == "trust_region":
        try:   # ε_KL may be a traced value (a sweep member's, train.Hyper): checked where concrete
            bad = eps_kl is None or not bool(eps_kl > 0)
        except jax.errors.ConcretizationTypeError:
            bad = False
        if bad:
            raise ValueError(f"make_optimizer: mode 'trust_region' needs eps_kl > 0, got {eps_kl!r}")
        parts = [scale_by_trust_region(eps_kl, max_alpha=max_alpha), optax.sgd(1.0)]
    else:
        raise ValueError(
            f"make_optimizer: mode must be 'fixed', 'schedule' or 'trust_region', got {mode!r}"
        )
    if max_norm is not None and max_norm > 0:
        parts.append(optax.clip_by_global_norm(max_norm))
    return optax.chain(*parts)


# --------------------------------------------------------------------------------------------
# One ENAC update: critic evaluation + gated actor update
# --------------------------------------------------------------------------------------------
class EnacUpdate(NamedTuple):
    theta: jax.Array
    opt_state: Any
    stats: EnacStats
    w: jax.Array
    J: jax.Array
    angle: jax.Array
    stepped: jax.Array
    w_ref: jax.Array


__all__.append("EnacUpdate")


def all_finite(tree):
    """True where every leaf of ``tree`` is finite (a scalar bool array; True for no leaves)."""
    leaves = jax.tree_util.tree_leaves(tree)
    ok = jnp.asarray(True)
    for leaf in leaves:
        leaf = jnp.asarray(leaf)
        if jnp.issubdtype(leaf.dtype, jnp.inexact):
            ok = ok & jnp.all(jnp.isfinite(leaf))
    return ok


def _select(pred, on_true, on_false):
    return jax.tree_util.tree_map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


def enac_update(
    theta,
    opt_state,
    stats: EnacStats,
    psi,
    returns,
    mask=None,
    *,
    ridge=0.0,
    forgetting=1.0,
    gate_eps=float(np.pi),
    w_ref,
    optimizer: optax.GradientTransformation,
    post_step_decay=0.0,
    rcond=None,
    equilibrate=False,
    ridge_rel=0.0,
    min_n=0.0,
    fisher=None,
    allow=True,
) -> EnacUpdate:
    """One pass of the Algorithm ENAC: critic evaluation and gated actor update for one batch.

    Semantics (jit-able; no Python branching on traced values):

    1. Critic evaluation (eq. (7)-(10)): ``stats' = stats_update(stats, ψ, R, mask, forgetting)``
       (A ← λA + Σφφᵀ over the unmasked rollouts, …) and ``(w, J) = stats_solve(stats', ridge)``.
       Batched mode: N rollouts per call; sequential mode: N = 1 per call, accumulating in stats
       -- the same function.
    2. Gate ("when the gradient is converged, ∠(w_{e+1}, w_{e−τ}) ≤ ε"): ``angle =
       gate_angle(w, w_ref)`` where ``w_ref`` is the estimate of the previous call (τ = 1
       evaluation); the gate is open iff angle ≤ ``gate_eps``.  ``w_ref`` starts as zeros, whose
       angle is π/2, so with ε < π/2 the first call never steps; ``gate_eps ≥ π`` (the default)
       steps on every call.  Note: while the gate is closed and statistics accumulate, successive
       estimates share most of their data, so their angle shrinks roughly like 1/n; in
       sequential mode the gate therefore tests the *stability* of the running estimate (it
       opens after some tens of episodes), whereas in batched mode with ``forgetting = 0``
       consecutive estimates come from independent batches.
    3. Actor update if the gate is open and everything is finite: θ ← θ + α w through
       ``optimizer`` (fed ``−w`` and the extra argument ``fisher = A'[:K,:K]/n'``, see
       :func:`make_optimizer`), then the statistics are reset (``post_step_decay`` = 0, default)
       or decayed by that factor, because they describe the old θ.  If the gate is closed, θ and
       opt_state are unchanged and the statistics keep accumulating at the same θ.
    4. ``w_ref`` ← w whenever w is finite (consecutive estimates are compared, whether or not a
       step was taken; comparing against the last *stepped* w could dead-lock the gate).

    NaN safety: if stats', w, J or the new θ are not finite (e.g. an unmasked NaN rollout), the
    step is skipped and θ, opt_state, stats and w_ref are returned unchanged; masked rollouts
    cannot inject NaN at all.  The returned ``w``/``J`` are the raw estimates (NaN visible for
    logging); ``stepped`` (bool) says whether θ changed.

    Well-posedness when N < K + 1 (defaults: off): ``ridge_rel`` adds ridge_rel · tr(A_ψψ) / K to
    ``ridge`` (a ridge relative to the mean diagonal of the statistics, so it means the same for
    any scale of ψ and any number of episodes: shrinkage of w towards 0 where the episodes do
    not determine it); ``min_n`` keeps the gate shut while n < min_n.  ``fisher`` (K, K):
    the Fisher matrix of the trust region where it is known exactly (parameter-space
    exploration: I / σ_p²) instead of the estimate A[:K, :K] / n. ``allow`` (bool) false keeps
    the gate shut for this call whatever its angle (e.g. the first episode of a mirrored pair).

    Returns :class:`EnacUpdate` ``(theta, opt_state, stats, w, J, angle, stepped, w_ref)``.
    """
    theta = jnp.asarray(theta)
    new_stats = stats_update(stats, psi, returns, mask, forgetting)
    K = new_stats.K
    ridge_eff = ridge + ridge_rel * jnp.trace(new_stats.A[:K, :K]) / K
    w, J = stats_solve(new_stats, ridge_eff, rcond=rcond, equilibrate=equilibrate)
    w = w.astype(theta.dtype)
    finite = all_finite(new_stats) & all_finite(w) & jnp.isfinite(J)
    angle = gate_angle(w, w_ref)
    open_ = (gate_open(angle, gate_eps) & finite & (new_stats.n > 0) & (new_stats.n >= min_n)
             & allow)

    w_safe = jnp.where(finite, w, 0.0)
    F = fisher_from_stats(new_stats) if fisher is None else jnp.asarray(fisher, theta.dtype)
    fisher = jnp.where(finite, F, 0.0).astype(theta.dtype)
    opt = optax.with_extra_args_support(optimizer)  # plain transformations ignore `fisher`
    updates, cand_opt_state = opt.update(-w_safe, opt_state, theta, fisher=fisher)
    cand_theta = optax.apply_updates(theta, updates)
    stepped = open_ & all_finite(cand_theta) & all_finite(cand_opt_state)

    theta_out = jnp.where(stepped, cand_theta, theta)
    opt_state_out = _select(stepped, cand_opt_state, opt_state)
    decayed = jax.tree_util.tree_map(
        lambda x: jnp.asarray(post_step_decay, x.dtype) * x, new_stats
    )
    stats_out = _select(stepped, decayed, _select(finite, new_stats, stats))
    w_ref_out = jnp.where(finite, w, jnp.asarray(w_ref, w.dtype))
    return EnacUpdate(theta_out, opt_state_out, stats_out, w, J, angle, stepped, w_ref_out)
