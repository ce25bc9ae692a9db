"""The RBF policy in the training harness (actor.kind), the trunk push of the episode, the compare table (rollouts-to-target, ENAC/REINFORCE ratio) and the generalisation
conditions.  No MJX compile in this file (the push's effect on the motion: test_walk)."""
import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from enac_jax.studies import compare, generalise
from enac_jax import config
from enac_jax.run import trainer as train
from enac_jax.biped.episode import Episode
from overrides import SMALL_RUN, STAND_IN

OVR = SMALL_RUN


def _cfg(*extra):
    return config.load("quick", OVR + list(extra))


# --------------------------------------------------------------------------- actor.kind
@pytest.mark.parametrize("layout", ["full", "paper"])
def test_rbf_actor_parameter_count_and_outputs(layout):
    cf = _cfg(f"actor.layout={layout}")
    cr = _cfg(f"actor.layout={layout}", "actor.kind=rbf")
    _, th_f, _, _ = train.build_actor(cf)
    module, th_r, unravel, apply = train.build_actor(cr)
    # comparable size: within 15 % of the fuzzy ACTOR's (170 / 170, 62 / 70)
    assert abs(th_r.shape[0] - th_f.shape[0]) <= 0.15 * th_f.shape[0]
    assert th_r.shape[0] == {"full": 170, "paper": 70}[layout]
    assert tuple(module.input_scale) == (cr.actor.input_scale_x, cr.actor.input_scale_y)
    x = jnp.array([[0.0, 0.0], [0.01, -0.02], [0.5, 0.5], [-3.0, 1e-4]], jnp.float32)
    np.testing.assert_array_equal(np.asarray(jax.vmap(lambda z: apply(th_r, z))(x)), 0.0)
    th = th_r + 0.3 * jax.random.normal(jax.random.PRNGKey(3), th_r.shape)
    u = jax.vmap(lambda z: apply(th, z))(x)
    assert u.shape == (4, 6) and bool(jnp.all(jnp.isfinite(u)))
    assert float(jnp.max(jnp.abs(u))) > 1e-3          # the parameters reach the output
    # the ENAC score needs ∂μ/∂θ: finite, and nonzero for consequents of the active kernels
    g = jax.grad(lambda t: jnp.sum(apply(t, x[1]) ** 2))(th)
    assert bool(jnp.all(jnp.isfinite(g))) and float(jnp.linalg.norm(g)) > 0


def test_trainer_builds_the_rbf_policy():
    cfg = _cfg("actor.kind=rbf", "train.learner=pi2")
    tr = train.Trainer(cfg)
    assert tr.K == 170 and tr.theta0.shape == (170,)
    ts = tr.init_state()
    assert ts.lstate.theta.shape == (170,)
    np.testing.assert_array_equal(np.asarray(tr.unravel(tr.theta0)["params"]["consequent"]), 0.0)
    assert tr.apply(tr.theta0, jnp.array([0.01, 0.0])).shape == (6,)


def test_actor_kind_invalid_is_a_one_line_config_error():
    with pytest.raises(config.ConfigError, match=r"^actor\.kind: 'mlp' is not one of fuzzy, rbf$"):
        config.from_dict({"actor": {"kind": "mlp"}})
    with pytest.raises(config.ConfigError, match=r"^compare\.policies\[1\]"):
        config.from_dict({"compare": {"policies": ["fuzzy", "mlp"]}})
    with pytest.raises(config.ConfigError, match=r"^push\.force"):
        config.from_dict({"push": {"force": [1.0, 2.0, 3.0]}})


# --------------------------------------------------------------------------- push
def test_push_is_a_value_of_the_condition():
    """The push config becomes the condition's arrays (a world force on the base body, a window
    of control steps); the motion it causes is tested on the walk's program (test_walk)."""
    ep0 = Episode(_cfg())
    assert not np.any(np.asarray(ep0.params.push_force))       # default: no push
    assert int(ep0.params.push_window[0]) == int(ep0.params.push_window[1])
    cfg = _cfg("push.force=[40.0, 0.0]", "push.start=0.004", "push.duration=0.012")
    ep = Episode(cfg)
    xf = ep.params.push_force
    k0, k1 = (int(k) for k in ep.params.push_window)
    assert (k0, k1) == (2, 8)
    assert np.count_nonzero(np.asarray(xf)) == 1 and float(xf[ep.spec.base_body, 0]) == 40.0
    # the push is a value of the condition: the push-free episode's params with the push config
    # give the same arrays
    pushed = ep0.condition(push=cfg.push)
    np.testing.assert_array_equal(np.asarray(pushed.push_force), np.asarray(xf))
    np.testing.assert_array_equal(np.asarray(pushed.push_window), [k0, k1])


