"""A Gaussian radial-basis (kernel-regression) policy beside the fuzzy ACTOR.

The paper's conclusion (Katić 2012, §5) names "a policy represented by Gaussian kernel
regression" as a next step.  :class:`RbfActor` is a normalised Gaussian RBF network
(Nadaraya–Watson kernel regression with fixed support points; Moody & Darken 1989) over the
same two inputs as :class:`enac_jax.learn.fuzzy.FuzzyActor`, with the same call convention, the same
rule/centre order and -- by default -- the same parameter count (170)::

    z      = x · input_scale                                   (x = (Δx_zmp, Δy_zmp), (..., 2))
    c_ij   = (g_x[i], g_y[j]),   i, j ∈ 0..4                   5 × 5 grid of centres, index 5 i + j
    s_ij   = (σ_x[i], σ_y[j]),   σ = softplus(width_raw) > 0   per grid line and input
    a_ij   = −½ [((z_1 − g_x[i]) / σ_x[i])² + ((z_2 − g_y[j]) / σ_y[j])²]
    φ_ij   = exp(a_ij) / Σ_kl exp(a_kl)                        (normalised RBF = softmax of a)
    u      = torque_scale · Σ_ij φ_ij y_ij                      (6 torques)

The normalisation is computed as a softmax of the log-kernels, so it never divides by zero, also
far outside the grid where every exp(a) underflows (there the output tends to the consequent
of the nearest centre -- the analogue of the fuzzy sets' shoulders).

Parameters (``params["params"]``, flat order of ``ravel_pytree``: alphabetical):

* ``centre`` (2, 5) -- grid-line coordinates g_x, g_y (initialised to −1, −0.5, 0, 0.5, 1, the
  fuzzy ACTOR's set centres), **learnable** by default (``learn_centres=True``); with
  ``learn_centres=False`` they are fixed constants and not parameters;
* ``width_raw`` (2, 5) -- σ = softplus(width_raw), initial σ = ``width_init`` = 0.25 (half the
  grid spacing: neighbouring kernels cross at exp(−2), and the normalised output moves from one
  centre's consequent to the next over about one grid spacing, like the triangular sets);
* ``consequent`` (25, n_out) -- y_ij, initialised to zero (× ``consequent_init_scale`` noise if
  > 0): the initial policy is "no compensation".

K = 10 + 10 + 25·6 = 170 (= the fuzzy ACTOR's "full" layout); 160 with fixed centres.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn

from ..fuzzy import param_count

__all__ = ["RbfActor", "rbf_init", "expected_rbf_param_count", "GRID"]

GRID = (-1.0, -0.5, 0.0, 0.5, 1.0)
"""Initial grid-line coordinates (scaled input units) of the 5 × 5 centres, per input."""


def _softplus_inverse(y: float) -> float:
    return float(y + np.log(-np.expm1(-y)))


def expected_rbf_param_count(n_out: int = 6, learn_centres: bool = True) -> int:
    """K of :class:`RbfActor`: 2·5 centres (if learnable) + 2·5 widths + 25·n_out consequents."""
    return (10 if learn_centres else 0) + 10 + 25 * n_out


class RbfActor(nn.Module):
    """Normalised Gaussian RBF policy mean over (Δx_zmp, Δy_zmp) → n_out torques.

    Call as ``module.apply(params, x)`` with x of shape (2,) or (..., 2); output (..., n_out).
    See the module docstring for the equations and parameters.
    """

    n_out: int = 6
    input_scale: Sequence[float] = (50.0, 50.0)
    torque_scale: float = 1.0
    learn_centres: bool = True
    width_init: float = 0.25
    consequent_init_scale: float = 0.0
    param_dtype: Any = jnp.float32

    def setup(self):
        if len(self.input_scale) != 2:
            raise ValueError(f"RbfActor.input_scale must have 2 entries, got {self.input_scale!r}")
        if not self.width_init > 0:
            raise ValueError(f"RbfActor.width_init must be > 0, got {self.width_init!r}")
        pd = self.param_dtype
        grid = np.broadcast_to(np.asarray(GRID), (2, 5))
        if self.learn_centres:
            self.centre = self.param("centre", lambda k, s: jnp.asarray(grid, pd), (2, 5))
        else:
            self.centre = jnp.asarray(grid, pd)
        w0 = _softplus_inverse(self.width_init)
        self.width_raw = self.param("width_raw", lambda k, s: jnp.full(s, w0, pd), (2, 5))
        scale = self.consequent_init_scale

        def cons_init(key, shape):
            if scale > 0:
                return scale * jax.random.normal(key, shape, pd)
            return jnp.zeros(shape, pd)

        self.consequent = self.param("consequent", cons_init, (25, self.n_out))

    def _create_params(self):
        """No-op for ``init(..., method=)``: creates the parameters without a forward pass."""
        return self.consequent

    def activations(self, x):
        """Normalised kernel activations φ (..., 25), rule index 5 i + j (i: Δx line, j: Δy)."""
        x = jnp.asarray(x)
        if x.ndim == 0 or x.shape[-1] != 2:
            raise ValueError(f"RbfActor expects inputs of shape (..., 2), got {x.shape}")
        dtype = jnp.result_type(x.dtype, self.consequent.dtype)
        z = x.astype(dtype) * jnp.asarray(self.input_scale, dtype)
        c = jnp.asarray(self.centre, dtype)
        s = jax.nn.softplus(self.width_raw.astype(dtype))
        a = -0.5 * ((z[..., :, None] - c) / s) ** 2          # (..., 2, 5)
        logk = (a[..., 0, :, None] + a[..., 1, None, :]).reshape(a.shape[:-2] + (25,))
        return jax.nn.softmax(logk, axis=-1)

    def __call__(self, x):
        phi = self.activations(x)
        y = self.consequent.astype(phi.dtype)
        return jnp.asarray(self.torque_scale, phi.dtype) * (phi @ y)


def rbf_init(key, **module_kwargs):
    """Build an :class:`RbfActor` and its initial parameters: ``(module, params)``.

    Zero consequents (zero output); parameter count asserted against
    :func:`expected_rbf_param_count` (170 by default).  Use
    :func:`enac_jax.learn.fuzzy.flatten_params` / :func:`enac_jax.learn.fuzzy.make_apply_fn` for flat θ.
    """
    module = RbfActor(**module_kwargs)
    params = module.init(key, method=RbfActor._create_params)
    n = param_count(params)
    expected = expected_rbf_param_count(module.n_out, module.learn_centres)
    assert n == expected, f"RbfActor has {n} parameters, expected {expected}"
    return module, params
