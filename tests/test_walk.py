"""`enac-jax walk` (enac_jax.studies.walk).

* Bad input, in-process: one line on stderr, exit status 2, nothing written.
* ``zmp.sole_zmp_errors`` against eq. (2) written as moments of the sensing points' offsets in
  float64 numpy (random forces, single and double support, a sole that does not carry its share).
* ``Episode.draw_model`` (``model_error.per_rollout``): each key its own estimated model within
  the configured relative errors, the world body untouched; off, the condition's own model.
* One compiled program (``--config walk``'s stabilised CTC, a 4-step window, 2 seeds, per-sample
  records): no fall, each step's single support on that step's stance sole (the stance switches
  at every lift-off), the per-sole ZMP RMS of each episode against float64 numpy eq. (2) of its
  recorded forces, the per-sole reward and ACTOR input (``reward.zmp: sole``) from the same
  forces, each seed its own model error and start, the push sweep's bisection consistent with the
  falls it saw, and after a fall every step left scored BAD (``reward.fall_penalty``).
"""
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from enac_jax import config
from enac_jax.biped import zmp
from enac_jax.studies import walk


# --------------------------------------------------------------------------- bad input
def test_walk_bad_input(cli_error, tmp_path):
    not_run = tmp_path / "not_a_run"
    not_run.mkdir()
    cases = [
        (("--controller", "sideways"), "--controller"),
        (("--controller", "learned"), "--run DIR"),
        (("--config", "quick", "--run", str(not_run)), "not both"),
        (("--run", str(tmp_path / "missing")), "no such run folder"),
        (("--run", str(not_run)), "not an enac-jax run folder"),
        (("--steps", "0"), "--steps"),
        (("--steps", str(walk.MAX_STEPS + 1)), "--steps"),
        (("--steps", "ten"), "--steps"),
        (("--seeds", "0"), "--seeds"),
        (("--seeds", "2.5"), "--seeds"),
        (("--first-seed", "-1"), "--first-seed"),
        (("--steps", "2", "--push-sweep"), "--push-sweep"),
        (("--config", "quik"), "unknown config"),
        (("--config", str(tmp_path / "none.yaml")), "not found"),
        (("--set", "gait.speed=9"), "gait.speed"),
        (("--set", "controller.contacts=reference"), "controller.dcm.cop_limit"),
        (("--set", "model.path=nowhere.xml"), "model.path"),
    ]
    for args, needle in cases:
        line = cli_error("walk", *args)
        assert needle in line, (args, line)


# --------------------------------------------------------------------------- eq. (2) per sole
def _eq2_numpy(F, F0, offsets, floor=0.25):
    """Per sole: Δ = Σ_i r_i (F_i − F0_i) / max(Fr, floor·Fr0), r_i the sensing point's offset
    from the sole centre (x forward, y left); 0 where the sole has no planned load."""
    F, F0 = np.asarray(F, np.float64), np.asarray(F0, np.float64)
    d = F - F0
    Fr, Fr0 = F.sum(-1), F0.sum(-1)
    den = np.where(Fr0 > 1e-6, np.maximum(Fr, floor * Fr0), 1.0)
    dz = np.einsum("...i,ik->...k", d, np.asarray(offsets, np.float64)) / den[..., None]
    dz = np.where((Fr0 > 1e-6)[..., None], dz, 0.0)
    w = Fr0 / np.maximum(Fr0.sum(-1, keepdims=True), 1e-12)
    return dz, w


def test_sole_zmp_errors_is_eq2_per_sole():
    rng = np.random.default_rng(3)
    off = np.array([[0.06, -0.03], [0.06, 0.03], [-0.05, -0.03], [-0.05, 0.03]])
    F = rng.uniform(0, 30, (64, 2, 4))
    F0 = rng.uniform(0, 30, (64, 2, 4))
    F0[:16, 1] = 0.0                        # single support on the right sole
    F[16:24, 0] *= 0.05                     # a sole far below its planned share
    dz, w = zmp.sole_zmp_errors(jnp.asarray(F, jnp.float32), jnp.asarray(F0, jnp.float32),
                                0.06, 0.05, 0.06)
    ref_dz, ref_w = _eq2_numpy(F, F0, off)
    np.testing.assert_allclose(np.asarray(dz), ref_dz, atol=2e-6)
    np.testing.assert_allclose(np.asarray(w), ref_w, atol=1e-6)
    assert np.all(np.asarray(dz)[:16, 1] == 0.0) and np.allclose(np.asarray(w)[:16, 0], 1.0)
    # with the measured load equal to the planned one, eq. (2) is CoP(F) − CoP(F0) on the sole
    G = F0[32:, 0] + rng.normal(0, 2, (32, 4))
    G *= (F0[32:, 0].sum(-1) / G.sum(-1))[:, None]
    dzg, _ = zmp.sole_zmp_errors(jnp.asarray(G), jnp.asarray(F0[32:, 0]), 0.06, 0.05, 0.06)
    cop = lambda f: f @ off / f.sum(-1, keepdims=True)
    np.testing.assert_allclose(np.asarray(dzg), cop(G) - cop(F0[32:, 0]), atol=2e-6)


