"""eq. (2), centre of pressure, support polygon: against float64 numpy formulas and statics."""
import jax
import jax.numpy as jnp
import numpy as np

from enac_jax.biped import zmp


def _eq2_numpy(F, F0, l1, l2, l3):
    d = F - F0
    dMx = l3 / 2 * (d[..., 1] + d[..., 3]) - l3 / 2 * (d[..., 0] + d[..., 2])
    dMy = l2 * (d[..., 2] + d[..., 3]) - l1 * (d[..., 0] + d[..., 1])
    Fr = F.sum(-1)
    return -dMy / Fr, dMx / Fr


def test_eq2_random_batched():
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        F = rng.uniform(1, 40, (7, 5, 4))
        F0 = rng.uniform(1, 40, (7, 5, 4))
        dx, dy = zmp.zmp_deviation(jnp.asarray(F), jnp.asarray(F0), 0.06, 0.05, 0.06)
        ex, ey = _eq2_numpy(F, F0, 0.06, 0.05, 0.06)
        np.testing.assert_allclose(dx, ex, rtol=1e-12)
        np.testing.assert_allclose(dy, ey, rtol=1e-12)


def test_static_load_at_known_offset():
    """A vertical load W at (px, py) on a rigid sole, shared by the four sensors by statics."""
    l1, l2, l3, W = 0.06, 0.05, 0.06, 80.0
    with jax.enable_x64(True):
        for px, py in [(0.02, 0.01), (-0.03, -0.02), (0.0, 0.025)]:
            # bilinear statics: exact moment balance about the sole centre
            u = (px + l2) / (l1 + l2)
            v = (py + l3 / 2) / l3
            F = W * np.array([u * (1 - v), u * v, (1 - u) * (1 - v), (1 - u) * v])
            F0 = W * np.array([l2 / (l1 + l2) / 2] * 2 + [l1 / (l1 + l2) / 2] * 2)  # load at centre
            dx, dy = zmp.zmp_deviation(jnp.asarray(F), jnp.asarray(F0), l1, l2, l3)
            assert abs(float(dx) - px) < 1e-12 and abs(float(dy) - py) < 1e-12


def test_zero_force_defined():
    dx, dy = zmp.zmp_deviation(jnp.zeros(4), jnp.ones(4), 0.06, 0.05, 0.06)
    assert float(dx) == 0.0 and float(dy) == 0.0


def test_cop_and_generalised_error():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.1, 0.1, (8, 2))
    F = rng.uniform(0, 30, 8)
    F0 = rng.uniform(0, 30, 8)
    cop, Fr = zmp.center_of_pressure(jnp.asarray(F), jnp.asarray(pts))
    np.testing.assert_allclose(cop, (F[:, None] * pts).sum(0) / F.sum(), rtol=1e-5)
    e = zmp.zmp_error(jnp.asarray(F), jnp.asarray(F0), jnp.asarray(pts))
    ref = (F[:, None] * pts).sum(0) / F.sum() - (F0[:, None] * pts).sum(0) / F0.sum()
    np.testing.assert_allclose(e, ref, atol=1e-6)


def test_support_polygon_margin_rectangle():
    sq = jnp.array([[0.06, -0.03], [0.06, 0.03], [-0.05, -0.03], [-0.05, 0.03]])
    act = jnp.ones(4, bool)
    assert abs(float(zmp.support_polygon_margin(jnp.array([0.0, 0.0]), sq, act)) - 0.03) < 1e-6
    assert float(zmp.support_polygon_margin(jnp.array([0.08, 0.0]), sq, act)) < 0
    assert abs(float(zmp.support_polygon_margin(jnp.array([0.05, 0.0]), sq, act)) - 0.01) < 1e-6
    # two feet: the hull spans the gap between them
    two = jnp.concatenate([sq + jnp.array([0.0, -0.05]), sq + jnp.array([0.2, 0.05])])
    mid = jnp.array([0.1, 0.0])
    assert bool(zmp.inside_support_polygon(mid, two, jnp.ones(8, bool)))
    assert not bool(zmp.inside_support_polygon(mid, two, jnp.array([True] * 4 + [False] * 4)))
    assert float(zmp.support_polygon_margin(mid, two, jnp.zeros(8, bool))) == -np.inf
