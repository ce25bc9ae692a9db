"""Tests of enac_jax.learn.fuzzy against independent float64 numpy references (paper §3.2, §3.3, Table 1)."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from enac_jax.learn import fuzzy

TOL64 = 1e-12  # float64 vs float64 reference

# jitted entry points (one compilation per shape/dtype instead of one per eager primitive)
reward = jax.jit(fuzzy.zmp_reinforcement)
tri = jax.jit(fuzzy.triangular)


# ------------------------------------------------------------------------------------------
# independent references
# ------------------------------------------------------------------------------------------
def tri_ref(x, a, b, c):
    """Piecewise definition, written independently of the min/clip formula in the module."""
    if x < b:
        if a == b:
            return 1.0  # left shoulder
        return max(0.0, (x - a) / (b - a))
    if x == b:
        return 1.0
    if b == c:
        return 1.0  # right shoulder
    return max(0.0, (c - x) / (c - b))


def sets_ref(d, se, mp, hs):
    """SMALL / MEDIUM / HUGE of |d| as described in RewardParams (Fig. 4 style)."""
    d = abs(d)
    if d <= se:
        S = 1.0
    elif d < mp:
        S = (mp - d) / (mp - se)
    else:
        S = 0.0
    if d <= se or d >= hs:
        M = 0.0
    elif d <= mp:
        M = (d - se) / (mp - se)
    else:
        M = (hs - d) / (hs - mp)
    if d <= mp:
        H = 0.0
    elif d < hs:
        H = (d - mp) / (hs - mp)
    else:
        H = 1.0
    return {"S": S, "M": M, "H": H}


TABLE1 = {  # (x set, y set) -> output label
    ("S", "S"): "E", ("M", "S"): "G", ("H", "S"): "B",
    ("S", "M"): "G", ("M", "M"): "G", ("H", "M"): "B",
    ("S", "H"): "B", ("M", "H"): "B", ("H", "H"): "B",
}


def reward_ref(dx, dy, p, tnorm="product"):
    mx = sets_ref(dx, p.x_small_end, p.x_medium_peak, p.x_huge_start)
    my = sets_ref(dy, p.y_small_end, p.y_medium_peak, p.y_huge_start)
    level = {"E": p.excellent, "G": p.good, "B": p.bad}
    num = den = 0.0
    for (i, j), lab in TABLE1.items():
        w = mx[i] * my[j] if tnorm == "product" else min(mx[i], my[j])
        num += w * level[lab]
        den += w
    return num / den


def softplus_np(v):
    return np.log1p(np.exp(-np.abs(v))) + np.maximum(v, 0.0)


def actor_ref(params, x, layout, input_scale, torque_scale=1.0, synergy=None, eps=1e-6):
    """Five layers of §3.2 written out with explicit loops in float64."""
    p = {k: np.asarray(v, np.float64) for k, v in params["params"].items()}
    raw = p["centre_raw"]
    centres = np.zeros((2, 5))
    for i in range(2):
        centres[i, 0] = raw[i, 0]
        for k in range(1, 5):
            centres[i, k] = centres[i, k - 1] + softplus_np(raw[i, k])
    feet = np.zeros((2, 5, 3))
    for i in range(2):
        for k in range(5):
            ck = centres[i, k]
            if layout == "full":
                h = softplus_np(p["half_width_raw"][i, k])
                lo, hi = ck - h, ck + h
            else:
                s = softplus_np(p["width_scale_raw"][i])
                lo = ck - s * (ck - centres[i, k - 1]) if k > 0 else ck
                hi = ck + s * (centres[i, k + 1] - ck) if k < 4 else ck
            if k == 0:
                lo = ck
            if k == 4:
                hi = ck
            feet[i, k] = (lo, ck, hi)
    x = np.atleast_2d(np.asarray(x, np.float64))
    outs = []
    for xs in x:
        z = xs * np.asarray(input_scale, np.float64)  # layer 1
        mu = [[tri_ref(z[i], *feet[i, k]) for k in range(5)] for i in range(2)]  # layer 2
        num = np.zeros(p["consequent"].shape[1])
        den = 0.0
        for i in range(5):
            for j in range(5):
                w = mu[0][i] * mu[1][j]  # layer 3
                num += w * p["consequent"][5 * i + j]  # layer 4
                den += w
        y = num / max(den, eps)  # layer 5
        if layout == "paper":
            y = np.asarray(synergy, np.float64) @ y
        outs.append(torque_scale * y)
    return np.array(outs)


def random_params(params, rng, scale_c=0.3, scale_w=0.5, scale_y=1.0):
    def perturb(path, v):
        name = path[-1].key
        s = {"centre_raw": scale_c, "half_width_raw": scale_w, "width_scale_raw": scale_w}.get(
            name, scale_y
        )
        return v + s * rng.standard_normal(v.shape).astype(v.dtype)

    return jax.tree_util.tree_map_with_path(perturb, params)


# ------------------------------------------------------------------------------------------
# triangular
# ------------------------------------------------------------------------------------------
def test_triangular_matches_numpy_formula():
    rng = np.random.default_rng(0)
    n = 4000
    abc = np.sort(rng.uniform(-1, 1, size=(n, 3)), axis=1)
    kind = rng.integers(0, 4, size=n)  # 0 plain, 1 left shoulder, 2 right shoulder, 3 both
    abc[kind == 1, 0] = abc[kind == 1, 1]
    abc[kind == 2, 2] = abc[kind == 2, 1]
    abc[kind == 3, 0] = abc[kind == 3, 1]
    abc[kind == 3, 2] = abc[kind == 3, 1]
    x = rng.uniform(-1.5, 1.5, size=n)
    x[:200] = abc[:200, 1]  # exactly at the peaks
    x[200:400] = abc[200:400, 0]  # exactly at the feet
    x[400:600] = abc[400:600, 2]
    ref = np.array([tri_ref(*row) for row in zip(x, *abc.T)])
    with jax.enable_x64(True):
        got = np.asarray(tri(x, abc[:, 0], abc[:, 1], abc[:, 2]))
    np.testing.assert_allclose(got, ref, rtol=0, atol=TOL64)
    assert got.min() >= 0.0 and got.max() <= 1.0
    got32 = np.asarray(tri(x.astype(np.float32), *abc.T.astype(np.float32)))
    np.testing.assert_allclose(got32, ref, rtol=0, atol=1e-5)


def test_triangular_shoulders_and_degenerate():
    x = np.linspace(-3.0, 3.0, 61, dtype=np.float32)
    left = tri(x, 0.0, 0.0, 1.0)
    assert np.all(np.asarray(left)[np.asarray(x) <= 0] == 1.0)
    right = tri(x, -1.0, 0.0, 0.0)
    assert np.all(np.asarray(right)[np.asarray(x) >= 0] == 1.0)
    both = tri(x, 0.5, 0.5, 0.5)
    assert np.all(np.asarray(both) == 1.0)
    # explicit flags: a zero-width side that is not a shoulder is a step (a spike, not a shoulder)
    spike = np.asarray(tri(x, 0.5, 0.5, 0.5, False, False))
    np.testing.assert_array_equal(spike, (np.asarray(x) == 0.5).astype(spike.dtype))
    half = np.asarray(tri(x, 0.0, 0.0, 1.0, False, None))  # zero-width rising edge, no shoulder
    ref = np.array([0.0 if v < 0 else tri_ref(v, 0.0, 0.0, 1.0) for v in np.asarray(x)])
    np.testing.assert_allclose(half, ref, atol=1e-6)
    np.testing.assert_array_equal(
        np.asarray(tri(x, -1.0, 0.0, 1.0, True, True)), 1.0
    )  # flags force shoulders
    # gradients of degenerate sets are finite for all arguments
    g = jax.jit(jax.vmap(jax.grad(fuzzy.triangular, argnums=(0, 1, 2, 3)), (0, None, None, None)))(
        x, 0.5, 0.5, 0.5
    )
    assert all(np.all(np.isfinite(np.asarray(gi))) for gi in g)


def test_triangular_gradients_finite_at_kinks():
    pts = np.array([-1.0, -0.5, 0.0, 0.5, 1.0, -2.0, 2.0], np.float32)
    grads = jax.jit(jax.vmap(jax.grad(fuzzy.triangular, argnums=(0, 1, 2, 3)), (0, None, None, None)))
    for a, b, c in [(-1.0, 0.0, 1.0), (0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, 0.0, 0.0)]:
        for gi in grads(pts, np.float32(a), np.float32(b), np.float32(c)):
            assert np.all(np.isfinite(np.asarray(gi)))


# ------------------------------------------------------------------------------------------
# fuzzy reinforcement, Table 1
# ------------------------------------------------------------------------------------------
P0 = fuzzy.RewardParams()


def test_reward_default_breakpoints_ordered_and_documented():
    for ax in "xy":
        se, mp, hs = (getattr(P0, f"{ax}_{n}") for n in ("small_end", "medium_peak", "huge_start"))
        assert 0.0 <= se < mp < hs
    assert (P0.excellent, P0.good, P0.bad) == (0.0, -0.5, -1.0)
    # one source of the numbers: the config's reward section (what training uses)
    from enac_jax.config import RewardConfig
    rc = RewardConfig()
    assert (P0.x_small_end, P0.x_medium_peak, P0.x_huge_start) == (rc.x_small, rc.x_medium, rc.x_huge)
    assert (P0.y_small_end, P0.y_medium_peak, P0.y_huge_start) == (rc.y_small, rc.y_medium, rc.y_huge)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_reward_zero_is_excellent_exactly(dtype):
    with jax.enable_x64(dtype == np.float64):
        r = reward(np.zeros((), dtype), np.zeros((), dtype))
        assert float(r) == 0.0
        assert float(reward(0.0, 0.0, None)) == 0.0


def test_reward_minus_one_in_huge_zone():
    rng = np.random.default_rng(1)
    n = 2000
    dx_h = rng.choice([-1, 1], n) * rng.uniform(P0.x_huge_start, 0.5, n)
    dy_any = rng.uniform(-0.1, 0.1, n)
    dy_h = rng.choice([-1, 1], n) * rng.uniform(P0.y_huge_start, 0.5, n)
    dx_any = rng.uniform(-0.1, 0.1, n)
    for dx, dy in [(dx_h, dy_any), (dx_any, dy_h)]:
        r = np.asarray(reward(dx.astype(np.float32), dy.astype(np.float32)))
        assert np.all(r == -1.0)
    # exactly at huge_start
    assert float(reward(P0.x_huge_start, 0.0)) == -1.0
    assert float(reward(0.0, -P0.y_huge_start)) == -1.0


def test_reward_matches_numpy_table1():
    rng = np.random.default_rng(2)
    n = 3000
    dx = rng.uniform(-0.06, 0.06, n)
    dy = rng.uniform(-0.03, 0.03, n)
    with jax.enable_x64(True):
        for p in [P0, fuzzy.RewardParams(good=-0.3, x_small_end=0.0, y_huge_start=0.03)]:
            ref = np.array([reward_ref(a, b, p) for a, b in zip(dx, dy)])
            got = np.asarray(reward(dx, dy, p))
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
        pm = fuzzy.RewardParams(tnorm="min")
        ref = np.array([reward_ref(a, b, pm, "min") for a, b in zip(dx, dy)])
        np.testing.assert_allclose(np.asarray(reward(dx, dy, pm)), ref, atol=1e-12)
    got32 = np.asarray(reward(dx.astype(np.float32), dy.astype(np.float32)))
    ref = np.array([reward_ref(a, b, P0) for a, b in zip(dx, dy)])
    np.testing.assert_allclose(got32, ref, rtol=0, atol=2e-5)


def test_reward_degenerate_breakpoints_are_crisp():
    # coincident breakpoints: crisp sets, still a valid reward (no set silently ≡ 1)
    p = fuzzy.RewardParams(x_small_end=0.02, x_medium_peak=0.02, x_huge_start=0.02)
    d = np.array([0.0, 0.01, 0.019, 0.021, 0.05], np.float32)
    r = np.asarray(reward(d, np.zeros_like(d), p))
    np.testing.assert_array_equal(r, [0.0, 0.0, 0.0, -1.0, -1.0])


@pytest.mark.parametrize("tnorm", ["product", "min"])
def test_reward_range_symmetry(tnorm):
    p = fuzzy.RewardParams(tnorm=tnorm)
    rng = np.random.default_rng(3)
    dx = rng.uniform(-0.08, 0.08, 5000).astype(np.float32)
    dy = rng.uniform(-0.04, 0.04, 5000).astype(np.float32)
    r = np.asarray(reward(dx, dy, p))
    assert r.min() >= -1.0 and r.max() <= 0.0
    np.testing.assert_array_equal(r, np.asarray(reward(-dx, dy, p)))
    np.testing.assert_array_equal(r, np.asarray(reward(dx, -dy, p)))
    np.testing.assert_array_equal(r, np.asarray(reward(-dx, -dy, p)))
    assert float(reward(0.0, 0.0, p)) == 0.0


@pytest.mark.parametrize("tnorm", ["product", "min"])
def test_reward_monotone_and_continuous_on_grid(tnorm):
    p = fuzzy.RewardParams(tnorm=tnorm)
    h = 2.5e-4
    ax = np.arange(0.0, 0.06 + h / 2, h)
    ay = np.arange(0.0, 0.03 + h / 2, h)
    with jax.enable_x64(True):
        X, Y = np.meshgrid(ax, ay, indexing="ij")
        r = np.asarray(reward(X, Y, p))
    ddx = np.diff(r, axis=0)
    ddy = np.diff(r, axis=1)
    if tnorm == "product":  # the min t-norm + weighted average is not monotone (documented)
        assert ddx.max() <= 1e-12 and ddy.max() <= 1e-12  # non-increasing in |dx|, |dy|
    # continuity: a Lipschitz bound from the set slopes (max output span over min ramp width)
    span = p.excellent - p.bad
    lx = span / min(p.x_medium_peak - p.x_small_end, p.x_huge_start - p.x_medium_peak)
    ly = span / min(p.y_medium_peak - p.y_small_end, p.y_huge_start - p.y_medium_peak)
    assert np.abs(ddx).max() <= 2 * lx * h and np.abs(ddy).max() <= 2 * ly * h


def test_reward_jit_vmap_params_pytree():
    dx = np.linspace(-0.05, 0.05, 7, dtype=np.float32)
    r1 = reward(dx, dx * 0.2, P0)
    r2 = jax.jit(jax.vmap(lambda a, b: fuzzy.zmp_reinforcement(a, b)))(dx, dx * 0.2)
    np.testing.assert_allclose(np.asarray(r1), np.asarray(r2), atol=1e-7)
    g = jax.jit(jax.grad(lambda a: fuzzy.zmp_reinforcement(a, 0.004)))(0.015)
    assert np.isfinite(float(g)) and float(g) < 0


# ------------------------------------------------------------------------------------------
# ACTOR
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("layout,count", [("full", 170), ("paper", 62)])
def test_actor_parameter_counts(layout, count):
    module, params = fuzzy.actor_init(jax.random.PRNGKey(0), layout)
    assert fuzzy.param_count(params) == count
    theta, unravel = fuzzy.flatten_params(params)
    assert theta.shape == (count,)
    # initial ACTOR = no compensation (zero consequents; the output is checked in
    # test_actor_batch_shapes_and_jit)
    assert np.all(np.asarray(params["params"]["consequent"]) == 0.0)
    assert fuzzy.expected_param_count(layout) == count


@pytest.mark.parametrize("layout", ["full", "paper"])
def test_initial_sets_partition_of_unity(layout):
    module, params = fuzzy.actor_init(jax.random.PRNGKey(0), layout, input_scale=(1.0, 1.0))
    memberships = jax.jit(functools.partial(module.apply, method=module.memberships))
    raw = np.asarray(params["params"]["centre_raw"], np.float64)
    centres = np.cumsum(np.concatenate([raw[:, :1], softplus_np(raw[:, 1:])], axis=1), axis=1)
    np.testing.assert_allclose(centres, np.tile([-1.0, -0.5, 0.0, 0.5, 1.0], (2, 1)), atol=1e-6)
    z = np.linspace(-1.0, 1.0, 401)
    x = np.stack([z, z[::-1]], axis=-1)
    x = np.concatenate([x, [[-5.0, 5.0]]])
    mu = np.asarray(memberships(params, x))
    out, mu = mu[-1:], mu[:-1]
    assert mu.shape == (401, 2, 5)
    np.testing.assert_allclose(mu.sum(-1), 1.0, atol=1e-6)
    # compare with the five textbook sets on [-1, 1]
    cen = [-1.0, -0.5, 0.0, 0.5, 1.0]
    for k, ck in enumerate(cen):
        lo = ck if k == 0 else ck - 0.5
        hi = ck if k == 4 else ck + 0.5
        ref = np.array([tri_ref(v, lo, ck, hi) for v in z])
        np.testing.assert_allclose(mu[:, 0, k], ref, atol=1e-6)
    # saturation outside the range
    np.testing.assert_allclose(out[0, 0], [1, 0, 0, 0, 0], atol=0)
    np.testing.assert_allclose(out[0, 1], [0, 0, 0, 0, 1], atol=0)


@pytest.mark.parametrize("layout", ["full", "paper"])
def test_actor_matches_numpy_five_layers(layout):
    rng = np.random.default_rng(4 if layout == "full" else 5)
    kw = dict(input_scale=(50.0, 80.0), torque_scale=2.5)
    with jax.enable_x64(True):
        module, params = fuzzy.actor_init(
            jax.random.PRNGKey(1), layout, param_dtype=jnp.float64, **kw
        )
        apply = jax.jit(module.apply)
        for trial in range(2):
            p = random_params(params, rng)
            x = rng.uniform(-0.04, 0.04, size=(64, 2))
            got = np.asarray(apply(p, x))
            ref = actor_ref(p, x, layout, kw["input_scale"], kw["torque_scale"], module.synergy)
            np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)
    if layout != "full":
        return
    # float32 path agrees too
    module32, params32 = fuzzy.actor_init(jax.random.PRNGKey(1), layout, **kw)
    p32 = random_params(params32, rng)
    x = rng.uniform(-0.04, 0.04, size=(16, 2)).astype(np.float32)
    np.testing.assert_allclose(
        np.asarray(jax.jit(module32.apply)(p32, x)),
        actor_ref(p32, x, layout, kw["input_scale"], kw["torque_scale"], module32.synergy),
        rtol=1e-4, atol=1e-4,
    )


def test_actor_batch_shapes_and_jit():
    module, params0 = fuzzy.actor_init(jax.random.PRNGKey(0))
    params = random_params(params0, np.random.default_rng(10))
    assert jax.eval_shape(module.apply, params, jnp.zeros((3, 4, 2))).shape == (3, 4, 6)
    theta, unravel = fuzzy.flatten_params(params)
    theta0, _ = fuzzy.flatten_params(params0)
    apply_fn = jax.jit(fuzzy.make_apply_fn(module, unravel))
    xb = np.random.default_rng(13).uniform(-0.03, 0.03, size=(5, 2)).astype(np.float32)
    batch = np.asarray(apply_fn(theta, xb))
    single = np.asarray(apply_fn(theta, xb[2]))  # input of shape (2,)
    assert single.shape == (6,)
    np.testing.assert_allclose(single, batch[2], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(apply_fn(theta0, xb)), 0.0)  # initial: no compensation


def test_paper_layout_uses_synergy_matrix():
    syn = np.asarray(fuzzy.DEFAULT_SYNERGY)
    assert syn.shape == (6, 2)
    np.testing.assert_allclose(syn.T @ syn, np.eye(2), atol=1e-12)  # orthonormal columns
    module, params = fuzzy.actor_init(jax.random.PRNGKey(0), "paper")
    params = random_params(params, np.random.default_rng(11))
    out = np.asarray(jax.jit(module.apply)(params, np.array([[0.004, -0.01], [0.02, 0.0]], np.float32)))
    # every output lies in the span of the synergy columns
    resid = out - out @ syn @ syn.T
    np.testing.assert_allclose(resid, 0.0, atol=1e-5)


@pytest.mark.parametrize("layout", ["full", "paper"])
def test_antecedents_valid_for_any_raw_parameters(layout):
    module, params = fuzzy.actor_init(jax.random.PRNGKey(0), layout)
    rng = np.random.default_rng(6)
    p = random_params(params, rng, scale_c=5.0, scale_w=5.0)
    antecedents = jax.jit(functools.partial(module.apply, method=module.antecedents))
    a, b, c = (np.asarray(v) for v in antecedents(p))
    assert np.all(np.diff(b, axis=1) > 0)  # ordered centres
    assert np.all(a <= b) and np.all(b <= c)  # valid triangles
    assert np.all(a[:, 0] == b[:, 0]) and np.all(c[:, -1] == b[:, -1])  # shoulders
    assert np.all(b[:, 1:] - a[:, 1:] > 0) and np.all(c[:, :-1] - b[:, :-1] > 0)


@pytest.mark.parametrize("layout", ["full", "paper"])
def test_actor_gradients_finite_everywhere(layout):
    scale = (50.0, 50.0)
    module, params = fuzzy.actor_init(jax.random.PRNGKey(0), layout, input_scale=scale)
    params = random_params(params, np.random.default_rng(12), scale_c=0.0, scale_w=0.0)
    theta, unravel = fuzzy.flatten_params(params)
    centres = np.array([-1.0, -0.5, 0.0, 0.5, 1.0]) / scale[0]
    pts = list(itertools.product(centres, centres))  # exactly at set centres (and feet)
    pts += [(0.5, 0.0), (-0.5, 0.5), (1e3, -1e3), (0.25 / 50, 0.0)]  # far outside, midpoints
    x = jnp.asarray(pts, jnp.float32)

    def f(th, xx):
        return jnp.sum(module.apply(unravel(th), xx) ** 2)

    value_and_grads = jax.jit(jax.vmap(jax.value_and_grad(f, argnums=(0, 1)), (None, 0)))
    val, (gth, gx) = value_and_grads(theta, x)
    assert np.all(np.isfinite(np.asarray(gth))) and np.all(np.isfinite(np.asarray(gx)))
    # degenerate, gappy sets (tiny widths / overlap scale): all memberships vanish between the
    # centres, the output is 0 there and values and gradients stay finite
    p = jax.tree_util.tree_map(lambda v: v, params)
    name = "half_width_raw" if layout == "full" else "width_scale_raw"
    p["params"][name] = jnp.full_like(p["params"][name], -30.0)
    th2, _ = fuzzy.flatten_params(p)
    val2, (g2, gx2) = value_and_grads(th2, x)
    for v in (val2, g2, gx2):
        assert np.all(np.isfinite(np.asarray(v)))
    assert float(val2[-1]) == 0.0  # the midpoint (0.25, 0) lies in a gap
