"""Property tests (hypothesis) of the pure numerical pieces: no MJX, fixed shapes, one jit each.

* ``zmp.zmp_deviation``: zero total vertical force gives a defined (0, 0), never NaN; elsewhere it
  equals eq. (2) computed in float64 numpy.
* ``fuzzy.triangular``: values in [0, 1] (and finite gradients) for any breakpoints a <= b <= c,
  degenerate widths and shoulder flags included.
* ``fuzzy.zmp_reinforcement``: r in [BAD, EXCELLENT] = [-1, 0], even in dx and dy, non-increasing
  in |dx| and |dy| (pairs and dense grids), for the default and any valid breakpoints.
* ``enac.enac_estimate``: finite (w, J) for rank-deficient psi, N < K, returns of 1e6.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from enac_jax.learn import enac, fuzzy
from enac_jax.biped import zmp

FAST = settings(max_examples=150, deadline=None, derandomize=False,
                suppress_health_check=[HealthCheck.too_slow])

f64 = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)
f32 = lambda lo, hi: st.floats(float(np.float32(lo)), float(np.float32(hi)), allow_nan=False,
                               allow_infinity=False, width=32)
lengths = f64(1e-3, 0.5)


# --------------------------------------------------------------------------- zmp_deviation
def _eq2_numpy(F, F0, l1, l2, l3):
    d = F - F0
    dMx = l3 / 2 * (d[1] + d[3]) - l3 / 2 * (d[0] + d[2])
    dMy = l2 * (d[2] + d[3]) - l1 * (d[0] + d[1])
    Fr = F.sum()
    return -dMy / Fr, dMx / Fr


_zmp32 = jax.jit(zmp.zmp_deviation)


@FAST
@given(F0=hnp.arrays(np.float32, 4, elements=f32(-1e4, 1e4)), l1=lengths, l2=lengths, l3=lengths,
       sign=hnp.arrays(np.float32, 4, elements=st.sampled_from([0.0, -0.0])))
def test_zmp_zero_vertical_force_is_defined(F0, l1, l2, l3, sign):
    """Foot in the air (all four sensors read 0, signed zeros too): (0, 0), not NaN or inf."""
    dx, dy = _zmp32(jnp.asarray(sign), jnp.asarray(F0), l1, l2, l3)
    assert float(dx) == 0.0 and float(dy) == 0.0


@FAST
@given(F=hnp.arrays(np.float32, 4, elements=f32(-50.0, 50.0)), F0=hnp.arrays(np.float32, 4,
       elements=f32(-1e4, 1e4)), l1=lengths, l2=lengths, l3=lengths)
def test_zmp_total_force_not_positive_is_defined(F, F0, l1, l2, l3):
    """Any reading whose total is <= 0 (tensile noise cancelling the load): a defined (0, 0)."""
    F = F.copy()
    F[3] = -float(F[:3].sum(dtype=np.float64)) - abs(float(F[3]))   # total <= 0
    dx, dy = _zmp32(jnp.asarray(F), jnp.asarray(F0), l1, l2, l3)
    assert np.isfinite(float(dx)) and np.isfinite(float(dy))
    if float(jnp.sum(jnp.asarray(F))) <= 1e-6:
        assert float(dx) == 0.0 and float(dy) == 0.0


@FAST
@given(F=hnp.arrays(np.float64, 4, elements=f64(0.0, 1e4)), F0=hnp.arrays(np.float64, 4,
       elements=f64(0.0, 1e4)), l1=lengths, l2=lengths, l3=lengths)
def test_zmp_equals_eq2_where_loaded(F, F0, l1, l2, l3):
    if F.sum() <= 1e-3:                    # loaded sole (the defined-zero band is tested above)
        F = F + 1e-3
    with jax.enable_x64(True):
        dx, dy = zmp.zmp_deviation(jnp.asarray(F), jnp.asarray(F0), l1, l2, l3)
        dx, dy = float(dx), float(dy)
    ex, ey = _eq2_numpy(F, F0, l1, l2, l3)
    scale = (abs(F).sum() + abs(F0).sum()) * max(l1, l2, l3) / F.sum()
    assert np.isfinite(dx) and np.isfinite(dy)
    assert abs(dx - ex) <= 1e-12 * scale + 1e-15
    assert abs(dy - ey) <= 1e-12 * scale + 1e-15


# --------------------------------------------------------------------------- triangular
_tri = jax.jit(fuzzy.triangular)
_tri_flags = jax.jit(lambda x, a, b, c, ls, rs: fuzzy.triangular(x, a, b, c, ls, rs))
_tri_grad = jax.jit(jax.grad(lambda x, a, b, c: fuzzy.triangular(x, a, b, c), argnums=(0, 1, 2, 3)))


@st.composite
def _abc(draw):
    v = sorted(draw(st.lists(f32(-1e3, 1e3), min_size=3, max_size=3)))
    k = draw(st.sampled_from(["none", "ab", "bc", "abc"]))     # degenerate widths
    if k in ("ab", "abc"):
        v[0] = v[1]
    if k in ("bc", "abc"):
        v[2] = v[1]
    return [np.float32(x) for x in v]


@FAST
@given(x=f32(-2e3, 2e3), abc=_abc(), ls=st.booleans(), rs=st.booleans())
def test_triangular_in_unit_interval(x, abc, ls, rs):
    a, b, c = abc
    for mu in (_tri(x, a, b, c), _tri_flags(x, a, b, c, ls, rs)):
        mu = float(mu)
        assert 0.0 <= mu <= 1.0, (x, a, b, c, ls, rs, mu)
    g = _tri_grad(np.float32(x), a, b, c)
    assert all(np.isfinite(float(v)) for v in g), (x, a, b, c, g)


@pytest.mark.parametrize("w", [1e-19, 1e-20, 1.334957e-31])
def test_triangular_gradient_finite_for_tiny_widths(w):
    """For 0 < width < ~1e-19 a naive VJP of (c - x) / (c - b) forms 1 / (c - b)**2, whose float32
    square underflows (d/db = +inf, d/dc = -inf at x=5e-21, a=b=0, c=1e-20). Widths below
    fuzzy's minimum width are the crisp step of a zero width: the gradient stays finite."""
    g = _tri_grad(np.float32(w / 2), np.float32(0), np.float32(0), np.float32(w))
    assert all(np.isfinite(float(v)) for v in g), g


