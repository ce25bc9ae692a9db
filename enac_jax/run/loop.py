"""The training loop and the run folder: progress, one metrics row per update, checkpoints at
``train.checkpoint_every``, SIGINT-safe stop, resume, the first and last σ = 0 traces, figures.

Run folder::

    RUN/enac_run.json        marker: seed, library versions, device, host, start time
    RUN/config.yaml          the full config the run is trained on
    RUN/metrics.jsonl        one JSON row per update (see ``Trainer.make_update``'s metrics)
    RUN/checkpoints/         Orbax steps + ``<step>.sha256`` (:mod:`enac_jax.run.checkpoint`)
    RUN/traces_first.npz     σ = 0 episode of θ0 and of the final θ (``traces_last.npz``)
    RUN/fig5_return.png ...  the paper's Figs. 5-9 (:mod:`enac_jax.report.figures`)
"""
from __future__ import annotations

import contextlib
import json
import os
import platform
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import distributed
from ..config import Config, ConfigError, diff, dump, load
from . import checkpoint
from .files import LOCK, MARKER, append_row, read_metrics, run_lock
from .trainer import Trainer


class Terminated(KeyboardInterrupt):
    """SIGTERM (schedulers stop jobs with it) during training: handled like SIGINT -- the last
    finished update is checkpointed and the run is resumable; the CLI exits with 143."""


_TERM = threading.Event()   # a SIGTERM arrived while training (see sigterm_as_terminated)


@contextlib.contextmanager
def sigterm_as_terminated():
    """SIGTERM raises :class:`Terminated` in the main thread while training (elsewhere: as is).

    Python runs the handler wherever the main thread happens to be; when that is inside a
    callback whose exceptions Python ignores (JAX's gc callback is one), the raise is lost. The
    handler therefore also sets a flag, which :func:`raise_if_terminated` turns into
    :class:`Terminated` at the next safe point (the training loop checks it after every update).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        _TERM.set()
        raise Terminated()
    _TERM.clear()
    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
        _TERM.clear()


def raise_if_terminated() -> None:
    """Raise :class:`Terminated` if a SIGTERM came whose exception was swallowed on the way."""
    if _TERM.is_set():
        raise Terminated()


def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse folders that exist and are not ours, or are not writable (before touching them)."""
    if out.exists():
        if not out.is_dir():
            raise ConfigError(f"{out}: output path exists and is not a folder")
        contents = [p for p in out.iterdir() if p.name != LOCK]
        if contents and not (out / MARKER).exists():
            raise ConfigError(f"{out}: output folder exists and is not an enac-jax run")
        if contents and not overwrite:
            raise ConfigError(f"{out}: run folder exists (use --resume {out} or --overwrite)")
        if not os.access(out, os.W_OK):
            raise ConfigError(f"{out}: output folder is not writable")
    else:
        parent = out.parent if str(out.parent) else Path(".")
        p = parent
        while not p.exists():
            p = p.parent
        if not os.access(p, os.W_OK):
            raise ConfigError(f"{out}: cannot create output folder (parent not writable)")


def _env_info(cfg: Config) -> dict:
    import importlib.metadata as md
    vers = {}
    for p in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "optax", "orbax-checkpoint", "numpy"):
        try:
            vers[p] = md.version(p)
        except md.PackageNotFoundError:
            pass
    return {"seed": cfg.train.seed, "versions": vers, "python": platform.python_version(),
            "device": str(jax.devices()[0]), "platform": jax.default_backend(),
            "host": platform.node(), "started": time.strftime("%Y-%m-%dT%H:%M:%S")}


def host_metrics(m: dict) -> dict:
    """A metrics dict of device arrays as JSON-ready Python numbers (non-finite: None)."""
    out = {}
    for k, v in m.items():
        v = np.asarray(v)
        out[k] = v.item() if v.ndim == 0 else v.tolist()
        if isinstance(out[k], float) and not np.isfinite(out[k]):
            out[k] = None
    return out


