"""Figures in the style of the paper's Figs. 5–9, redrawn from a run folder's files alone.

Fig. 5 return over episodes; Figs. 6, 7 RMS ZMP error x and y over episodes; Fig. 8 joint-angle
errors of the position joints over the step; Fig. 9 joint-velocity errors of the compensation
joints over the step (first vs last ACTOR); plus the ZMP deviation over the step.
"""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _metrics(run: Path):
    rows = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines() if l.strip()]
    return rows


def _series(rows, key):
    return np.array([np.nan if r.get(key) is None else r[key] for r in rows], float)


def plot_run(run: str | Path) -> list[Path]:
    run = Path(run)
    rows = _metrics(run)
    out = []
    if rows:
        ep = _series(rows, "episodes")
        for fname, key, label, title in (
                ("fig5_return.png", "ret", "return (Σ r over the step)", "Fig. 5 – return during learning"),
                ("fig6_zmp_x.png", "zmp_rms_x_mm", "RMS ZMP error x [mm]", "Fig. 6 – ZMP error x"),
                ("fig7_zmp_y.png", "zmp_rms_y_mm", "RMS ZMP error y [mm]", "Fig. 7 – ZMP error y")):
            fig, ax = plt.subplots(figsize=(5, 3.2))
            ax.plot(ep, _series(rows, key), lw=1.5)
            ax.set_xlabel("episodes (rollouts)")
            ax.set_ylabel(label)
            ax.set_title(title)
            ax.grid(alpha=0.3)
            fig.tight_layout()
            fig.savefig(run / fname, dpi=110)
            plt.close(fig)
            out.append(run / fname)
    first, last = run / "traces_first.npz", run / "traces_last.npz"
    if first.exists():
        tr = {"first (θ before learning)": np.load(first)}
        if last.exists():
            tr["last (learned)"] = np.load(last)
        for fname, key, ylab, title in (
                ("fig8_joint_angle_err.png", "qerr_pos", "angle error [rad]",
                 "Fig. 8 – position joints: angle errors"),
                ("fig9_joint_vel_err.png", "verr_comp", "velocity error [rad/s]",
                 "Fig. 9 – compensation joints: velocity errors"),
                ("zmp_step.png", "dzmp", "ZMP deviation [mm]", "ZMP deviation over the step")):
            fig, axes = plt.subplots(1, len(tr), figsize=(5 * len(tr), 3.2), squeeze=False, sharey=True)
            for ax, (name, t) in zip(axes[0], tr.items()):
                y = t[key] * (1e3 if key == "dzmp" else 1.0)
                time = np.arange(y.shape[0]) * float(t["dt"])
                labels = ["x", "y"] if key == "dzmp" else [f"j{i}" for i in range(y.shape[1])]
                for i in range(y.shape[1]):
                    ax.plot(time, y[:, i], lw=1, label=labels[i])
                ax.set_title(f"{title}\n{name}", fontsize=9)
                ax.set_xlabel("time in the step [s]")
                ax.grid(alpha=0.3)
            axes[0][0].set_ylabel(ylab)
            axes[0][0].legend(fontsize=7, ncol=2)
            fig.tight_layout()
            fig.savefig(run / fname, dpi=110)
            plt.close(fig)
            out.append(run / fname)
    return out


def plot_reference(ref, spec, path: str | Path) -> Path:
    """The reference gait: feet, CoM and ZMP against time, the support polygon, leg joint angles."""
    path = Path(path)
    t = ref.t
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    ax = axes[0, 0]
    ax.plot(t, ref.com[:, 0], label="CoM x")
    ax.plot(t, ref.zmp_plan[:, 0], label="ZMP plan x")
    ax.plot(t, ref.zmp_mb[:, 0], "--", label="ZMP multibody x")
    for k, n in enumerate(("right", "left")):
        ax.plot(t, ref.feet[:, k, 0], lw=0.8, label=f"{n} sole x")
    ax.set_xlabel("t [s]"); ax.set_ylabel("x [m]"); ax.legend(fontsize=7); ax.grid(alpha=0.3)
    ax = axes[0, 1]
    ax.plot(t, ref.com[:, 1], label="CoM y")
    ax.plot(t, ref.zmp_plan[:, 1], label="ZMP plan y")
    ax.plot(t, ref.zmp_mb[:, 1], "--", label="ZMP multibody y")
    for k, n in enumerate(("right", "left")):
        ax.plot(t, ref.feet[:, k, 2], lw=0.8, label=f"{n} sole z")
    ax.set_xlabel("t [s]"); ax.set_ylabel("y, z [m]"); ax.legend(fontsize=7); ax.grid(alpha=0.3)
    ax = axes[1, 0]
    for i in range(0, ref.horizon, max(1, ref.horizon // 12)):
        for k in range(2):
            if ref.contact[i, k]:
                p = ref.sole_points[i, k][[0, 1, 3, 2, 0]]
                ax.plot(p[:, 0], p[:, 1], color="0.7", lw=0.6)
    ax.plot(ref.zmp_plan[:, 0], ref.zmp_plan[:, 1], label="ZMP plan")
    ax.plot(ref.zmp_mb[:, 0], ref.zmp_mb[:, 1], "--", label="ZMP multibody")
    ax.plot(ref.com[:, 0], ref.com[:, 1], label="CoM")
    ax.set_aspect("equal"); ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]")
    ax.set_title("support polygons (grey) and ZMP", fontsize=9); ax.legend(fontsize=7); ax.grid(alpha=0.3)
    ax = axes[1, 1]
    names = spec.joint_names
    for k in spec.leg_index.reshape(-1):
        ax.plot(t, ref.q0[:, spec.joint_qpos[k]], lw=0.8, label=names[k])
    ax.set_xlabel("t [s]"); ax.set_ylabel("q0 [rad]"); ax.legend(fontsize=6, ncol=2); ax.grid(alpha=0.3)
    fig.suptitle("MEXONE reference step (SSP → strike → DSP)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