# --------------------------------------------------------------------------- compare table
def _curve(learner, seed, evals, policy="fuzzy", per_update=32, batch=None):
    n_upd = 10
    return {"learner": learner, "policy": policy, "seed": seed, "K": 170,
            "rollouts": [per_update * (u + 1) for u in range(n_upd)],
            "zmp_rms_mm": batch or [30.0] * n_upd, "return": [0.0] * n_upd,
            "fell": [1] + [0] * (n_upd - 1), "wall_s": [1.0] * n_upd,
            "eval_update": [0, 2, 4, 6, 8, 10], "eval_rollouts": [0, 64, 128, 192, 256, 320],
            "eval_zmp_rms_mm": evals, "eval_fell": [False] * 6}


def _result(curves, ctc=40.0):
    return {"ctc_only": {"zmp_rms_mm": ctc}, "target_zmp_rms_mm": ctc / 2,
            "budget": {"updates": 10, "rollouts_per_update": 32}, "curves": curves}


def test_rollouts_to_target_first_crossing():
    assert compare.rollouts_to_target([10, 20, 30, 40], [30, 20.0, 25, 5], 20.0) == 20   # ≤ counts
    assert compare.rollouts_to_target([10, 20], [30, 21], 20.0) is None
    assert compare.rollouts_to_target([10, 20], [None, 3.0], 20.0) == 20


def test_summary_table_medians_ranges_and_ratio():
    never = [40, 35, 30, 28, 25, 22]
    curves = [_curve("enac", 0, [40, 19, 15, 10, 9, 8]),       # 64
              _curve("enac", 1, [40, 30, 20, 12, 10, 9]),      # 128 (= target counts)
              _curve("enac", 2, never),                        # not reached
              _curve("reinforce", 0, [40, 30, 25, 21, 20, 18]),  # 256
              _curve("reinforce", 1, never), _curve("reinforce", 2, never)]
    rows = {r["learner"]: r for r in compare.summary_table(_result(curves))}
    e, r = rows["enac"], rows["reinforce"]
    assert e["to_target"] == [64, 128, None] and e["not_reached"] == 1
    assert e["to_target_median"] == 128 and e["to_target_range"] == (64, 128)
    assert r["to_target_median"] is None and r["to_target_range"] == (256, 256)   # 2 of 3: ∞
    assert e["final_eval_mm"][0] == pytest.approx((8 + 9 + 22) / 3)
    assert e["final_eval_mm"][1] == pytest.approx(np.std([8, 9, 22]))
    assert e["falls_train"] == 3 and e["falls_eval"] == 0 and e["budget"] == 320
    # REINFORCE's median is beyond the budget: the ratio is an upper bound 128 / 320
    assert e["ratio_vs_reinforce"] == {"value": pytest.approx(0.4), "bound": "<"}
    assert "ratio_vs_reinforce" not in r
    md = compare.summary_markdown(_result(curves))
    assert "| enac | fuzzy | 170 | 13.0 ± 6.4 |" in md and "128 [64–128]" in md
    assert "variant" not in md                     # no grid: no variant column
    assert "not reached [256–256] | 2/3 |" in md and "(fuzzy): < 0.40" in md

    # both reached: the plain ratio of the medians (ENAC 64 vs REINFORCE 256 → 0.25)
    curves2 = [_curve("enac", 0, [40, 19, 15, 10, 9, 8]),
               _curve("reinforce", 0, [40, 30, 25, 21, 20, 18])]
    rows2 = {r["learner"]: r for r in compare.summary_table(_result(curves2))}
    assert rows2["enac"]["ratio_vs_reinforce"] == {"value": 0.25, "bound": "="}
    # neither reached; the batch curve variant; policies kept apart
    curves3 = [_curve("enac", 0, never, batch=[30] * 9 + [19]), _curve("reinforce", 0, never),
               _curve("enac", 0, [40] + [10] * 5, policy="rbf")]
    rows3 = compare.summary_table(_result(curves3))
    assert rows3[0]["ratio_vs_reinforce"] == {"value": None, "bound": "n/a"}
    assert "ratio_vs_reinforce" not in rows3[2] and rows3[2]["to_target_median"] == 64
    rows3b = compare.summary_table(_result(curves3), curve="batch")
    assert rows3b[0]["to_target"] == [320]
    assert math.isclose(enac_ratio(rows3b), 320 / 320)


def enac_ratio(rows):
    return [r for r in rows if r["learner"] == "enac"][0]["ratio_vs_reinforce"]["value"]


def test_compare_resume_refuses_another_config(tmp_path):
    (tmp_path / "compare.json").write_text(json.dumps(
        {"config": config.to_dict(_cfg("gait.speed=0.5")), "curves": []}))
    with pytest.raises(config.ConfigError, match="gait"):
        compare.run_compare(_cfg(), tmp_path, seeds=1, resume=True, progress=False)
    with pytest.raises(config.ConfigError, match=r"compare\.learners\[0\]"):
        compare.run_compare(_cfg(), tmp_path / "x", learners=("ppo",), progress=False)
    assert not (tmp_path / "x").exists()


