"""Config schema: YAML + dotted overrides, and one-line errors naming the key (exit status 2)."""
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from enac_jax import config

ROOT = Path(__file__).resolve().parent.parent


def test_shipped_configs_load():
    for name in ("paper", "quick", "gpu"):
        cfg = config.load(name)
        assert cfg.gait.speed == pytest.approx(0.60)
        assert cfg.gait.step_length == pytest.approx(0.40)
    assert config.load("paper").actor.layout == "paper"
    assert config.load("paper").enac.mode == "sequential"


def test_configs_by_name_or_path(tmp_path, monkeypatch):
    """A name is a packaged config; a path is a file (relative: the working folder, else the
    package folder, so the pre-packaging spelling configs/quick.yaml still works)."""
    assert config.config_names() == ["compare", "gpu", "paper", "quick", "walk"]
    packaged = config.config_path("quick")
    assert packaged == config.resource_path("configs/quick.yaml") and packaged.is_file()
    monkeypatch.chdir(tmp_path)
    assert config.config_path("configs/quick.yaml") == packaged
    assert config.load("configs/quick.yaml") == config.load("quick") == config.load(packaged)
    (tmp_path / "mine.yaml").write_text("gait: {speed: 0.5}\n")
    assert config.config_path("mine.yaml") == Path("mine.yaml")
    assert config.load("mine.yaml").gait.speed == 0.5
    with pytest.raises(config.ConfigError) as e:
        config.load("quik")
    msg = str(e.value)
    assert "\n" not in msg and "'quik'" in msg and "compare, gpu, paper, quick, walk" in msg
    with pytest.raises(config.ConfigError, match="not found"):
        config.load("nowhere/quick.yaml")


def test_model_path_default_and_old_run_folders(tmp_path, monkeypatch):
    """model.path defaults to the packaged model; a run folder written before the packaging
    (config.yaml: model.path models/mexone/scene.xml, train.eval_episodes) still loads."""
    monkeypatch.chdir(tmp_path)
    model = config.resource_path("models/mexone/scene.xml")
    assert model.is_file() and model.parent.parent.parent == Path(config.__file__).parent
    assert config.resolve_path(config.from_dict({}).model.path) == model
    old = config.to_dict(config.load("quick"))
    old["model"]["path"] = "models/mexone/scene.xml"
    old["train"]["eval_episodes"] = 4                  # retired key, nothing read it
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(old, sort_keys=False))
    cfg = config.load(tmp_path / "config.yaml")
    assert cfg == config.load("quick") and config.resolve_path(cfg.model.path) == model
    with pytest.raises(config.ConfigError, match="train.eval_episodes: unknown key"):
        config.load("quick", ["train.eval_episodes=2"])


def test_reward_defaults_are_the_configs():
    """One place for the reward numbers: fuzzy.RewardParams() is the config's reward.*."""
    from enac_jax.learn import fuzzy
    p, r = fuzzy.RewardParams(), config.from_dict({}).reward
    assert (p.x_small_end, p.x_medium_peak, p.x_huge_start, p.y_small_end, p.y_medium_peak,
            p.y_huge_start, p.good) == (r.x_small, r.x_medium, r.x_huge, r.y_small, r.y_medium,
                                        r.y_huge, r.good)