_tiny_w = st.floats(1e-38, 1e-14, allow_nan=False).map(np.float32)


@FAST
@given(x=st.one_of(f32(-2e3, 2e3), f32(-1e-14, 1e-14)), w1=st.one_of(st.just(np.float32(0)), _tiny_w),
       w2=st.one_of(st.just(np.float32(0)), _tiny_w), ls=st.booleans(), rs=st.booleans())
def test_triangular_tiny_widths_finite_gradients(x, w1, w2, ls, rs):
    """Widths down to 1e-38 around a peak at 0: values in [0, 1], every gradient finite, with and
    without shoulder flags; at and above fuzzy._min_width a side is still a ramp."""
    a, b, c = -w1, np.float32(0), w2
    for mu in (_tri(x, a, b, c), _tri_flags(x, a, b, c, ls, rs)):
        assert 0.0 <= float(mu) <= 1.0, (x, a, b, c, mu)
    g = _tri_grad(np.float32(x), a, b, c)
    assert all(np.isfinite(float(v)) for v in g), (x, a, b, c, g)
    if w2 > fuzzy._min_width(np.float32) and 0 < x < w2:          # on the falling ramp
        assert float(_tri(x, a, b, c)) == pytest.approx(float((w2 - x) / w2), rel=1e-5)


_TINY = float(np.finfo(np.float32).tiny)


@FAST
@given(abc=_abc())
def test_triangular_peak_and_feet(abc):
    a, b, c = abc
    # XLA on CPU flushes float32 subnormals to zero: a width below `tiny` is a zero width there
    assume(not (0 < float(b) - float(a) < _TINY) and not (0 < float(c) - float(b) < _TINY))
    assert float(_tri(b, a, b, c)) == 1.0
    if a < b:
        assert float(_tri(a, a, b, c)) == 0.0
    if b < c:
        assert float(_tri(c, a, b, c)) == 0.0


# --------------------------------------------------------------------------- zmp_reinforcement
@st.composite
def _reward_params(draw):
    if draw(st.booleans()):
        return fuzzy.RewardParams()
    xs = sorted(draw(st.lists(f64(1e-4, 0.2), min_size=3, max_size=3)))
    ys = sorted(draw(st.lists(f64(1e-4, 0.2), min_size=3, max_size=3)))
    good = draw(f64(-1.0, 0.0))
    return fuzzy.RewardParams(x_small_end=xs[0], x_medium_peak=xs[1], x_huge_start=xs[2],
                              y_small_end=ys[0], y_medium_peak=ys[1], y_huge_start=ys[2], good=good)


