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
def trainer(quick_trainer):
    """The quick config's Trainer (tests/conftest.py: one per suite)."""
    return quick_trainer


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


def test_double_support_split_is_the_nearest_planned_wrench(episode):
    """Double support with the plan's split (controller.double_support_torque) = numpy's
    solution of the equality-constrained least squares min (λ−λp)ᵀW(λ−λp), Jbᵀλ = b_base (KKT,
    float64, MuJoCo C's sole Jacobians), λp each sole's F0 as a vertical force at the CoP of its
    sensing points; and with the CoP box, each ankle's torques are those of its sole's wrench
    with the CoP clamped into the box, the other joints' unchanged."""
    m, sp, ref = episode.mj_model, episode.spec, episode.ref
    ds = np.flatnonzero(np.asarray(ref.phase) == 1)
    i = int(ds[len(ds) // 2])
    rng = np.random.default_rng(2)
    q = ref.q0[i].copy()
    q[7:] += rng.normal(0, 0.03, m.nq - 7)
    v = ref.dq0[i] + rng.normal(0, 0.2, m.nv)
    F0 = np.asarray(ref.F0[i], np.float64)                       # (2, 4)
    assert np.all(F0.sum(axis=1) > 1.0)                          # both soles planned to push
    box = (np.array([-0.02, -0.015]), np.array([0.03, 0.015]))
    with jax.enable_x64(True):
        mx = mjx.put_model(m)
        mxh = mjx.put_model(episode.estimated_mj_model())
        g = controller.Gains(kp=jnp.asarray(episode.gains.kp), kv=jnp.asarray(episode.gains.kv))
        r3 = tuple(jnp.asarray(x[i]) for x in (ref.q0, ref.dq0, ref.ddq0))

        @jax.jit
        def run(q, v):
            d = mjx.make_data(mx).replace(qpos=q, qvel=v)
            d = mjx.fwd_velocity(mx, mjx.fwd_position(mx, d))
            a = controller.desired_acceleration(sp, g, d.qpos, d.qvel, *r3)
            b = controller.estimated_rne(mxh, d, a)[0]
            F = jnp.asarray(F0)
            return (b, controller.double_support_torque(sp, mx, d, b, F),
                    controller.double_support_torque(sp, mx, d, b, F, tuple(map(jnp.asarray, box))))
        b, tau, tau_box = (np.asarray(x) for x in run(jnp.asarray(q), jnp.asarray(v)))
        assert tau.dtype == np.float64
    dc = mujoco.MjData(m)
    dc.qpos[:], dc.qvel[:] = q, v
    mujoco.mj_forward(m, dc)
    J, lp, R = [], [], []
    for j in range(2):
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        site = int(sp.sole_sites[j])
        mujoco.mj_jac(m, dc, jp, jr, dc.site_xpos[site], int(sp.foot_bodies[j]))
        J.append(np.vstack([jp, jr]))
        Rj = dc.site_xmat[site].reshape(3, 3)
        R.append(Rj)
        cop = (F0[j] @ np.asarray(sp.sole_offsets)) / F0[j].sum()
        r = Rj @ np.array([cop[0], cop[1], 0.0])
        f = np.array([0.0, 0.0, F0[j].sum()])
        lp.append(np.concatenate([f, np.cross(r, f)]))
    Jc, lp = np.vstack(J), np.concatenate(lp)
    Jb = Jc[:, :6]
    W = np.diag(np.tile([1.0, 1.0, 1.0, 0.05 ** -2, 0.05 ** -2, 0.05 ** -2], 2))
    kkt = np.block([[W, Jb], [Jb.T, np.zeros((6, 6))]])
    lam = np.linalg.solve(kkt, np.concatenate([W @ lp, b[:6]]))[:12]
    dof = np.asarray(sp.joint_dof)
    want = b[dof] - Jc[:, dof].T @ lam
    scale = np.abs(want).max()
    np.testing.assert_allclose(tau, want, rtol=1e-8, atol=1e-9 * scale)
    # the CoP box: each sole's ankle pitch/roll torques from its wrench with the CoP clamped
    want_box = want.copy()
    for j in range(2):
        f, t = lam[6 * j:6 * j + 3], lam[6 * j + 3:6 * j + 6]
        cop_w = np.array([-t[1] / f[2], t[0] / f[2], 0.0])
        cl = R[j] @ np.concatenate([np.clip((R[j].T @ cop_w)[:2], *box), [(R[j].T @ cop_w)[2]]])
        lc = lam.copy()
        lc[6 * j + 3:6 * j + 6] = [cl[1] * f[2], -cl[0] * f[2], t[2]]
        ankle = np.asarray(sp.leg_index[j, 4:6])
        want_box[ankle] = (b[dof] - Jc[:, dof].T @ lc)[ankle]
    np.testing.assert_allclose(tau_box, want_box, rtol=1e-8, atol=1e-9 * scale)
    assert not np.allclose(tau_box, tau)           # the box binds at this sample
