"""The tree-scan kinematics stage (sim.kinematics: tree) against MuJoCo C's mj_kinematics, in
float64, at random configurations of MEXONE (free base with a non-unit quaternion included)."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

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
