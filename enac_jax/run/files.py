"""The run folder's plain files, with no JAX in sight (cheap to import): metrics rows that a kill
can tear only at the end, and the lock that keeps a second writer out.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sys
import tempfile
from pathlib import Path

from ..config import ConfigError

LOCK = ".lock"
MARKER = "enac_run.json"          # marks a folder as an enac-jax run folder


@contextlib.contextmanager
def run_lock(out: Path, enabled: bool = True):
    """Hold ``out/.lock`` (an exclusive ``flock``) while a process writes the run folder: a second
    writer is refused with a ConfigError naming the holder's pid. The kernel drops the lock when
    its process dies, so a crashed or killed run never leaves the folder stuck."""
    if not enabled:
        yield
        return
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise ConfigError(f"{out}: another enac-jax process (pid {holder}) is writing this "
                              "run folder") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)       # closing the descriptor releases the lock


def append_row(fh, row: dict) -> None:
    """One metrics row, as one line, flushed to the OS (a kill can tear only the last line)."""
    fh.write(json.dumps(row) + "\n")
    fh.flush()


def read_metrics(path: Path) -> list[dict]:
    """The rows of ``metrics.jsonl``. A torn LAST line (a kill in the middle of a write) is
    dropped with a warning -- its update is recomputed on resume; a bad line before the last is a
    ConfigError naming it."""
    if not path.exists():
        return []
    lines = path.read_text(errors="replace").splitlines()
    rows = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                print(f"warning: {path}: dropped a truncated last line ({len(line)} characters)",
                      file=sys.stderr)
            else:
                raise ConfigError(f"{path}: line {i + 1} is not a JSON row") from None
    return rows


# --------------------------------------------------------------------------- command-line checks
def parse_number(flag: str, text, lo: float, hi: float, integer: bool = False):
    """A command-line number in [lo, hi] (an integer with ``integer``), or a one-line error."""
    try:
        v = int(text) if integer else float(text)
    except (TypeError, ValueError):
        raise ConfigError(f"{flag} {text!r}: expected {'an integer' if integer else 'a number'}") \
            from None
    if not (lo <= v <= hi):
        fmt = (lambda x: str(int(x))) if integer else (lambda x: f"{x:g}")
        raise ConfigError(f"{flag} {text}: must be in {fmt(lo)}..{fmt(hi)}")
    return v


def check_output(out, exts: tuple[str, ...], flag: str = "--out") -> Path:
    """The output file ``out``: its extension one of ``exts``, its folder existing and
    writable, and not itself a folder. Nothing is created."""
    if not out:
        raise ConfigError(f"{flag}: give the output file ({' or '.join('FILE' + e for e in exts)})")
    p = Path(out)
    if p.suffix.lower() not in exts:
        raise ConfigError(f"{flag} {out}: unknown extension {p.suffix or '(none)'!r} "
                          f"(one of {', '.join(exts)})")
    if p.is_dir():
        raise ConfigError(f"{flag} {out}: is a folder")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"{flag} {out}: output folder {parent} does not exist")
    try:                                # os.access says yes to root on read-only mounts
        tempfile.TemporaryFile(dir=parent, prefix=".enac-jax-").close()
    except OSError:
        raise ConfigError(f"{flag} {out}: output folder {parent} is not writable") from None
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(f"{flag} {out}: file exists and is not writable")
    return p


def check_run_folder(run) -> Path:
    """A run folder that ``load_run`` can read (marker, config, a checkpoint step)."""
    r = Path(run)
    if not r.is_dir():
        raise ConfigError(f"--run {run}: no such run folder")
    if not (r / MARKER).exists() or not (r / "config.yaml").exists():
        raise ConfigError(f"--run {run}: not an enac-jax run folder (no {MARKER} / config.yaml)")
    ck = r / "checkpoints"
    if not ck.is_dir() or not any(c.name.isdigit() for c in ck.iterdir()):
        raise ConfigError(f"--run {run}: no checkpoint (checkpoints/ is empty)")
    return r


__all__ = ["LOCK", "MARKER", "append_row", "read_metrics", "run_lock", "parse_number",
           "check_output", "check_run_folder"]