# --------------------------------------------------------------------------- generalise
def test_generalise_condition_configs():
    cfg = _cfg()
    cs = generalise.condition_configs(cfg, generalise.Settings())
    assert cs["model"].model_error.seed != cfg.model_error.seed
    assert cs["model"].model_error.mass_rel == pytest.approx(0.10)
    assert cs["push"].push.duration > 0 and cs["push"].push.force == (10.0, 5.0)
    assert (cs["gait"].gait.step_length, cs["gait"].gait.speed) != (cfg.gait.step_length, cfg.gait.speed)
    walk = cs["ten_steps"]          # one 10-step window from the training step, one IK solve
    assert (walk.gait.window_step, walk.gait.window_steps) == (cfg.gait.window_step, 10)
    assert walk.gait.n_steps == cfg.gait.window_step + 12 and walk.model_error == cfg.model_error
    with pytest.raises(config.ConfigError, match="gait.step_length"):
        generalise.condition_configs(cfg, generalise.Settings(step_length=5.0))
    s = {"episodes": 1, "fell": 0, "zmp_rms_x_mm": 3.0, "zmp_rms_y_mm": 4.0, "zmp_rms_mm": 5.0,
         "zmp_max_x_mm": 9.0, "zmp_max_y_mm": 8.0}
    md = generalise.markdown({"conditions": {"push": {"learned": s, "ctc_only": dict(s, fell=1),
                                                      "reduction_vs_ctc": 0.5}}})
    assert "| push | learned | 3.0 | 4.0 | 5.0 | 9.0 | 8.0 | 0/1 | 50 % |" in md
    assert "| push | CTC alone | 3.0 | 4.0 | 5.0 | 9.0 | 8.0 | 1/1 |  |" in md
    walked = dict(s, steps=10, steps_completed=10, fall_time_s=None)
    md = generalise.markdown({"conditions": {"ten_steps": {
        "learned": walked, "ctc_only": dict(walked, fell=1, steps_completed=4, fall_time_s=2.9),
        "reduction_vs_ctc": 0.5}}})
    assert "- ten_steps, learned: 10/10 steps completed, no fall" in md
    assert "- ten_steps, CTC alone: 4/10 steps completed, fell at 2.90 s" in md


# --------------------------------------------------------------------------- seeds as one program
def test_vmapped_seeds_equal_the_seed_by_seed_updates():
    """Three seeds of ENAC as ONE vmapped program (compare --vmap-seeds) = each seed's own update,
    twice in a row, up to float32 reassociation. The stand-in episode of test_distributed (same
    rollout signature and outputs, no MJX) keeps the compile to seconds."""
    from test_distributed import _fake_episode_cls
    cfg = config.load("quick", STAND_IN)
    ep = _fake_episode_cls()()
    tr = train.Trainer(cfg, ep)
    seeds = [0, 3, 7]
    update, evaluate, ts = compare.vmapped_seeds(tr, seeds)
    ts, m = update(ts)
    ts, m = update(ts)
    # the seed axis is the mesh axis "seeds" of a 2-D mesh (1 × 1 on one device; 4 devices:
    # tests/test_distributed.py)
    assert update.mesh.axis_names == ("seeds", "batch")
    assert update.mesh.shape["seeds"] == np.gcd(3, jax.device_count())
    assert ts.theta.sharding.spec == jax.sharding.PartitionSpec("seeds")
    for i, seed in enumerate(seeds):
        s = tr.init_state().replace(key=jax.random.PRNGKey(seed))
        s, _ = tr.update(s)
        s, mi = tr.update(s)
        np.testing.assert_allclose(np.asarray(ts.theta[i]), np.asarray(s.theta), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(np.asarray(ts.lstate.stats.A[i]), np.asarray(s.lstate.stats.A), rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(ts.key[i]), np.asarray(s.key))
        for k in ("ret", "zmp_rms_mm"):
            np.testing.assert_allclose(float(m[k][i]), float(mi[k]), rtol=1e-5)
    assert not np.allclose(np.asarray(ts.theta[0]), np.asarray(ts.theta[1]))  # seeds differ
    st, fell = evaluate(ts.theta, ts.hp)
    assert np.asarray(fell).shape == (3, 1) and len(compare._eval_rows(st, fell, ep.horizon)) == 3
    # the study's driver over the same program: curves per seed, σ = 0 evaluations before and after
    c2 = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, updates=2))
    curves = compare._run_vmapped(tr, "enac", "fuzzy", seeds, c2, eval_every=1)
    assert [c["seed"] for c in curves] == seeds and all(c["vmapped_seeds"] == 3 for c in curves)
    assert all(c["rollouts"] == [8, 16] and c["eval_update"] == [0, 1, 2] for c in curves)
    np.testing.assert_allclose(curves[1]["zmp_rms_mm"][-1], float(m["zmp_rms_mm"][1]), rtol=1e-5)


