"""The tree-scan kinematics stage (sim.kinematics: tree) against MuJoCo C's mj_kinematics, in
float64, at random configurations of MEXONE (free base with a non-unit quaternion included)."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from enac_jax.biped import controller as ctl
from enac_jax.biped import kinematics as kin
from enac_jax.biped.robot import load_model
from enac_jax.config import resource_path

FIELDS = ("xpos", "xquat", "xmat", "xanchor", "xaxis", "xipos", "ximat", "geom_xpos",
          "geom_xmat", "site_xpos", "site_xmat")


@pytest.fixture(scope="module")
def model():
    return load_model(resource_path("models/mexone/scene.xml"))


def test_tree_kinematics_equals_mujoco_c(model):
    m = model
    p = kin.plan(m)
    assert p.body.shape[0] == 6 and kin.supported(m)
    rng = np.random.default_rng(3)
    qs = []
    for _ in range(4):
        q = m.qpos0.copy()
        q[:3] += rng.normal(size=3)
        q[3:7] = rng.normal(size=4) * 1.7            # not unit: normalised on the way
        q[7:] += rng.uniform(-0.8, 0.8, m.nq - 7)
        qs.append(q)
    with jax.enable_x64(True):
        mx = mjx.put_model(m)
        d0 = mjx.make_data(mx)
        f = jax.jit(jax.vmap(lambda q: kin.kinematics(p, mx, d0.replace(qpos=q))))
        out = f(jnp.asarray(np.stack(qs), jnp.float64))
    for i, q in enumerate(qs):
        d = mujoco.MjData(m)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        qn = d.qpos.copy()                  # MuJoCo C normalises the quaternion in place of
        qn[3:7] /= np.linalg.norm(qn[3:7])   # use; MJX (and the tree) write it back to qpos
        np.testing.assert_allclose(np.asarray(out.qpos[i]), qn, atol=1e-12)
        for fld in FIELDS:
            ref = getattr(d, fld).reshape(np.shape(getattr(out, fld))[1:])
            np.testing.assert_allclose(np.asarray(getattr(out, fld)[i]), ref, atol=1e-10,
                                       err_msg=fld)


def test_unsupported_joints_are_refused():
    m = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint type='ball'/><geom size='0.1'/></body></worldbody></mujoco>")
    assert not kin.supported(m)
    with pytest.raises(ValueError, match="hinge and free"):
        kin.plan(m)


def test_fwd_position_equals_mjx_fwd_position(model):
    """The whole position stage (the tree kinematics, then MJX's own com_pos … transmission)
    against mjx.fwd_position, float32, at a configuration with the soles in contact: every
    field of Data, contacts and constraint rows included."""
    m = model
    p = kin.plan(m)
    mx = mjx.put_model(m)
    q = m.qpos0.copy()
    q[2] -= 0.01                                     # into the floor: sole contacts active
    q[7:] += np.random.default_rng(5).uniform(-0.05, 0.05, m.nq - 7)
    d = mjx.make_data(mx).replace(qpos=jnp.asarray(q, jnp.float32))
    a = jax.jit(lambda d: mjx.fwd_position(mx, d))(d)
    b = jax.jit(lambda d: kin.fwd_position(p, mx, d))(d)
    assert float(jnp.min(a._impl.contact.dist)) < 0           # the soles do touch
    for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind == "f":
            scale = max(1.0, float(np.max(np.abs(x), initial=0.0)))
            np.testing.assert_allclose(y, x, atol=1e-5 * scale, err_msg=jax.tree_util.keystr(path))
        else:
            np.testing.assert_array_equal(y, x, err_msg=jax.tree_util.keystr(path))


def test_fwd_velocity_equals_mjx_fwd_velocity(model):
    """The velocity stage on public fields (controller.fwd_velocity: com_velocity, passive, the
    bias forces of one Newton-Euler pass) against mjx.fwd_velocity, float32, at a moving
    configuration with the soles in contact: every field of Data but MJX's private actuator
    and tendon velocities, which MEXONE's motors and sensors never read."""
    m = model
    assert ctl.velocity_stage_supported(m)
    mx = mjx.put_model(m)
    rng = np.random.default_rng(7)
    q = m.qpos0.copy()
    q[2] -= 0.01
    q[7:] += rng.uniform(-0.05, 0.05, m.nq - 7)
    d = mjx.make_data(mx).replace(qpos=jnp.asarray(q, jnp.float32),
                                  qvel=jnp.asarray(rng.uniform(-1, 1, m.nv), jnp.float32))
    d = jax.jit(lambda d: kin.fwd_position(kin.plan(m), mx, d))(d)
    a = jax.jit(lambda d: mjx.fwd_velocity(mx, d))(d)
    b = jax.jit(lambda d: ctl.fwd_velocity(mx, d))(d)
    assert float(jnp.max(jnp.abs(a.qfrc_bias))) > 1.0 and float(jnp.max(jnp.abs(a.cdof_dot))) > 0.1
    skip = ("actuator_velocity", "ten_velocity")
    for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves(b)):
        name = jax.tree_util.keystr(path)
        if name.endswith(skip):
            continue
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind == "f":
            scale = max(1.0, float(np.max(np.abs(x), initial=0.0)))
            np.testing.assert_allclose(y, x, atol=1e-5 * scale, err_msg=name)
        else:
            np.testing.assert_array_equal(y, x, err_msg=name)


def test_tree_sums_both_forms_equal_a_loop(model):
    """The tree sums of the Newton-Euler pass and the velocity stage, in both forms (the masked
    sum over the ancestry matrix that GPUs run and the level sweep that the CPU runs), against a
    float64 loop over each body's ancestors / descendants on MEXONE's tree."""
    parent = np.asarray(model.body_parentid)
    n = len(parent)
    x = np.random.default_rng(5).normal(size=(n, 6))

    def above(b):                  # b and every body above it, the world included
        out = [b]
        while out[-1] != 0:
            out.append(parent[out[-1]])
        return out
    down = np.stack([x[above(b)].sum(axis=0) for b in range(n)])
    up = np.stack([x[[c for c in range(n) if a in above(c)]].sum(axis=0) for a in range(n)])
    assert np.ptp([len(above(b)) for b in range(n)]) >= 5       # a deep tree, not a star
    with jax.enable_x64(True):
        for form in (ctl._tree_sum_masked, ctl._tree_sum_levels, ctl._tree_sum):
            for flag, ref in ((True, down), (False, up)):
                got = jax.jit(lambda v: form(parent, v, flag))(jnp.asarray(x))
                np.testing.assert_allclose(np.asarray(got), ref, rtol=0, atol=1e-12)
