"""The run folder's plain files, with no JAX in sight (cheap to import): metrics rows that a kill
can tear only at the end, and the lock that keeps a second writer out.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sys
from pathlib import Path

from ..config import ConfigError

LOCK = ".lock"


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


__all__ = ["LOCK", "append_row", "read_metrics", "run_lock"]
