"""Config schema: YAML + dotted overrides, and one-line errors naming the key (exit status 2)."""
import subprocess
import sys
from pathlib import Path

import pytest

from enac_jax import config

ROOT = Path(__file__).resolve().parent.parent


def test_shipped_configs_load():
    for name in ("paper", "quick", "gpu"):
        cfg = config.load(name)
        assert cfg.gait.speed == pytest.approx(0.60)
        assert cfg.gait.step_length == pytest.approx(0.40)
    assert config.load("paper").actor.layout == "paper"
    assert config.load("paper").enac.mode == "sequential"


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


def test_cli_bad_input_exit_2_nothing_written(tmp_path):
    out = tmp_path / "run"
    cases = [
        ("train", "--config", "quick", "--out", str(out), "--set", "enac.batch_size=0"),
        ("train", "--config", "quick", "--out", str(out), "--set", "gait.sped=1"),
        ("train", "--config", str(tmp_path / "missing.yaml"), "--out", str(out)),
        ("train", "--config", "quick", "--out", str(out), "--set", "model.path=nowhere.xml"),
    ]
    for args in cases:
        r = _cli(*args)
        assert r.returncode == 2, (args, r.stderr)
        lines = [l for l in r.stderr.strip().splitlines() if not l.startswith("Failed to import")]
        assert len(lines) == 1, r.stderr
        assert r.stdout == "", r.stdout      # stdout is for results (mjx's warp notice goes to stderr)
        assert not out.exists()
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "data.txt").write_text("keep me")
    r = _cli("train", "--config", "quick", "--out", str(foreign))
    assert r.returncode == 2 and "not an enac-jax run" in r.stderr
    assert sorted(p.name for p in foreign.iterdir()) == ["data.txt"]
