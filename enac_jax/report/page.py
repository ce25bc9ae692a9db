"""``enac-jax report``: one self-contained HTML page of a run folder, readable offline.

Everything is inside the page (figures and the video as base64 ``data:`` URIs, the style inline,
no external link): the run's marker (seed, versions, device), the learning summary from
``metrics.jsonl``, the video (``--video``, an ``enac-jax render`` MP4 or GIF), the paper's
Figs. 5–9 (the run's PNGs; missing ones are redrawn by :func:`enac_jax.report.figures.plot_run`
in a temporary folder, the run folder is not touched), the evaluation and generalisation
tables found in the run folder (``*.json`` in the shape of ``enac-jax eval`` or
``enac-jax generalise``; a ``*.md`` table without its JSON as text) and ``config.yaml``.
"""
from __future__ import annotations

import base64
import html
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from ..config import ConfigError

FIGURES = (("fig5_return.png", "Fig. 5: return over episodes"),
           ("fig6_zmp_x.png", "Fig. 6: RMS ZMP error x"),
           ("fig7_zmp_y.png", "Fig. 7: RMS ZMP error y"),
           ("fig8_joint_angle_err.png", "Fig. 8: position joints, angle errors over the step"),
           ("fig9_joint_vel_err.png", "Fig. 9: compensation joints, velocity errors over the step"),
           ("zmp_step.png", "ZMP deviation over the step"))
