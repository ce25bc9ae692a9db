"""What a cluster does to a run folder, on real processes and signals (no MJX compile here): a
SIGKILL in the middle of a metrics row, a second writer, a crashed writer's lock, a read-only run
folder on resume, the exit statuses of SIGINT and SIGTERM."""
import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from enac_jax import cli, config
from enac_jax.run import files, loop

ROOT = Path(__file__).resolve().parent.parent

# a writer process: metrics rows of ~4 MB through the training loop's own append_row, forever
_WRITER = """
import sys
from enac_jax.run.files import append_row
with open(sys.argv[1], "a") as fh:
    i = 0
    while True:
        append_row(fh, {"update": i, "pad": "x" * 4_000_000, "end": i})
        i += 1
"""

# a process that holds the run folder's lock, prints its pid once it has it, then sleeps
_HOLDER = """
import sys, time
from pathlib import Path
from enac_jax.run.files import run_lock
with run_lock(Path(sys.argv[1])):
    print("locked", flush=True)
    time.sleep(600)
"""


@contextlib.contextmanager
def _tmpfs(path: Path, size: str):
    """A real small filesystem mounted at ``path`` (root: CI runs as root), unmounted after."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (CI runs as root)")
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return env


def _last_byte(path):
    with open(path, "rb") as fh:
        fh.seek(0, os.SEEK_END)
        if fh.tell() == 0:
            return b"\n"
        fh.seek(-1, os.SEEK_END)
        return fh.read(1)


def test_sigkill_during_metrics_writes_tears_at_most_the_last_line(tmp_path, capsys):
    """Real SIGKILLs at random moments of a writer: every kill leaves only complete rows before the
    last line; read_metrics keeps those and drops a torn last line with a warning. A kill lands in
    the middle of a row in at least one of the tries (else the test tested nothing)."""
    import random
    rng = random.Random(1)
    torn = 0
    for i in range(12):
        path = tmp_path / f"m{i}.jsonl"
        p = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], env=_env())
        t_end = time.time() + 60
        while (not path.exists() or path.stat().st_size == 0) and time.time() < t_end:
            time.sleep(0.005)
        # half the kills at a random moment, half as soon as a row is seen half-written
        if i % 2:
            time.sleep(rng.uniform(0.0, 0.4))
        else:
            t_end = time.time() + 10
            while time.time() < t_end and _last_byte(path) == b"\n":
                time.sleep(0.0005)
        p.send_signal(signal.SIGKILL)
        p.wait()
        text = path.read_text()
        whole = text.endswith("\n")
        capsys.readouterr()
        rows = files.read_metrics(path)
        warned = "dropped a truncated last line" in capsys.readouterr().err
        assert warned == (not whole), (i, len(text))
        torn += not whole
        assert [r["update"] for r in rows] == list(range(len(rows)))
        assert all(r["end"] == r["update"] and len(r["pad"]) == 4_000_000 for r in rows)
        if torn and i >= 3:
            break
    assert torn >= 1


def test_a_bad_row_before_the_last_is_an_error(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"update": 0}\n{"upd\n{"update": 2}\n')
    with pytest.raises(config.ConfigError, match=r"line 2 is not a JSON row"):
        files.read_metrics(path)


def test_second_writer_is_refused_and_a_killed_writer_leaves_no_stale_lock(tmp_path, capsys):
    out = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(out)], env=_env(),
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        cfg = config.load("quick")
        # a second `enac-jax train` on the same folder: one line naming the holder, exit 2, and
        # nothing of the folder touched (--overwrite deletes only once it holds the lock)
        (out / "keep.txt").write_text("x")
        (out / loop.MARKER).write_text("{}")
        before = sorted(p.name for p in out.iterdir())
        with pytest.raises(config.ConfigError, match=rf"pid {holder.pid}\) is writing"):
            loop.train(cfg, out, overwrite=True, progress=False)
        assert sorted(p.name for p in out.iterdir()) == before
        rc = cli.main(["train", "--config", "quick", "--out", str(out), "--overwrite",
                       "--no-progress"])
        err = [l for l in capsys.readouterr().err.splitlines() if not l.startswith("Failed to")]
        assert rc == 2 and len(err) == 1 and "is writing this run folder" in err[0], err
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    with files.run_lock(out):      # the kernel released the dead holder's lock
        assert (out / files.LOCK).read_text().strip() == str(os.getpid())


def test_resume_into_a_read_only_run_folder_is_refused_before_any_work(tmp_path, monkeypatch):
    """Root ignores permission bits (CI runs as root), so the refusal is checked through the
    os.access call it makes; nothing is written."""
    out = tmp_path / "run"
    out.mkdir()
    (out / loop.MARKER).write_text("{}")
    real = os.access
    monkeypatch.setattr(loop.os, "access", lambda p, mode, **kw: (
        False if mode & os.W_OK and Path(p) == out else real(p, mode, **kw)))
    with pytest.raises(config.ConfigError, match="run folder is not writable"):
        loop.train(config.load("quick"), out, resume=True, progress=False)
    assert sorted(p.name for p in out.iterdir()) == [loop.MARKER]


@pytest.mark.parametrize("exc,rc", [(KeyboardInterrupt, 130), (loop.Terminated, 143)])
def test_interrupt_exit_statuses(monkeypatch, capsys, exc, rc):
    def dispatch(args):
        raise exc()
    monkeypatch.setattr(cli, "_dispatch", dispatch)
    assert cli.main(["plot", "--run", "nowhere"]) == rc
    assert ("terminated" if rc == 143 else "interrupted") in capsys.readouterr().err


def test_sigterm_raises_terminated_only_while_training():
    """loop's SIGTERM handler turns the signal into Terminated (a KeyboardInterrupt, so the loop's
    checkpoint-on-interrupt path runs) and restores the previous handler afterwards."""
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(loop.Terminated):
        with loop.sigterm_as_terminated():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)
    assert signal.getsignal(signal.SIGTERM) == before


def test_sigterm_swallowed_by_a_finaliser_still_stops_training():
    """Python ignores exceptions raised in finalisers and gc callbacks (JAX runs one), so a SIGTERM
    that lands there loses its Terminated; the handler's flag still stops the loop at its next
    check. Here a real SIGTERM is delivered inside ``__del__``."""
    import gc

    class Dies:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(10000):          # the handler runs (and its raise is lost) in here
                pass

    with loop.sigterm_as_terminated():
        d = Dies()
        del d
        gc.collect()
        time.sleep(0.1)                      # nothing raised: the exception was swallowed
        with pytest.raises(loop.Terminated):
            loop.raise_if_terminated()
    loop.raise_if_terminated()               # the flag does not outlive the training block


def test_full_disk_during_a_checkpoint_keeps_the_previous_one(tmp_path, capfd, monkeypatch):
    """A real full filesystem (a 2 MiB tmpfs): the save of a checkpoint that does not fit raises
    one CheckpointWriteError (Orbax's per-thread error logs kept out), the incomplete step is never
    restored, the previous checkpoint restores exactly, and the CLI turns the error into one line
    and exit status 1."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from enac_jax.run import checkpoint
    from enac_jax.run.trainer import TrainState
    with _tmpfs(tmp_path / "disk", "2m") as disk:
        out = disk / "run"
        out.mkdir()
        small = TrainState(theta=jnp.arange(10.0), lstate={"a": jnp.ones(5)},
                           key=jax.random.PRNGKey(0), update=jnp.int32(1))
        mgr = checkpoint.manager(out)
        assert checkpoint.save(mgr, small, 1)
        big = small.replace(theta=jax.random.normal(jax.random.PRNGKey(1), (1_000_000,)),
                            update=jnp.int32(2))        # 4 MB of incompressible data
        capfd.readouterr()
        with pytest.raises(checkpoint.CheckpointWriteError, match="checkpoint 2 not written: no "
                           "space left on device; the earlier checkpoints are intact") as e:
            checkpoint.save(mgr, big, 2)
        assert "Traceback" not in capfd.readouterr().err
        mgr.close()
        assert not (out / "checkpoints" / "2.sha256").exists()
        ts, step = checkpoint.restore_state(out, small)
        assert step == 1
        np.testing.assert_array_equal(np.asarray(ts.theta), np.asarray(small.theta))
        err = e.value

        def dispatch(args):
            raise err
        monkeypatch.setattr(cli, "_dispatch", dispatch)
        assert cli.main(["plot", "--run", str(out)]) == 1
        lines = [l for l in capfd.readouterr().err.splitlines() if l.strip()]
        assert len(lines) == 1 and "no space left on device" in lines[0], lines


def test_run_folder_on_a_read_only_mount_is_refused_before_any_work(tmp_path, capsys):
    """A real read-only filesystem (a tmpfs remounted ro: root cannot write there either): a new
    run and a resume are both refused with one line, exit status 2, before any compile."""
    with _tmpfs(tmp_path / "ro", "1m") as disk:
        (disk / "run").mkdir()
        (disk / "run" / loop.MARKER).write_text("{}")
        (disk / "run" / "config.yaml").write_text("train:\n  updates: 1\n")
        subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True)
        for args, what in ((["--resume", str(disk / "run")], "run folder is not writable"),
                           (["--config", "quick", "--out", str(disk / "new")],
                            "parent not writable")):
            rc = cli.main(["train", *args, "--no-progress"])
            err = [l for l in capsys.readouterr().err.splitlines() if not l.startswith("Failed")]
            assert rc == 2 and len(err) == 1 and what in err[0], err
        assert sorted(p.name for p in disk.rglob("*")) == ["config.yaml", loop.MARKER, "run"]