# --------------------------------------------------------------------------- one compiled walk
STEPS, SEEDS = 4, [walk.DEFAULT_FIRST_SEED, walk.DEFAULT_FIRST_SEED + 1]


@pytest.fixture(scope="module")
def walked():
    from enac_jax.biped.episode import Episode
    from enac_jax.run.trainer import Trainer
    cfg = walk.window_config(config.load("walk", ["actor.double_support_input=soles"]),
                             "stabilised", STEPS)
    assert cfg.reward.zmp == "sole" and cfg.reward.fall_penalty
    tr = Trainer(cfg, Episode(cfg))
    params, keys = walk.seed_conditions(tr.ep, cfg, SEEDS)
    f = walk.make_program(tr, "ctc", record=True)
    run_batch = lambda p: jax.device_get(f(tr.theta0, p, keys))
    return cfg, tr, params, keys, run_batch, run_batch(params)


def test_window_config():
    cfg = config.load("quick")
    for ctl, stab in (("ctc", "none"), ("stabilised", "dcm")):
        w = walk.window_config(cfg, ctl, 12)
        assert w.controller.stabiliser == stab and w.gait.window_steps == 12
        assert w.gait.n_steps == cfg.gait.window_step + 12 + 2
    n = walk.window_config(cfg, "ctc", 3, nominal=True)
    assert n.model_error.mass_rel == n.init.joint_dev == n.init.vel_dev == 0.0
    assert walk.window_config(cfg, "ctc", walk.MAX_STEPS).gait.n_steps <= 64
    # a feedforward learned on one step and walked for several: a note; none for a run trained
    # on walking windows, for one step, or without the feedforward
    assert cfg.actor.time_basis > 0 and "actor.time_basis" in walk.feedforward_notice(cfg, 12)
    assert walk.feedforward_notice(cfg, 1) is None
    assert walk.feedforward_notice(config.load("quick", ["actor.time_basis=0"]), 12) is None
    assert walk.feedforward_notice(config.load("walk", ["actor.time_basis=8"]), 12) is None
    # a push sweep on a walk that ends soon after the push says that later falls are missed
    short = walk.push_notice(walk.PUSH_STEP + 2)
    assert short is not None and f"--steps {walk.PUSH_STEP + 1 + walk.PUSH_STEPS_AFTER}" in short
    assert walk.push_notice(walk.PUSH_STEP + 1 + walk.PUSH_STEPS_AFTER) is None


