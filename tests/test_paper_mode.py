"""stats_recenter against a float64 numpy reference, and the parameter-exploration config keys."""
import numpy as np
import pytest

from enac_jax import config
from enac_jax.learn import enac


def test_stats_recenter_matches_shifted_rollouts():
    rng = np.random.default_rng(0)
    K, N = 7, 5
    psi = rng.normal(size=(N, K))
    R = rng.normal(size=N)
    shift = rng.normal(size=K)
    lam = 0.9
    st = enac.stats_init(K)
    for i in range(N):         # accumulated with forgetting, as the sequential mode does
        st = enac.stats_update(st, psi[i:i + 1], R[i:i + 1], forgetting=lam)
    got = enac.stats_recenter(st, shift)
    # reference: the statistics of the shifted rollouts, in float64
    wts = lam ** np.arange(N - 1, -1, -1)
    phi = np.concatenate([psi - shift, np.ones((N, 1))], axis=1)
    A = (wts[:, None] * phi).T @ phi
    b = (wts[:, None] * phi).T @ R
    np.testing.assert_allclose(np.asarray(got.A), A, rtol=2e-5, atol=2e-5)
    np.testing.assert_allclose(np.asarray(got.b), b, rtol=2e-5, atol=2e-5)
    np.testing.assert_allclose(float(got.n), wts.sum(), rtol=1e-6)
    # the critic's slope is the same (the baseline absorbs the shift) when it is well posed
    w0, J0 = enac.stats_solve(st)
    K2 = K + 3
    st2 = enac.stats_update(enac.stats_init(K), rng.normal(size=(K2, K)), rng.normal(size=K2))
    w0, J0 = enac.stats_solve(st2)
    w1, J1 = enac.stats_solve(enac.stats_recenter(st2, shift))
    np.testing.assert_allclose(np.asarray(w1), np.asarray(w0), rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(float(J1), float(J0) + float(np.dot(np.asarray(w0), shift)),
                               rtol=1e-3, atol=1e-3)


def test_parameter_exploration_keys():
    cfg = config.load("paper")
    assert cfg.enac.exploration == "parameter"
    q = config.load("gpu").enac       # the gpu config keeps the paper's SAM and old update
    assert (q.exploration, q.recenter, q.ridge_rel, q.min_episodes, q.eps_kl_decay) == \
        ("action", False, 0.0, 0.0, 1.0)
    with pytest.raises(config.ConfigError):
        config.load("gpu", ["enac.recenter=true"])


def test_enac_update_ridge_rule_gate_minimum_and_fisher():
    import jax.numpy as jnp
    rng = np.random.default_rng(3)
    K, N = 6, 4                                   # N < K + 1: the ridge rule poses the critic
    psi = rng.normal(size=(N, K)) * 20.0
    R = rng.normal(size=N)
    rho, sig = 0.3, 0.05
    opt = enac.make_optimizer("trust_region", eps_kl=4.0)
    theta = jnp.zeros(K)
    kw = dict(w_ref=jnp.zeros(K), optimizer=opt, gate_eps=np.pi, ridge_rel=rho)
    res = enac.enac_update(theta, opt.init(theta), enac.stats_init(K), psi, R,
                           fisher=np.eye(K) / sig ** 2, **kw)
    phi = np.concatenate([psi, np.ones((N, 1))], 1)
    A = phi.T @ phi
    ridge = rho * np.trace(A[:K, :K]) / K
    x = np.linalg.solve(A + ridge * np.diag([1.0] * K + [0.0]), phi.T @ R)
    np.testing.assert_allclose(np.asarray(res.w), x[:K], rtol=1e-3, atol=1e-6)
    assert bool(res.stepped)
    # exact Fisher I / σ²: the step has ‖Δθ‖ = σ · sqrt(ε_KL)
    np.testing.assert_allclose(float(jnp.linalg.norm(res.theta)), sig * 2.0, rtol=1e-4)
    shut = enac.enac_update(theta, opt.init(theta), enac.stats_init(K), psi, R, min_n=N + 1, **kw)
    assert not bool(shut.stepped)


def test_antithetic_critic_ignores_even_terms():
    """Mirrored δ: the critic's slope is the fit of the odd part of the return alone (here the
    linear term), whatever the even part (a quadratic form and a constant), as the float64
    least squares of the same ridge rule says; independent δ do not have this property."""
    import jax
    K, n, sig, rho = 5, 8, 0.1, 0.3
    d = np.asarray(enac.perturbations(jax.random.PRNGKey(0), n, (K,), sig, antithetic=True),
                   np.float64)
    np.testing.assert_array_equal(d[n // 2:], -d[:n // 2])
    rng = np.random.default_rng(1)
    g = rng.normal(size=K)
    H = rng.normal(size=(K, K))

    def critic(delta, R):
        st = enac.stats_update(enac.stats_init(K), delta / sig ** 2, R)
        A = np.asarray(st.A, np.float64)
        w, _ = enac.stats_solve(st, rho * np.trace(A[:K, :K]) / K)
        return np.asarray(w, np.float64)

    def quad(delta, H):
        return 3.0 + delta @ g + np.einsum("ni,ij,nj->n", delta, H, delta) * 50.0

    w_lin, w_quad = critic(d, quad(d, 0 * H)), critic(d, quad(d, H))
    np.testing.assert_allclose(w_quad, w_lin, rtol=1e-4, atol=1e-6)
    # float64 reference: ridge least squares of the odd part on ψ alone
    psi = d / sig ** 2
    ridge = rho * np.trace(psi.T @ psi) / K
    ref = np.linalg.solve(psi.T @ psi + ridge * np.eye(K), psi.T @ (d @ g))
    np.testing.assert_allclose(w_lin, ref, rtol=1e-4, atol=1e-7)
    d2 = np.asarray(enac.perturbations(jax.random.PRNGKey(0), n, (K,), sig), np.float64)
    assert np.abs(critic(d2, quad(d2, H)) - critic(d2, quad(d2, 0 * H))).max() > 1e-3
    with pytest.raises(config.ConfigError, match="^enac.antithetic"):
        config.load("quick", ["enac.exploration=parameter", "enac.antithetic=true",
                              "enac.batch_size=63"])


def test_sequential_pairs_mirror_consecutive_episodes():
    """The key scheme of one-episode mirrored pairs, run as the update runs it: episodes 2k and
    2k + 1 draw the same δ (and condition key), the next pair a new one."""
    import jax
    import jax.numpy as jnp
    from enac_jax.run.trainer import sequential_pair
    key, deltas, conds = jax.random.PRNGKey(4), [], []
    for u in range(6):
        nxt, k_roll, _ = jax.random.split(key, 3)
        key, first = sequential_pair(jnp.asarray(u), key, nxt)
        k_delta, k_run = jax.random.split(k_roll)
        d = enac.perturbations(k_delta, 1, (3,), 0.1)[0]
        deltas.append(np.asarray(jnp.where(first, d, -d)))
        conds.append(np.asarray(k_run))
        assert bool(first) == (u % 2 == 0)
    for k in range(3):
        np.testing.assert_array_equal(deltas[2 * k + 1], -deltas[2 * k])
        np.testing.assert_array_equal(conds[2 * k + 1], conds[2 * k])
    assert np.abs(deltas[2] - deltas[0]).min() > 0 and np.abs(deltas[4] - deltas[2]).min() > 0