def train(cfg: Config, out: str | Path, resume: bool = False, init_from: str | None = None,
          overwrite: bool = False, progress: bool = True, stop_after: int | None = None) -> Path:
    """Run (or resume) training into ``out``; returns the run folder.

    Multi-process (``jax.distributed``): every process runs this function (the rollouts and
    evaluations are collective); only process 0 writes the run folder's files (config, marker,
    metrics, traces, figures) and prints progress; checkpoints go through Orbax, which every
    process calls and which writes once.
    """
    out = Path(out)
    distributed.maybe_initialize()    # before is_main_process(), which starts the XLA backend
    main = distributed.is_main_process()
    if resume:
        if not (out / MARKER).exists():
            raise ConfigError(f"{out}: not an enac-jax run folder (nothing to resume)")
        if main and not os.access(out, os.W_OK):
            raise ConfigError(f"{out}: run folder is not writable (nothing to resume into)")
    else:
        check_out_dir(out, overwrite)
    created = not out.exists()
    try:
        with run_lock(out, enabled=main), sigterm_as_terminated():
            if not resume and overwrite:
                for p in out.iterdir():          # the folder's own lock stays: it is held
                    if p.name != LOCK:
                        shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
            return _train(cfg, out, tr=Trainer(cfg), main=main, resume=resume,
                          init_from=init_from, progress=progress, stop_after=stop_after)
    except BaseException:  # stopped before writing (a bad model or --init-from, Ctrl-C while it
        # compiles): a folder this call created holds only the lock, and goes
        if created and main and out.is_dir() and [p.name for p in out.iterdir()] == [LOCK]:
            shutil.rmtree(out)
        raise


def _train(cfg, out, tr, main, resume, init_from, progress, stop_after):
    ts = tr.init_state()
    if init_from is not None:
        src = Path(init_from)
        if not (src / MARKER).exists():
            raise ConfigError(f"{src}: --init-from is not an enac-jax run folder")
        src_ts, _ = checkpoint.restore_state(src, ts)
        if src_ts is None:
            raise ConfigError(f"{src}: --init-from has no readable checkpoint")
        if src_ts.theta.shape != ts.theta.shape:
            raise ConfigError(f"{src}: --init-from θ has {src_ts.theta.shape[0]} parameters, "
                              f"this config's ACTOR has {ts.theta.shape[0]}")
        ts = tr.init_state(theta=jnp.asarray(src_ts.theta))
    _compile(tr, ts, progress and main)
    out.mkdir(parents=True, exist_ok=True)
    metrics_path = out / "metrics.jsonl"
    start = 0
    if resume:
        got, step = checkpoint.restore_state(out, ts)
        if got is not None:
            ts, start = jax.tree_util.tree_map(jnp.asarray, got), step
        rows = [r for r in read_metrics(metrics_path) if r["update"] < start]
        if main:
            metrics_path.write_text("".join(json.dumps(r) + "\n" for r in rows))
        # step folders newer than the restored step are unreadable (restore_state fell back past
        # them); Orbax would skip every save until a newer step than those exists, so move them
        # out of checkpoints/ (kept for inspection) before training continues
        ck = out / "checkpoints"
        bad = sorted((p for p in ck.iterdir() if p.name.isdigit() and int(p.name) > start),
                     key=lambda p: int(p.name)) if ck.is_dir() else []
        if bad and main:
            aside = out / "checkpoints_unreadable"
            aside.mkdir(exist_ok=True)
            for p in bad:
                dst = aside / p.name
                if dst.exists():
                    shutil.rmtree(dst) if dst.is_dir() else dst.unlink()
                os.replace(p, dst)
                (ck / f"{p.name}.sha256").unlink(missing_ok=True)
            print(f"warning: unreadable checkpoints {', '.join(p.name for p in bad)} moved to "
                  f"{aside}; resuming from update {start}", file=sys.stderr)
    else:
        if main:
            dump(cfg, out / "config.yaml")
            (out / MARKER).write_text(json.dumps(_env_info(cfg), indent=1))
            metrics_path.write_text("")
        save_traces(tr, ts.theta, out / "traces_first.npz", write=main)
    if main:
        print(f"ACTOR '{cfg.actor.kind}/{cfg.actor.layout}': {tr.K} parameters; {tr.batch} "
              f"rollouts/update, {tr.ep.horizon} steps/rollout", file=sys.stderr)
    mgr = checkpoint.manager(out)
    total = cfg.train.updates
    bar = None
    if progress and main:
        from tqdm import tqdm
        bar = tqdm(total=total, initial=start, desc="ENAC", unit="upd", file=sys.stderr)
    t_start = time.time()
    u = start
    try:
        with (open(metrics_path, "a") if main else open(os.devnull, "w")) as fh:
            for u in range(start, total):
                t0 = time.time()
                new_ts, m = tr.update(ts)
                m = host_metrics(jax.device_get(m))
                m["update"] = u
                m["episodes"] = (u + 1) * tr.batch
                m["wall_s"] = time.time() - t0
                append_row(fh, m)
                # only now, with row u on disk: a SIGINT before this line saves update u's input
                # state (row u is dropped and recomputed on resume), never a state without its row
                ts = new_ts
                if m.get("skipped") and main:
                    print(f"warning: update {u}: {m['fall_fraction']:.0%} of rollouts fell; θ kept",
                          file=sys.stderr)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(zmp=f"{m['zmp_rms_mm']:.1f}mm", ret=f"{m['ret']:.1f}")
                if (u + 1) % cfg.train.checkpoint_every == 0 or u + 1 == total:
                    checkpoint.save(mgr, ts, u + 1)
                if stop_after is not None and u + 1 >= stop_after:
                    break
                raise_if_terminated()
            raise_if_terminated()
    except KeyboardInterrupt as e:  # SIGINT / SIGTERM: keep what is done, resumable
        done = int(ts.update)
        if done > 0 and done not in mgr.all_steps():
            checkpoint.save(mgr, ts, done)
        if main:
            what = "terminated" if isinstance(e, Terminated) else "interrupted"
            print(f"{what}: checkpoint at update {done}; continue with --resume {out}",
                  file=sys.stderr)
        raise
    if bar is not None:
        bar.close()
    if int(ts.update) >= total:
        save_traces(tr, ts.theta, out / "traces_last.npz", write=main)
        if main:
            try:
                from ..report import figures
            except ImportError as e:  # e.g. a GPU image without matplotlib: `enac-jax plot` later
                print(f"warning: no figures ({e}); run `enac-jax plot --run {out}`", file=sys.stderr)
            else:
                figures.plot_run(out)
    if main:
        print(f"done: {int(ts.update)} updates in {time.time() - t_start:.1f} s -> {out}",
              file=sys.stderr)
    return out


