"""Checkpoints of a run folder: Orbax saves of the TrainState, each verified by a sha256 file.

``checkpoints/<step>/`` is Orbax's; ``checkpoints/<step>.sha256`` (written atomically once the
save has finished) holds :func:`checksum` of the saved state. :func:`restore_state` returns the
newest step that Orbax can read and whose checksum matches, falling back to older ones. The
run's numbers (``TrainState.hp``) are not saved: they come from the run's config.
"""
from __future__ import annotations

import contextlib
import logging
import os
import sys
from pathlib import Path

import jax
import numpy as np


def manager(out: Path):
    import orbax.checkpoint as ocp
    opts = ocp.CheckpointManagerOptions(max_to_keep=3, create=True)
    return ocp.CheckpointManager((out / "checkpoints").absolute(), options=opts)


class CheckpointWriteError(OSError):
    """A checkpoint could not be written (a full disk, a quota, an I/O error). The step is not
    complete -- no checksum file, so :func:`restore_state` never takes it -- and the earlier
    checkpoints are untouched."""


# what Orbax / TensorStore put in the ValueError of a failed write
_WRITE_FAILURE = ("RESOURCE_EXHAUSTED", "No space left", "Failed writing", "os_error_code")


@contextlib.contextmanager
def _orbax_errors_as_one(where, step: int):
    """Orbax logs a failed background write from each of its threads (absl ERROR, with
    tracebacks) before it raises; while saving, its errors are kept to one exception."""
    absl = logging.getLogger("absl")
    level = absl.level
    absl.setLevel(logging.CRITICAL)
    try:
        yield
    except OSError as e:
        raise CheckpointWriteError(f"{where}: checkpoint {step} not written: {e.strerror or e}; "
                                   "the earlier checkpoints are intact") from None
    except ValueError as e:
        msg = str(e)
        if not any(w in msg for w in _WRITE_FAILURE):
            raise
        why = ("no space left on device" if "No space left" in msg or "code='28'" in msg
               else msg.splitlines()[0][:200])
        raise CheckpointWriteError(f"{where}: checkpoint {step} not written: {why}; the earlier "
                                   "checkpoints are intact") from None
    finally:
        absl.setLevel(level)


def save(mgr, ts, step: int) -> bool:
    """Orbax save of ``step``, then its checksum file ``checkpoints/<step>.sha256`` (written
    atomically once the save has finished); checksum files of steps Orbax has deleted
    (``max_to_keep``) are removed.  Returns whether Orbax saved the step; a write that fails
    (full disk, …) raises :class:`CheckpointWriteError`."""
    import orbax.checkpoint as ocp
    host = jax.device_get(ts.replace(hp=None))    # hp comes from the run's config, not the file
    with _orbax_errors_as_one(mgr.directory, step):
        saved = bool(mgr.save(step, args=ocp.args.StandardSave(host)))
        mgr.wait_until_finished()
    if jax.process_index() != 0:      # Orbax writes from the primary process; so do we
        return saved
    d = Path(mgr.directory)
    if saved:
        tmp = d / f"{step}.sha256.tmp"
        with _orbax_errors_as_one(d, step):
            try:
                with open(tmp, "w") as fh:
                    fh.write(checksum(host) + "\n")
                    fh.flush()
                    os.fsync(fh.fileno())
                os.replace(tmp, d / f"{step}.sha256")
            except OSError:
                tmp.unlink(missing_ok=True)
                raise
    else:
        print(f"warning: checkpoint {step} not saved (Orbax skipped it: a step >= {step} exists "
              f"in {d})", file=sys.stderr)
    for f in d.glob("*.sha256*"):     # stale: the step folder is gone (or a leftover tmp file)
        if f.name.endswith(".tmp") or not (d / f.name.split(".")[0]).is_dir():
            f.unlink(missing_ok=True)
    return saved


def checksum(ts) -> str:
    """sha256 over every leaf of a (host) TrainState, in pytree leaf order: index, dtype, shape
    and the raw bytes of each leaf; ``hp`` (not checkpointed) is left out."""
    import hashlib
    if getattr(ts, "hp", None) is not None:
        ts = ts.replace(hp=None)
    h = hashlib.sha256()
    for i, x in enumerate(jax.tree_util.tree_leaves(ts)):
        x = np.ascontiguousarray(np.asarray(x))
        h.update(f"{i}:{x.dtype.str}:{x.shape};".encode())
        h.update(x.tobytes())
    return h.hexdigest()


def restore_state(out: Path, template, step=None):
    """Latest (or given) complete checkpoint of a run; falls back to older ones if one is bad.

    A step is bad when Orbax cannot restore it or when the restored state does not match the
    step's checksum file (``checkpoints/<step>.sha256``, written by :func:`save`).  A step without
    a checksum file (a run saved before checksums existed, or a kill between the finished Orbax
    save and the checksum write) is accepted with a warning that it was not verified.  Each step
    is tried with a fresh CheckpointManager: a failed restore can leave a manager unusable for
    every other step."""
    import orbax.checkpoint as ocp
    d = (Path(out) / "checkpoints").absolute()
    if step is None:
        mgr = manager(out)
        steps = sorted(mgr.all_steps(), reverse=True)
        mgr.close()
    else:
        steps = [step]
    tmpl = jax.device_get(template.replace(hp=None))
    for s in steps:
        mgr = manager(out)
        try:
            ts = mgr.restore(s, args=ocp.args.StandardRestore(tmpl))
            why = None
        except Exception as e:  # a truncated or corrupted checkpoint: try the previous one
            why = type(e).__name__
        finally:
            mgr.close()
        if why is None:
            f = d / f"{s}.sha256"
            if not f.exists():
                print(f"warning: checkpoint {s} has no checksum file ({f.name}); restored "
                      "unverified", file=sys.stderr)
                return ts.replace(hp=template.hp), int(s)
            try:
                if f.read_text().strip() == checksum(ts):
                    return ts.replace(hp=template.hp), int(s)
                why = "checksum mismatch"
            except (OSError, UnicodeDecodeError) as e:
                why = f"checksum file: {type(e).__name__}"
        print(f"warning: checkpoint {s} unreadable ({why}); trying an older one", file=sys.stderr)
    return None, None


__all__ = ["manager", "save", "checksum", "restore_state", "CheckpointWriteError"]
