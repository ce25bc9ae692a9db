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


def _sole_states(m, spec, rng):
    """MuJoCo C states with the soles on the floor: both flat (double support), or one foot
    lifted by a bent knee (single support); spheres sunk 0.2-1 mm, small random motion."""
    import mujoco
    geoms = spec.sole_geoms.reshape(-1)
    for lift in (None, 0, 1, None):
        d = mujoco.MjData(m)
        q = m.key("stand").qpos.copy()
        q[7:] += rng.uniform(-0.003, 0.003, m.nq - 7)
        if lift is not None:
            side = ("right", "left")[lift]
            for j, dq in (("hip_pitch", -0.3), ("knee", 0.6), ("ankle_pitch", -0.3)):
                q[m.jnt_qposadr[m.joint(f"{side}_{j}").id]] += dq
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        d.qpos[2] -= np.min(d.geom_xpos[geoms, 2] - spec.sole_radius) + rng.uniform(2e-4, 1e-3)
        d.qvel[:] = rng.normal(0, 0.05, m.nv)
        d.ctrl[:] = rng.normal(0, 1, m.nu)
        mujoco.mj_forward(m, d)
        yield lift, d


def test_sole_forces_touch_sensors_against_mujoco():
    """zmp.sole_forces reads the touch sensors (MJX's sensor stage on MuJoCo C's contacts and
    constraint forces): equal, in float64, to each sphere's contact normal force by
    mj_contactForce and to MuJoCo C's own touch readings, in double and single support."""
    import mujoco
    from mujoco import mjx

    from enac_jax import config
    from enac_jax.biped import robot
    m = mujoco.MjModel.from_xml_path(str(config.resource_path("models/mexone/scene.xml")))
    spec = robot.robot_spec(m)
    geoms = spec.sole_geoms.reshape(-1)
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        mx = mjx.put_model(m)
        read = jax.jit(lambda d: zmp.sole_forces(spec, mjx.sensor_acc(mx, d)))
        for lift, d in _sole_states(m, spec, rng):
            ref = np.zeros(8)
            f = np.zeros(6)
            for i in range(d.ncon):
                mujoco.mj_contactForce(m, d, i, f)
                c = d.contact[i]
                for g in (c.geom1, c.geom2):
                    ref[geoms == g] += f[0]
            touching = ref > 0
            assert touching.sum() >= (4 if lift is None else 2), (lift, ref)
            if lift is not None:     # the lifted foot reads nothing
                assert not touching[4 * lift: 4 * lift + 4].any(), (lift, ref)
            got = np.asarray(read(mjx.put_data(m, d)))
            assert got.dtype == np.float64 and got.shape == (2, 4)
            np.testing.assert_allclose(got.reshape(-1), ref, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(d.sensordata[spec.sole_sensors.reshape(-1)], ref,
                                       rtol=1e-12, atol=1e-12)
