"""Fuzzy parts of the paper: triangular sets, the fuzzy reinforcement of §3.3 and the ACTOR of §3.2.

Paper: D. Katić, "Episodic Reinforcement Learning Control Approach for Biped Walking",
Serbian J. Electrical Engineering 9(2), 2012.

* :func:`triangular` -- the triangular membership functions used throughout (§3.2: "The member
  functions are chosen in triangular form"; Fig. 4).
* :class:`RewardParams`, :func:`zmp_reinforcement` -- the fuzzy reinforcement signal of §3.3,
  Table 1 and Fig. 4: SMALL / MEDIUM / HUGE on |Δx_zmp| and |Δy_zmp| mapped to
  EXCELLENT / GOOD / BAD and defuzzified to a scalar r ∈ [BAD, EXCELLENT] = [−1, 0].
* :class:`FuzzyActor` -- the five-layer fuzzy-neural ACTOR of §3.2 (input, fuzzification with
  NB/NS/ZE/PS/PB, 25 product rules, consequents, weighted-average defuzzification) whose output
  is the mean of the SAM Gaussian (eq. (4), see :mod:`enac_jax.learn.policy`).
* :func:`actor_init`, :func:`flatten_params`, :func:`param_count` -- helpers that give the flat
  parameter vector θ ∈ R^K on which ENAC (eq. (5)-(10), :mod:`enac_jax.learn.enac`) operates.

Everything here is a pure function of arrays / pytrees: jit-, vmap- and grad-able.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn
from flax import struct
from jax.flatten_util import ravel_pytree

from ..config import RewardConfig as _RewardConfig

__all__ = [
    "triangular",
    "RewardParams",
    "zmp_reinforcement",
    "reward_memberships",
    "FuzzyActor",
    "DEFAULT_SYNERGY",
    "SET_NAMES",
    "actor_init",
    "flatten_params",
    "param_count",
    "softplus_inverse",
    "PAPER_PARAM_COUNT",
    "expected_param_count",
]

SET_NAMES = ("NB", "NS", "ZE", "PS", "PB")
"""The five linguistic values of each ACTOR input (§3.2), in order of increasing centre."""


# --------------------------------------------------------------------------------------------
# Triangular membership
# --------------------------------------------------------------------------------------------
def triangular(x, a, b, c, left_shoulder=None, right_shoulder=None):
    """Triangular membership μ(x; a, b, c) with feet a, c and peak b (a ≤ b ≤ c), elementwise.

    μ = 0 for x ≤ a, rises linearly to 1 at x = b, falls linearly to 0 at x = c.  Shoulders:

    * ``a == b`` -- left shoulder: μ = 1 for every x ≤ b (the rising edge is removed), so the
      set saturates for inputs far to the left (NB of §3.2, SMALL of Fig. 4);
    * ``b == c`` -- right shoulder: μ = 1 for every x ≥ b (PB, HUGE);
    * ``a == b == c`` -- both shoulders: μ ≡ 1.

    ``left_shoulder`` / ``right_shoulder`` (bool arrays, optional) state the shoulders explicitly
    instead of inferring them from a == b / b == c.  A side that is *not* a shoulder but has zero
    width (e.g. a learned width that underflowed, c − h == c in floating point) is then a step:
    the set degenerates to a spike (μ = 1 only at x = b) instead of silently turning into a
    shoulder that is 1 on a whole half-line.  The ACTOR passes the flags.

    All arguments broadcast against each other.  Values are in [0, 1]; degenerate widths never
    divide by zero (the denominators are replaced by 1 inside ``jnp.where`` before dividing), so
    both the value and its gradients w.r.t. x, a, b, c are finite everywhere.  A width that is
    positive but below ``2**10 · sqrt(tiny)`` of the dtype (float32: 1.1e-16) counts as a zero
    width for the ramp (the crisp step above; a shoulder is still inferred only from a == b /
    b == c): dividing by it would make the gradient overflow to ±inf.  At the kinks
    (x = a, b, c) the gradient is one of the one-sided derivatives (or their mean at ties), as
    usual for piecewise-linear functions in JAX.
    """
    x, a, b, c = jnp.broadcast_arrays(*_promote(x, a, b, c))
    left_w = b - a
    right_w = c - b
    has_left = left_w > 0
    has_right = right_w > 0
    ls = ~has_left if left_shoulder is None else jnp.asarray(left_shoulder, bool)
    rs = ~has_right if right_shoulder is None else jnp.asarray(right_shoulder, bool)
    # a ramp needs width > _min_width: below it the VJP of (x - a) / w, which forms 1 / w**2,
    # overflows (w**2 underflows), so such a side is the crisp step of a zero width instead
    # (shoulders are still inferred from width == 0 alone)
    w_min = _min_width(x.dtype)
    ramp_left = left_w > w_min
    ramp_right = right_w > w_min
    rise = jnp.where(ramp_left, (x - a) / jnp.where(ramp_left, left_w, 1.0), (x >= b).astype(x.dtype))
    fall = jnp.where(ramp_right, (c - x) / jnp.where(ramp_right, right_w, 1.0), (x <= b).astype(x.dtype))
    rise = jnp.where(ls, 1.0, rise)
    fall = jnp.where(rs, 1.0, fall)
    return jnp.clip(jnp.minimum(rise, fall), 0.0, 1.0)


def _min_width(dtype) -> float:
    """Smallest ramp width :func:`triangular` differentiates as a ramp: 2**10 · sqrt(tiny) of the
    dtype (float32: 1.1e-16, float64: 1.5e-151), so 1 / width**2 stays a normal number, at least
    2**20 below the largest one, and cotangent · (x − a) · width**-2 stays finite."""
    return float(np.sqrt(np.finfo(dtype).tiny)) * 2.0 ** 10


def _promote(*xs):
    """Convert to jnp arrays of one common floating dtype (integers -> default float)."""
    xs = [jnp.asarray(x) for x in xs]
    dtype = jnp.result_type(*xs)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    return [x.astype(dtype) for x in xs]


def softplus_inverse(y):
    """Inverse of softplus, log(exp(y) − 1), for y > 0 (numerically stable for large y)."""
    y = jnp.asarray(y)
    return y + jnp.log(-jnp.expm1(-y))


def _np_softplus_inverse(y: float) -> float:
    """float64 numpy :func:`softplus_inverse` for constants used by initialisers."""
    return float(y + np.log(-np.expm1(-y)))


# --------------------------------------------------------------------------------------------
# Fuzzy reinforcement, §3.3, Table 1, Fig. 4
# --------------------------------------------------------------------------------------------
@struct.dataclass
class RewardParams:
    """Breakpoints (metres) and output levels of the fuzzy reinforcement of §3.3 / Fig. 4.

    The three sets on a deviation magnitude d = |Δ| (separately for x and y) form a strict
    partition of unity (μ_S + μ_M + μ_H = 1 for all d ≥ 0), in the style of Fig. 4::

        SMALL  : 1 on [0, small_end], falls linearly to 0 at medium_peak   (left shoulder from 0)
        MEDIUM : triangle with feet small_end, huge_start and peak medium_peak
        HUGE   : 0 up to medium_peak, rises linearly to 1 at huge_start, 1 beyond (right shoulder)

    so ``small_end`` is where SMALL stops being fully true, ``medium_peak`` where MEDIUM is fully
    true, and beyond ``huge_start`` only HUGE is active (r = BAD there).  Requires
    0 ≤ small_end ≤ medium_peak ≤ huge_start.

    Defaults: the breakpoints and GOOD are :class:`enac_jax.config.RewardConfig`'s defaults (the
    config's ``reward.*`` keys, one place for the numbers; the rationale is written there), so
    ``RewardParams()`` is the reward a run with the default config trains on
    (x: 0.015 / 0.040 / 0.100 m, y: 0.010 / 0.025 / 0.060 m).

    Output singletons (Fig. 4, "reinforcement"): EXCELLENT = 0, GOOD = −0.5, BAD = −1.
    Monotonicity of r in |Δx|, |Δy| requires BAD ≤ GOOD ≤ EXCELLENT.

    ``tnorm`` (static): ``"product"`` (default; with the partition of unity the rule weights then
    sum to exactly one and r = BAD + (GOOD − BAD)(1 − μ_Hx)(1 − μ_Hy) + (EXC − GOOD) μ_Sx μ_Sy,
    monotone and continuous) or ``"min"`` (Mamdani; keeps r(0,0) = 0, r = BAD in the HUGE zone,
    range, symmetry and continuity, but the weighted average of min-strengths is *not* monotone
    in the MEDIUM band -- r rises by up to ~0.01 there -- so it is not the default).
    """

    x_small_end: float = _RewardConfig.x_small
    x_medium_peak: float = _RewardConfig.x_medium
    x_huge_start: float = _RewardConfig.x_huge
    y_small_end: float = _RewardConfig.y_small
    y_medium_peak: float = _RewardConfig.y_medium
    y_huge_start: float = _RewardConfig.y_huge
    excellent: float = 0.0
    good: float = _RewardConfig.good
    bad: float = -1.0
    tnorm: str = struct.field(pytree_node=False, default="product")


def reward_memberships(d, small_end, medium_peak, huge_start):
    """(μ_SMALL, μ_MEDIUM, μ_HUGE) of |d| (Fig. 4); each with the broadcast shape of the inputs."""
    d = jnp.abs(jnp.asarray(d))
    # explicit shoulder flags: coincident breakpoints give crisp steps, never an all-1 set
    small = triangular(d, small_end, small_end, medium_peak, True, False)  # left shoulder
    medium = triangular(d, small_end, medium_peak, huge_start, False, False)
    huge = triangular(d, medium_peak, huge_start, huge_start, False, True)  # right shoulder
    return small, medium, huge


def zmp_reinforcement(dx, dy, params: RewardParams | None = None):
    """Fuzzy reinforcement r(Δx_zmp, Δy_zmp) of §3.3, Table 1, elementwise over arrays.

    Rules (Table 1; rows Δy, columns Δx)::

                  x SMALL     x MEDIUM   x HUGE
        y SMALL   EXCELLENT   GOOD       BAD
        y MEDIUM  GOOD        GOOD       BAD
        y HUGE    BAD         BAD        BAD

    Rule strength w_ij = T(μ_i(|Δx|), μ_j(|Δy|)) with the product t-norm by default
    (``params.tnorm``), and the output is the weighted average of the output singletons
    (centroid defuzzification of singletons)::

        r = Σ_ij w_ij o_ij / Σ_ij w_ij,   o ∈ {EXCELLENT, GOOD, BAD}.

    It is evaluated as r = BAD + [(EXC − BAD) W_E + (GOOD − BAD) W_G] / W (same value), which
    makes r = BAD exactly where only BAD rules fire and r(0, 0) = EXCELLENT exactly.

    Properties (defaults): r(0, 0) = 0; r = −1 wherever |Δx| ≥ x_huge_start or |Δy| ≥
    y_huge_start; r ∈ [−1, 0]; even in Δx and in Δy; non-increasing in |Δx| and |Δy|; continuous.
    ``params=None`` uses :class:`RewardParams` defaults.
    """
    p = RewardParams() if params is None else params
    dx, dy = jnp.broadcast_arrays(*_promote(dx, dy))
    sx, mx, hx = reward_memberships(dx, p.x_small_end, p.x_medium_peak, p.x_huge_start)
    sy, my, hy = reward_memberships(dy, p.y_small_end, p.y_medium_peak, p.y_huge_start)
    if p.tnorm == "product":
        t = jnp.multiply
    elif p.tnorm == "min":
        t = jnp.minimum
    else:
        raise ValueError(f"RewardParams.tnorm must be 'product' or 'min', got {p.tnorm!r}")
    w_exc = t(sx, sy)
    w_good = t(mx, sy) + t(sx, my) + t(mx, my)
    w_bad = t(hx, sy) + t(hx, my) + t(hx, hy) + t(sx, hy) + t(mx, hy)
    total = w_exc + w_good + w_bad
    safe_total = jnp.where(total > 0, total, 1.0)
    exc, good, bad = (jnp.asarray(v, dx.dtype) for v in (p.excellent, p.good, p.bad))
    r = bad + ((exc - bad) * w_exc + (good - bad) * w_good) / safe_total
    # total == 0 cannot happen for valid breakpoints (partition of unity); be safe anyway.
    return jnp.where(total > 0, r, bad)


# --------------------------------------------------------------------------------------------
# The fuzzy-neural ACTOR, §3.2
# --------------------------------------------------------------------------------------------
_S = 1.0 / np.sqrt(6.0)
DEFAULT_SYNERGY = (
    (_S, _S),
    (_S, _S),
    (_S, _S),
    (_S, -_S),
    (_S, -_S),
    (_S, -_S),
)
"""Default 6 × 2 synergy matrix of the ``"paper"`` layout (rows: compensation joints).