def test_stabilised_walk_and_per_sole_metric(walked):
    cfg, tr, params, keys, run_batch, out = walked
    ep = tr.ep
    ends = walk.step_ends(ep.ref)
    assert len(ends) == STEPS
    rows = walk.episode_rows(out, SEEDS, ends)
    assert [r["fell"] for r in rows] == [False, False]
    assert [r["steps_completed"] for r in rows] == [STEPS, STEPS]
    assert np.asarray(out["live"]).all()
    weight = ep.spec.mass * 9.81
    F0 = np.asarray(params.F0[0]).reshape(-1, 2, 4)
    e2_all = []                      # each episode's per-sample squared errors, for the phases
    for i, r in enumerate(rows):
        F = np.asarray(out["F"][i], np.float64)
        # each step's single support (after the lift-off) rests on that step's stance sole
        load = F.sum(axis=2)
        for a, b in zip(np.append(0, ends[:-1]), ends):
            ssp = np.arange(a, b)[ep.ref.phase[a:b] == 0][20:]
            k = ep.ref.stance[a]
            assert np.median(load[ssp, k]) > 0.9 * weight
            assert np.median(load[ssp, 1 - k]) < 0.02 * weight
        # the reported RMS is the load-weighted per-sole eq. (2) over the live samples
        dz, w = _eq2_numpy(F, F0, ep.spec.sole_offsets)
        e2 = (w[..., None] * dz ** 2).sum(axis=1)
        e2_all.append(e2)
        np.testing.assert_allclose([r["zmp_rms_x_mm"], r["zmp_rms_y_mm"]],
                                   np.sqrt(e2.mean(axis=0)) * 1e3, rtol=2e-4)
        assert 2.0 < r["zmp_rms_x_mm"] < 60.0 and r["zmp_rms_y_mm"] < 40.0   # measured ~22, ~10
        # reward.zmp sole: r = Σ_f w_f r(Δ_f), the ACTOR's input Σ_f w_f Δ_f
        from enac_jax.learn import fuzzy
        r_ref = (w * np.asarray(fuzzy.zmp_reinforcement(dz[..., 0], dz[..., 1],
                                                        tr.hp.reward))).sum(axis=1)
        np.testing.assert_allclose(np.asarray(out["r"][i]), r_ref, atol=2e-5)
        np.testing.assert_allclose(np.asarray(out["dzmp"][i]), (w[..., None] * dz).sum(axis=1),
                                   atol=2e-6)
        np.testing.assert_allclose(float(out["R"][i]), r_ref.sum(), rtol=1e-4)
        # actor.double_support_input soles: the input for a double-support step is Δx of the
        # trailing sole (the stance sole until lift-off) and Δx of the leading one on the y
        # input's scale; for a single-support step the weighted error
        nxt = np.minimum(np.arange(len(dz)) + 1, len(dz) - 1)
        trail = np.asarray(ep.params.stance)[nxt]
        t = np.arange(len(dz))
        ratio = cfg.actor.input_scale_x / cfg.actor.input_scale_y
        soles = np.stack([dz[t, trail, 0], dz[t, 1 - trail, 0] * ratio], axis=-1)
        ds = np.asarray(ep.params.phase)[nxt] == 1
        assert 0.1 < ds.mean() < 0.3
        want = np.where(ds[:, None], soles, (w[..., None] * dz).sum(axis=1))
        np.testing.assert_allclose(np.asarray(out["actor_in"][i]), want, atol=2e-6)
        # cop_rms: the combined CoP of both feet against F0's, from the same forces and points
        P = np.asarray(out["sole_pts"][i], np.float64)[..., :2].reshape(-1, 8, 2)
        Fm, F0m = F.reshape(-1, 8), F0.reshape(-1, 8).astype(np.float64)
        c = (np.einsum("tn,tnk->tk", Fm, P) / Fm.sum(1, keepdims=True)
             - np.einsum("tn,tnk->tk", F0m, P) / F0m.sum(1, keepdims=True))
        np.testing.assert_allclose([r["cop_rms_x_mm"], r["cop_rms_y_mm"]],
                                   np.sqrt((c ** 2).mean(axis=0)) * 1e3, rtol=2e-4)
    # zmp_rms_by_phase_mm: the same errors pooled over both episodes, split by the gait phase
    e2 = np.concatenate(e2_all)
    phase = np.tile(np.asarray(ep.ref.phase), len(rows))
    by = walk.phase_rms(out)
    for name, ph in (("single", 0), ("double", 1)):
        np.testing.assert_allclose(by[name], np.sqrt(e2[phase == ph].mean(axis=0)) * 1e3,
                                   rtol=2e-4)
    assert by["double_fraction"] == pytest.approx(np.mean(phase == 1))
    assert 0.1 < by["double_fraction"] < 0.3
    s = walk.summary(rows)
    assert s["episodes"] == 2 and s["fell"] == 0 and s["steps_completed_min"] == STEPS
    assert json.loads(json.dumps(s)) == s


def test_each_seed_its_own_condition(walked):
    cfg, tr, params, keys, run_batch, out = walked
    ep = tr.ep
    again, _ = walk.seed_conditions(ep, cfg, SEEDS)
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))          # reproducible
    one = lambda i: jax.tree_util.tree_map(lambda x: x[i], params)
    h0, h1 = (np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(one(i).hat)])
              for i in (0, 1))
    exact = ep.condition(model_error=dataclasses.replace(cfg.model_error, mass_rel=0.0,
                                                         com_rel=0.0, inertia_rel=0.0)).hat
    h_ex = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(exact)])
    assert not np.allclose(h0, h1) and not np.allclose(h0, h_ex)
    d0, d1 = (np.asarray(ep.initial_deviation(one(i), keys[i])[0]) for i in (0, 1))
    assert not np.allclose(d0, d1)
    assert np.abs(d0).max() <= cfg.init.joint_dev and np.abs(d0).max() > 0.3 * cfg.init.joint_dev
    assert out["sx2"][0] != out["sx2"][1]