_rew = jax.jit(fuzzy.zmp_reinforcement)
_GRID = 513


def _grid(p, axis):
    hi = (p.x_huge_start if axis == "x" else p.y_huge_start) * 1.5
    bps = ([p.x_small_end, p.x_medium_peak, p.x_huge_start] if axis == "x"
           else [p.y_small_end, p.y_medium_peak, p.y_huge_start])
    g = np.concatenate([np.linspace(0.0, hi, _GRID - 9), bps,
                        np.nextafter(np.float32(bps), np.float32(0)), np.nextafter(np.float32(bps), np.float32(1))])
    return np.sort(g.astype(np.float32))


@FAST
@given(p=_reward_params(), dx=f32(-0.5, 0.5), dy=f32(-0.5, 0.5))
def test_reinforcement_range_and_symmetry(p, dx, dy):
    r = np.asarray(_rew(jnp.array([dx, -dx, dx, -dx]), jnp.array([dy, dy, -dy, -dy]), p))
    assert np.all(np.isfinite(r))
    assert np.all(r >= -1.0) and np.all(r <= 0.0), r
    assert r[0] == r[1] == r[2] == r[3], r             # even in dx and in dy, exactly


@FAST
@given(p=_reward_params(), d=st.lists(f32(-0.5, 0.5), min_size=3, max_size=3))
def test_reinforcement_monotone_pairs(p, d):
    a, b, other = d
    lo, hi = sorted([abs(a), abs(b)])
    r = np.asarray(_rew(jnp.array([lo, hi, other, other]), jnp.array([other, other, lo, hi]), p))
    assert r[0] >= r[1] - 1e-6, ("x", lo, hi, other, r)
    assert r[2] >= r[3] - 1e-6, ("y", lo, hi, other, r)


@settings(max_examples=40, deadline=None)
@given(p=_reward_params(), other=f32(0.0, 0.3))
def test_reinforcement_monotone_dense_grid(p, other):
    for axis in ("x", "y"):
        g = _grid(p, axis)
        o = np.full_like(g, other)
        r = np.asarray(_rew(g, o, p) if axis == "x" else _rew(o, g, p))
        assert np.all(np.diff(r) <= 1e-6), (axis, g[np.argmax(np.diff(r))], np.max(np.diff(r)))
    assert float(_rew(0.0, 0.0, p)) == 0.0


# --------------------------------------------------------------------------- enac_estimate
_SHAPES = [(4, 10), (20, 6), (1, 3), (12, 12)]     # N < K, N > K, a single rollout, N = K
_est = {m: jax.jit(lambda psi, R, ridge, mask, m=m: enac.enac_estimate(psi, R, ridge, mask, method=m))
        for m in ("normal", "lstsq")}


@st.composite
def _batch(draw, N, K):
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    rank = draw(st.integers(0, min(N, K)))
    scale = 10.0 ** draw(st.integers(-3, 3))
    psi = (rng.normal(size=(N, rank)) @ rng.normal(size=(rank, K))) * scale if rank else np.zeros((N, K))
    if draw(st.booleans()) and K > 1:                          # a duplicated and a zero column
        psi[:, -1] = psi[:, 0]
        psi[:, K // 2] = 0.0
    kind = draw(st.sampled_from(["1e6", "const1e6", "mixed", "unit"]))
    R = {"1e6": 1e6 * rng.normal(size=N), "const1e6": np.full(N, 1e6),
         "mixed": rng.normal(size=N) * 10.0 ** rng.integers(-3, 7, size=N),
         "unit": rng.normal(size=N)}[kind]
    mask = (rng.random(N) < 0.8).astype(np.float32) if draw(st.booleans()) else np.ones(N, np.float32)
    ridge = draw(st.sampled_from([0.0, 1e-6, 1e-4, 1.0]))
    return psi.astype(np.float32), R.astype(np.float32), np.float32(ridge), mask, rank


@pytest.mark.parametrize("N,K", _SHAPES)
@pytest.mark.parametrize("method", ["normal", "lstsq"])
def test_enac_estimate_finite(method, N, K):
    @settings(max_examples=40, deadline=None)
    @given(b=_batch(N, K))
    def check(b):
        psi, R, ridge, mask, rank = b
        w, J = _est[method](psi, R, ridge, mask)
        w, J = np.asarray(w), float(J)
        assert w.shape == (K,)
        assert np.all(np.isfinite(w)) and np.isfinite(J), (rank, ridge, R[:3])
        if not mask.any():
            assert np.all(w == 0) and J == 0.0
    check()
