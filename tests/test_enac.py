"""Tests of enac_jax.learn.enac (eq. (5)-(10), Algorithm ENAC) against float64 numpy and closed forms."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from enac_jax.learn import enac


# jitted entry points: one compilation per shape instead of one per eager primitive
estimate = jax.jit(enac.enac_estimate, static_argnames="method")
stats_update = jax.jit(enac.stats_update)
stats_solve = jax.jit(enac.stats_solve)
gate_angle = jax.jit(enac.gate_angle)


def design(psi):
    return np.concatenate([psi, np.ones((psi.shape[0], 1))], axis=1)


# ------------------------------------------------------------------------------------------
# critic least squares
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["normal", "lstsq"])
def test_estimate_matches_numpy_lstsq_full_rank(method):
    rng = np.random.default_rng(0)
    N, K = 200, 12
    psi = rng.normal(size=(N, K)) * rng.uniform(0.5, 3.0, size=K)
    R = psi @ rng.normal(size=K) + 0.7 + 0.1 * rng.normal(size=N)
    ref = np.linalg.lstsq(design(psi), R, rcond=None)[0]
    with jax.enable_x64(True):
        w, J = estimate(psi, R, method=method)
    np.testing.assert_allclose(np.asarray(w), ref[:-1], rtol=1e-10, atol=1e-11)
    np.testing.assert_allclose(float(J), ref[-1], rtol=1e-10, atol=1e-11)
    if method == "normal":  # float32 default path: loose agreement
        w32, J32 = estimate(psi.astype(np.float32), R.astype(np.float32), method=method)
        np.testing.assert_allclose(np.asarray(w32), ref[:-1], rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize("method", ["normal", "lstsq"])
def test_estimate_ridge_does_not_touch_baseline(method):
    rng = np.random.default_rng(1)
    N, K, lam = 40, 6, 3.0
    psi = rng.normal(size=(N, K))
    R = rng.normal(size=N) + 5.0
    Phi = design(psi)
    D = np.diag(np.r_[np.ones(K), 0.0])
    ref = np.linalg.solve(Phi.T @ Phi + lam * D, Phi.T @ R)
    with jax.enable_x64(True):
        w, J = estimate(psi, R, ridge=lam, method=method)
    np.testing.assert_allclose(np.r_[np.asarray(w), float(J)], ref, rtol=1e-10, atol=1e-11)


@pytest.mark.parametrize("method", ["normal", "lstsq"])
def test_estimate_underdetermined_is_min_norm(method):
    rng = np.random.default_rng(2)
    N, K = 5, 20  # N < K + 1
    psi = rng.normal(size=(N, K))
    R = rng.normal(size=N)
    Phi = design(psi)
    ref = np.linalg.pinv(Phi) @ R  # minimum-norm least-squares solution
    with jax.enable_x64(True):
        w, J = estimate(psi, R, method=method)
    x = np.r_[np.asarray(w), float(J)]
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(Phi.T @ (Phi @ x - R), 0.0, atol=1e-10)  # normal equations
    np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-10)
    if method == "normal":  # float32: finite and close
        w32, J32 = estimate(psi.astype(np.float32), R.astype(np.float32), method=method)
        np.testing.assert_allclose(np.r_[np.asarray(w32), float(J32)], ref, rtol=1e-3, atol=1e-3)


def test_estimate_rank_deficient_psi():
    rng = np.random.default_rng(3)
    N, K = 100, 8
    psi = rng.normal(size=(N, K))
    psi[:, 5] = psi[:, 2]  # duplicated column
    psi[:, 7] = 0.0  # dead parameter
    R = rng.normal(size=N)
    Phi = design(psi)
    ref = np.linalg.pinv(Phi) @ R
    with jax.enable_x64(True):
        w, J = estimate(psi, R)
    x = np.r_[np.asarray(w), float(J)]
    np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-10)
    assert x[7] == 0.0
    np.testing.assert_allclose(x[5], x[2], rtol=1e-9)
    # empty statistics: w = 0, J = 0
    w0, J0 = stats_solve(enac.stats_init(4))
    assert np.all(np.asarray(w0) == 0.0) and float(J0) == 0.0


@pytest.mark.parametrize("method", ["normal", "lstsq"])
def test_masked_nan_rows_equal_dropping_them(method):
    rng = np.random.default_rng(4)
    N, K = 60, 7
    psi = rng.normal(size=(N, K))
    R = rng.normal(size=N)
    mask = rng.uniform(size=N) > 0.3
    psi_bad = psi.copy()
    R_bad = R.copy()
    bad = np.flatnonzero(~mask)
    psi_bad[bad[::2]] = np.nan
    psi_bad[bad[1::2], 0] = np.inf
    R_bad[bad] = np.nan
    with jax.enable_x64(True):
        w, J = estimate(psi_bad, R_bad, mask=mask.astype(np.float64), method=method)
        w_ref, J_ref = estimate(psi[mask], R[mask], method=method)
    np.testing.assert_allclose(np.asarray(w), np.asarray(w_ref), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(float(J), float(J_ref), rtol=1e-12, atol=1e-13)
    assert np.all(np.isfinite(np.asarray(w)))


def test_stats_accumulation_equals_batch_estimate():
    rng = np.random.default_rng(5)
    N, K = 90, 5
    psi = rng.normal(size=(N, K))
    R = rng.normal(size=N)
    mask = rng.uniform(size=N) > 0.2
    with jax.enable_x64(True):
        w_b, J_b = estimate(psi, R, ridge=0.1, mask=mask)
        s = enac.stats_init(K, jnp.float64)
        w1, J1 = stats_solve(stats_update(s, psi, R, mask), ridge=0.1)
        np.testing.assert_allclose(np.asarray(w_b), np.asarray(w1), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(float(J_b), float(J1), rtol=1e-13, atol=1e-15)
        # sequential single episodes (N = 1 each) give the same statistics
        for i in range(N):
            s = stats_update(s, psi[i : i + 1], R[i : i + 1], mask[i : i + 1])
        w2, J2 = stats_solve(s, ridge=0.1)
        np.testing.assert_allclose(np.asarray(w2), np.asarray(w_b), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(float(J2), float(J_b), rtol=1e-10, atol=1e-12)
        assert float(s.n) == mask.sum()
        # forgetting λ: equals weighted least squares with weights λ^age
        lam = 0.8
        s = enac.stats_init(K, jnp.float64)
        chunks = np.array_split(np.arange(N), 6)
        for idx in chunks:
            s = stats_update(s, psi[idx], R[idx], forgetting=lam)
        age = np.concatenate([np.full(len(idx), len(chunks) - 1 - c) for c, idx in enumerate(chunks)])
        sw = np.sqrt(lam**age)
        ref = np.linalg.lstsq(design(psi) * sw[:, None], R * sw, rcond=None)[0]
        w3, J3 = stats_solve(s)
        np.testing.assert_allclose(np.r_[np.asarray(w3), float(J3)], ref, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(float(s.n), np.sum(lam**age), rtol=1e-12)


def test_discounted_return():
    rng = np.random.default_rng(6)
    r = rng.normal(size=(3, 10))
    with jax.enable_x64(True):
        got = np.asarray(enac.discounted_return(r, 0.95))
        mask = np.arange(10) < 6
        got_m = np.asarray(enac.discounted_return(np.where(mask, r, np.nan), 0.95, mask))
    disc = 0.95 ** np.arange(10)
    np.testing.assert_allclose(got, r @ disc, rtol=1e-13)
    np.testing.assert_allclose(got_m, r[:, :6] @ disc[:6], rtol=1e-13)


# ------------------------------------------------------------------------------------------
# linear-Gaussian problem with a closed-form natural gradient
#   u ~ N(θ, σ² I), r(u) = −‖u − u*‖²:  ∇J = −2(θ − u*),  F = I/σ²,  F⁻¹∇J = −2σ²(θ − u*)
# ------------------------------------------------------------------------------------------
M = 4
U_STAR = np.array([0.5, -1.0, 0.25, 2.0])


def lg_batch(eps, theta, sigma):
    """One batch of one-step episodes from standard-normal draws eps (N, M) (fixed numpy seed)."""
    u = theta + sigma * eps
    psi = (u - theta) / sigma**2  # ∇θ log N(u; θ, σ² I)
    R = -jnp.sum((u - U_STAR) ** 2, axis=-1)
    return psi, R


def draws(seed, *shape):
    return np.random.default_rng(seed).standard_normal(shape).astype(np.float32)


lg_batch_jit = jax.jit(lg_batch)


def test_linear_gaussian_natural_gradient_closed_form():
    sigma = 0.3
    theta = jnp.array([1.5, 0.0, -0.5, 1.0])
    psi, R = lg_batch_jit(draws(0, 20000, M), theta, sigma)
    w, J = estimate(psi, R)
    w_true = -2 * sigma**2 * (np.asarray(theta) - U_STAR)
    err = np.linalg.norm(np.asarray(w) - w_true) / np.linalg.norm(w_true)
    assert err < 0.03, err
    # J = E[R] = −‖θ − u*‖² − Mσ²
    J_true = -np.sum((np.asarray(theta) - U_STAR) ** 2) - M * sigma**2
    assert abs(float(J) - J_true) < 0.03 * abs(J_true)
    # Fisher estimate from the statistics ≈ I / σ²
    s = stats_update(enac.stats_init(M, jnp.float32), psi, R)
    F = np.asarray(enac.fisher_from_stats(s))
    np.testing.assert_allclose(F * sigma**2, np.eye(M), atol=0.05)


# ------------------------------------------------------------------------------------------
# gate
# ------------------------------------------------------------------------------------------
def test_gate_angle_properties():
    rng = np.random.default_rng(7)
    with jax.enable_x64(True):
        for _ in range(20):
            a, b = rng.normal(size=(2, 9))
            ref = np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))
            ang = float(gate_angle(a, b))
            assert ang == pytest.approx(ref, abs=1e-10)
            assert float(gate_angle(b, a)) == pytest.approx(ang, abs=1e-14)  # symmetric
            assert float(gate_angle(3.0 * a, 0.5 * b)) == pytest.approx(ang, abs=1e-12)  # scale-free
            assert float(gate_angle(a, -b)) == pytest.approx(np.pi - ang, abs=1e-12)
        a = rng.normal(size=9)
        assert float(gate_angle(a, a)) == 0.0
        assert float(gate_angle(a, -a)) == pytest.approx(np.pi, abs=1e-12)
        # tiny angles are resolved (no arccos cancellation)
        b = a.copy()
        b[0] += 1e-9 * np.linalg.norm(a)
        assert 0 < float(gate_angle(a, b)) < 1e-8
    z = jnp.zeros(5)
    one = jnp.ones(5)
    assert float(gate_angle(z, one)) == pytest.approx(enac.ZERO_ANGLE)
    assert float(gate_angle(z, z)) == pytest.approx(enac.ZERO_ANGLE)
    assert float(gate_angle(one.at[2].set(jnp.nan), one)) == pytest.approx(enac.NONFINITE_ANGLE)
    assert float(gate_angle(one, one.at[0].set(jnp.inf))) == pytest.approx(enac.NONFINITE_ANGLE)
    # huge and tiny magnitudes: no overflow / underflow
    assert float(gate_angle(1e30 * one, 1e-30 * one)) == pytest.approx(0.0, abs=1e-6)
    assert bool(enac.gate_open(0.1, 0.2)) and not bool(enac.gate_open(0.3, 0.2))
    assert bool(enac.gate_open(gate_angle(one, -one), np.pi))  # ε = π: always open


# ------------------------------------------------------------------------------------------
# optimizer
# ------------------------------------------------------------------------------------------
def test_optimizer_modes_step_sizes():
    w = jnp.array([1.0, -2.0, 0.5])
    theta = jnp.zeros(3)
    F = jnp.diag(jnp.array([2.0, 1.0, 4.0]))
    # fixed: θ + α w
    opt = enac.make_optimizer("fixed", alpha=0.3)
    upd, _ = opt.update(-w, opt.init(theta), theta, fisher=F)
    np.testing.assert_allclose(np.asarray(optax.apply_updates(theta, upd)), 0.3 * np.asarray(w), rtol=1e-6)
    # trust region: α = sqrt(ε / wᵀFw), so (αw)ᵀ F (αw) = ε
    eps = 0.05
    opt = enac.make_optimizer("trust_region", alpha=123.0, eps_kl=eps)
    upd, _ = opt.update(-w, opt.init(theta), theta, fisher=F)
    step = np.asarray(optax.apply_updates(theta, upd))
    wn = np.asarray(w)
    alpha = np.sqrt(eps / (wn @ np.asarray(F) @ wn))
    np.testing.assert_allclose(step, alpha * wn, rtol=1e-6)
    assert step @ np.asarray(F) @ step == pytest.approx(eps, rel=1e-5)
    # no curvature information: no step
    upd0, _ = opt.update(-w, opt.init(theta), theta, fisher=jnp.zeros((3, 3)))
    assert np.all(np.asarray(upd0) == 0.0)
    # schedule: exponential decay over steps taken
    opt = enac.make_optimizer(
        "schedule", alpha=1.0, schedule={"type": "exponential_decay", "transition_steps": 1, "decay_rate": 0.5}
    )
    st = opt.init(theta)
    sizes = []
    for _ in range(3):
        upd, st = opt.update(-w, st, theta)
        sizes.append(float(np.asarray(optax.apply_updates(theta, upd))[0] / wn[0]))
    np.testing.assert_allclose(sizes, [1.0, 0.5, 0.25], rtol=1e-6)
    sched = enac.make_schedule({"kind": "exponential", "decay": 0.98}, alpha=0.1)  # short form
    np.testing.assert_allclose([float(sched(i)) for i in (0, 1, 5)], 0.1 * 0.98 ** np.array([0, 1, 5]), rtol=1e-6)
    # clipping of ‖Δθ‖
    opt = enac.make_optimizer("fixed", alpha=10.0, max_norm=0.1)
    upd, _ = opt.update(-w, opt.init(theta), theta)
    assert np.linalg.norm(np.asarray(upd)) == pytest.approx(0.1, rel=1e-5)
    opt = enac.make_optimizer("fixed", alpha=10.0, max_norm=0.0)  # max_norm ≤ 0: no clipping
    upd, _ = opt.update(-w, opt.init(theta), theta)
    np.testing.assert_allclose(np.asarray(upd), 10.0 * np.asarray(w), rtol=1e-6)
    with pytest.raises(ValueError, match="mode"):
        enac.make_optimizer("adam")
    with pytest.raises(ValueError, match="eps_kl"):
        enac.make_optimizer("trust_region")


# ------------------------------------------------------------------------------------------
# enac_update: the Algorithm
# ------------------------------------------------------------------------------------------
def run_training(optimizer, n_updates, batch, sigma, gate_eps, theta0, seed=0, forgetting=1.0):
    K = theta0.shape[0]
    noise = draws(seed, n_updates, batch, K)
    update = functools.partial(
        enac.enac_update, ridge=0.0, forgetting=forgetting, gate_eps=gate_eps, optimizer=optimizer
    )

    def body(carry, eps):
        theta, opt_state, stats, w_ref = carry
        psi, R = lg_batch(eps, theta, sigma)
        out = update(theta, opt_state, stats, psi, R, None, w_ref=w_ref)
        return (out.theta, out.opt_state, out.stats, out.w_ref), (out.stepped, out.angle)

    @jax.jit
    def train(theta0, noise):
        carry = (theta0, optimizer.init(theta0), enac.stats_init(K, theta0.dtype), jnp.zeros(K))
        return jax.lax.scan(body, carry, noise)

    return train(theta0, noise)


def test_enac_update_converges_fixed_alpha_with_gate():
    theta0 = jnp.array([2.0, 1.0, -1.5, 0.0])
    sigma = 0.5
    (theta, _, _, _), (stepped, angle) = run_training(
        enac.make_optimizer("fixed", alpha=0.4), 300, 64, sigma, 0.5, theta0
    )
    assert not bool(stepped[0])  # w_ref = 0 → angle π/2 > ε: first call only evaluates
    assert float(angle[0]) == pytest.approx(np.pi / 2)
    assert int(stepped.sum()) > 50
    assert np.all(np.isfinite(np.asarray(angle)))
    err0 = np.linalg.norm(np.asarray(theta0) - U_STAR)
    err = np.linalg.norm(np.asarray(theta) - U_STAR)
    assert err < 0.1 * err0, (err, err0)


def test_enac_update_converges_trust_region():
    theta0 = jnp.array([2.0, 1.0, -1.5, 0.0])
    sigma = 0.5
    (theta, _, _, _), (stepped, _) = run_training(
        enac.make_optimizer("trust_region", eps_kl=0.01), 300, 256, sigma, np.pi, theta0
    )
    assert bool(np.all(np.asarray(stepped)))  # ε = π: every update steps
    err0 = np.linalg.norm(np.asarray(theta0) - U_STAR)
    err = np.linalg.norm(np.asarray(theta) - U_STAR)
    assert err < 0.1 * err0, (err, err0)


def test_enac_update_sequential_mode_single_episodes():
    """N = 1 per call, statistics accumulated until the gate opens (same function)."""
    theta0 = jnp.array([1.0, 0.0, 0.0, 1.0])
    sigma = 0.5
    (theta, _, _, _), (stepped, _) = run_training(
        enac.make_optimizer("fixed", alpha=0.2), 1000, 1, sigma, 0.05, theta0, seed=3
    )
    assert 0 < int(stepped.sum()) < 1000
    err0 = np.linalg.norm(np.asarray(theta0) - U_STAR)
    err = np.linalg.norm(np.asarray(theta) - U_STAR)
    assert err < 0.3 * err0, (err, err0)


def test_enac_update_step_semantics():
    K = M
    theta = jnp.array([1.0, 1.0, 1.0, 1.0])
    opt = enac.make_optimizer("fixed", alpha=0.1)
    psi, R = lg_batch_jit(draws(1, 128, M), theta, 0.5)
    st0 = enac.stats_init(K, jnp.float32)
    f = jax.jit(functools.partial(enac.enac_update, ridge=0.0, forgetting=1.0, optimizer=opt))
    out = f(theta, opt.init(theta), st0, psi, R, None, gate_eps=np.pi, w_ref=jnp.zeros(K))
    w_direct, J_direct = estimate(psi, R)
    np.testing.assert_allclose(np.asarray(out.w), np.asarray(w_direct), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(out.theta), np.asarray(theta + 0.1 * w_direct), rtol=1e-5)
    assert bool(out.stepped)
    assert float(out.stats.n) == 0.0 and np.all(np.asarray(out.stats.A) == 0)  # reset after step
    np.testing.assert_array_equal(np.asarray(out.w_ref), np.asarray(out.w))
    # closed gate: θ unchanged, statistics kept, w_ref updated
    out2 = f(theta, opt.init(theta), st0, psi, R, None, gate_eps=0.0, w_ref=-out.w)
    assert not bool(out2.stepped)
    np.testing.assert_array_equal(np.asarray(out2.theta), np.asarray(theta))
    assert float(out2.stats.n) == 128.0
    np.testing.assert_array_equal(np.asarray(out2.w_ref), np.asarray(out2.w))
    assert float(out2.angle) == pytest.approx(np.pi, abs=1e-3)


def test_nan_injection_never_reaches_theta():
    K = M
    theta = jnp.array([1.0, -1.0, 0.5, 0.0])
    opt = enac.make_optimizer("trust_region", eps_kl=0.01)
    opt_state = opt.init(theta)
    f = jax.jit(
        functools.partial(enac.enac_update, ridge=0.0, forgetting=1.0, gate_eps=np.pi, optimizer=opt)
    )
    psi, R = (np.asarray(v) for v in lg_batch_jit(draws(2, 64, M), theta, 0.5))
    mask = np.ones(64, bool)
    mask[::3] = False
    psi_bad = psi.copy()
    psi_bad[::3] = np.nan
    R_bad = R.copy()
    R_bad[::3] = np.nan
    R_bad[3::6] = np.inf
    st0 = enac.stats_init(K, jnp.float32)
    w_ref = jnp.zeros(K)
    out = f(theta, opt_state, st0, psi_bad, R_bad, mask, w_ref=w_ref)
    clean = f(theta, opt_state, st0, psi, R, mask, w_ref=w_ref)  # same rows, no NaN
    assert bool(out.stepped)
    assert np.all(np.isfinite(np.asarray(out.theta)))
    np.testing.assert_allclose(np.asarray(out.theta), np.asarray(clean.theta), rtol=1e-5, atol=1e-6)
    # a fully-NaN unmasked batch: the step is skipped, nothing changes, nothing is NaN
    all_rows = np.ones(64, bool)
    st1 = stats_update(st0, psi, R, all_rows)  # some accumulated statistics
    w_prev = jnp.array([0.1, 0.2, 0.3, 0.4])
    nan_psi = np.full_like(psi, np.nan)
    nan_R = np.full_like(R, np.nan)
    out = f(theta, opt_state, st1, nan_psi, nan_R, all_rows, w_ref=w_prev)
    assert not bool(out.stepped)
    np.testing.assert_array_equal(np.asarray(out.theta), np.asarray(theta))
    np.testing.assert_array_equal(np.asarray(out.stats.A), np.asarray(st1.A))
    np.testing.assert_array_equal(np.asarray(out.stats.b), np.asarray(st1.b))
    assert float(out.stats.n) == float(st1.n)
    np.testing.assert_array_equal(np.asarray(out.w_ref), np.asarray(w_prev))
    assert np.isfinite(float(out.angle))
    for leaf in jax.tree_util.tree_leaves(out.opt_state):
        assert np.all(np.isfinite(np.asarray(leaf)))
    # same with an unmasked inf in the returns only
    R_inf = R.copy()
    R_inf[5] = np.inf
    out = f(theta, opt_state, st1, psi, R_inf, all_rows, w_ref=w_prev)
    assert not bool(out.stepped)
    np.testing.assert_array_equal(np.asarray(out.theta), np.asarray(theta))
