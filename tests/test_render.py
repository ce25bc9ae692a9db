"""`enac-jax render` and `enac-jax report`.

* A small render (96×72, the first 4 frames) through the CLI, in a subprocess: MuJoCo picks its
  OpenGL backend when it is first imported, and the CLI chooses it (EGL, else OSMesa) before
  that. Its rollout is the call of ``run.evaluate.ctc_summary`` (``mode="ctc", record=True,
  n=1`` on the quick config), so the compiled program comes from the suite's persistent cache
  when test_install's ``eval --config quick --controller ctc`` (or this test) built it. The
  test needs headless OpenGL (EGL or OSMesa: docs/render.md); it fails rather than skips
  without it, since CI has EGL and Mesa.
* The video writer on synthetic frames (MP4 and GIF), frame selection, the hull of the sole
  points.
* Bad input of both commands, in-process: one line on stderr, exit status 2, nothing written.
* The report of a run folder made from files alone: it parses as HTML and every image or video
  it names is an embedded data URI.
"""
import base64
import json
import os
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import jax
# imported first, so that the in-process CLI calls below leave this process's OpenGL
# backend as it is (video.select_gl chooses one only before mujoco is imported)
import mujoco  # noqa: F401
import numpy as np
import pytest

from enac_jax import cli, config
from enac_jax.report import video
from procenv import child_env

ROOT = Path(__file__).resolve().parent.parent


def _read_frames(path):
    import imageio.v2 as iio
    r = iio.get_reader(str(path))
    try:
        return [np.asarray(f) for f in r]
    finally:
        r.close()