# --------------------------------------------------------------------------- configs as a sweep axis
def test_grid_variants_in_one_vmapped_program_equal_their_own_configs():
    """compare --grid: members (seed, config variant) of ONE vmapped program = a Trainer built from
    each variant's own config, stepped alone (its numbers as the program's values, train.Hyper).
    Variants change ε_KL, the post-step decay and the reward breakpoints; they must change θ."""
    from test_distributed import _fake_episode_cls
    cfg = config.load("quick", STAND_IN)
    grid = compare.parse_grid(["enac.eps_kl=0.5,0.05", "reward.x_small=0.01,0.001"])
    variants = compare.grid_variants(cfg, grid)
    assert [v for v, _ in variants] == [
        "enac.eps_kl=0.5,reward.x_small=0.01", "enac.eps_kl=0.5,reward.x_small=0.001",
        "enac.eps_kl=0.05,reward.x_small=0.01", "enac.eps_kl=0.05,reward.x_small=0.001"]
    assert variants[3][1].enac.eps_kl == 0.05 and variants[3][1].reward.x_small == 0.001
    assert variants[3][1].enac.post_step_decay == 0.5 and variants[3][1].gait == cfg.gait
    ep = _fake_episode_cls()()
    tr = train.Trainer(cfg, ep)
    seeds = [0, 0, 5, 5]
    members = [(v, train.hyper(vc)) for v, vc in variants]
    update, evaluate, ts = compare.vmapped_seeds(tr, seeds, hypers=[h for _, h in members])
    ts, m = update(ts)
    ts, m = update(ts)
    thetas = []
    for i, (seed, (_, vc)) in enumerate(zip(seeds, variants)):
        own = train.Trainer(vc, ep)                 # the variant's config, its own program
        s = own.init_state().replace(key=jax.random.PRNGKey(seed))
        s, _ = own.update(s)
        s, mi = own.update(s)
        np.testing.assert_allclose(np.asarray(ts.theta[i]), np.asarray(s.theta), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(m["ret"][i]), float(mi["ret"]), rtol=1e-5)
        thetas.append(np.asarray(s.theta))
    # same seed, other numbers: the variants are really different runs
    assert not np.allclose(thetas[0], thetas[2]) and not np.allclose(thetas[0], thetas[1])
    # the study's driver: curves labelled by variant, one table row per variant
    c2 = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, updates=1))
    curves = compare._run_vmapped(tr, "enac", "fuzzy", seeds, c2, eval_every=1, members=members)
    assert [c["variant"] for c in curves] == [v for v, _ in variants]
    res = {"ctc_only": {"zmp_rms_mm": 40.0}, "target_zmp_rms_mm": 20.0,
           "budget": {"updates": 1, "rollouts_per_update": 8}, "curves": curves}
    rows = compare.summary_table(res)
    assert [r["variant"] for r in rows] == [v for v, _ in variants] and all(r["seeds"] == 1 for r in rows)
    assert "| enac | fuzzy | enac.eps_kl=0.05,reward.x_small=0.001 | " in compare.summary_markdown(res)


def test_grid_errors_name_the_key(tmp_path):
    with pytest.raises(config.ConfigError, match=r"grid actor\.layout: not a sweepable number"):
        compare.grid_variants(_cfg(), {"actor.layout": [1.0]})
    with pytest.raises(config.ConfigError, match=r"--grid 'enac.eps_kl=a,b'"):
        compare.parse_grid(["enac.eps_kl=a,b"])
    with pytest.raises(config.ConfigError, match=r"enac\.eps_kl"):      # the config's own range check
        compare.run_compare(_cfg(), tmp_path / "g", grid={"enac.eps_kl": [-1.0]}, progress=False)
    assert not (tmp_path / "g").exists()
    # the config's own grid (compare.grid, YAML list of the same items) when none is passed
    with pytest.raises(config.ConfigError, match=r"enac\.eps_kl"):
        compare.run_compare(_cfg("compare.grid=[enac.eps_kl=-1]"), tmp_path / "h", progress=False)
    with pytest.raises(config.ConfigError, match=r"compare\.grid 'x'"):
        compare.run_compare(_cfg("compare.grid=[x]"), tmp_path / "h", progress=False)
    assert not (tmp_path / "h").exists()
    assert compare.parse_grid(_cfg("compare.grid=['enac.eps_kl=0.1,0.5']").compare.grid) == \
        {"enac.eps_kl": [0.1, 0.5]}