def test_push_sweep_bisection(walked):
    cfg, tr, params, keys, run_batch, out = walked
    res = walk.push_sweep(run_batch, tr.ep, params, directions=("forward",))
    best = res["push_survived_ns"]["forward"]
    tried = res["push"]["tried"]["forward"]
    assert best % walk.PUSH_RESOLUTION == 0 and 0.0 <= best <= walk.PUSH_MAX
    for t in tried:          # every impulse tried up to the answer was survived, above it not
        assert (t["fell"] == 0) == (t["impulse_ns"] <= best), (best, tried)
    if best < walk.PUSH_MAX:
        assert any(abs(t["impulse_ns"] - best - walk.PUSH_RESOLUTION) < 1e-9 for t in tried)
    assert best >= 1.0                       # measured 2.5 N·s (seeds 10000-10003)
    # a push every seed falls from: each control step from the fall on is BAD (r = −1)
    start, stance = walk.push_window(tr.ep, walk.PUSH_STEP)
    out_y = -1.0 if stance == 0 else 1.0            # 100 N outward for 0.2 s: 20 N·s
    o = run_batch(walk.with_push(tr.ep, params, config.PushConfig(
        force=(0.0, 100.0 * out_y), start=start, duration=0.2)))
    assert np.asarray(o["fell"]).all()
    H = tr.ep.horizon
    for i in range(2):
        live, r = np.asarray(o["live"][i]), np.asarray(o["r"][i])
        n = int(live.sum())
        assert n < H - 100 and np.all(r[~live] == -1.0) and np.all(r[live] >= -1.0 - 1e-5)
        np.testing.assert_allclose(float(o["R"][i]), r[live].sum() - (H - n), rtol=1e-5)


def test_push_acts_on_the_trunk_in_its_window(walked):
    """A forward push (1 N·s over 0.1 s, the sweep's window) leaves every state before its window
    bit for bit as unpushed, changes the first step of the window, and by the window's end has
    given the pushed body (the base) a forward velocity of the order of impulse / mass."""
    cfg, tr, params, keys, run_batch, out = walked
    ep = tr.ep
    start, _ = walk.push_window(ep, walk.PUSH_STEP)
    pushed_params = walk.with_push(ep, params, config.PushConfig(
        force=(1.0 / walk.PUSH_DURATION, 0.0), start=start, duration=walk.PUSH_DURATION))
    k0, k1 = (int(k) for k in np.asarray(pushed_params.push_window[0]))
    assert k1 - k0 == round(walk.PUSH_DURATION / cfg.gait.control_dt)
    pushed = run_batch(pushed_params)
    q0, q1 = np.asarray(out["qpos"], np.float64), np.asarray(pushed["qpos"], np.float64)
    np.testing.assert_array_equal(q1[:, :k0], q0[:, :k0])
    assert np.all(np.any(q1[:, k0] != q0[:, k0], axis=-1))
    dt = cfg.gait.control_dt
    vx = lambda q: (q[:, k1 - 1, 0] - q[:, k1 - 2, 0]) / dt
    gain = vx(q1) - vx(q0)
    dv_com = 1.0 / ep.spec.mass
    assert np.all(gain > 0.25 * dv_com) and np.all(gain < 8.0 * dv_com), (gain, dv_com)


def test_draw_model_per_rollout():
    from enac_jax.biped.episode import Episode
    cfg = config.load("walk", ["gait.window_steps=1", "gait.n_steps=6"])
    ep = Episode(cfg)
    p = ep.params
    assert bool(p.hat_random)
    m = ep.mj_model
    a, b = (ep.draw_model(p, jax.random.PRNGKey(i)).hat for i in (0, 1))
    for h in (a, b):
        rel = np.asarray(h.mass) / np.where(m.body_mass > 0, m.body_mass, 1.0) - 1.0
        assert np.abs(rel[m.body_mass > 0]).max() <= cfg.model_error.mass_rel + 1e-6
        assert np.abs(rel[m.body_mass > 0]).max() > 0.5 * cfg.model_error.mass_rel
        assert float(h.mass[0]) == float(m.body_mass[0])                  # the world body
        np.testing.assert_allclose(np.asarray(h.inertia)[0], m.body_inertia[0])
    assert not np.allclose(np.asarray(a.mass), np.asarray(b.mass))
    off = p.replace(hat_random=jnp.zeros((), bool))
    same = ep.draw_model(off, jax.random.PRNGKey(0)).hat
    for x, y in zip(jax.tree_util.tree_leaves(same), jax.tree_util.tree_leaves(p.hat)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
