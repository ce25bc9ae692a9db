"""Tests of enac_jax.learn.policy (SAM, eq. (4); score of eq. (6)-(7)) against float64 numpy references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from enac_jax.learn import fuzzy, policy


def gauss_logpdf_ref(u, mean, sigma):
    u, mean, sigma = np.broadcast_arrays(
        np.asarray(u, np.float64), np.asarray(mean, np.float64), np.asarray(sigma, np.float64)
    )
    return np.sum(
        -((u - mean) ** 2) / (2.0 * sigma**2) - np.log(sigma * np.sqrt(2.0 * np.pi)), axis=-1
    )


def test_sam_sigma_formula_and_floor():
    r = np.linspace(-3.0, 3.0, 121)
    with jax.enable_x64(True):
        for scale, smin in [(1.0, 1e-3), (0.5, 0.05), (2.0, 0.3)]:
            got = np.asarray(policy.sam_sigma(r, scale, smin))
            raw = scale * (1.0 - np.exp(-np.abs(r)))  # eq. (4)
            np.testing.assert_allclose(got, np.maximum(raw, smin), rtol=1e-13, atol=0)
            above = raw > smin
            np.testing.assert_allclose(got[above], raw[above], rtol=1e-13)
            assert np.all(got[~above] == smin)
    assert float(policy.sam_sigma(0.0, 1.0, 0.02)) == pytest.approx(0.02, rel=1e-7)
    # the paper's eq. (4) with default scale for the fuzzy reward range [-1, 0]
    assert float(policy.sam_sigma(-1.0)) == pytest.approx(1 - np.exp(-1), rel=1e-6)


def test_log_prob_matches_numpy():
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        u = rng.normal(size=(50, 6))
        m = rng.normal(size=(50, 6))
        for sig in [0.3, rng.uniform(0.1, 2.0, size=(50, 1)), rng.uniform(0.1, 2.0, size=(50, 6))]:
            got = np.asarray(policy.log_prob(u, m, sig))
            assert got.shape == (50,)
            np.testing.assert_allclose(got, gauss_logpdf_ref(u, m, sig), rtol=1e-13, atol=1e-12)
        single = policy.log_prob(u[0], m[0], 0.7)
        assert np.shape(single) == ()
        np.testing.assert_allclose(float(single), gauss_logpdf_ref(u[0], m[0], 0.7), rtol=1e-13)


def _actor(layout, dtype=jnp.float64):
    module, params = fuzzy.actor_init(jax.random.PRNGKey(3), layout, param_dtype=dtype)
    theta, unravel = fuzzy.flatten_params(params)
    rng = np.random.default_rng(7)
    theta = np.asarray(theta) + 0.5 * rng.normal(size=theta.shape)
    return fuzzy.make_apply_fn(module, unravel), theta


@pytest.mark.parametrize("layout", ["full", "paper"])
def test_grad_log_prob_matches_finite_difference(layout):
    with jax.enable_x64(True):
        apply_fn, theta = _actor(layout)
        rng = np.random.default_rng(8)
        x = np.array([0.007, -0.013])
        sigma = 0.4
        eps = rng.normal(size=6)
        h = 1e-6

        @jax.jit
        def run(theta):
            u = apply_fn(theta, x) + sigma * eps
            g = policy.grad_log_prob(apply_fn, theta, x, u, sigma)

            def lp(th):
                return policy.log_prob(u, apply_fn(th, x), sigma)

            eye = jnp.eye(theta.size, dtype=theta.dtype)
            vals = jax.vmap(lp)(jnp.concatenate([theta + h * eye, theta - h * eye]))
            fd = (vals[: theta.size] - vals[theta.size :]) / (2 * h)
            return g, fd

        g, fd = (np.asarray(v) for v in run(theta))
        assert g.shape == theta.shape
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("layout", ["paper", "full"])
def test_sample_with_score_is_the_sam_action_and_its_score(layout):
    """The rollouts' sampler: u = μ + σε and its score equal grad_log_prob at that u (float64),
    and a zero noise scale gives the mean action with the same score formula."""
    with jax.enable_x64(True):
        apply_fn, theta = _actor(layout)
        rng = np.random.default_rng(3)
        theta = theta + 0.05 * jnp.asarray(rng.normal(size=theta.shape))
        x = np.array([0.011, -0.006])
        sigma, eps = 0.3, jnp.asarray(rng.normal(size=6))
        u, g = jax.jit(lambda th: policy.sample_with_score(apply_fn, th, x, sigma, eps))(theta)
        mu = np.asarray(apply_fn(theta, x))
        np.testing.assert_allclose(np.asarray(u), mu + sigma * np.asarray(eps), rtol=0, atol=1e-15)
        ref = policy.grad_log_prob(apply_fn, theta, x, u, sigma)
        np.testing.assert_allclose(np.asarray(g), np.asarray(ref), rtol=1e-9, atol=1e-12)
        u0, g0 = policy.sample_with_score(apply_fn, theta, x, sigma, eps, noise=0.0 * eps)
        np.testing.assert_allclose(np.asarray(u0), mu, rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.asarray(g0), np.asarray(g), rtol=1e-12, atol=1e-14)


def test_grad_log_prob_episode_sum_and_episode_score():
    with jax.enable_x64(True):
        apply_fn, theta = _actor("full")
        rng = np.random.default_rng(9)
        T = 7
        gamma = 0.9
        xs = rng.uniform(-0.03, 0.03, size=(T, 2))
        sig = rng.uniform(0.1, 0.5, size=(T, 1))
        noise = rng.normal(size=(T, 6))
        mask = np.ones(T, bool)
        mask[4:] = False

        @jax.jit
        def run(theta):
            us = apply_fn(theta, xs) + sig * noise
            per_step = jax.vmap(lambda x, u, s: policy.grad_log_prob(apply_fn, theta, x, u, s))(
                xs, us, sig
            )
            score = policy.episode_score(apply_fn, theta, xs, us, sig, gamma)
            summed = policy.grad_log_prob(apply_fn, theta, xs, us, sig)
            # masked steps holding NaN / inf contribute nothing
            xs_bad = jnp.asarray(xs).at[5].set(jnp.nan)
            us_bad = us.at[6].set(jnp.inf)
            score_m = policy.episode_score(apply_fn, theta, xs_bad, us_bad, sig, gamma, mask)
            return per_step, score, summed, score_m

        per_step, got, summed, got_m = (np.asarray(v) for v in run(theta))
        ref = np.sum((gamma ** np.arange(T))[:, None] * per_step, axis=0)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
        # gamma = 1: the batch call of grad_log_prob sums the steps
        np.testing.assert_allclose(summed, per_step.sum(0), rtol=1e-12, atol=1e-12)
        ref_m = np.sum((gamma ** np.arange(4))[:, None] * per_step[:4], axis=0)
        np.testing.assert_allclose(got_m, ref_m, rtol=1e-12, atol=1e-12)


def test_sample_moments():
    key = jax.random.PRNGKey(42)
    mean = jnp.array([0.5, -1.0, 0.0, 2.0, 0.1, -0.3])
    sigma = jnp.array([0.1, 0.5, 1.0, 2.0, 0.3, 0.05])
    n = 20000
    u = jax.jit(jax.vmap(lambda k: policy.sample(k, mean, sigma)))(jax.random.split(key, n))
    assert u.shape == (n, 6)
    emp_mean = np.asarray(u).mean(0)
    emp_std = np.asarray(u).std(0)
    # 5 standard errors for the mean, 3% for the std (se of std ≈ 0.5 %)
    assert np.all(np.abs(emp_mean - np.asarray(mean)) < 5 * np.asarray(sigma) / np.sqrt(n))
    np.testing.assert_allclose(emp_std, np.asarray(sigma), rtol=0.03)
    # scalar sigma broadcast
    us = policy.sample(key, mean, 0.2)
    assert us.shape == (6,)


def test_time_basis_feedforward():
    """actor.time_basis: the hat functions sum to 1 over the episode and their weighted sum is the
    piecewise-linear interpolation of the weights (against numpy's interp); the Trainer's θ0
    gains B × n zeros, its ACTOR reads only its own part; the episode's action is ACTOR +
    φ(k) W (eager, no MJX compile)."""
    from enac_jax import config
    from enac_jax.biped.episode import Episode
    from enac_jax.run.trainer import build_actor

    H, B, n = 333, 8, 6
    ks = np.arange(H)
    phi = np.asarray(jax.vmap(lambda k: policy.time_basis(k, H, B))(jnp.asarray(ks)))
    np.testing.assert_allclose(phi.sum(axis=1), 1.0, atol=1e-6)
    assert phi.min() >= 0.0 and int(np.count_nonzero(phi[100])) <= 2
    W = np.random.default_rng(0).normal(size=(B, n)).astype(np.float32)
    centres = np.linspace(0, H - 1, B)
    interp = np.stack([np.interp(ks, centres, W[:, i]) for i in range(n)], axis=1)
    np.testing.assert_allclose(phi @ W, interp, atol=1e-5)

    cfg = config.load("quick", [f"actor.time_basis={B}"])
    _, th0, _, apply = build_actor(cfg)
    _, th_plain, _, apply_plain = build_actor(config.load("quick", ["actor.time_basis=0"]))
    K0 = th_plain.shape[0]
    assert th0.shape[0] == K0 + B * n and not np.any(np.asarray(th0[K0:]))
    th = jnp.asarray(np.random.default_rng(1).normal(size=th0.shape[0]) * 0.1, jnp.float32)
    x = jnp.asarray([0.01, -0.004], jnp.float32)
    np.testing.assert_array_equal(np.asarray(apply(th, x)), np.asarray(apply_plain(th[:K0], x)))

    ep = Episode(cfg)
    assert ep.horizon == H
    toy = lambda t, x: t[:n] * x[0]
    act = ep.policy(toy)
    thw = jnp.concatenate([jnp.arange(1.0, n + 1.0), jnp.asarray(W.reshape(-1))])
    for k in (0, 57, 200, H - 1):
        np.testing.assert_allclose(np.asarray(act(ep.params, thw, x, k)),
                                   np.arange(1.0, n + 1.0) * 0.01 + interp[k], rtol=1e-5, atol=1e-6)


def test_time_basis_every_step_mirrored():
    """actor.time_basis in a multi-step window: the functions restart at each step (a step runs
    from the stance change to the next, as the window's step ends say), and on the other stance
    leg the ACTOR's input is (Δx, −Δy) and ACTOR + feedforward are swapped right_* ↔ left_*
    (against numpy's interp over each step's own samples; eager, no MJX compile)."""
    from enac_jax import config
    from enac_jax.biped.episode import Episode
    from enac_jax.studies.walk import step_ends

    B, n = 5, 6
    cfg = config.load("quick", [f"actor.time_basis={B}", "gait.window_steps=2", "gait.n_steps=7"])
    ep = Episode(cfg)
    ends = step_ends(ep.ref)
    assert len(ends) == 2 and ends[-1] == ep.horizon
    W = np.random.default_rng(2).normal(size=(B, n)).astype(np.float32)
    lin = np.arange(1.0, n + 1.0, dtype=np.float32)
    toy = lambda t, x: t[:n] * x[0] + t[n:2 * n] * x[1]
    act = ep.policy(toy)
    th = jnp.concatenate([jnp.asarray(lin), jnp.asarray(lin[::-1]), jnp.asarray(W.reshape(-1))])
    x = np.asarray([0.01, -0.004], np.float32)
    perm = np.asarray(ep.mirror_perm())
    assert sorted(perm) == list(range(n)) and np.any(perm != np.arange(n))
    for step, (k0, k1) in enumerate(zip([0, *ends[:-1]], ends)):
        centres = np.linspace(0, k1 - k0 - 1, B)
        for k in (k0, k0 + 101, k1 - 1):
            ff = np.array([np.interp(k - k0, centres, W[:, i]) for i in range(n)])
            xs = x if step == 0 else x * np.asarray([1.0, -1.0], np.float32)
            u = lin * xs[0] + lin[::-1] * xs[1] + ff
            want = u if step == 0 else u[perm]
            np.testing.assert_allclose(np.asarray(act(ep.params, th, jnp.asarray(x), k)), want,
                                       rtol=1e-5, atol=1e-6)


def test_mirror_sign_gives_the_mirror_image_motion():
    """actor.mirror with roll joints among the compensation joints: a torque on a right joint and
    mirror_sign × that torque on its left partner accelerate the free-floating robot (MuJoCo C,
    float64, off the floor, at the symmetric qpos0) into mirror images of each other under
    y → −y: the base's linear acceleration reflected (M a), its angular one as a pseudovector
    (−M ω̇); the pitch joints keep their sign, the roll joints flip it."""
    import mujoco
    from enac_jax import config
    from enac_jax.biped.episode import Episode

    joints = ["right_hip_pitch", "right_knee", "right_ankle_pitch", "left_hip_pitch", "left_knee",
              "left_ankle_pitch", "right_hip_roll", "left_hip_roll", "right_ankle_roll",
              "left_ankle_roll"]
    ep = Episode(config.load("quick", ["model.compensation_joints=[" + ", ".join(joints) + "]"]))
    perm, sign = ep.mirror_perm(), np.asarray(ep.mirror_sign())
    assert list(sign) == [1.0] * 6 + [-1.0] * 4
    m = ep.mj_model
    d = mujoco.MjData(m)
    M = np.array([1.0, -1.0, 1.0])

    def base_acc(tau_act):
        d.qpos[:] = m.qpos0
        d.qpos[2] += 1.0                                  # no contact
        d.qvel[:] = 0.0
        d.ctrl[:] = tau_act
        mujoco.mj_forward(m, d)
        return d.qacc[:3].copy(), d.qacc[3:6].copy()     # linear (world), angular (body = world)

    lin0, ang0 = base_acc(np.zeros(m.nu))
    for i in range(len(joints)):
        tau = np.zeros(m.nu)
        tau[ep.spec.comp_index[i]] = 0.5
        lin_r, ang_r = (a - b for a, b in zip(base_acc(tau), (lin0, ang0)))
        tau = np.zeros(m.nu)
        tau[ep.spec.comp_index[perm[i]]] = 0.5 * sign[i]
        lin_l, ang_l = (a - b for a, b in zip(base_acc(tau), (lin0, ang0)))
        scale = np.linalg.norm(np.concatenate([lin_r, ang_r]))
        assert scale > 1e-3, joints[i]
        np.testing.assert_allclose(lin_l, M * lin_r, atol=1e-3 * scale)
        np.testing.assert_allclose(ang_l, -M * ang_r, atol=1e-3 * scale)


def test_double_support_parameters_of_their_own():
    """actor.double_support own: in double support (params.phase 1) the ACTOR runs on θ's second
    half, in single support on its first; none: no torques in double support; both mirrored on
    the other stance leg like the shared ACTOR, the input too except double support's soles
    input (actor.double_support_input) (eager, no MJX compile)."""
    from enac_jax import config
    from enac_jax.biped.episode import Episode
    from enac_jax.run.trainer import build_actor

    n = 6
    toy = lambda t, x: t[:n] * x[0] + t[n:2 * n] * x[1]
    lin = np.arange(1.0, n + 1.0, dtype=np.float32)
    a_ss, b_ss = lin, lin[::-1]
    a_ds, b_ds = -3.0 * lin, 0.5 * lin
    x = np.asarray([0.01, -0.004], np.float32)
    for mode, inp in (("own", "mean"), ("none", "mean"), ("own", "soles")):
        cfg = config.load("quick", [f"actor.double_support={mode}", "actor.time_basis=0",
                                    f"actor.double_support_input={inp}", "reward.zmp=sole",
                                    "gait.window_steps=2", "gait.n_steps=7"])
        assert build_actor(cfg)[1].shape[0] == (340 if mode == "own" else 170)
        ep = Episode(cfg)
        act = ep.policy(toy)
        parts = [a_ss, b_ss] + ([a_ds, b_ds] if mode == "own" else [])
        th = jnp.asarray(np.concatenate(parts))
        phase, stance = np.asarray(ep.params.phase), np.asarray(ep.params.stance)
        perm, sign = ep.mirror_perm(), np.asarray(ep.mirror_sign())
        ks = [int(np.flatnonzero((phase == ph) & (stance == st))[j])
              for ph in (0, 1) for st in (0, 1) for j in (0, -1)]
        for k in ks:
            mir = stance[k] != stance[0]
            # the soles input of double support (two Δx) is not mirrored
            flip = mir and not (inp == "soles" and phase[k] == 1)
            xs = x * np.asarray([1.0, -1.0], np.float32) if flip else x
            if phase[k] == 0:
                u = a_ss * xs[0] + b_ss * xs[1]
            else:
                u = a_ds * xs[0] + b_ds * xs[1] if mode == "own" else np.zeros(n, np.float32)
            want = u[perm] * sign if mir else u
            np.testing.assert_allclose(np.asarray(act(ep.params, th, jnp.asarray(x), k)), want,
                                       rtol=1e-5, atol=1e-7)