@pytest.fixture(scope="module")
def small_render(tmp_path_factory):
    out = tmp_path_factory.mktemp("render") / "small.mp4"
    r = subprocess.run([sys.executable, "-m", "enac_jax.cli", "render", "--config", "quick",
                        "--controller", "ctc", "--size", "96x72", "--fps", "10", "--speed", "1",
                        "--frames", "4", "--no-progress", "--out", str(out)],
                       cwd=ROOT, env=child_env(), capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip() == str(out)
    return out


def test_small_render(small_render):
    frames = _read_frames(small_render)
    # 4 frames asked for; the step (333 samples of 2 ms) at 10 fps and real time has 6
    assert len(frames) == 4
    assert all(f.shape == (72, 96, 3) for f in frames)
    assert min(float(f.std()) for f in frames) > 10.0, "a blank frame"
    # the robot moves (and the tracking camera with it): the scene below the time label changes
    body = [f[16:].astype(float) for f in frames]
    diffs = [float(np.abs(b - a).mean()) for a, b in zip(body, body[1:])]
    assert min(diffs) > 1.0, diffs
    assert not any(p.name.startswith(".") for p in small_render.parent.iterdir())


def test_frame_indices():
    # one step of 333 samples at 2 ms: 0.666 s; ×0.25 at 30 fps is 79 frames
    idx = video.frame_indices(333, 0.002, 30, 0.25)
    assert len(idx) == 79 and idx[0] == 0 and idx[-1] <= 332
    assert np.all(np.diff(idx) > 0)
    assert len(video.frame_indices(333, 0.002, 10, 1.0)) == 6
    assert len(video.frame_indices(333, 0.002, 30, 0.25, frames=5)) == 5


def test_convex_hull():
    sq = [(0, 0), (1, 0), (1, 1), (0, 1), (0.5, 0.5), (0.2, 0.9)]
    hull = video.convex_hull(np.array(sq, float))
    assert sorted(hull) == [(0, 0), (0, 1), (1, 0), (1, 1)]


@pytest.mark.parametrize("ext", [".mp4", ".gif"])
def test_write_video(tmp_path, ext):
    frames = [np.zeros((32, 48, 3), np.uint8) for _ in range(5)]
    for k, f in enumerate(frames):                 # a bar moving across a grey field
        f[:] = 90
        f[:, 8 * k:8 * k + 8] = (250, 120, 20)
    out = tmp_path / f"v{ext}"
    assert video.write_video(out, iter(frames), fps=10, total=5, progress=False) == 5
    back = _read_frames(out)
    assert len(back) == 5 and back[0].shape[:2] == (32, 48)
    assert [p.name for p in tmp_path.iterdir()] == [out.name]      # no temporary file left


def _unwritable_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    if os.access(ro, os.W_OK):         # root: permissions do not stop it; procfs does
        ro.chmod(0o755)
        ro.rmdir()
        return Path("/proc")
    return ro


def test_render_bad_input(cli_error, tmp_path):
    out = str(tmp_path / "x.mp4")
    not_run = tmp_path / "not_a_run"
    not_run.mkdir()
    ro = _unwritable_folder(tmp_path)
    cases = [
        (("--run", str(tmp_path / "missing"), "--out", out), "no such run folder"),
        (("--run", str(not_run), "--out", out), "not an enac-jax run folder"),
        (("--config", "quick", "--controller", "stabilised", "--set",
          "controller.contacts=reference", "--out", out), "controller.dcm.cop_limit"),
        (("--config", "quick", "--controller", "sideways", "--out", out), "--controller"),
        (("--config", "quick", "--size", "640", "--out", out), "--size"),
        (("--config", "quick", "--size", "641x480", "--out", out), "even"),
        (("--config", "quick", "--size", "8x8", "--out", out), "--size"),
        (("--config", "quick", "--fps", "0", "--out", out), "--fps"),
        (("--config", "quick", "--fps", "fast", "--out", out), "--fps"),
        (("--config", "quick", "--out", str(tmp_path / "nowhere" / "x.mp4")), "does not exist"),
        (("--config", "quick", "--out", str(ro / "x.mp4")), "not writable"),
        (("--config", "quick", "--out", str(tmp_path / "x.avi")), "extension"),
        (("--config", "quick"), "--out"),
        (("--config", "quik", "--out", out), "unknown config"),
        (("--config", "quick", "--steps", "0", "--out", out), "--steps"),
        (("--config", "quick", "--set", "gait.speed=9", "--out", out), "gait.speed"),
        (("--out", out), "--run DIR or --config"),
    ]
    for args, needle in cases:
        line = cli_error("render", *args)
        assert needle in line, (args, line)


# --------------------------------------------------------------------------- report
def _summary(rms):
    return {"episodes": 1, "fell": 0, "zmp_rms_x_mm": rms * 0.8, "zmp_rms_y_mm": rms * 0.6,
            "zmp_rms_mm": rms, "zmp_max_x_mm": 3 * rms, "zmp_max_y_mm": 2 * rms,
            "zmp_inside_fraction": 1.0, "joint_pos_rms_rad": 0.01, "joint_vel_rms_rad_s": 0.1,
            "return": -50.0}


@pytest.fixture
def run_folder(tmp_path):
    """A run folder from its files alone (no training): marker, config, metrics, traces, the
    eval and generalise JSON, no figures (the report redraws them)."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "enac_run.json").write_text(json.dumps({"seed": 0, "versions": {"jax": jax.__version__},
                                                   "device": "cpu", "started": "2026-12-16"}))
    config.dump(config.load("quick"), run / "config.yaml")
    rows = [dict(update=u, episodes=64 * (u + 1), ret=-100.0 + 10 * u, zmp_rms_mm=60.0 - 5 * u,
                 zmp_rms_x_mm=50.0 - 4 * u, zmp_rms_y_mm=25.0 - u, fell=0, wall_s=3.0)
            for u in range(3)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    T = 20
    np.savez(run / "traces_first.npz", dt=0.002, dzmp=np.zeros((T, 2)), qerr_pos=np.zeros((T, 6)),
             verr_comp=np.zeros((T, 6)))
    ev = dict(_summary(30.0), ctc_only=_summary(60.0), reduction_vs_ctc=0.5,
              heldout_init={"learned": _summary(35.0), "ctc_only": _summary(55.0)})
    (run / "eval.json").write_text(json.dumps(ev))
    gen = {"settings": {}, "conditions": {
        "nominal": {"learned": _summary(30.0), "ctc_only": _summary(60.0), "reduction_vs_ctc": 0.5},
        "ten_steps": {"learned": dict(_summary(40.0), steps=10, steps_completed=10, fall_time_s=None),
                      "ctc_only": dict(_summary(70.0), steps=10, steps_completed=4, fall_time_s=2.7),
                      "reduction_vs_ctc": 0.43}}}
    (run / "generalise.json").write_text(json.dumps(gen))
    (run / "generalise.md").write_text("| the same table |\n")
    return run


class _Media(HTMLParser):
    def __init__(self):
        super().__init__()
        self.media, self.links, self.tags = [], [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append(tag)
        if tag in ("img", "video", "source", "audio", "embed", "iframe", "script"):
            self.media.append((tag, a.get("src")))
        if tag == "link" or (tag == "script" and a.get("src")):
            self.links.append((tag, a.get("href") or a.get("src")))


@pytest.mark.parametrize("ext", [".gif", ".mp4"])
def test_report_self_contained(run_folder, tmp_path, capsys, ext):
    clip = tmp_path / f"clip{ext}"
    video.write_video(clip, iter([np.full((32, 48, 3), 60 * k + 30, np.uint8) for k in range(3)]),
                      fps=10, progress=False)
    before = sorted(p.name for p in run_folder.iterdir())
    out = tmp_path / "report.html"
    assert cli.main(["report", "--run", str(run_folder), "--out", str(out),
                     "--video", str(clip)]) == 0
    assert sorted(p.name for p in run_folder.iterdir()) == before     # the run is not touched
    text = out.read_text(encoding="utf-8")
    p = _Media()
    p.feed(text)
    p.close()
    assert p.tags[:2] == ["html", "head"] and "body" in p.tags
    assert not p.links, p.links
    imgs = [src for tag, src in p.media if tag == "img"]
    assert len(imgs) >= 5, "the figures (redrawn: Figs. 5-9)"
    assert p.media and all(src and src.startswith("data:") for _, src in p.media), p.media
    for _, src in p.media:
        head, b64 = src.split(",", 1)
        assert head.endswith(";base64")
        raw = base64.b64decode(b64, validate=True)
        assert raw[:4] in (b"\x89PNG", b"GIF8") or raw[4:8] == b"ftyp", head
    tags = [t for t, _ in p.media]
    assert ("video" if ext == ".mp4" else "img") in tags
    for needle in ("Evaluation (eval.json)", "Generalisation (generalise.json)", "ten_steps",
                   "4/10 steps completed", "sigma_scale", "held-out initial deviations"):
        assert needle in text, needle
    assert "the same table" not in text        # the .md of a JSON that is shown already


def test_report_bad_input(cli_error, tmp_path, run_folder):
    out = str(tmp_path / "r.html")
    cases = [
        (("--run", str(tmp_path / "missing"), "--out", out), "no such run folder"),
        (("--run", str(tmp_path), "--out", out), "not an enac-jax run folder"),
        (("--run", str(run_folder), "--out", str(tmp_path / "r.pdf")), "extension"),
        (("--run", str(run_folder), "--out", str(tmp_path / "no" / "r.html")), "does not exist"),
        (("--run", str(run_folder), "--out", out, "--video", str(tmp_path / "v.mp4")), "no such file"),
        (("--run", str(run_folder), "--out", out, "--video", str(tmp_path / "v.avi")), "--video"),
        (("--out", out), "--run"),
    ]
    for args, needle in cases:
        line = cli_error("report", *args)
        assert needle in line, (args, line)
