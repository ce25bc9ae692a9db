"""Training runs: metrics, checkpoints, resume to the same result, init-from, eval and plots."""
import dataclasses
import json

import jax
import numpy as np
import pytest

from enac_jax import config
from enac_jax.run import loop as train
from enac_jax.run.evaluate import evaluate_run
from overrides import SMALL_RUN

OVR = SMALL_RUN


def _rows(run):
    rows = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines() if l.strip()]
    for r in rows:
        r.pop("wall_s")
    return rows


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    cfg = config.load("quick", OVR)
    base = tmp_path_factory.mktemp("runs")
    a = train.train(cfg, base / "a", progress=False)
    b = train.train(cfg, base / "b", progress=False, stop_after=1)   # "killed" after update 1
    with open(b / "metrics.jsonl", "a") as fh:                        # a half-written later row
        fh.write(json.dumps({"update": 1, "ret": 0.0, "wall_s": 0.0}) + "\n")
    train.train(cfg, b, resume=True, progress=False)
    return cfg, a, b


def test_run_folder_contents(runs):
    cfg, a, b = runs
    rows = _rows(a)
    assert [r["update"] for r in rows] == [0, 1, 2]
    for k in ("ret", "zmp_rms_x_mm", "zmp_rms_y_mm", "zmp_max_x_mm", "joint_pos_rms_rad",
              "joint_vel_rms_rad_s", "sigma", "w_norm", "gate_angle", "fall_fraction"):
        assert k in rows[0] and rows[0][k] is not None
    assert config.load(a / "config.yaml") == cfg
    info = json.loads((a / train.MARKER).read_text())
    assert info["seed"] == cfg.train.seed and "jax" in info["versions"]
    for f in ("fig5_return.png", "fig6_zmp_x.png", "fig7_zmp_y.png", "fig8_joint_angle_err.png",
              "fig9_joint_vel_err.png", "traces_first.npz", "traces_last.npz"):
        assert (a / f).exists(), f


def test_resume_gives_the_same_theta_and_metrics(runs):
    cfg, a, b = runs
    assert _rows(a) == _rows(b)
    _, _, ta = train.load_run(a)
    _, _, tb = train.load_run(b)
    np.testing.assert_array_equal(np.asarray(ta.theta), np.asarray(tb.theta))
    assert int(ta.update) == int(tb.update) == cfg.train.updates
    assert not np.array_equal(np.asarray(ta.theta), np.asarray(train.Trainer(cfg).theta0))


def test_resume_refuses_changed_config(runs, tmp_path, capsys):
    cfg, a, b = runs
    changed = config.load("quick", OVR + ["gait.speed=0.5"])
    with pytest.raises(config.ConfigError, match="gait.speed"):
        train.resume_config_check(a, changed, force=False)
    # force proceeds and rewrites the run's config.yaml (on a copy: run a is used below)
    (tmp_path / "config.yaml").write_bytes((a / "config.yaml").read_bytes())
    train.resume_config_check(tmp_path, changed, force=True)
    assert config.load(tmp_path / "config.yaml") == changed
    assert "gait.speed" in capsys.readouterr().err
    assert config.load(a / "config.yaml") == cfg


def test_init_from_and_eval(runs, tmp_path):
    cfg, a, b = runs
    # the same shapes and constants as run a (eps_kl baked into the update): the program is reused
    cfg1 = config.load("quick", OVR + ["train.updates=1"])
    c = train.train(cfg1, tmp_path / "c", init_from=str(a), progress=False)
    assert len(_rows(c)) == 1
    cfg_a, tr, ts = train.load_run(a)
    out = evaluate_run(cfg_a, tr, ts, n_heldout=2, heldout_model=False)
    for k in ("episodes", "fell", "zmp_rms_x_mm", "zmp_rms_y_mm", "joint_pos_rms_rad", "return"):
        assert k in out and k in out["ctc_only"]
    assert out["heldout_init"]["learned"]["episodes"] == 2