Row order: rows 0-2 the three compensation joints (hip pitch, knee, ankle pitch of §3.2) of one
leg, rows 3-5 those of the other leg, as the robot spec lists them (``robot.py`` default: right
hip/knee/ankle, then left).  The order *within* a leg is irrelevant because the weights within a
leg are equal.

* column 1 -- sagittal "rigid-leg" synergy of both legs: equal torques τ at ankle, knee and hip
  about parallel pitch axes leave shank and thigh without net joint moment (τ − τ = 0) and act as
  one moment τ between the ground and the trunk, i.e. an ankle torque that shifts the sagittal
  ZMP by ≈ τ / F_z without fighting the CTC tracking of the intermediate links;
* column 2 -- stance-vs-swing differential of the same profile (+ first leg, − second leg;
  within one episode -- one step -- the stance leg is fixed, so this is stance-vs-swing up to a
  sign).

The two columns are orthonormal and span "independent amplitude per leg".  The signs of the
learned consequents are free, so the sign of column 2 (which leg is first) does not matter; the
equal-sign profile within a leg assumes the ankle/knee/hip pitch axes of the model point the
same way -- flip the knee entries if the model's knee axis is reversed.
"""


_NB_ONLY = np.array([True, False, False, False, False])  # left shoulder: NB only
_PB_ONLY = np.array([False, False, False, False, True])  # right shoulder: PB only


def _ordered_centres(raw):
    """Layer-2 centres from raw parameters: c_0 = raw_0, c_k = c_{k−1} + softplus(raw_k).

    Strictly increasing for any raw values (validity by parameterisation, not by clipping)."""
    steps = jnp.concatenate([raw[..., :1], jax.nn.softplus(raw[..., 1:])], axis=-1)
    return jnp.cumsum(steps, axis=-1)


def _raw_centres_init(dtype):
    """Raw centre parameters giving centres (−1, −0.5, 0, 0.5, 1) for both inputs."""
    def init(key, shape):
        del key
        gap = _np_softplus_inverse((0.5))
        row = np.array([-1.0, gap, gap, gap, gap])
        return jnp.asarray(np.broadcast_to(row, shape), dtype)
    return init


def _const_init(value, dtype):
    def init(key, shape):
        del key
        return jnp.asarray(np.full(shape, value), dtype)
    return init


class FuzzyActor(nn.Module):
    """Five-layer fuzzy-neural ACTOR of §3.2; its output is the SAM mean of eq. (4).

    Layers (x = (Δx_zmp, Δy_zmp), shape (..., 2)):

    1. input: z = x · ``input_scale`` (per input; default 1/0.02 m so the unit range [−1, 1] of the
       sets covers ±0.02 m of ZMP deviation);
    2. fuzzification: five triangular sets NB, NS, ZE, PS, PB per input with centres c_k
       (initialised at −1, −0.5, 0, 0.5, 1, learnable); NB is a left shoulder (μ = 1 for
       z ≤ c_NB) and PB a right shoulder, so inputs outside the range saturate;
    3. rules: the 25 rules (i, j) ↦ strength w_ij = μ_i(z_1) · μ_j(z_2) (product t-norm), flattened
       as rule index 5·i + j (i: set of Δx, j: set of Δy);
    4. consequents: one value per rule and output, y_ij;
    5. defuzzification: weighted average Σ w y / max(Σ w, ``eps``) (never divides by zero).

    Output: the 6 compensation torques (N·m) = ``torque_scale`` · layer-5 output.  Consequents are
    initialised to zero (× ``consequent_init_scale`` noise if > 0), so the ACTOR starts as "no
    compensation".

    Layouts (``layout``):

    * ``"full"`` (default, 170 parameters): per input and set a centre and a half-width
      (2 × 5 × 2 = 20 antecedent parameters) and a 25 × ``n_out`` consequent table (150).
      Set k is the triangle (c_k − h_k, c_k, c_k + h_k), h_k = softplus(raw) > 0 (initial
      h = 0.5, the Ruspini partition of unity); NB uses only its right half-width, PB its left.
    * ``"paper"`` (exactly the paper's 62 tuned parameters; the paper states only the total):
      antecedents 2 × (5 centres + 1 shared width scale s = softplus(raw) > 0, initial 1) = 12,
      where set k spans (c_k − s(c_k − c_{k−1}), c_k, c_k + s(c_{k+1} − c_k)) -- with s = 1 the
      five sets form a partition of unity for *any* learned centres, s ≠ 1 widens or narrows
      the overlap of all sets of that input alike; consequents 25 rules × 2 synergy amplitudes
      = 50, mapped to the 6 joints by the fixed matrix ``synergy`` (6 × 2, see
      :data:`DEFAULT_SYNERGY`).  12 + 50 = 62.

    Parameter validity (ordered centres, positive widths) holds by construction: centres are
    c_0 = raw_0, c_k = c_{k−1} + softplus(raw_k); widths are softplus of raw values.  Shoulders
    are fixed by position (NB left, PB right; explicit flags to :func:`triangular`), so a width
    that underflows in floating point makes an interior set a spike, never a shoulder; if all
    memberships vanish (gaps between narrowed sets) the output is 0 and gradients stay finite.

    Parameter names (``params["params"]``): ``centre_raw`` (2, 5), ``half_width_raw`` (2, 5)
    ["full"] or ``width_scale_raw`` (2,) ["paper"], ``consequent`` (25, n_out or 2).  Flat θ:
    :func:`flatten_params` (``ravel_pytree`` order: alphabetical by name).

    Call as ``module.apply(params, x)`` with x of shape (2,) or (..., 2); output (..., n_out).
    """

    layout: str = "full"
    n_out: int = 6
    input_scale: Sequence[float] = (50.0, 50.0)
    torque_scale: float = 1.0
    synergy: Sequence[Sequence[float]] = DEFAULT_SYNERGY
    eps: float = 1e-6
    consequent_init_scale: float = 0.0
    param_dtype: Any = jnp.float32

    N_INPUTS = 2
    N_SETS = 5

    def setup(self):
        if self.layout not in ("full", "paper"):
            raise ValueError(f"FuzzyActor.layout must be 'full' or 'paper', got {self.layout!r}")
        if len(self.input_scale) != 2:
            raise ValueError(f"FuzzyActor.input_scale must have 2 entries, got {self.input_scale!r}")
        pd = self.param_dtype
        self.centre_raw = self.param("centre_raw", _raw_centres_init(pd), (2, 5))
        if self.layout == "full":
            self.half_width_raw = self.param(
                "half_width_raw", _const_init(_np_softplus_inverse(0.5), pd), (2, 5)
            )
            n_cons = self.n_out
        else:
            if len(self.synergy) != self.n_out:
                raise ValueError(
                    f"FuzzyActor.synergy must have n_out={self.n_out} rows, got {len(self.synergy)}"
                )
            self.width_scale_raw = self.param(
                "width_scale_raw", _const_init(_np_softplus_inverse(1.0), pd), (2,)
            )
            n_cons = len(self.synergy[0])
        scale = self.consequent_init_scale

        def cons_init(key, shape):
            if scale > 0:
                return scale * jax.random.normal(key, shape, pd)
            return jnp.asarray(np.zeros(shape), pd)

        self.consequent = self.param("consequent", cons_init, (25, n_cons))

    def _create_params(self):
        """No-op method for ``init(..., method=)``: accessing a field runs setup() only."""
        return self.consequent

    def antecedents(self):
        """Feet/peaks (a, b, c), each (2, 5), of the layer-2 sets (rows: Δx, Δy; cols: NB..PB)."""
        c = _ordered_centres(self.centre_raw)
        if self.layout == "full":
            h = jax.nn.softplus(self.half_width_raw)
            a, cc = c - h, c + h
        else:
            s = jax.nn.softplus(self.width_scale_raw)[:, None]
            gaps = c[:, 1:] - c[:, :-1]  # (2, 4), > 0
            a = jnp.concatenate([c[:, :1], c[:, 1:] - s * gaps], axis=1)
            cc = jnp.concatenate([c[:, :-1] + s * gaps, c[:, -1:]], axis=1)
        # shoulders: NB has a == b (μ = 1 left of its centre), PB has b == c (μ = 1 right of it).
        a = a.at[:, 0].set(c[:, 0])
        cc = cc.at[:, -1].set(c[:, -1])
        return a, c, cc

    def memberships(self, x):
        """Layers 1-2: memberships μ (..., 2, 5) of the scaled inputs (use via ``apply(method=)``)."""
        x = jnp.asarray(x)
        if x.ndim == 0 or x.shape[-1] != 2:
            raise ValueError(f"FuzzyActor expects inputs of shape (..., 2), got {x.shape}")
        a, b, c = self.antecedents()
        dtype = jnp.result_type(x.dtype, a.dtype)
        z = x.astype(dtype) * jnp.asarray(self.input_scale, dtype)
        return triangular(
            z[..., :, None], a.astype(dtype), b.astype(dtype), c.astype(dtype),
            left_shoulder=_NB_ONLY, right_shoulder=_PB_ONLY,
        )

    def __call__(self, x):
        # layers 1-2: input scaling, fuzzification
        mu = self.memberships(x)
        dtype = mu.dtype
        # layer 3: 25 rules, product t-norm, rule index 5 i + j
        w = (mu[..., 0, :, None] * mu[..., 1, None, :]).reshape(mu.shape[:-2] + (25,))
        # layer 4: consequents
        y = self.consequent.astype(dtype)
        # layer 5: weighted-average defuzzification
        total = jnp.sum(w, axis=-1, keepdims=True)
        out = (w @ y) / jnp.maximum(total, jnp.asarray(self.eps, dtype))
        if self.layout == "paper":
            out = out @ jnp.asarray(self.synergy, dtype).T
        return jnp.asarray(self.torque_scale, dtype) * out


PAPER_PARAM_COUNT = 62
"""The paper's "total number of tuned parameters of the ACTOR" (§3.2)."""


def expected_param_count(layout: str = "full", n_out: int = 6, n_synergies: int = 2) -> int:
    """K of :class:`FuzzyActor`: full 20 + 25·n_out (170), paper 12 + 25·n_synergies (62)."""
    if layout == "full":
        return 2 * 5 * 2 + 25 * n_out
    if layout == "paper":
        return 2 * (5 + 1) + 25 * n_synergies
    raise ValueError(f"layout must be 'full' or 'paper', got {layout!r}")


def actor_init(key, layout: str = "full", **module_kwargs):
    """Build a :class:`FuzzyActor` and its initial parameters: ``(module, params)``.

    The initial ACTOR is "no compensation" (zero consequents) with the partition-of-unity sets of
    §3.2.  The parameter count is asserted against :func:`expected_param_count`; with the default
    6 outputs and 6 × 2 synergy it is 170 ("full") and exactly the paper's 62 ("paper").
    Parameters are created by ``setup()`` alone (no forward pass is traced or compiled).
    """
    module = FuzzyActor(layout=layout, **module_kwargs)
    params = module.init(key, method=FuzzyActor._create_params)
    n = param_count(params)
    expected = expected_param_count(layout, module.n_out, len(module.synergy[0]))
    assert n == expected, f"FuzzyActor layout {layout!r} has {n} parameters, expected {expected}"
    if layout == "paper" and module.n_out == 6 and len(module.synergy[0]) == 2:
        assert n == PAPER_PARAM_COUNT
    return module, params


def flatten_params(params):
    """Flat θ ∈ R^K of a parameter pytree and the inverse map: ``(theta, unravel)``."""
    return ravel_pytree(params)


def param_count(params) -> int:
    """Number of scalar parameters K in a pytree."""
    return int(sum(np.size(leaf) for leaf in jax.tree_util.tree_leaves(params)))


def make_apply_fn(module: FuzzyActor, unravel: Callable) -> Callable:
    """``apply_fn(theta, x) -> mean`` on the flat θ (the form :mod:`enac_jax.learn.policy` takes)."""

    def apply_fn(theta, x):
        return module.apply(unravel(theta), x)

    return apply_fn


__all__.append("make_apply_fn")