def test_bench_without_checkout_one_line(monkeypatch, capsys):
    from enac_jax import cli
    monkeypatch.setattr(config, "checkout_path", lambda rel: None)
    assert cli.main(["bench", "--batch", "4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "benchmarks/throughput.py" in err[0]


def test_dotted_override_and_types():
    cfg = config.from_dict({}, ["gait.speed=0.5", "enac.batch_size=8", "model.compensation_joints="
                                "a,b,c,d,e,f"])
    assert cfg.gait.speed == 0.5 and cfg.enac.batch_size == 8
    assert cfg.model.compensation_joints == ("a", "b", "c", "d", "e", "f")
    with pytest.raises(AttributeError):
        cfg.gait.speed = 1.0  # frozen


@pytest.mark.parametrize("data,key", [
    ({"gait": {"sped": 1}}, "gait.sped"),
    ({"enac": {"batch_size": 0}}, "enac.batch_size"),
    ({"enac": {"gamma": 1.5}}, "enac.gamma"),
    ({"enac": {"gamma": "x"}}, "enac.gamma"),
    ({"enac": {"ridge": -1.0}}, "enac.ridge"),
    ({"policy": {"sigma_min": 0.0}}, "policy.sigma_min"),
    ({"enac": {"mode": "parallel"}}, "enac.mode"),
    ({"nope": {}}, "nope"),
    ({"reward": {"x_small": 0.05}}, "reward.x_small"),
    ({"model": {"compensation_joints": []}}, "model.compensation_joints"),
    ({"model": {"compensation_joints": ["a", "a"]}}, "model.compensation_joints"),
    ({"actor": {"layout": "paper"}, "model": {"compensation_joints": ["a", "b"]}},
     "model.compensation_joints"),
    ({"enac": {"common_condition": True}}, "enac.common_condition"),
    ({"sim": {"impl": "cuda"}}, "sim.impl"),
    ({"sim": {"jacobian": "banded"}}, "sim.jacobian"),
    ({"actor": {"time_basis": 1}}, "actor.time_basis"),
    ({"actor": {"layout": "paper", "synergy": [[1.0, 0.0]] * 5}}, "actor.synergy"),
    ({"actor": {"layout": "paper", "synergy": [[1.0, 0.0]] * 5 + [[1.0]]}}, "actor.synergy"),
])
def test_errors_name_the_key(data, key):
    with pytest.raises(config.ConfigError) as e:
        config.from_dict(data)
    msg = str(e.value)
    assert msg.startswith(key) and "\n" not in msg


def test_roundtrip_and_diff(tmp_path):
    cfg = config.from_dict({}, ["gait.speed=0.55"])
    config.dump(cfg, tmp_path / "c.yaml")
    back = config.load(tmp_path / "c.yaml")
    assert back == cfg
    assert config.diff(cfg, config.from_dict({})) == ["gait.speed"]


def _cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "enac_jax.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_cli_bad_input_exit_2_nothing_written(tmp_path, cli_error):
    """Bad train input: one line, exit status 2, nothing written. One case as a real process
    (its exit status and an empty stdout: stdout is for results, mjx's warp notice goes to
    stderr); the others through cli.main in this process (the same code, no interpreter start)."""
    out = tmp_path / "run"
    r = _cli("train", "--config", "quick", "--out", str(out), "--set", "enac.batch_size=0")
    assert r.returncode == 2, r.stderr
    lines = [l for l in r.stderr.strip().splitlines() if not l.startswith("Failed to import")]
    assert len(lines) == 1 and "enac.batch_size" in lines[0], r.stderr
    assert r.stdout == "", r.stdout
    assert not out.exists()
    cases = [
        (("--set", "gait.sped=1"), "gait.sped"),
        (("--config", str(tmp_path / "missing.yaml")), "missing.yaml"),
        (("--set", "model.path=nowhere.xml"), "model.path"),
        (("--config", "quik"), "quik"),
    ]
    for args, needle in cases:
        line = cli_error("train", *(("--config", "quick") if args[0] == "--set" else ()), *args,
                         "--out", str(out))
        assert needle in line, (args, line)
        assert not out.exists()
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "data.txt").write_text("keep me")
    line = cli_error("train", "--config", "quick", "--out", str(foreign))
    assert "not an enac-jax run" in line
    assert sorted(p.name for p in foreign.iterdir()) == ["data.txt"]


def test_sim_solver_options_reach_mujoco_and_mjx():
    """sim.solver / sim.warmstart / the iteration counts set MuJoCo's options of the episode's
    model (which the MuJoCo C baseline steps) and of its MJX copy; the defaults are the MJCF's."""
    import mujoco

    from enac_jax.biped.episode import Episode
    m0 = Episode(config.load("quick")).mj_model
    assert m0.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert not m0.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_WARMSTART
    ep = Episode(config.load("quick", ["sim.solver=cg", "sim.warmstart=false",
                                       "sim.solver_iterations=3", "sim.ls_iterations=2"]))
    m = ep.mj_model
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_CG and (m.opt.iterations, m.opt.ls_iterations) == (3, 2)
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_WARMSTART
    assert int(ep.mx.opt.solver) == int(mujoco.mjtSolver.mjSOL_CG)
    assert int(ep.mx.opt.iterations) == 3 and int(ep.mx.opt.ls_iterations) == 2
    assert int(ep.mx.opt.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)
    with pytest.raises(config.ConfigError, match=r"^sim\.solver"):
        config.load("quick", ["sim.solver=pgs"])
    ms = Episode(config.load("quick", ["sim.jacobian=sparse"])).mj_model
    assert ms.opt.jacobian == mujoco.mjtJacobian.mjJAC_SPARSE
    assert m0.opt.jacobian == mujoco.mjtJacobian.mjJAC_AUTO


def test_compensation_joints_set_the_actor_outputs():
    """Ten compensation joints with layout full: ten ACTOR outputs and 20 + 25·10 parameters, plus
    ten feedforward torques per function of ``actor.time_basis``."""
    import jax.numpy as jnp

    from enac_jax.run.trainer import build_actor
    legs = [f"{s}_{j}" for s in ("right", "left")
            for j in ("hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")]
    cfg = config.load("quick", [f"model.compensation_joints=[{','.join(legs)}]"])
    _, theta0, _, apply = build_actor(cfg)
    assert theta0.shape == (270 + 10 * cfg.actor.time_basis,) and cfg.actor.time_basis > 0
    assert apply(theta0 + 0.1, jnp.asarray([0.01, -0.005])).shape == (10,)


def test_paper_layout_with_its_own_synergy():
    """actor.synergy: ten compensation joints and a 10 × 3 matrix give 12 + 25·3 parameters, and
    the ten torques are the synergy matrix times three amplitudes: they lie in its column space
    (least-squares residual at float32 rounding) and joints with equal rows get equal torques."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from enac_jax.run.trainer import build_actor
    pitch = [f"{s}_{j}" for s in ("right", "left") for j in ("hip_pitch", "knee", "ankle_pitch")]
    roll = [f"{s}_{j}" for s in ("right", "left") for j in ("hip_roll", "ankle_roll")]
    a = 6 ** -0.5
    S = np.array([[a, a, 0]] * 3 + [[a, -a, 0]] * 3 + [[0, 0, 0.5]] * 4)
    cfg = config.from_dict({"actor": {"layout": "paper", "synergy": S.tolist()},
                            "model": {"compensation_joints": pitch + roll}})
    _, theta0, _, apply = build_actor(cfg)
    assert theta0.shape == (87,)
    th = theta0 + 0.3 * jax.random.normal(jax.random.PRNGKey(1), theta0.shape)
    u = np.asarray(apply(th, jnp.asarray([0.012, -0.007])), np.float64)
    amp, *_ = np.linalg.lstsq(S, u, rcond=None)
    assert np.abs(S @ amp - u).max() < 1e-5 * max(np.abs(u).max(), 1.0)
    assert np.abs(amp).min() > 1e-3                      # all three synergies in use
    assert np.allclose(u[6:], u[6], atol=1e-6) and not np.allclose(u[:3], u[3:6], atol=1e-4)