MIME = {".png": "image/png", ".gif": "image/gif", ".mp4": "video/mp4"}
STYLE = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:24px auto;max-width:1120px;
color:#1b1f24;line-height:1.4;padding:0 12px}
h1{font-size:1.5em;margin-bottom:0}h2{font-size:1.15em;border-bottom:1px solid #d0d7de;
padding-bottom:3px;margin-top:28px}.sub{color:#57606a;margin-top:4px}
table{border-collapse:collapse;font-size:.88em;margin:6px 0}
td,th{border:1px solid #d0d7de;padding:3px 8px;text-align:right}
th{background:#f3f5f7}td:first-child,th:first-child,td.l{text-align:left}
.figs{display:flex;flex-wrap:wrap;gap:10px}.figs figure{margin:0;flex:1 1 340px;max-width:540px}
.figs figure.wide{flex:1 1 100%;max-width:100%}
figure img{width:100%;border:1px solid #d0d7de}figcaption{font-size:.82em;color:#57606a}
pre{background:#f6f8fa;padding:8px;font-size:.8em;overflow:auto;max-height:480px}
video,.video img{max-width:100%;border:1px solid #d0d7de}
"""


def data_uri(path: Path) -> str:
    """The file as a base64 ``data:`` URI."""
    path = Path(path)
    mime = MIME.get(path.suffix.lower(), "application/octet-stream")
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _e(x) -> str:
    return html.escape(str(x))


def _num(v, fmt="{:.1f}"):
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        return fmt.format(v) if isinstance(v, float) else str(v)
    return _e(v)


def _table(head, rows) -> str:
    h = "".join(f"<th>{_e(c)}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


SUMMARY_HEAD = ("condition", "controller", "RMS ZMP x [mm]", "RMS ZMP y [mm]", "RMS ZMP [mm]",
                "max x [mm]", "max y [mm]", "falls", "reduction vs CTC")


def _summary_row(cond, who, s, reduction=None):
    falls = f"{s.get('fell', '–')}/{s.get('episodes', '–')}"
    red = "" if reduction is None else f"{100 * reduction:.0f} %"
    return [_e(cond), _e(who)] + [_num(s.get(k)) for k in (
        "zmp_rms_x_mm", "zmp_rms_y_mm", "zmp_rms_mm", "zmp_max_x_mm", "zmp_max_y_mm")] \
        + [falls, red]


def _reduction(learned, ctc):
    a, b = learned.get("zmp_rms_mm"), ctc.get("zmp_rms_mm")
    return None if a is None or not b else 1.0 - a / b


def eval_table(res: dict) -> str:
    """The table of an ``enac-jax eval --run`` JSON (the config's condition, held-out initial
    deviations, a held-out model error)."""
    rows = [_summary_row("the config's condition", "learned", res,
                         res.get("reduction_vs_ctc", _reduction(res, res["ctc_only"]))),
            _summary_row("the config's condition", "CTC alone", res["ctc_only"])]
    for key, name in (("heldout_init", "held-out initial deviations"),
                      ("heldout_model_error", "held-out model error")):
        part = res.get(key)
        if isinstance(part, dict) and "learned" in part and "ctc_only" in part:
            rows.append(_summary_row(name, "learned", part["learned"],
                                     _reduction(part["learned"], part["ctc_only"])))
            rows.append(_summary_row(name, "CTC alone", part["ctc_only"]))
    return _table(SUMMARY_HEAD, rows)


def generalise_table(res: dict) -> str:
    """The table of an ``enac-jax generalise`` JSON (one pair of rows per condition)."""
    rows = []
    for name, r in res["conditions"].items():
        rows.append(_summary_row(name, "learned", r["learned"], r.get("reduction_vs_ctc")))
        rows.append(_summary_row(name, "CTC alone", r["ctc_only"]))
    notes = []
    for name, r in res["conditions"].items():
        for who, label in (("learned", "learned"), ("ctc_only", "CTC alone")):
            s = r[who]
            if s.get("steps", 1) > 1:
                ft = s.get("fall_time_s")
                notes.append(f"{name}, {label}: {s.get('steps_completed')}/{s['steps']} steps "
                             "completed" + (f", fell at {ft:.2f} s" if ft is not None else ", no fall"))
    return _table(SUMMARY_HEAD, rows) + "".join(f"<p class=sub>{_e(n)}</p>" for n in notes)


def learning_table(rows: list) -> str:
    """First, best and last update of ``metrics.jsonl``."""
    if not rows:
        return "<p>metrics.jsonl is empty (no update finished).</p>"
    keys = [("ret", "return", "{:.2f}"), ("zmp_rms_mm", "RMS ZMP [mm]", "{:.1f}"),
            ("zmp_rms_x_mm", "RMS ZMP x [mm]", "{:.1f}"), ("zmp_rms_y_mm", "RMS ZMP y [mm]", "{:.1f}"),
            ("joint_pos_rms_rad", "joint angle RMS [rad]", "{:.4f}"),
            ("fell", "falls in the batch", "{}"), ("wall_s", "update time [s]", "{:.2f}")]
    keys = [k for k in keys if any(k[0] in r for r in rows)]
    ok = [r for r in rows if isinstance(r.get("zmp_rms_mm"), (int, float))]
    best = min(ok, key=lambda r: r["zmp_rms_mm"]) if ok else None
    pick = [("first", rows[0])] + ([("best RMS ZMP", best)] if best is not None else []) \
        + [("last", rows[-1])]
    head = ["", "update", "episodes"] + [k[1] for k in keys]
    out = []
    for name, r in pick:
        out.append([_e(name), _num(r.get("update")), _num(r.get("episodes"))]
                   + [_num(r.get(k), f) for k, _, f in keys])
    return _table(head, out)


def _png_aspect(path: Path) -> float:
    """Width / height of a PNG (its IHDR chunk)."""
    head = Path(path).read_bytes()[:24]
    w, h = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    return w / max(h, 1)


def _figures(run: Path) -> list[tuple[str, str, bool]]:
    """(caption, data URI, wide) of the figures: the run's PNGs, missing ones redrawn
    elsewhere; wide: a figure of several panels (first and last θ side by side)."""
    have = {f: run / f for f, _ in FIGURES if (run / f).is_file()}
    missing = [f for f, _ in FIGURES if f not in have]
    tmpdir = None
    try:
        if missing and (run / "metrics.jsonl").is_file():
            from .figures import plot_run
            tmpdir = Path(tempfile.mkdtemp(prefix="enac-jax-report-"))
            for f in ("metrics.jsonl", "traces_first.npz", "traces_last.npz"):
                if (run / f).is_file():
                    shutil.copy2(run / f, tmpdir / f)
            for p in plot_run(tmpdir):
                if p.name in missing:
                    have[p.name] = p
        return [(cap, data_uri(have[f]), _png_aspect(have[f]) > 2.2) for f, cap in FIGURES
                if f in have]
    finally:
        if tmpdir is not None:
            shutil.rmtree(tmpdir, ignore_errors=True)


def _tables(run: Path) -> list[tuple[str, str]]:
    """(title, HTML) of the evaluation / generalisation results in the run folder."""
    from ..run.loop import MARKER as MARKER_NAME
    out, used = [], set()
    for p in sorted(run.glob("*.json")):
        if p.name == MARKER_NAME:
            continue
        try:
            res = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(res, dict) and isinstance(res.get("conditions"), dict):
            out.append((f"Generalisation ({p.name})", generalise_table(res)))
        elif isinstance(res, dict) and "zmp_rms_mm" in res and isinstance(res.get("ctc_only"), dict):
            out.append((f"Evaluation ({p.name})", eval_table(res)))
        else:
            continue
        used.add(p.stem)
    for p in sorted(run.glob("*.md")):
        if p.stem not in used:
            out.append((p.name, f"<pre>{_e(p.read_text())}</pre>"))
    return out


def build_page(run, video=None) -> str:
    """The HTML of the report of the run folder ``run`` (and the video file ``video``)."""
    run = Path(run)
    from ..run.loop import MARKER as MARKER_NAME
    marker = {}
    try:
        marker = json.loads((run / MARKER_NAME).read_text())
    except (OSError, ValueError):
        pass
    rows = []
    if (run / "metrics.jsonl").is_file():
        for line in (run / "metrics.jsonl").read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:
                pass
    parts = [f"<!DOCTYPE html><html lang=en><head><meta charset=utf-8>"
             f"<title>enac-jax run {_e(run.name)}</title><style>{STYLE}</style></head><body>",
             f"<h1>enac-jax run <code>{_e(run.name)}</code></h1>"]
    info = [f"seed {marker['seed']}" if "seed" in marker else None,
            f"started {marker['started']}" if "started" in marker else None,
            f"device {marker['device']}" if "device" in marker else None,
            f"host {marker['host']}" if "host" in marker else None]
    vers = marker.get("versions") or {}
    if vers:
        info.append(", ".join(f"{k} {v}" for k, v in vers.items()))
    parts.append(f"<p class=sub>{_e(str(run.resolve()))}<br>"
                 + _e(" · ".join(i for i in info if i)) + "</p>")
    parts.append("<h2>Learning</h2>" + learning_table(rows))
    if video is not None:
        video = Path(video)
        uri = data_uri(video)
        if video.suffix.lower() == ".gif":
            tag = f"<img src=\"{uri}\" alt=\"episode video\">"
        else:
            tag = (f"<video controls autoplay loop muted playsinline src=\"{uri}\">"
                   "the episode video (H.264 MP4)</video>")
        parts.append(f"<h2>Video</h2><div class=video>{tag}</div><p class=sub>{_e(video.name)}</p>")
    figs = _figures(run)
    if figs:
        parts.append("<h2>Learning curves and traces</h2><div class=figs>" + "".join(
            f"<figure{' class=wide' if wide else ''}><img src=\"{uri}\" alt=\"{_e(cap)}\">"
            f"<figcaption>{_e(cap)}</figcaption></figure>" for cap, uri, wide in figs) + "</div>")
    for title, body in _tables(run):
        parts.append(f"<h2>{_e(title)}</h2>{body}")
    if (run / "config.yaml").is_file():
        parts.append(f"<h2>Config</h2><pre>{_e((run / 'config.yaml').read_text())}</pre>")
    parts.append(f"<p class=sub>enac-jax report, {_e(time.strftime('%Y-%m-%d %H:%M'))}</p>"
                 "</body></html>")
    return "\n".join(parts)


def write_report(run, out, video=None) -> Path:
    """Write the report of ``run`` to ``out`` (atomically: a temporary file renamed)."""
    out = Path(out)
    page = build_page(run, video)
    tmp = out.with_name(f".{out.name}.partial")
    try:
        tmp.write_text(page, encoding="utf-8")
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    return out


def main(args) -> int:
    """``enac-jax report``: bad input is one line and exit status 2, nothing written."""
    from ..run.files import MARKER as MARKER_NAME, check_output
    if not args.run:
        raise ConfigError("report: give --run DIR")
    run = Path(args.run)
    if not run.is_dir():
        raise ConfigError(f"--run {args.run}: no such run folder")
    if not (run / MARKER_NAME).exists():
        raise ConfigError(f"--run {args.run}: not an enac-jax run folder (no {MARKER_NAME})")
    out = check_output(args.out, (".html", ".htm"))
    video = None
    if args.video:
        video = Path(args.video)
        if video.suffix.lower() not in (".mp4", ".gif"):
            raise ConfigError(f"--video {args.video}: an .mp4 or .gif file (enac-jax render)")
        if not video.is_file():
            raise ConfigError(f"--video {args.video}: no such file")
    write_report(run, out, video)
    print(f"-> {out} ({out.stat().st_size / 1e6:.2f} MB)", file=sys.stderr)
    print(out)
    return 0


__all__ = ["build_page", "write_report", "eval_table", "generalise_table", "learning_table",
           "data_uri", "FIGURES"]
