"""``enac-jax render``: a video of one episode, replayed from the project's own rollout.

The episode is ``Trainer.evaluate(θ, key, mode, record=True, n=1, params)``, the rollout that
training, ``eval`` and the studies run (``mode="mean"``: the ACTOR at σ = 0, ``"ctc"``: CTC
alone). Its per-step records (``Episode.step``'s ``out``) hold the state after each control step
(``qpos``, frozen after a fall), the sole forces ``F`` at the sensing points ``sole_pts`` and the
reference ZMP ``zmp_ref`` that the ZMP deviation is measured against. Each frame replays one
record's ``qpos`` into an ``MjData`` of the true model (``mj_forward``) and draws it with MuJoCo's
own renderer (``mujoco.Renderer``) from a camera that follows the trunk. Drawn into the scene as
user geoms, on the floor:

* the measured CoP of each sole (blue: right, green: left) and of both feet, the ZMP (yellow),
  and the reference ZMP (red); the soles are drawn translucent so that the markers under them
  show;
* the support polygon: the convex hull of the sensing points that carry load (white);
* one bar per sensing point, its height proportional to the point's force (orange; the robot's
  weight is ``BAR_PER_WEIGHT`` metres);

a top-down inset of the same (``draw_soles``: the loaded soles seen from above, with the last
0.12 s of the ZMP and of the reference as trails) and, in a corner of the frame, the controller,
the time, the control step, the footstep and its phase, and the RMS ZMP error so far. ``controller="both"`` renders CTC alone and CTC + the
learned compensator on the same condition (same model error, same initial deviation) side by
side. A single step lasts 0.67 s, so the default playback is slowed (``speed`` = 0.25: a quarter
of real time); ``speed`` = 1 is real time.

Headless OpenGL: ``select_gl()`` chooses ``MUJOCO_GL`` (EGL, else OSMesa) before MuJoCo is first
imported (``mujoco`` reads it at import time); the CLI calls it before anything else.
Output: H.264 MP4 (yuv420p) through imageio-ffmpeg, or a GIF (``.gif``) through Pillow.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
import warnings
from pathlib import Path

from ..config import ConfigError
from ..run.files import check_output, check_run_folder, parse_number

CONTROLLERS = ("ctc", "stabilised", "learned", "both")
VIDEO_EXTS = (".mp4", ".gif")
SPEED = 0.25                   # default playback: sim seconds per video second
BAR_PER_WEIGHT = 0.25          # force bar height [m] for a force equal to the robot's weight
MAX_SIDE = 4096
LABELS = {"ctc": "CTC alone", "stabilised": "CTC + DCM stabiliser",
          "learned": "CTC + learned compensator",
          "theta0": "CTC + untrained ACTOR (θ0)"}

# --------------------------------------------------------------------------- headless OpenGL
_GL_PROBE = ("import mujoco\n"
             "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\".1\"/>"
             "</worldbody></mujoco>')\n"
             "r = mujoco.Renderer(m, 16, 16)\n"
             "d = mujoco.MjData(m); mujoco.mj_forward(m, d); r.update_scene(d); r.render()\n")
_gl_error: str | None = None
_gl_chosen = False


def _probe_gl(backend: str) -> str | None:
    """None if MuJoCo's renderer makes an image with ``MUJOCO_GL=backend`` (in a fresh process:
    the backend is fixed when ``mujoco`` is imported), else the reason (one line)."""
    env = dict(os.environ, MUJOCO_GL=backend)
    try:
        r = subprocess.run([sys.executable, "-c", _GL_PROBE], env=env, capture_output=True,
                           text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        return type(e).__name__
    if r.returncode == 0:
        return None
    lines = [l.strip() for l in r.stderr.strip().splitlines() if l.strip()]
    return lines[-1][:160] if lines else f"exit status {r.returncode}"


def select_gl() -> str | None:
    """Choose MuJoCo's OpenGL backend before ``mujoco`` is imported; returns the problem (one
    line) or None. ``MUJOCO_GL`` set by the user is kept (and checked); otherwise, without a
    display (``DISPLAY``/``WAYLAND_DISPLAY``), EGL, else OSMesa; with one, GLFW first. Each
    candidate is tried in a subprocess that renders a 16×16 image (about 1.5 s). Once
    ``mujoco`` is imported the choice is fixed: this then only reports what is in effect."""
    global _gl_error, _gl_chosen
    if _gl_chosen:
        return _gl_error
    _gl_chosen = True
    if "mujoco" in sys.modules:        # too late to choose; render() finds out when it starts
        return None
    user = os.environ.get("MUJOCO_GL", "").strip()
    if user:
        why = _probe_gl(user)
        _gl_error = None if why is None else (
            f"MUJOCO_GL={user}: MuJoCo's renderer cannot start ({why}); unset MUJOCO_GL to "
            "choose EGL or OSMesa automatically (docs/render.md lists the system packages)")
        return _gl_error
    display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    tried = []
    for backend in (("glfw",) if display else ()) + ("egl", "osmesa"):
        why = _probe_gl(backend)
        if why is None:
            os.environ["MUJOCO_GL"] = backend
            return None
        tried.append(f"{backend}: {why}")
    _gl_error = ("no OpenGL for MuJoCo's renderer (" + "; ".join(tried) + "); install EGL "
                 "(Debian: libegl1 libopengl0 libegl-mesa0 libgl1-mesa-dri) or OSMesa (libosmesa6), "
                 "see docs/render.md")
    return _gl_error


# --------------------------------------------------------------------------- arguments
def parse_size(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480): even, 16 ≤ side ≤ 4096 (H.264 yuv420p needs even sides)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", str(text))
    if not m:
        raise ConfigError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 640x480")
    w, h = int(m.group(1)), int(m.group(2))
    for v in (w, h):
        if v < 16 or v > MAX_SIDE or v % 2:
            raise ConfigError(f"--size {text}: width and height must be even and in "
                              f"16..{MAX_SIDE}")
    return w, h


# --------------------------------------------------------------------------- frames
def frame_indices(horizon: int, dt: float, fps: float, speed: float = SPEED,
                  frames: int | None = None):
    """Record index of each video frame: frame j shows sim time j·speed/fps (record i is the
    state at (i + 1)·dt); all frames of the window, or its first ``frames``."""
    import numpy as np
    n = int(np.floor(horizon * dt * fps / speed + 1e-9))
    n = max(1, n if frames is None else min(n, frames))
    t = np.arange(n) * speed / fps
    return np.clip(np.round(t / dt).astype(int) - 1, 0, horizon - 1)


def convex_hull(p):
    """Counter-clockwise convex hull (Andrew's monotone chain) of points p (n, 2)."""
    pts = sorted(map(tuple, p))
    if len(pts) <= 2:
        return pts
    cross = lambda o, a, b: (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    lower, upper = [], []
    for q in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    for q in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    return lower[:-1] + upper[:-1]


class _Panel:
    """One episode to draw: its records (numpy, per control step), label and replay data."""

    def __init__(self, label: str, traj: dict, mj_model):
        import mujoco
        import numpy as np
        self.label = label
        self.traj = traj
        self.data = mujoco.MjData(mj_model)
        dz = np.where(traj["live"][:, None], traj["dzmp"], 0.0)
        n = np.maximum(np.cumsum(traj["live"].astype(float)), 1.0)
        self.rms_mm = 1e3 * np.sqrt(np.cumsum(np.sum(dz ** 2, axis=1)) / n)
        live = traj["live"].astype(bool)
        self.fall_index = int(np.argmin(live)) if not live.all() else None


def _add_geom(scene, gtype, size, pos, rgba, mat=None):
    import mujoco
    import numpy as np
    if scene.ngeom >= scene.maxgeom:
        return None
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, int(gtype), np.asarray(size, float), np.asarray(pos, float),
                        np.eye(3).reshape(-1) if mat is None else mat,
                        np.asarray(rgba, np.float32))
    g.category = int(mujoco.mjtCatBit.mjCAT_DECOR)
    scene.ngeom += 1
    return g


COLORS = {"zmp_ref": (0.95, 0.1, 0.1, 1.0), "zmp": (1.0, 0.85, 0.0, 1.0),
          "cop_right": (0.2, 0.45, 1.0, 1.0), "cop_left": (0.1, 0.8, 0.25, 1.0),
          "polygon": (1.0, 1.0, 1.0, 1.0), "force": (1.0, 0.5, 0.0, 0.85)}


def add_markers(scene, rec: dict, weight: float) -> None:
    """The floor markers of one record (a dict of one control step's entries of the records):
    the sole CoPs, the ZMP, the reference ZMP, the support polygon and the force bars."""
    import mujoco
    import numpy as np
    G = mujoco.mjtGeom
    F = np.asarray(rec["F"], float)                      # (2, 4)
    P = np.asarray(rec["sole_pts"], float)               # (2, 4, 3)
    if not (np.all(np.isfinite(F)) and np.all(np.isfinite(P))):
        return
    z = 0.0015                                            # just above the floor plane
    for s in range(2):
        for i in range(4):
            h = BAR_PER_WEIGHT * F[s, i] / weight
            if h > 1e-3:
                _add_geom(scene, G.mjGEOM_BOX, (0.005, 0.005, h / 2),
                          (P[s, i, 0], P[s, i, 1], h / 2), COLORS["force"])
    active = F.reshape(8) > 0.01 * weight
    pts = P[..., :2].reshape(8, 2)[active]
    hull = convex_hull(pts) if len(pts) else []
    if len(hull) >= 2:
        ring = hull + hull[:1] if len(hull) >= 3 else hull
        for a, b in zip(ring[:-1], ring[1:]):
            g = _add_geom(scene, G.mjGEOM_CAPSULE, (0.002, 0.0, 0.0), (0.0, 0.0, 0.0),
                          COLORS["polygon"])
            if g is not None:
                mujoco.mjv_connector(g, int(G.mjGEOM_CAPSULE), 0.002,
                                     np.array([a[0], a[1], z]), np.array([b[0], b[1], z]))

    def disc(xy, r, color, dz=0.0):
        _add_geom(scene, G.mjGEOM_CYLINDER, (r, 0.0015, 0.0), (xy[0], xy[1], z + dz), color)

    for s, name in ((0, "cop_right"), (1, "cop_left")):
        Fs = F[s].sum()
        if Fs > 0.01 * weight:
            disc(F[s] @ P[s, :, :2] / Fs, 0.013, COLORS[name])
    Ft = F.sum()
    if Ft > 0.01 * weight:
        disc(F.reshape(8) @ P[..., :2].reshape(8, 2) / Ft, 0.017, COLORS["zmp"], 0.001)
    ref = np.asarray(rec["zmp_ref"], float)
    if np.all(np.isfinite(ref)) and np.any(ref != 0):
        disc(ref, 0.022, COLORS["zmp_ref"], -0.0005)
        _add_geom(scene, G.mjGEOM_CAPSULE, (0.003, 0.04, 0.0), (ref[0], ref[1], 0.04),
                  COLORS["zmp_ref"])


# --------------------------------------------------------------------------- text
_fonts: dict = {}


def _font(px: int):
    """DejaVu Sans (shipped with matplotlib: it has θ and ×, Pillow's own font is ASCII only)."""
    from PIL import ImageFont
    if px not in _fonts:
        try:
            from matplotlib import font_manager
            _fonts[px] = ImageFont.truetype(font_manager.findfont("DejaVu Sans"), px)
        except (ImportError, OSError, ValueError):
            _fonts[px] = ImageFont.load_default(size=px)
    return _fonts[px]


def draw_text(img, lines, legend: bool = True):
    """Write ``lines`` ((text, rgb) pairs) into the top-left corner of the frame ``img``
    (H, W, 3 uint8) and, on frames ≥ 240 px high, the markers' legend along the bottom."""
    import numpy as np
    from PIL import Image, ImageDraw
    h, w = img.shape[:2]
    px = max(8, int(round(min(h / 26, w / 30))))
    im = Image.fromarray(img)
    dr = ImageDraw.Draw(im)
    font = _font(px)
    y = max(2, px // 3)
    for text, rgb in lines:
        dr.text((max(2, px // 2), y), text, fill=rgb, font=font, stroke_width=max(1, px // 10),
                stroke_fill=(0, 0, 0))
        y += int(px * 1.25)
    if legend and h >= 240:
        x, yb = max(2, px // 2), h - int(px * 1.6)
        font = _font(max(8, int(px * 0.8)))
        for name, text in (("zmp_ref", "reference ZMP"), ("zmp", "ZMP"), ("cop_right", "CoP R"),
                           ("cop_left", "CoP L"), ("polygon", "support polygon"),
                           ("force", "sole force")):
            rgb = tuple(int(255 * c) for c in COLORS[name][:3])
            dr.rectangle((x, yb + px // 5, x + px - 2, yb + px - 2), fill=rgb, outline=(0, 0, 0))
            x += px + 3
            dr.text((x, yb), text, fill=(255, 255, 255), font=font, stroke_width=1,
                    stroke_fill=(0, 0, 0))
            x += int(dr.textlength(text, font=font)) + px
            if x > w - 4 * px:
                break
    return np.asarray(im)


def _loaded_centre(F, P, weight):
    """Mean of the centres of the soles that carry load (all of them if none does)."""
    import numpy as np
    on = F.sum(axis=-1) > 0.01 * weight                      # (..., 2)
    ctr = P.mean(axis=-2)                                    # (..., 2, 2)
    w = np.where(on.any(axis=-1, keepdims=True), on, True).astype(float)
    return (w[..., None] * ctr).sum(axis=-2) / w.sum(axis=-1, keepdims=True)


def draw_soles(img, traj: dict, i: int, weight: float, span: float = 0.36, trail: int = 60):
    """A top-down view of the soles that carry load (x, the walking direction, to the right;
    ``span`` metres across, panning smoothly) in the bottom-right corner of ``img``: each
    sole's outline (filled while loaded), a disc per sensing point of area ∝ its force, the
    support polygon, the sole CoPs, the ZMP and the reference ZMP with their last ``trail``
    records as lines. Drawn on frames ≥ 160 px high."""
    import numpy as np
    from PIL import Image, ImageDraw
    h, w = img.shape[:2]
    if h < 160 or not bool(traj["live"][i]):
        return img
    F, P = np.asarray(traj["F"][i], float), np.asarray(traj["sole_pts"][i], float)[..., :2]
    if not (np.all(np.isfinite(F)) and np.all(np.isfinite(P))):
        return img
    lo = max(0, i - trail)
    live = np.asarray(traj["live"][lo:i + 1], bool)
    Fw = np.asarray(traj["F"][lo:i + 1], float)
    Pw = np.asarray(traj["sole_pts"][lo:i + 1], float)[..., :2]
    c = _loaded_centre(Fw[live], Pw[live], weight).mean(axis=0)
    S = int(min(h * 0.36, w * 0.45))
    to_px = lambda q: (S / 2 + (q[0] - c[0]) / span * S, S / 2 - (q[1] - c[1]) / span * S)
    rgb = lambda name, a=255: tuple(int(255 * v) for v in COLORS[name][:3]) + (a,)
    inset = Image.new("RGBA", (S, S), (20, 25, 35, 200))
    dr = ImageDraw.Draw(inset, "RGBA")
    for s in range(2):
        loaded = F[s].sum() > 0.01 * weight
        dr.polygon([to_px(q) for q in convex_hull(P[s])],
                   fill=(150, 150, 160, 130) if loaded else None, outline=(210, 210, 220, 255))
    active = F.reshape(8) > 0.01 * weight
    hull = convex_hull(P.reshape(8, 2)[active]) if active.any() else []
    if len(hull) >= 3:
        dr.polygon([to_px(q) for q in hull], outline=rgb("polygon"), width=2)
    r_full = S * 0.09                          # the disc of a point carrying the whole weight
    for s in range(2):
        for k in range(4):
            r = r_full * np.sqrt(max(F[s, k], 0.0) / weight)
            if r >= 0.5:
                x, y = to_px(P[s, k])
                dr.ellipse((x - r, y - r, x + r, y + r), fill=rgb("force", 190))
    tot = Fw.reshape(-1, 8).sum(axis=1)
    zmp = np.einsum("tn,tnk->tk", Fw.reshape(-1, 8), Pw.reshape(-1, 8, 2)) \
        / np.maximum(tot, 1e-9)[:, None]
    ref = np.asarray(traj["zmp_ref"][lo:i + 1], float)
    for q, ok, name in ((ref, live & np.any(ref != 0, axis=1), "zmp_ref"),
                        (zmp, live & (tot > 0.01 * weight), "zmp")):
        pts = [to_px(v) for v in q[ok]]
        if len(pts) >= 2:
            dr.line(pts, fill=rgb(name, 230), width=2)
        if ok[-1]:
            x, y = to_px(q[-1])
            r = max(3.0, S * 0.035)
            dr.ellipse((x - r, y - r, x + r, y + r), fill=rgb(name), outline=(0, 0, 0, 255))
    for s, name in ((0, "cop_right"), (1, "cop_left")):
        if F[s].sum() > 0.01 * weight:
            x, y = to_px(F[s] @ P[s] / F[s].sum())
            r = max(2.5, S * 0.025)
            dr.ellipse((x - r, y - r, x + r, y + r), fill=rgb(name), outline=(0, 0, 0, 255))
    dr.rectangle((0, 0, S - 1, S - 1), outline=(200, 200, 200, 255))
    title = f"soles from above, {span * 100:.0f} cm" if S >= 150 else f"soles, {span * 100:.0f} cm"
    dr.text((4, 2), title, fill=(230, 230, 230, 255),
            font=_font(max(8, S // 14)))
    im = Image.fromarray(img).convert("RGBA")
    im.alpha_composite(inset, (w - S - 6, h - S - int(h / 26 * 1.8)))
    return np.asarray(im.convert("RGB"))


# --------------------------------------------------------------------------- render
def _render_model(ep, size):
    """A copy of the episode's true model for drawing: an offscreen buffer for any size, the
    feet translucent (the floor markers under a sole stay visible)."""
    import copy
    m = copy.copy(ep.mj_model)
    w, h = size
    m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), w)
    m.vis.global_.offheight = max(int(m.vis.global_.offheight), h)
    # MuJoCo's default 4096² shadow map costs ~0.25 s a frame in software GL (Mesa llvmpipe);
    # 1024² looks the same at video sizes
    m.vis.quality.shadowsize = min(int(m.vis.quality.shadowsize), 1024)
    feet = set(int(b) for b in ep.spec.foot_bodies)
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        while b > 0 and b not in feet:
            b = int(m.body_parentid[b])
        if b in feet:
            m.geom_rgba[g, 3] = min(float(m.geom_rgba[g, 3]), 0.25)
    return m


def iter_frames(ep, panels: list, size: tuple[int, int], idx, phase_names=("SSP", "DSP"),
                header: str = ""):
    """Frames (H, n·W, 3 uint8) of the n panels side by side, each of ``size`` = (W, H), one
    per record index in ``idx``."""
    import mujoco
    import numpy as np
    pw, h = size
    m = _render_model(ep, (pw, h))
    try:
        renderer = mujoco.Renderer(m, height=h, width=pw)
    except Exception as e:            # no GL context: one line (the CLI checked GL beforehand)
        raise ConfigError(f"MuJoCo's renderer cannot start (MUJOCO_GL="
                          f"{os.environ.get('MUJOCO_GL', '')!r}): {e}".splitlines()[0]) from None
    weight = float(ep.spec.mass * 9.81)
    dt = float(ep.ref.dt)
    H = ep.horizon
    stance = getattr(ep.ref, "stance", None)
    stance = np.zeros(H, int) if stance is None else np.asarray(stance)
    footstep = np.concatenate([[0], np.cumsum(np.diff(stance) != 0)]) + 1
    n_steps = int(footstep[-1])
    cam = mujoco.MjvCamera()
    cam.type = int(mujoco.mjtCamera.mjCAMERA_FREE)
    cam.distance, cam.azimuth, cam.elevation = 1.6, 60.0, -30.0
    opt = mujoco.MjvOption()
    try:
        for i in idx:
            tiles = []
            for p in panels:
                rec = {k: v[i] for k, v in p.traj.items()}
                p.data.qpos[:] = rec["qpos"]
                mujoco.mj_forward(m, p.data)
                cam.lookat[:] = (rec["qpos"][0], rec["qpos"][1], 0.3)
                renderer.update_scene(p.data, camera=cam, scene_option=opt)
                # no floor reflection: its mirror image blurs the floor markers (and costs
                # a fifth of the frame in software GL)
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
                if bool(rec["live"]):
                    add_markers(renderer.scene, rec, weight)
                img = renderer.render()
                fell = p.fall_index is not None and i >= p.fall_index
                lines = [(p.label, (255, 255, 255)),
                         (f"t {(i + 1) * dt:5.3f} s   control step {i + 1}/{H}   footstep "
                          f"{footstep[i]}/{n_steps} {phase_names[int(rec['phase'])]}",
                          (255, 255, 255)),
                         (f"RMS ZMP error so far {p.rms_mm[i]:5.1f} mm", (255, 255, 255))]
                if header:
                    lines.append((header, (200, 200, 200)))
                if fell:
                    lines.append((f"FELL at t {(p.fall_index + 1) * dt:.3f} s", (255, 80, 80)))
                if h < 160:             # a thumbnail: the time only
                    lines = [(f"t {(i + 1) * dt:.3f} s" + (" FELL" if fell else ""),
                              (255, 80, 80) if fell else (255, 255, 255))]
                img = draw_soles(img, p.traj, i, weight)
                tiles.append(draw_text(img, lines))
            yield np.concatenate(tiles, axis=1)
    finally:
        renderer.close()


def _write_gif(path: Path, frames: list, fps: float, colors: int = 128) -> None:
    """An animated GIF with one palette for all frames (taken from up to 8 of them) and no
    dithering: the tracking camera moves the whole floor every frame, so per-frame palettes and
    dithered noise would make every frame a different picture to compress (a third larger)."""
    import numpy as np
    from PIL import Image
    pick = np.unique(np.linspace(0, len(frames) - 1, min(8, len(frames))).round().astype(int))
    w = frames[0].shape[1]
    # the marker and text colours as blocks of their own, or the median cut merges them away
    # (they are a few pixels of each frame)
    keys = [tuple(int(255 * v) for v in c[:3]) for c in COLORS.values()] \
        + [(255, 255, 255), (0, 0, 0), (255, 80, 80), (200, 200, 200)]
    swatch = np.repeat(np.repeat(np.array(keys, np.uint8)[None], 24, axis=0),
                       max(1, w // len(keys)), axis=1)
    swatch = np.pad(swatch, ((0, 0), (0, w - swatch.shape[1]), (0, 0)), mode="edge")
    mosaic = Image.fromarray(np.concatenate([frames[i] for i in pick] + [swatch] * len(pick)))
    pal = mosaic.quantize(colors=colors, method=Image.Quantize.MEDIANCUT,
                          dither=Image.Dither.NONE)
    ims = [Image.fromarray(f).quantize(palette=pal, dither=Image.Dither.NONE) for f in frames]
    ims[0].save(path, format="GIF", save_all=True, append_images=ims[1:],
                duration=int(round(1000.0 / fps)), loop=0)


def write_video(path: Path, frames, fps: float, total: int | None = None,
                progress: bool = True) -> int:
    """Write the frames to ``path`` (.mp4: H.264 yuv420p; .gif) through a hidden temporary file
    beside it, renamed when complete (an interrupted or failed render leaves nothing). Returns
    the frame count."""
    import imageio.v2 as iio2
    from tqdm import tqdm
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    bar = tqdm(total=total, desc="render", unit="frame", file=sys.stderr, disable=not progress)
    n = 0
    try:
        if path.suffix.lower() == ".gif":
            stack = []
            for f in frames:
                stack.append(f)
                bar.update(1)
            n = len(stack)
            _write_gif(tmp, stack, fps)
        else:
            w = iio2.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                pixelformat="yuv420p", macro_block_size=2, quality=7,
                                ffmpeg_log_level="error")
            try:
                for f in frames:
                    with warnings.catch_warnings():
                        # ffmpeg starts on the first frame: a fork+exec of a binary, which
                        # does not run the threads JAX warns about
                        warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
                        w.append_data(f)
                    n += 1
                    bar.update(1)
            finally:
                w.close()
        os.replace(tmp, path)
    except OSError as e:              # the encoder or the file system refused the output
        raise ConfigError(f"--out {path}: cannot write the video "
                          f"({(str(e).strip().splitlines() or [type(e).__name__])[0]})") from None
    finally:
        bar.close()
        if tmp.exists():
            tmp.unlink()
    return n


def record(tr, theta, mode: str, params):
    """Per-step records (numpy, leading axis the control step) of one σ = 0 (``mode="mean"``) or
    CTC-alone (``"ctc"``) episode of the condition ``params``: the call of
    :func:`enac_jax.run.evaluate.ctc_summary` and ``loop.save_traces``, so its compiled program
    is theirs (a persistent-cache hit after ``train`` or ``eval``)."""
    import jax
    import numpy as np
    _, _, traj = tr.evaluate(theta, jax.random.PRNGKey(0), mode=mode, record=True, n=1,
                             params=params)
    return {k: np.asarray(v)[0] for k, v in jax.device_get(traj).items()}


def render(tr, theta, out, controller: str = "both", params=None, size=(640, 480),
           fps: float = 30.0, speed: float = SPEED, frames: int | None = None,
           learned_label: str = LABELS["learned"], header: str = "",
           progress: bool = True) -> dict:
    """Render one episode of ``tr`` (a :class:`enac_jax.run.trainer.Trainer`) to ``out``.

    controller: 'ctc' (CTC alone; with ``tr``'s config's stabiliser, if any: 'stabilised'
    labels it so), 'learned' (CTC + the ACTOR θ at σ = 0) or 'both' (side by side, same
    condition). params: the condition (default: the config's, ``ep.params.nominal()``).
    size: (W, H) of one view, even (``both``: two views side by side, 2W × H); fps: video
    frames per second; speed: sim seconds per video second; frames: only the first ``frames``
    frames. Returns what was written (frames, seconds, bytes)."""
    if controller not in CONTROLLERS:
        raise ConfigError(f"--controller {controller!r}: one of {', '.join(CONTROLLERS)}")
    ep = tr.ep
    params = ep.params.nominal() if params is None else params
    modes = {"ctc": [("ctc", LABELS["ctc"])], "stabilised": [("ctc", LABELS["stabilised"])],
             "learned": [("mean", learned_label)],
             "both": [("ctc", LABELS["ctc"]), ("mean", learned_label)]}[controller]
    panels = []
    for mode, label in modes:
        t0 = time.perf_counter()
        if progress:
            print(f"rollout {label}: compiling (or loading from the compile cache) …",
                  file=sys.stderr, flush=True)
        traj = record(tr, tr.theta0 if mode == "ctc" else theta, mode, params)
        if progress:
            print(f"rollout {label}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        panels.append(_Panel(label, traj, ep.mj_model))
    idx = frame_indices(ep.horizon, float(ep.ref.dt), fps, speed, frames)
    t0 = time.perf_counter()
    n = write_video(Path(out), iter_frames(ep, panels, size, idx, header=header), fps,
                    total=len(idx), progress=progress)
    return {"out": str(out), "frames": n, "size": list(size), "fps": fps, "speed": speed,
            "render_s": time.perf_counter() - t0, "bytes": Path(out).stat().st_size,
            "fell": {p.label: p.fall_index is not None for p in panels}}


# --------------------------------------------------------------------------- CLI
def main(args) -> int:
    """``enac-jax render``: every argument is checked (one line, exit status 2, nothing
    written) before the episode is built or compiled."""
    from ..config import load, resolve_path
    controller = str(args.controller)
    if controller not in CONTROLLERS:
        raise ConfigError(f"--controller {controller!r}: one of {', '.join(CONTROLLERS)}")
    if bool(args.run) == bool(args.config):
        raise ConfigError("render: give --run DIR or --config NAME|FILE (one of them)")
    size = parse_size(args.size)
    fps = parse_number("--fps", args.fps, 1, 120)
    speed = parse_number("--speed", args.speed, 0.01, 10)
    frames = None if args.frames is None else parse_number("--frames", args.frames, 1, 10 ** 6, True)
    seed = None if args.seed is None else parse_number("--seed", args.seed, 0, 2 ** 31 - 1, True)
    steps = None if args.steps is None else parse_number("--steps", args.steps, 1, 59, True)
    out = check_output(args.out, VIDEO_EXTS)
    run = check_run_folder(args.run) if args.run else None
    overrides = list(args.overrides)
    # the stabilised CTC is the config's CTC with the DCM balance stabiliser on (as `enac-jax
    # walk --controller stabilised`); 'ctc' is the config's controller as it is
    if controller == "stabilised":
        overrides.append("controller.stabiliser=dcm")
    src = run / "config.yaml" if run else args.config
    cfg = load(src, overrides)
    if steps is not None:
        # a window of `steps` steps from the config's step on, in a plan long enough for it (as
        # studies.generalise.condition_configs builds its ten-step window)
        overrides += [f"gait.window_steps={steps}",
                      f"gait.n_steps={cfg.gait.window_step + steps + 2}"]
        cfg = load(src, overrides)
    if not resolve_path(cfg.model.path).exists():
        raise ConfigError(f"model.path: {cfg.model.path}: model file not found")
    why = select_gl()
    if why:
        raise ConfigError(why)

    from ..run.trainer import Trainer
    progress = not args.no_progress
    if progress:
        print("building the episode …", file=sys.stderr, flush=True)
    if controller == "stabilised":     # no θ: the run (if any) gives only its config
        tr = Trainer(cfg)
        theta, learned_label = tr.theta0, LABELS["theta0"]
    elif run is not None and not overrides:
        from ..run.loop import load_run
        cfg, tr, ts = load_run(run)
        theta, learned_label = ts.theta, LABELS["learned"]
    elif run is not None:             # the run's θ on another condition of its config
        from ..run import checkpoint
        tr = Trainer(cfg)
        ts, _ = checkpoint.restore_state(run, tr.init_state())
        if ts is None:
            raise ConfigError(f"--run {run}: no readable checkpoint for this config")
        theta, learned_label = ts.theta, LABELS["learned"]
    else:
        tr = Trainer(cfg)
        theta, learned_label = tr.theta0, LABELS["theta0"]
        if controller not in ("ctc", "stabilised") and progress:
            print("note: --config has no trained θ; 'learned' is the untrained ACTOR θ0 (zero "
                  "compensation); give --run DIR for a trained one", file=sys.stderr)
    ep = tr.ep
    params = ep.params.nominal()
    cond = "the config's initial deviation"
    if seed is not None:
        from ..run.evaluate import heldout_deviations
        dev = heldout_deviations(cfg.init, len(ep.leg_q), 1, seed)[0]
        params = ep.condition(params, deviation=dev)
        cond = f"held-out initial deviation (seed {seed})"
    name = run.name if run is not None else Path(str(args.config)).stem
    info = render(tr, theta, out, controller, params=params, size=size, fps=fps, speed=speed,
                  frames=frames, learned_label=learned_label, progress=progress,
                  header=f"{name}: {cond}, ×{speed:g} speed")
    print(f"-> {out}: {info['frames']} frames of {len(info['fell'])} × {size[0]}x{size[1]} "
          f"at {fps:g} fps, "
          f"{info['bytes'] / 1e6:.2f} MB, rendered in {info['render_s']:.1f} s", file=sys.stderr)
    print(out)
    return 0


__all__ = ["render", "record", "iter_frames", "write_video", "frame_indices", "add_markers",
           "select_gl", "parse_size", "check_output", "CONTROLLERS", "SPEED"]
