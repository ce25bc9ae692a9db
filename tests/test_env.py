"""The episode under CTC alone (MJX), and the controller's hot path against the pure-JAX dynamics."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from enac_jax import config, dynamics
from enac_jax.biped import controller, episode as env

EXACT = ["model_error.mass_rel=0", "model_error.com_rel=0", "model_error.inertia_rel=0",
         "init.joint_dev=0", "init.vel_dev=0"]


@pytest.fixture(scope="module")
def trainer():
    """The quick config's Trainer: its σ = 0 / CTC evaluation program (record=True, n=1) is the
    one eval, train()'s traces, render and the other test modules run (one compile per suite)."""
    from enac_jax.run.trainer import Trainer
    return Trainer(config.load("quick"))


@pytest.fixture(scope="module")
def episode():
    cfg = config.load("quick", EXACT)
    return env.Episode(cfg)


def test_estimated_model_and_hot_path(episode):
    """Ĥa* + ĥ from one MJX RNE pass on the estimated model = pure-JAX inverse dynamics (float64);
    the estimated model of a seed is the one dynamics.perturbed draws for that seed."""
    m = episode.mj_model
    with jax.enable_x64(True):
        hat = controller.estimated_inertia(m, 0.1, 0.1, 0.1, seed=3, dtype=jnp.float64)
        mh = hat.to_mujoco(m)
    assert abs(mh.body_mass.sum() / m.body_mass.sum() - 1) < 0.1
    assert not np.allclose(mh.body_mass, m.body_mass)
    pm = dynamics.perturbed(dynamics.RigidBodyModel.from_mujoco(m), 0.1, 0.1, 0.1, seed=3)
    for a, b in ((mh.body_mass, pm.body_mass), (mh.body_ipos, pm.body_ipos),
                 (mh.body_inertia, pm.body_inertia)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=0)
    rng = np.random.default_rng(0)
    q = episode.ref.q0[100].copy()
    q[7:] += rng.normal(0, 0.05, m.nq - 7)
    v = episode.ref.dq0[100] + rng.normal(0, 0.2, m.nv)
    a = rng.normal(0, 1.0, m.nv)
    with jax.enable_x64(True):
        mx = mjx.put_model(m)
        mxh = mjx.put_model(mh)
        rb = dynamics.RigidBodyModel.from_mujoco(mh)

        @jax.jit     # one compile instead of op-by-op dispatch of every MJX op (eager: ~60 s)
        def both(q, v, a):
            d = mjx.make_data(mx).replace(qpos=q, qvel=v)
            d = mjx.fwd_velocity(mx, mjx.fwd_position(mx, d))
            return controller.estimated_rne(mxh, d, a)[0], dynamics.inverse_dynamics(rb, q, v, a)
        b, ref = both(jnp.asarray(q), jnp.asarray(v), jnp.asarray(a))
        assert b.dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(b), np.asarray(ref), rtol=1e-9, atol=1e-9)
    # and against MuJoCo C's mj_rne on the estimated model
    dc = mujoco.MjData(mh)
    dc.qpos[:], dc.qvel[:] = q, v
    mujoco.mj_forward(mh, dc)
    dc.qacc[:] = a
    out = np.zeros(mh.nv)
    mujoco.mj_rne(mh, dc, 1, out)
    np.testing.assert_allclose(np.asarray(b), out + mh.dof_armature * a, rtol=1e-8, atol=1e-8)


def test_ctc_alone_completes_the_step(trainer, episode):
    """CTC alone with the exact model and no initial deviation (the EXACT config's condition, as
    a value of the quick episode: Episode.condition) completes the step on the stance sole."""
    ep = trainer.ep
    zero = config.load("quick", EXACT)
    params = ep.condition(ep.params.nominal(), model_error=zero.model_error,
                          deviation=(np.zeros(len(ep.leg_q), np.float32),) * 2)
    # (init_scale: the size of *random* deviations, unused by a fixed one)
    same = params.replace(init_scale=episode.params.init_scale)
    for a, b in zip(jax.tree_util.tree_leaves(same), jax.tree_util.tree_leaves(episode.params)):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-6, atol=1e-9)
    st, fell, traj = trainer.evaluate(trainer.theta0, jax.random.PRNGKey(0), mode="ctc",
                                      record=True, n=1, params=params)
    traj = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], traj)
    s = env.summarize(jax.device_get(st), np.asarray(fell), ep.horizon)
    assert s["fell"] == 0
    assert bool(np.all(np.asarray(traj["live"])))
    for k in ("dzmp", "qerr_leg", "verr_leg", "tau_comp", "F"):
        assert np.all(np.isfinite(np.asarray(traj[k])))
    # the stance sole carries the robot during single support
    F = np.asarray(traj["F"])
    ssp = episode.ref.phase == 0
    total = F[ssp].sum(axis=(1, 2))
    assert abs(np.median(total) / (episode.spec.mass * 9.81) - 1) < 0.1
    assert s["joint_pos_rms_rad"] < 0.3


def test_stance_closed_form_equals_projector(episode):
    """The closed-form stance torque (6×6 solve) = the general projected form (42×42 projector and
    36×36 solve) = numpy's solution of Sᵀτ + Jcᵀλ = b with MuJoCo C's sole Jacobian (float64)."""
    m, sp = episode.mj_model, episode.spec
    rng = np.random.default_rng(1)
    q = episode.ref.q0[60].copy()
    q[7:] += rng.normal(0, 0.05, m.nq - 7)
    v = episode.ref.dq0[60] + rng.normal(0, 0.2, m.nv)
    k = episode.stance
    with jax.enable_x64(True):
        mx = mjx.put_model(m)
        mxh = mjx.put_model(episode.estimated_mj_model())
        g = controller.Gains(kp=jnp.asarray(episode.gains.kp), kv=jnp.asarray(episode.gains.kv))
        ref = tuple(jnp.asarray(x[61]) for x in (episode.ref.q0, episode.ref.dq0, episode.ref.ddq0))

        @jax.jit     # one compile instead of op-by-op dispatch of every MJX op
        def three(q, v):
            d = mjx.make_data(mx).replace(qpos=q, qvel=v)
            d = mjx.fwd_velocity(mx, mjx.fwd_position(mx, d))
            args = (sp, g, mx, mxh, d, *ref, jnp.asarray(np.eye(2)[k]))
            fast = controller.computed_torque(*args, form="projected", stance=k)
            slow = controller.computed_torque(*args, form="projected", ridge=1e-12)
            a = controller.desired_acceleration(sp, g, d.qpos, d.qvel, *ref)
            return fast, slow, controller.estimated_rne(mxh, d, a)[0]
        fast, slow, b = (np.asarray(x) for x in three(jnp.asarray(q), jnp.asarray(v)))
        assert b.dtype == np.float64
    dc = mujoco.MjData(m)
    dc.qpos[:], dc.qvel[:] = q, v
    mujoco.mj_forward(m, dc)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    site = int(sp.sole_sites[k])
    mujoco.mj_jac(m, dc, jp, jr, dc.site_xpos[site], int(sp.foot_bodies[k]))
    St = np.zeros((m.nv, m.nu))
    St[sp.joint_dof, np.arange(m.nu)] = 1.0
    x = np.linalg.solve(np.hstack([St, np.vstack([jp, jr]).T]), b)
    np.testing.assert_allclose(fast, x[:m.nu], rtol=1e-8, atol=1e-8 * np.abs(x).max())
    np.testing.assert_allclose(slow, fast, rtol=1e-5, atol=1e-5 * np.abs(fast).max())