def test_program_key_shares_only_what_the_loop_reads(runs):
    """Trainers of configs that differ only in what the loop reads share the episode and the
    jitted programs (the runs above: resume and --init-from); every key the program reads
    separates them. That the shared program computes what a program of its own would is
    test_reliability's check (run_a in-process against the CLI run b, bit for bit)."""
    from enac_jax.run.trainer import Trainer, program_key
    cfg = runs[0]
    key = program_key(cfg)
    for o in ("train.seed=3", "train.updates=7", "train.checkpoint_every=4", "compare.seeds=2",
              "model_error.seed=3", "model_error.mass_rel=0.2"):
        assert program_key(config.load("quick", OVR + [o])) == key, o
    for o in ("gait.speed=0.5", "enac.batch_size=4", "enac.eps_kl=1.0", "model_error.per_rollout=true",
              "init.seed=2", "train.learner=pi2", "train.probe=true", "push.duration=0.1",
              "sim.solver_iterations=3", "reward.good=-0.4"):
        assert program_key(config.load("quick", OVR + [o])) != key, o
    a, b = Trainer(cfg), Trainer(config.load("quick", OVR + ["train.seed=5"]))
    assert a.ep is b.ep and a.update is b.update
    assert not (a.init_state().key == b.init_state().key).all()
    # another model error: the same compiled update, run on that config's estimated model
    from enac_jax.biped import controller as ctl
    me = dataclasses.replace(cfg.model_error, seed=1)
    c = Trainer(config.load("quick", OVR + ["model_error.seed=1"]))
    assert c.update.program is a.update.program and c.ep.mx is a.ep.mx and c.ep.cfg.model_error == me
    own = ctl.estimated_inertia(a.ep.mj_model, me.mass_rel, me.com_rel, me.inertia_rel, seed=1)
    for x, y in zip(jax.tree_util.tree_leaves(c.ep.params.hat), jax.tree_util.tree_leaves(own)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert a.ep.params is Trainer(cfg).ep.params              # the first config's untouched
    ts = a.init_state()
    (_, ma), (_, mc), (_, ma2) = (jax.device_get(t.update(ts)) for t in (a, c, Trainer(cfg)))
    assert ma["zmp_rms_mm"] != mc["zmp_rms_mm"]
    assert all(np.array_equal(ma[k], ma2[k]) for k in ma)
    # with the suite's compilation cache on, the update runs exported (enac_jax.run.programs);
    # a later process loads the file instead of tracing: the same update, bit for bit
    from enac_jax.run import programs
    assert programs.folder() is not None and a.update.exported
    assert any(programs.folder().glob("*.stablehlo"))
    programs._LOADED.clear()
    b = c.update
    fresh = type(b)(b.program, b.params, b.key, b.episode, b.sharding)
    _, mf = jax.device_get(fresh(ts))
    assert fresh.exported and all(np.array_equal(mc[k], mf[k]) for k in mc)


def test_train_seeds(runs, tmp_path, capsys, cli_error):
    """train --seeds 2 (seeds 0 and 1, the module runs' settings, so their programs are compiled
    already): one run folder per seed with its own learner and model error seed; the rows of seeds.json are the σ = 0 evaluation of each run (evaluate_run
    again), and the summary is their mean and sd; bad counts are refused."""
    from enac_jax import cli
    out = tmp_path / "s"
    sets = [a for o in OVR + ["train.updates=1"] for a in ("--set", o)]
    assert cli.main(["train", "--config", "quick", "--seeds", "2", "--first-seed", "0",
                     "--out", str(out), "--no-progress", *sets]) == 0
    summary = json.loads(capsys.readouterr().out)
    data = json.loads((out / "seeds.json").read_text())
    assert data["summary"] == summary and summary["seeds"] == [0, 1] and summary["n"] == 2
    for row in data["runs"]:
        cfg_k, tr, ts = train.load_run(out / f"seed-{row['seed']}")
        assert cfg_k.train.seed == cfg_k.model_error.seed == row["seed"]
        ev = evaluate_run(cfg_k, tr, ts, heldout_model=False)
        np.testing.assert_allclose(row["learned_mm"], ev["zmp_rms_mm"], rtol=1e-6)
        np.testing.assert_allclose(row["ctc_mm"], ev["ctc_only"]["zmp_rms_mm"], rtol=1e-6)
        np.testing.assert_allclose(row["ratio"], row["learned_mm"] / row["ctc_mm"], rtol=1e-12)
    ctc = [r["ctc_mm"] for r in data["runs"]]
    assert ctc[0] != ctc[1]                     # two estimated models, two CTC errors
    ratio = np.array([r["ratio"] for r in data["runs"]])
    np.testing.assert_allclose(summary["ratio_mean"], ratio.mean(), rtol=1e-12)
    np.testing.assert_allclose(summary["ratio_sd"], ratio.std(ddof=1), rtol=1e-12)
    assert summary["at_target"] == int(np.sum(ratio <= 0.5))
    assert "--seeds" in cli_error("train", "--seeds", "0")
    assert "--first-seed" in cli_error("train", "--seeds", "2", "--first-seed", "-1")
    assert cli_error("train", "--seeds", "2", "--first-seed", "2147483646").endswith(
        "must be in 0..2147483645")             # integer bounds printed as integers