def _compile(tr: Trainer, ts, progress: bool) -> float:
    """The update and the trace rollout compiled side by side (Trainer.compile), before anything
    is written; with ``progress``, the seconds spent are shown while it runs."""
    if not progress:
        return tr.compile(ts)
    from tqdm import tqdm
    with tqdm(desc="compiling the update and the trace rollout", bar_format="{desc}: {elapsed}",
              file=sys.stderr) as bar:
        return tr.compile(ts, tick=lambda s: bar.refresh())


def save_traces(tr: Trainer, theta, path: Path, write: bool = True):
    st, fell, traj = tr.trace_rollout(theta)      # collective: every process runs it
    if not write:
        return
    keep = ("dzmp", "qerr_pos", "qerr_comp", "verr_comp", "tau_comp", "phase", "live", "F")
    np.savez(path, dt=tr.ep.ref.dt, **{k: np.asarray(traj[k])[0] for k in keep})


def load_run(run: str | Path):
    """(cfg, trainer, state) of a finished or partial run folder."""
    run = Path(run)
    if not (run / MARKER).exists():
        raise ConfigError(f"{run}: not an enac-jax run folder")
    cfg = load(run / "config.yaml")
    tr = Trainer(cfg)
    ts, _ = checkpoint.restore_state(run, tr.init_state())
    if ts is None:
        raise ConfigError(f"{run}: no readable checkpoint")
    return cfg, tr, jax.tree_util.tree_map(jnp.asarray, ts)


def resume_config_check(run: Path, cfg: Config, force: bool) -> Config:
    """Refuse to resume ``run`` with a config that differs from its ``config.yaml`` (but in
    ``train.updates``) unless ``force``.  When it proceeds with any difference, ``config.yaml`` is
    rewritten (atomically) with ``cfg`` and the changed keys are printed, so that ``load_run`` and
    ``eval`` rebuild the run from the config it is trained on from now on."""
    run = Path(run)
    saved = load(run / "config.yaml")
    keys = diff(saved, cfg)
    changed = [k for k in keys if k != "train.updates"]
    if changed and not force:
        raise ConfigError(f"{run}: config differs from the run's ({', '.join(changed)}); use --force")
    if keys:
        def value(c, k):
            for part in k.split("."):
                c = getattr(c, part)
            return c
        tmp = run / "config.yaml.tmp"
        dump(cfg, tmp)
        os.replace(tmp, run / "config.yaml")
        print("resume: config.yaml updated: " + ", ".join(
            f"{k} {value(saved, k)!r} -> {value(cfg, k)!r}" for k in keys), file=sys.stderr)
    return cfg


__all__ = ["train", "load_run", "resume_config_check", "check_out_dir", "host_metrics",
           "append_row", "read_metrics", "run_lock", "sigterm_as_terminated",
           "raise_if_terminated", "Terminated", "MARKER", "LOCK"]
