"""Baseline learners (REINFORCE, PI^BB, PI²-CMA, CMA-ES; ENAC for comparison) and the RBF policy.

Every learner is checked on a task whose optimum is known in closed form:

* action space -- one-step episodes u ~ N(θ, σ²I), R = −‖u − u*‖²,
  ψ = ∇θ log π = (u − θ)/σ²: J(θ) = −‖θ − u*‖² − dσ², ∇J = −2(θ − u*);
* parameter space -- R(θ) = −(θ − θ*)ᵀ A (θ − θ*) in K = 10, from θ0 = 0, with A = I and (for
  CMA-ES) a rotated ill-conditioned A (eigenvalues 1 … 1e3).

The RBF network is compared with an independent float64 numpy implementation.  Training loops
are one ``lax.scan`` each (one compilation per learner).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from enac_jax.learn import fuzzy
from enac_jax.learn.baselines import LEARNERS, get_learner, reinforce_gradient, resolve_cfg
from enac_jax.learn.baselines.pi2 import pi2_weights
from enac_jax.learn.baselines.rbf import expected_rbf_param_count, rbf_init

# ------------------------------------------------------------------------------- action space
D_ACT = 3
SIGMA = 0.3
U_STAR = np.array([0.5, -1.0, 1.5], np.float32)


def _one_step_batch(theta, key, n):
    """ψ (n, d) and R (n,) of n one-step episodes of the Gaussian policy N(θ, σ²I)."""
    e = jax.random.normal(key, (n, D_ACT))
    u = theta + SIGMA * e
    return e / SIGMA, -jnp.sum((u - U_STAR) ** 2, axis=-1)


ACTION_CASES = {"reinforce": dict(step="fixed", alpha=0.1), "enac": dict(step="fixed", alpha=1.0)}


@pytest.fixture(scope="module")
def action_results(n=50, updates=300, seed=1):
    """Final θ of each action-space learner (one compiled program for all of them)."""
    inits = {name: get_learner(name).init(jnp.zeros(D_ACT), cfg) for name, cfg in ACTION_CASES.items()}

    def train(name, state):
        L = get_learner(name)

        def body(st, k):
            psi, R = _one_step_batch(st.theta, k, n)
            return L.update(st, psi, R, jnp.ones(n)), None

        keys = jax.random.split(jax.random.PRNGKey(seed), updates)
        return jax.lax.scan(body, state, keys)[0].theta

    out = jax.jit(lambda states: {nm: train(nm, st) for nm, st in states.items()})(inits)
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.mark.parametrize("name", sorted(ACTION_CASES))
def test_action_learners_reach_known_optimum(name, action_results):
    theta = action_results[name]
    dist0, dist = float(np.linalg.norm(U_STAR)), float(np.linalg.norm(theta - U_STAR))
    print(f"{name} {ACTION_CASES[name]}: |θ − u*| {dist0:.3f} -> {dist:.4f} ({dist0 / dist:.0f}×) "
          f"in 300 updates of 50 rollouts")
    assert np.all(np.isfinite(theta))
    assert dist < 0.15, (name, theta)


def test_reinforce_optimal_baseline_gradient_is_unbiased():
    """At N = 20000 the estimate equals the analytic gradient −2(θ − u*) within a few %."""
    theta = np.array([1.0, 0.0, 0.5], np.float32)
    rng = np.random.default_rng(0)
    e = rng.standard_normal((20000, D_ACT))
    u = theta + SIGMA * e
    psi = (e / SIGMA).astype(np.float32)
    R = (-np.sum((u - U_STAR) ** 2, axis=-1)).astype(np.float32)
    g, b = jax.jit(reinforce_gradient)(psi, R)
    g_true = -2.0 * (theta - U_STAR)
    rel = float(np.linalg.norm(np.asarray(g) - g_true) / np.linalg.norm(g_true))
    print(f"REINFORCE gradient relative error at N=20000: {rel:.4f}")
    assert rel < 0.05
    # the baseline is the closed form Σψ²R / Σψ² (float64 reference)
    b_ref = np.sum(psi.astype(np.float64) ** 2 * R[:, None], 0) / np.sum(psi.astype(np.float64) ** 2, 0)
    np.testing.assert_allclose(np.asarray(b), b_ref, rtol=1e-4)


# ------------------------------------------------------------------------------- parameter space
K_PAR = 10
THETA_STAR = (np.linspace(-1.0, 1.0, K_PAR) + 0.3).astype(np.float32)


def _rotated_ill_conditioned(K=K_PAR, cond=1e3, seed=0):
    Q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((K, K)))
    return (Q @ np.diag(np.logspace(0, np.log10(cond), K)) @ Q.T).astype(np.float32)


PARAM_CASES = {  # name: (learner, cfg, rollouts per update)
    "pi2": ("pi2", dict(sigma0=0.5, decay=0.95), 10),
    "pi2cma": ("pi2cma", dict(sigma0=0.5), 10),
    "pi2cma-diag": ("pi2cma", dict(sigma0=0.5, diagonal=True), 10),
    "cmaes": ("cmaes", dict(sigma0=0.5, population_size=10), 10),
}


@pytest.fixture(scope="module")
def param_results(updates=300, seed=1):
    """|θ − θ*| after ``updates`` for each case on the sphere and on the rotated ellipsoid.

    One compiled program for all cases (vmapped over the two quadratics)."""
    cases = {k: v for k, v in PARAM_CASES.items()}
    try:
        import evosax  # noqa: F401
    except ImportError:
        cases.pop("cmaes")
    inits = {k: get_learner(nm).init(jnp.zeros(K_PAR), cfg) for k, (nm, cfg, _) in cases.items()}
    As = jnp.stack([jnp.eye(K_PAR), jnp.asarray(_rotated_ill_conditioned())])

    def train(key_name, state, A):
        nm, _, n = cases[key_name]
        L = get_learner(nm)

        def body(st, k):
            th = L.sample(st, k, n)
            d = th - THETA_STAR
            R = -jnp.einsum("ni,ij,nj->n", d, A, d)
            return L.update(st, th, R, jnp.ones(n)), None

        keys = jax.random.split(jax.random.PRNGKey(seed), updates)
        theta = jax.lax.scan(body, state, keys)[0].theta
        return jnp.linalg.norm(theta - THETA_STAR), jnp.all(jnp.isfinite(theta))

    def run_all(states, As):
        return {k: jax.vmap(lambda A, k=k: train(k, states[k], A))(As) for k in states}

    out = jax.jit(run_all)(inits, As)
    return {k: tuple(np.asarray(x) for x in v) for k, v in out.items()}


@pytest.mark.parametrize("case", sorted(PARAM_CASES))
def test_parameter_learners_improve_100x(case, param_results):
    if case not in param_results:
        pytest.skip("evosax not installed")
    (dist, finite), dist0 = param_results[case], float(np.linalg.norm(THETA_STAR))
    for label, d in zip(("sphere", "rotated ellipsoid (cond 1e3)"), dist):
        print(f"{case} {PARAM_CASES[case][1]} on {label}: |θ − θ*| {dist0:.3f} -> {float(d):.2e} "
              f"({dist0 / float(d) if d > 0 else np.inf:.3g}×) in 300 updates of "
              f"{PARAM_CASES[case][2]}")
    assert np.all(finite)
    assert float(dist[0]) * 100 <= dist0, case                 # sphere: every learner
    if case == "cmaes":
        assert float(dist[1]) * 100 <= dist0, case             # ill-conditioned: CMA-ES


def test_pi2_weights_closed_form():
    R = np.array([-3.0, -1.0, -2.0, np.nan, -5.0], np.float32)
    mask = np.array([1, 1, 1, 0, 1], np.float32)
    w = jax.jit(pi2_weights)
    P = np.asarray(w(R, mask, 10.0))
    S = -R[[0, 1, 2, 4]].astype(np.float64)
    ref = np.exp(-10 * (S - S.min()) / (S.max() - S.min()))
    np.testing.assert_allclose(P[[0, 1, 2, 4]], ref / ref.sum(), rtol=1e-5)
    assert P[3] == 0 and abs(P.sum() - 1) < 1e-6
    # equal costs: uniform over the unmasked; nothing unmasked: all zero
    np.testing.assert_allclose(np.asarray(w(np.full(5, -1.0, np.float32), mask, 10.0)),
                               [0.25, 0.25, 0.25, 0, 0.25], rtol=1e-6)
    assert not np.any(np.asarray(w(np.full(5, np.nan, np.float32), 0 * mask, 10.0)))


# ------------------------------------------------------------------------------- NaN safety
N_NAN, K_NAN = 10, 10  # the sizes of the CMA-ES case above: its evosax set-up is reused
MASKED = np.array([2, 5])
DIAGNOSTICS = {"enac": ("w", "J", "angle"), "reinforce": ("g", "b")}  # raw estimates, may be NaN


@pytest.fixture(scope="module")
def nan_results():
    """For each learner: its initial state and the updated states of four batches (one program).

    ``nan`` / ``big``: rows 2 and 5 masked and holding NaN / huge finite values (ψ or θ_n and R);
    ``all_nan``: everything NaN and masked; ``unmasked_nan``: one unmasked NaN return.
    """
    names = sorted(LEARNERS)
    try:
        import evosax  # noqa: F401
    except ImportError:
        names.remove("cmaes")
    rng = np.random.default_rng(3)
    theta0 = np.linspace(-0.5, 0.5, K_NAN).astype(np.float32)
    mask = np.ones(N_NAN, np.float32)
    mask[MASKED] = 0
    R = rng.standard_normal(N_NAN).astype(np.float32)
    states, batches = {}, {}
    for nm in names:
        L = get_learner(nm)
        states[nm] = L.init(jnp.asarray(theta0), dict(population_size=N_NAN) if nm == "cmaes" else None)
        X = rng.standard_normal((N_NAN, K_NAN)).astype(np.float32)  # ψ_n, or ε_n of θ_n = θ0 + 0.2 ε_n
        if L.kind == "parameter":
            X = theta0 + 0.2 * X
        X_nan, R_nan, X_big, R_big = X.copy(), R.copy(), X.copy(), R.copy()
        X_nan[MASKED], R_nan[MASKED] = np.nan, np.nan
        X_big[MASKED], R_big[MASKED] = 1e3, 1e6
        R_bad = R_big.copy()
        R_bad[0] = np.nan
        batches[nm] = dict(nan=(X_nan, R_nan, mask), big=(X_big, R_big, mask),
                           all_nan=(np.full_like(X, np.nan), np.full_like(R, np.nan), 0 * mask),
                           unmasked_nan=(X_big, R_bad, mask))

    variants = list(batches[names[0]])
    stacked = {nm: tuple(np.stack([batches[nm][v][i] for v in variants]) for i in range(3))
               for nm in names}

    def run(states, stacked):  # the four batches of a learner vmapped: one update per learner
        return {nm: jax.vmap(lambda X, R, m, nm=nm: get_learner(nm).update(states[nm], X, R, m))(
            *stacked[nm]) for nm in states}

    out = jax.jit(run)(states, stacked)
    unstack = lambda tree, i: jax.tree_util.tree_map(lambda x: x[i], tree)
    return states, {nm: {v: unstack(out[nm], i) for i, v in enumerate(variants)} for nm in names}


def _leaves(s):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(s)]


@pytest.mark.parametrize("name", sorted(LEARNERS))
def test_nan_safety(name, nan_results):
    states, out = nan_results
    if name not in out:
        pytest.skip("evosax not installed")
    state, res = states[name], out[name]
    a, b = res["nan"], res["big"]
    assert bool(a.stepped) and bool(b.stepped)
    assert np.all(np.isfinite(np.asarray(a.theta)))
    assert not np.allclose(np.asarray(a.theta), np.asarray(state.theta))  # a real step was taken
    for x, y in zip(_leaves(a), _leaves(b)):  # masked rows do not matter, whatever they hold
        np.testing.assert_array_equal(x, y)
    # all-NaN and masked, or an unmasked NaN return (skipped, as enac_update does): no change
    diag = DIAGNOSTICS.get(name, ())
    core = lambda s: _leaves(s.replace(stepped=state.stepped, **{f: getattr(state, f) for f in diag}))
    for variant in ("all_nan", "unmasked_nan"):
        s = res[variant]
        assert not bool(s.stepped), variant
        np.testing.assert_array_equal(np.asarray(s.theta), np.asarray(state.theta))
        for x, y in zip(core(s), core(state)):  # the whole state, less the raw diagnostics
            np.testing.assert_array_equal(x, y)


# ------------------------------------------------------------------------------- registry
def test_registry_kinds_and_config_errors():
    assert set(LEARNERS) == {"enac", "reinforce", "pi2", "pi2cma", "cmaes"}
    kinds = {n: L.kind for n, L in LEARNERS.items()}
    assert kinds == {"enac": "action", "reinforce": "action", "pi2": "parameter",
                     "pi2cma": "parameter", "cmaes": "parameter"}
    for L in LEARNERS.values():
        assert (L.sample is None) == (L.kind == "action")
    with pytest.raises(ValueError, match="unknown config key"):
        LEARNERS["pi2"].init(jnp.zeros(3), {"eliteness": 10})
    with pytest.raises(ValueError, match="unknown learner"):
        get_learner("ppo")
    assert resolve_cfg("x", {"a": 1, "b": 2}, {"b": 3}) == {"a": 1, "b": 3}
    # equal configs give equal tree structures (states of several seeds stack and vmap)
    names = [n for n in LEARNERS if n != "cmaes"]
    try:
        import evosax  # noqa: F401
        names.append("cmaes")
    except ImportError:
        pass
    for n in names:
        s1, s2 = LEARNERS[n].init(jnp.zeros(K_PAR), None), LEARNERS[n].init(jnp.ones(K_PAR), None)
        assert jax.tree_util.tree_structure(s1) == jax.tree_util.tree_structure(s2), n


def test_cmaes_population_size_must_match():
    pytest.importorskip("evosax")
    L = LEARNERS["cmaes"]
    st = L.init(jnp.zeros(K_PAR), {"population_size": 10})
    with pytest.raises(ValueError, match="population_size=10"):
        L.sample(st, jax.random.PRNGKey(0), 7)
    assert st.population_size == 10
    from enac_jax.learn.baselines.cmaes import default_population_size
    assert default_population_size(170) == 4 + int(3 * math.log(170)) == 19


# ------------------------------------------------------------------------------- RBF policy
def _np_softplus(x):
    return np.log1p(np.exp(-np.abs(x))) + np.maximum(x, 0)


def _np_rbf(p, x, input_scale=(50.0, 50.0), torque_scale=1.0, centres=None):
    """Independent float64 reference: normalised Gaussian RBF on the 5 × 5 grid."""
    x = np.asarray(x, np.float64)
    z = x * np.asarray(input_scale)
    c = np.asarray(p["centre"] if centres is None else centres, np.float64)
    s = _np_softplus(np.asarray(p["width_raw"], np.float64))
    y = np.asarray(p["consequent"], np.float64)
    out = np.zeros(x.shape[:-1] + (y.shape[1],))
    for idx in np.ndindex(*x.shape[:-1]):
        logk = np.empty(25)
        for i in range(5):
            for j in range(5):
                logk[5 * i + j] = -0.5 * (((z[idx][0] - c[0, i]) / s[0, i]) ** 2
                                          + ((z[idx][1] - c[1, j]) / s[1, j]) ** 2)
        w = np.exp(logk - logk.max())
        out[idx] = torque_scale * (w / w.sum()) @ y
    return out


def test_rbf_actor_matches_numpy_reference_and_starts_at_zero():
    module, params = rbf_init(jax.random.PRNGKey(0), torque_scale=2.0)
    K = fuzzy.param_count(params)
    K_fuzzy = fuzzy.expected_param_count("full")
    print(f"RbfActor parameters: {K} (fuzzy ACTOR 'full': {K_fuzzy})")
    assert K == expected_rbf_param_count() == 170 == K_fuzzy
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0, 0.02, (6, 2)), [[0.1, -0.08], [0.0, 0.0]]]).astype(np.float32)
    apply = jax.jit(module.apply)
    assert np.all(np.asarray(apply(params, x)) == 0.0)       # zero consequents: no compensation
    assert jax.eval_shape(module.apply, params, x[0]).shape == (6,)
    assert jax.eval_shape(module.apply, params, x.reshape(2, 4, 2)).shape == (2, 4, 6)

    p = params["params"]
    rand = {"centre": np.asarray(p["centre"]) + rng.normal(0, 0.1, (2, 5)),
            "width_raw": rng.normal(-1.0, 0.3, (2, 5)),
            "consequent": rng.normal(0, 1, (25, 6))}
    rand = {k: v.astype(np.float32) for k, v in rand.items()}
    # x plus a point far outside the grid (every kernel underflows; log-space normalisation)
    x_far = np.concatenate([x, [[1.0, -1.0]]]).astype(np.float32)
    got = np.asarray(apply({"params": rand}, x_far))
    np.testing.assert_allclose(got, _np_rbf(rand, x_far, torque_scale=2.0), rtol=2e-5, atol=2e-5)
    # flat-θ form, as the trainer uses it, and a finite gradient far outside the grid
    theta, unravel = fuzzy.flatten_params({"params": rand})
    f = fuzzy.make_apply_fn(module, unravel)
    val, g = jax.jit(jax.value_and_grad(lambda t: jnp.sum(f(t, x_far) ** 2)))(theta)
    np.testing.assert_allclose(float(val), float(np.sum(got ** 2)), rtol=1e-5)
    assert np.all(np.isfinite(np.asarray(g)))

    fixed, fparams = rbf_init(jax.random.PRNGKey(0), learn_centres=False)
    assert fuzzy.param_count(fparams) == 160 and "centre" not in fparams["params"]
    fr = {"width_raw": rand["width_raw"], "consequent": rand["consequent"]}
    grid = np.broadcast_to(np.array([-1.0, -0.5, 0.0, 0.5, 1.0]), (2, 5))
    np.testing.assert_allclose(np.asarray(jax.jit(fixed.apply)({"params": fr}, x)),
                               _np_rbf(fr, x, centres=grid), rtol=2e-5, atol=2e-5)
