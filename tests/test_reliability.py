"""Reliability: interruptions, corrupted checkpoints, faults in rollouts, bad input, seeds.

Runs use the quick config with the overrides test_train.py uses (``OVR``, tests/overrides.py's
``SMALL_RUN``), so that every compiled program is a persistent-cache hit (tests/conftest.py's cache is handed to the subprocesses).

* ``run_a`` -- the uninterrupted reference, trained in-process by ``loop.train`` with the
  ``update`` program the seed-1 trainer has already traced (``Trainer`` shares it by
  ``trainer.program_key``, which leaves train.seed out; a program that differed from the CLI
  processes' own would show up as a mismatch below, never as a silent pass); no trace files or
  figures (they cost a trace and do not enter the comparison).
* CLI subprocesses (``python -m enac_jax.cli train``), started in the background by a thread
  (:class:`_Orchestra`) once this process has compiled their programs (``warm``), while the
  in-process tests compute:
  ``b`` is SIGKILLed at a random moment after its first checkpoint appears (half of the seeds:
  during the next checkpoint save), then ``--resume``d; ``c`` runs with
  ``train.checkpoint_every=10`` (no checkpoint yet) and gets SIGTERM right after its first metrics
  row: the handler must write the checkpoint and exit with 143; then ``--resume --force`` with a
  changed key that does not touch training (``compare.seeds``). The resumes run ``cli.main`` in
  this process.

Set ``ENAC_RELIABILITY_SEED`` to replay the SIGKILL moment of a failing run (it is printed in
the assertion messages).
"""
from __future__ import annotations

import contextlib
import copy
import io
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from enac_jax import cli, config
from enac_jax.run import checkpoint, loop
from enac_jax.run.trainer import Trainer
from overrides import SMALL_RUN
from procenv import child_env

ROOT = Path(__file__).resolve().parent.parent
OVR = SMALL_RUN
TRAIN = ["train", "--config", "quick", "--no-progress"] + sum((["--set", o] for o in OVR), [])
KILL_WINDOW_S = 4.0           # the rest of the run after checkpoint 1: ~1 s of updates and saves, then traces and figures
RUNS_TIMEOUT_S = 900.0


# --------------------------------------------------------------------------- helpers
def _rows(run, drop_wall=True):
    p = Path(run) / "metrics.jsonl"
    rows = [json.loads(l) for l in p.read_text().splitlines() if l.strip()] if p.exists() else []
    if drop_wall:
        for r in rows:
            r.pop("wall_s", None)
    return rows


def _steps(run):
    d = Path(run) / "checkpoints"
    return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit()) if d.exists() else []


def _saving(run):
    """An Orbax save in progress: its '<step>.orbax-checkpoint-tmp-<time>' folder exists."""
    d = Path(run) / "checkpoints"
    try:
        return any(".orbax-checkpoint-tmp" in p.name for p in d.iterdir())
    except FileNotFoundError:
        return False


def _leaves_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def _all_finite(tree):
    return all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(tree)
               if np.issubdtype(np.asarray(x).dtype, np.inexact))


def _snapshot(folder):
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in Path(folder).rglob("*")}


def _one_line(err):
    lines = [l for l in err.strip().splitlines() if l.strip() and not l.startswith("Failed to import")]
    assert len(lines) == 1, err
    return lines[0]


# --------------------------------------------------------------------------- background CLI runs
_WATCH = """
import os, signal, sys, time
path, pid = sys.argv[1], int(sys.argv[2])
while True:
    try:
        os.kill(pid, 0)
    except OSError:
        sys.exit(1)                      # the run ended before its first row
    try:
        if os.path.getsize(path) > 0:
            os.kill(pid, signal.SIGTERM)       # a scheduler's stop (Slurm, Kubernetes)
            sys.exit(0)
    except OSError:
        pass
    time.sleep(0.005)
"""


def _default_signals():
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class _Proc:
    def __init__(self, name, args, logs):
        self.name, self.args, self.log = name, args, logs / f"{name}.log"
        self._fh = open(self.log, "w")
        # SIG_DFL for SIGINT in the child: a suite started in the background by a non-interactive
        # shell (`make test &`) inherits SIGINT ignored, and Python then installs no
        # KeyboardInterrupt handler, so the SIGINT test would measure the shell, not the code
        self.p = subprocess.Popen([sys.executable, "-m", "enac_jax.cli", *args], cwd=ROOT,
                                  env=child_env(), stdout=self._fh, stderr=subprocess.STDOUT,
                                  preexec_fn=_default_signals)
        self.t0, self.t1 = time.time(), None

    def done(self):
        if self.p.poll() is not None and self.t1 is None:
            self.t1 = time.time()
            self._fh.close()
        return self.p.returncode is not None

    @property
    def rc(self):
        return self.p.returncode

    def text(self):
        return self.log.read_text()

    def describe(self):
        return f"{self.name}: rc={self.rc}, {((self.t1 or time.time()) - self.t0):.0f} s\n{self.text()[-3000:]}"


class _Orchestra(threading.Thread):
    def __init__(self, base: Path):
        super().__init__(daemon=True)
        self.base = base
        self.b, self.c = base / "b", base / "c"
        self.seed = int(os.environ.get("ENAC_RELIABILITY_SEED", time.time_ns() % 2 ** 31))
        rng = random.Random(self.seed)
        # "time": SIGKILL at a uniform moment in [0, KILL_WINDOW_S] after the first checkpoint
        # (an update, a save, the final traces and figures, or after the end); "save": at the
        # first checkpoint save seen in progress after the first checkpoint (else at the moment)
        self.kill_mode = rng.choice(["time", "save"])
        self.kill_delay = rng.uniform(0.0, KILL_WINDOW_S)
        self.procs: dict[str, _Proc] = {}
        self.info: dict = {"seed": self.seed, "kill_mode": self.kill_mode,
                           "kill_delay_s": round(self.kill_delay, 2)}
        self.error = None

    def _start(self, name, args):
        self.procs[name] = _Proc(name, args, self.base)

    def run(self):
        try:
            self._run()
        except BaseException as e:  # reported by the `runs` fixture
            self.error = e

    def _run(self):
        P = self.procs
        self._start("b", TRAIN + ["--out", str(self.b)])
        self._start("c", TRAIN + ["--out", str(self.c), "--set", "train.checkpoint_every=10"])
        # the SIGTERM comes from a watcher PROCESS: this thread shares the GIL with the in-process
        # tests, whose tracing and lowering can hold it for seconds (c then finished unsignalled)
        watcher = subprocess.Popen([sys.executable, "-c", _WATCH, str(self.c / "metrics.jsonl"),
                                    str(P["c"].p.pid)])
        kill_at = sigint_sent = None
        t_end = time.time() + RUNS_TIMEOUT_S
        while time.time() < t_end:
            now = time.time()
            b = P["b"]
            if kill_at is None and _steps(self.b):
                kill_at = now + (self.kill_delay if self.kill_mode == "time" else 3 * KILL_WINDOW_S)
                self.info["b_steps_at_first_checkpoint"] = _steps(self.b)
                t_first = now
            saving = kill_at is not None and self.kill_mode == "save" and _saving(self.b)
            if kill_at is not None and (now >= kill_at or saving) and "b_killed" not in self.info:
                self.info["b_kill_point"] = ("during a checkpoint save" if saving else
                                             f"{now - t_first:.1f} s after the first checkpoint")
                self.info["b_killed"] = not b.done()
                if not b.done():
                    b.p.send_signal(signal.SIGKILL)
                    b.p.wait()
                b.done()
                self.info["b_steps_at_kill"] = _steps(self.b)
                self.info["b_rows_at_kill"] = _rows(self.b)
            if b.done() and "b_steps_at_exit" not in self.info:
                self.info.setdefault("b_steps_at_kill", _steps(self.b))
                self.info.setdefault("b_rows_at_kill", _rows(self.b))
                self.info.setdefault("b_killed", False)
                self.info["b_steps_at_exit"] = _steps(self.b)
            c = P["c"]
            if sigint_sent is None and watcher.poll() is not None:
                sigint_sent = now
            if c.done() and "c_steps_at_exit" not in self.info:
                self.info["c_steps_at_exit"] = _steps(self.c)
                self.info["c_rows_at_exit"] = _rows(self.c)
            if b.done() and c.done():
                self.info["wall_s"] = {n: round(p.t1 - p.t0, 1) for n, p in P.items()}
                return
            time.sleep(0.02)
        raise TimeoutError(f"CLI runs not done after {RUNS_TIMEOUT_S} s: " +
                           "; ".join(p.describe() for p in P.values()))

    def stop(self):
        for p in self.procs.values():     # only the processes this module started
            if isinstance(p, _InProcess):
                continue
            if p.p.poll() is None:
                p.p.kill()
                p.p.wait()
            p.done()


class _InProcess:
    """A CLI command run in this process (``cli.main``), with _Proc's rc, args, text, describe."""

    def __init__(self, name, args):
        self.name, self.args = name, args
        buf = io.StringIO()
        t0 = time.time()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            self.rc = cli.main(args)
        self.wall_s, self._text = time.time() - t0, buf.getvalue()

    def text(self):
        return self._text

    def describe(self):
        return f"{self.name} (in-process): rc={self.rc}, {self.wall_s:.0f} s\n{self._text[-3000:]}"


@pytest.fixture(scope="module")
def orchestra(tmp_path_factory, warm):
    o = _Orchestra(tmp_path_factory.mktemp("cli_runs"))
    o.start()
    yield o
    o.stop()


@pytest.fixture(scope="module")
def warm(trainer1):
    """The programs every CLI run of this module executes -- the update and the σ = 0 trace
    rollout of train()'s traces_first/last -- compiled once (Trainer.compile, the two side by
    side), in this process, into the persistent cache, before the CLI processes start: they then
    load them instead of compiling the same two programs on the same two cores."""
    trainer1.compile(trainer1.init_state())


@pytest.fixture(scope="module")
def overlap(request):
    """Start the background CLI runs now (so they overlap this in-process test) when a test of
    this pytest run will need them."""
    if any("orchestra" in getattr(it, "fixturenames", ()) for it in request.session.items):
        request.getfixturevalue("orchestra")


@pytest.fixture(scope="module")
def runs(orchestra):
    """The background runs b and c, then their resumes: ``train --resume`` through ``cli.main``
    in this process (the signals under test hit the CLI processes; the resumes share this
    process's compiled programs, trainer.program_key)."""
    orchestra.join(RUNS_TIMEOUT_S + 60)
    if orchestra.error is not None:
        raise orchestra.error
    assert not orchestra.is_alive(), "background CLI runs did not finish"
    P = orchestra.procs
    P["b_resume"] = _InProcess("b_resume", ["train", "--resume", str(orchestra.b), "--no-progress"])
    P["c_resume"] = _InProcess("c_resume", ["train", "--resume", str(orchestra.c), "--force", "--set",
                                            "compare.seeds=2", "--no-progress"])
    return orchestra


@pytest.fixture(scope="module")
def trainer1():
    """A Trainer of the same config with train.seed=1 (an Episode and a TrainState template)."""
    cfg = config.load("quick", OVR + ["train.seed=1"])
    return Trainer(cfg)


def _train_in_process(trainer, cfg, out, **kw):
    """train.train with ``trainer`` (its jitted update already traced); no trace files, no figures."""
    from enac_jax.report import figures as plots
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(loop, "Trainer", lambda c, episode=None: trainer)
        mp.setattr(loop, "save_traces", lambda *a, **k: None)
        mp.setattr(plots, "plot_run", lambda run: [])
        return loop.train(cfg, out, progress=False, **kw)


@pytest.fixture(scope="module")
def run_a(trainer1, tmp_path_factory):
    """The uninterrupted reference run (seed 0), in-process: its Trainer shares trainer1's
    episode and update program (trainer.program_key: train.seed is not part of it)."""
    cfg0 = config.load("quick", OVR)
    t0 = Trainer(cfg0)
    assert t0.update is trainer1.update
    return _train_in_process(t0, cfg0, tmp_path_factory.mktemp("inproc") / "a")


# --------------------------------------------------------------------------- faults in rollouts
@pytest.fixture(scope="module")
def injected(trainer1, warm):
    """Faults injected as values of the condition and of θ into the program every run of this
    module already has (``Trainer.trace_rollout``: the σ = 0 recorded rollout, compiled by
    ``warm``), one rollout each: 0 normal, 1 qpos all NaN (a NaN initial deviation), 2 a NaN
    compensation torque (θ all NaN: the physics blows up from a finite state), 3 the base below
    fall.min_base_height (the stance sole started that far below the floor); then
    Trainer.make_update() on injected batches built from them: rows [0, 2] (half fell: masked,
    update proceeds), then all four rows (3/4: skipped)."""
    tr = trainer1
    cfg = tr.cfg
    p0 = tr.ep.params.nominal()
    # the reset puts the base about at the reference's height: 5 cm below the fall height
    drop = float(p0.q0[0, 2]) - (cfg.fall.min_base_height - 0.05)
    dq, dv = p0.init_dev
    theta_nan = jnp.full_like(tr.theta0, jnp.nan)
    cases = [(tr.theta0, p0), (tr.theta0, p0.at_deviation((dq * jnp.nan, dv))),
             (theta_nan, p0), (tr.theta0, p0.replace(sole_z0=p0.sole_z0 - drop))]
    runs = [jax.device_get(tr.trace_rollout(th, p)) for th, p in cases]
    st = jax.tree_util.tree_map(lambda *x: np.concatenate(x), *[r[0] for r in runs])
    fell = np.concatenate([r[1] for r in runs])
    traj = {k: np.concatenate([r[2][k] for r in runs]) for k in runs[0][2]}
    key = jax.random.PRNGKey(3)
    kp, kr = jax.random.split(key)
    psi = jax.random.normal(kp, (4, tr.K), jnp.float32).at[1].set(jnp.nan)   # the NaN episode's
    R = (jnp.asarray(st.ret) + jax.random.normal(kr, (4,), jnp.float32)).at[1].set(jnp.nan)

    def update_on(rows, ts):
        t = copy.copy(tr)
        pick = lambda x: jnp.asarray(x)[np.asarray(rows)]
        t.rollouts = lambda theta, key, n, **kw: (pick(psi), pick(R),
                                                  jax.tree_util.tree_map(pick, st), pick(fell), None)
        return jax.device_get(jax.jit(t.make_update())(ts))

    ts0 = tr.init_state()
    ts1, m1 = update_on([0, 2], ts0)
    ts2, m2 = update_on([0, 1, 2, 3], ts1)
    return dict(st=st, fell=fell, traj=traj, ts0=jax.device_get(ts0), ts1=ts1, m1=m1,
                ts2=ts2, m2=m2, drop=drop)


def test_nan_and_fall_set_done_and_never_leak(overlap, injected, trainer1):
    fell, traj = injected["fell"], injected["traj"]
    live = np.asarray(traj["live"])                  # (4, H)
    np.testing.assert_array_equal(fell, [False, True, True, True])
    assert np.all(live[0]) and not np.any(live[1:])   # the faults end the episode in step 1
    # what the rollout feeds into ψ, R, the statistics and the next ACTOR input: finite, masked
    for k in ("r", "dzmp", "inside", "live"):
        assert np.all(np.isfinite(np.asarray(traj[k], float))), k
    for i in (1, 2, 3):
        assert np.all(traj["r"][i] == 0) and np.all(traj["dzmp"][i] == 0)
        assert not np.any(traj["inside"][i])
    # a blow-up from a finite state (2) and a fall (3): the state is frozen at its last finite
    # value (the reset state) through every step, and every output is finite (but the NaN torque
    # command itself)
    qpos = np.asarray(traj["qpos"])
    for i in (2, 3):
        np.testing.assert_array_equal(qpos[i], np.broadcast_to(qpos[i, 0], qpos[i].shape))
    assert qpos[2, 0, 2] - qpos[3, 0, 2] == pytest.approx(injected["drop"], abs=1e-5)
    assert qpos[3, 0, 2] < trainer1.cfg.fall.min_base_height < qpos[2, 0, 2]
    for i in (0, 2, 3):
        for k, v in traj.items():
            if not (i == 2 and k == "tau_comp"):
                assert np.all(np.isfinite(np.asarray(v, float)[i])), (i, k)
    # the statistics of the fallen rollouts count no step
    np.testing.assert_array_equal(np.asarray(injected["st"].n)[1:], 0.0)
    assert float(np.asarray(injected["st"].n)[0]) == live.shape[1]


def test_injected_faults_masked_out_of_enac(injected, trainer1):
    ts0, ts1, m1, ts2, m2 = (injected[k] for k in ("ts0", "ts1", "m1", "ts2", "m2"))
    # rows [0, 2]: the blown-up rollout is masked, counted, and the update proceeds on the other
    assert int(m1["fell"]) == 1 and float(m1["fall_fraction"]) == 0.5 and not bool(m1["skipped"])
    assert bool(m1["stepped"])
    assert not np.array_equal(np.asarray(ts1.theta), np.asarray(ts0.theta))
    # exactly one rollout entered the statistics (n = 1, scaled by post_step_decay after the step)
    assert float(ts1.lstate.stats.n) == pytest.approx(trainer1.cfg.enac.post_step_decay * 1.0)
    # all four rows: 3 of 4 fell or went NaN > max_fall_fraction: skipped, counted
    assert int(m2["fell"]) == 3 and float(m2["fall_fraction"]) == 0.75 and bool(m2["skipped"])
    for ts in (ts1, ts2):
        assert _all_finite((ts.theta, ts.lstate.opt_state, ts.lstate.stats, ts.lstate.w_ref))
    for m in (m1, m2):
        assert all(np.isfinite(float(v)) for v in m.values()), m


def test_skipped_update_keeps_theta(injected):
    """A skipped update keeps θ and the learner's state as they were: zeroing the mask alone is not
    enough, since enac.enac_update would still step on the statistics carried from earlier
    updates (post_step_decay > 0, n > 0, gate open)."""
    ts1, ts2, m2 = injected["ts1"], injected["ts2"], injected["m2"]
    assert bool(m2["skipped"]) and not bool(m2["stepped"])
    np.testing.assert_array_equal(np.asarray(ts2.theta), np.asarray(ts1.theta))
    assert _leaves_equal(ts2.lstate.opt_state, ts1.lstate.opt_state)
    assert _leaves_equal(ts2.lstate.stats, ts1.lstate.stats) and _leaves_equal(ts2.lstate.w_ref, ts1.lstate.w_ref)
    assert float(ts1.lstate.stats.n) > 0                        # there were carried statistics to step on
    # the key and the update counter still advance
    assert int(ts2.update) == int(ts1.update) + 1
    assert not np.array_equal(np.asarray(ts2.key), np.asarray(ts1.key))
    assert float(m2["theta_norm"]) == pytest.approx(float(np.linalg.norm(np.asarray(ts1.theta))))


# --------------------------------------------------------------------------- bad input (in-process CLI)
_LEGS = ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")
_AXES = ("0 0 1", "1 0 0", "0 1 0", "0 1 0", "0 1 0", "1 0 0")


def _legged_mjcf_without_sole_points():
    legs, acts = [], []
    for side, y in (("right", -0.05), ("left", 0.05)):
        xml = (f'<body name="{side}_foot" pos="0 0 -0.05"><joint name="{side}_ankle_roll" axis="1 0 0"/>'
               f'<geom type="box" size="0.07 0.04 0.01" mass="0.2"/><site name="{side}_sole" pos="0 0 -0.01"/></body>')
        for j, ax in reversed(list(zip(_LEGS[:-1], _AXES[:-1]))):
            xml = (f'<body name="{side}_{j}_link" pos="0 0 -0.05"><joint name="{side}_{j}" axis="{ax}"/>'
                   f'<geom type="capsule" fromto="0 0 0 0 0 -0.05" size="0.01" mass="0.1"/>{xml}</body>')
        legs.append(xml.replace('pos="0 0 -0.05"', f'pos="0 {y} -0.1"', 1))
        acts += [f'<motor joint="{side}_{j}" ctrlrange="-10 10" ctrllimited="true"/>' for j in _LEGS]
    return ('<mujoco model="no_sole_points"><worldbody><geom name="floor" type="plane" size="3 3 0.1"/>'
            '<body name="base" pos="0 0 0.5"><freejoint name="root"/><geom type="box" size="0.1 0.08 0.1" mass="4"/>'
            + "".join(legs) + "</body></worldbody><actuator>" + "".join(acts) + "</actuator></mujoco>")


_BARE_MJCF = ('<mujoco model="bare"><worldbody><body name="base" pos="0 0 0.5"><freejoint/>'
              '<geom type="sphere" size="0.1" mass="1"/></body></worldbody></mujoco>')


@pytest.mark.parametrize("xml,expect", [
    (_legged_mjcf_without_sole_points(), "sole sensing point 'right_F1' not found"),
    (_BARE_MJCF, "'right_hip_pitch' is not an actuated joint"),
], ids=["legs_no_sole_points", "bare_free_body"])
def test_mjcf_without_sole_points_exit_2_nothing_written(overlap, tmp_path, capsys, xml, expect):
    model = tmp_path / "robot.xml"
    model.write_text(xml)
    out = tmp_path / "run"
    rc = cli.main(TRAIN[:1] + ["--out", str(out)] + TRAIN[1:] + ["--set", f"model.path={model}"])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2, line
    assert expect in line and str(model) in line, line
    assert not out.exists()


_UNPRIVILEGED_CLI = """
import contextlib, io, json, sys
from enac_jax import cli
res = []
for out in sys.argv[2:]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli.main(json.loads(sys.argv[1]) + ["--out", out])
    res.append([rc, err.getvalue()])
print("RESULT " + json.dumps(res))
"""


def test_output_folder_not_writable_chmod(overlap, tmp_path, capsys):
    """A real read-only folder (mode 0o500). Root ignores permission bits, so where the suite runs
    as root (CI) the CLI runs in a child without capabilities (setpriv: root without
    CAP_DAC_OVERRIDE obeys the bits like any user); otherwise in-process."""
    import shutil as _sh
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    cases = ((ro / "run", "parent not writable"), (ro, "not writable"))
    try:
        if os.access(ro, os.W_OK):
            if _sh.which("setpriv") is None:
                pytest.skip("running as root without setpriv: a 0o500 folder stays writable "
                            "(the simulated test below covers the check)")
            args = TRAIN[:1] + TRAIN[1:]
            p = subprocess.run(["setpriv", "--inh-caps=-all", "--bounding-set=-all",
                                sys.executable, "-c", _UNPRIVILEGED_CLI, json.dumps(args),
                                *(str(o) for o, _ in cases)],
                               env=child_env(), cwd=ROOT, capture_output=True, text=True,
                               timeout=600)
            out = [l for l in p.stdout.splitlines() if l.startswith("RESULT ")]
            assert p.returncode == 0 and out, p.stdout + p.stderr
            results = json.loads(out[-1][len("RESULT "):])
        else:
            results = []
            for out, _ in cases:
                rc = cli.main(TRAIN[:1] + ["--out", str(out)] + TRAIN[1:])
                results.append([rc, capsys.readouterr().err])
        for (rc, err), (out, what) in zip(results, cases):
            line = _one_line(err)
            assert rc == 2 and what in line and str(out) in line, line
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o700)


def test_output_folder_not_writable_simulated(overlap, tmp_path, capsys, monkeypatch):
    """The same refusal where the test cannot take write permission away (root): os.access, the
    check enac_jax.run.loop.check_out_dir makes before touching anything, reports the folder read-only."""
    ro = tmp_path / "ro"
    ro.mkdir()
    real = os.access
    monkeypatch.setattr(loop.os, "access", lambda p, mode, **kw: (
        False if (mode & os.W_OK and Path(p).resolve().is_relative_to(ro.resolve())) else real(p, mode, **kw)))
    for out, what in ((ro / "run", "parent not writable"), (ro, "not writable")):
        rc = cli.main(TRAIN[:1] + ["--out", str(out)] + TRAIN[1:])
        line = _one_line(capsys.readouterr().err)
        assert rc == 2 and what in line and str(out) in line, line
    assert list(ro.iterdir()) == []


# --------------------------------------------------------------------------- seeds
@pytest.fixture(scope="module")
def seed1_update(trainer1):
    ts0 = trainer1.init_state()
    ts1, m = trainer1.update(ts0)
    return jax.device_get((ts0, ts1, m))


def test_seed1_first_update_is_finite(overlap, seed1_update):
    ts0, ts1, m = seed1_update
    assert _all_finite((ts1.theta, ts1.lstate.stats, ts1.lstate.opt_state)) and np.isfinite(float(m["ret"]))


def test_different_seed_gives_different_rollouts(run_a, seed1_update):
    ts0, ts1, m = seed1_update
    row0 = _rows(run_a)[0]
    ta1, _ = checkpoint.restore_state(run_a, ts0, step=1)
    assert float(m["ret"]) != row0["ret"]
    assert float(m["zmp_rms_mm"]) != row0["zmp_rms_mm"]
    assert not np.array_equal(np.asarray(ts1.theta), np.asarray(ta1.theta))
    assert not np.array_equal(np.asarray(ts0.key), np.asarray(ta1.key))


# --------------------------------------------------------------------------- corrupted checkpoints
def _data_files(step_dir):
    return sorted((p for p in (step_dir / "default").rglob("*") if p.is_file() and p.parent.name == "d"),
                  key=lambda p: p.stat().st_size)


def _truncate(p, frac=0.5):
    b = p.read_bytes()
    p.write_bytes(b[:int(len(b) * frac)])


CORRUPTIONS = {
    "truncate_largest_data_file": lambda d: _truncate(_data_files(d)[-1]),
    "empty_largest_data_file": lambda d: _truncate(_data_files(d)[-1], 0.0),
    "delete_a_data_file": lambda d: _data_files(d)[-1].unlink(),
    "delete_item_metadata": lambda d: (d / "default" / "_METADATA").unlink(),
    "delete_manifest": lambda d: (d / "default" / "manifest.ocdbt").unlink(),
}


@pytest.fixture
def run_copy(run_a, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(run_a, dst)
    return dst


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")   # Orbax's event loop
@pytest.mark.parametrize("how", sorted(CORRUPTIONS))
def test_corrupt_latest_checkpoint_falls_back_with_warning(run_copy, trainer1, capfd, how):
    tmpl = trainer1.init_state()
    good2, _ = checkpoint.restore_state(run_copy, tmpl, step=2)
    capfd.readouterr()
    CORRUPTIONS[how](run_copy / "checkpoints" / "3")
    ts, step = checkpoint.restore_state(run_copy, tmpl)
    err = capfd.readouterr().err
    assert step == 2, err
    assert "warning: checkpoint 3 unreadable" in err, err
    assert _leaves_equal(ts, good2)


def test_leftover_tmp_dir_of_a_killed_save_is_ignored(run_copy, trainer1):
    """What a SIGKILL during an Orbax save leaves behind: a partial '<step>.orbax-checkpoint-tmp-*'."""
    tmpl = trainer1.init_state()
    good3, _ = checkpoint.restore_state(run_copy, tmpl)
    tmp = run_copy / "checkpoints" / "4.orbax-checkpoint-tmp-1700000000000000"
    shutil.copytree(run_copy / "checkpoints" / "3", tmp)
    _truncate(_data_files(tmp)[-1])
    (tmp / "commit_success.txt").unlink(missing_ok=True)
    ts, step = checkpoint.restore_state(run_copy, tmpl)
    assert step == 3 and _leaves_equal(ts, good3)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("how", ["delete_item_folder", "empty_step_folder"])
def test_corrupt_latest_step_folder_falls_back(run_a, run_copy, trainer1, capfd, how):
    """A step without its item folder (or an empty one) falls back to the older step: each step is
    tried with a fresh CheckpointManager, since after a failed restore a reused one fails every
    older step too. A resume from step 2 then does not get stuck behind the broken step 3 (Orbax
    skips saves older than its newest)."""
    d = run_copy / "checkpoints" / "3"
    tmpl = trainer1.init_state()
    good2, _ = checkpoint.restore_state(run_copy, tmpl, step=2)
    if how == "delete_item_folder":
        shutil.rmtree(d / "default")
    else:
        shutil.rmtree(d)
        d.mkdir()
    ts, step = checkpoint.restore_state(run_copy, tmpl)
    err = capfd.readouterr().err
    assert step == 2 and _leaves_equal(ts, good2), err
    assert "warning: checkpoint 3 unreadable" in err, err
    # --resume (in-process, the same compiled update): the broken step 3 is moved aside, update
    # 2 is recomputed and saved as a new step 3, equal to the uninterrupted run's
    _train_in_process(trainer1, config.load(run_copy / "config.yaml"), run_copy, resume=True)
    err = capfd.readouterr().err
    assert "unreadable checkpoints 3 moved to" in err, err
    assert (run_copy / "checkpoints_unreadable" / "3").is_dir()
    assert _steps(run_copy) == [1, 2, 3] and _rows(run_copy) == _rows(run_a)
    ts3, step = checkpoint.restore_state(run_copy, tmpl)
    ta, _ = checkpoint.restore_state(run_a, tmpl)
    assert step == 3 and _leaves_equal(ts3, ta)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_bit_flip_in_latest_checkpoint_is_detected(run_copy, trainer1, capfd):
    """A flipped byte in the array data (here stats.A), which Orbax restores silently, is caught
    by the state's sha256 (checkpoints/<step>.sha256): warning, fallback to step 2."""
    tmpl = trainer1.init_state()
    good2, _ = checkpoint.restore_state(run_copy, tmpl, step=2)
    p = _data_files(run_copy / "checkpoints" / "3")[-1]      # the largest array-data file
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0x40
    p.write_bytes(bytes(b))
    capfd.readouterr()
    ts, step = checkpoint.restore_state(run_copy, tmpl)
    err = capfd.readouterr().err
    assert step == 2 and _leaves_equal(ts, good2), err
    assert "warning: checkpoint 3 unreadable (checksum mismatch)" in err, err


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_checksum_files_written_verified_and_pruned(run_copy, trainer1, capfd):
    """Every checkpoint has a <step>.sha256 of its state; a step without one (saved before
    checksums existed) is restored with a warning; a save past max_to_keep removes the checksum of
    the step Orbax deleted."""
    d = run_copy / "checkpoints"
    tmpl = trainer1.init_state()
    assert sorted(p.name for p in d.glob("*.sha256*")) == ["1.sha256", "2.sha256", "3.sha256"]
    good3, _ = checkpoint.restore_state(run_copy, tmpl)
    assert (d / "3.sha256").read_text().strip() == checkpoint.checksum(jax.device_get(good3))
    (d / "3.sha256").unlink()
    capfd.readouterr()
    ts, step = checkpoint.restore_state(run_copy, tmpl)
    err = capfd.readouterr().err
    assert step == 3 and _leaves_equal(ts, good3) and "checkpoint 3 has no checksum file" in err, err
    mgr = checkpoint.manager(run_copy)
    assert checkpoint.save(mgr, good3, 4)
    mgr.close()
    assert _steps(run_copy) == [2, 3, 4]
    assert sorted(p.name for p in d.glob("*.sha256*")) == ["2.sha256", "4.sha256"]
    ts, step = checkpoint.restore_state(run_copy, tmpl)
    assert step == 4 and _leaves_equal(ts, good3)


# --------------------------------------------------------------------------- interruptions
def test_sigint_between_state_advance_and_row_write_loses_no_row(trainer1, tmp_path):
    """The state advances only after its metrics row is on disk: a SIGINT between the two must
    never save checkpoint u+1 while metrics.jsonl ends at row u-1."""
    out = tmp_path / "run"
    real = json.dumps
    hit = []

    def dumps(obj, *a, **k):    # SIGINT arriving right there (the handler raises KeyboardInterrupt)
        if isinstance(obj, dict) and "ret" in obj and obj.get("update") == 1 and not hit:
            hit.append(1)
            raise KeyboardInterrupt
        return real(obj, *a, **k)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(json, "dumps", dumps)
        with pytest.raises(KeyboardInterrupt):
            _train_in_process(trainer1, trainer1.cfg, out)
    saved, rows = _steps(out), [r["update"] for r in _rows(out)]
    _train_in_process(trainer1, trainer1.cfg, out, resume=True)
    got = [r["update"] for r in _rows(out)]
    assert got == [0, 1, 2], f"checkpoints {saved} and rows {rows} at the interrupt; after --resume rows {got}"


def test_sigkill_at_random_point_then_resume_equals_uninterrupted(runs, run_a):
    P, info = runs.procs, runs.info
    msg = f"{info}\n{P['b'].describe()}\n{P['b_resume'].describe()}"
    assert P["b"].rc in (0, -signal.SIGKILL), msg
    assert P["b_resume"].rc == 0, msg
    assert 1 in info["b_steps_at_kill"], msg
    rows_a, rows_b = _rows(run_a), _rows(runs.b)
    assert [r["update"] for r in rows_b] == [0, 1, 2], msg        # no duplicated or missing rows
    assert rows_b == rows_a, msg
    _, _, tb = loop.load_run(runs.b)
    ta, _ = checkpoint.restore_state(run_a, tb)
    np.testing.assert_array_equal(np.asarray(tb.theta), np.asarray(ta.theta), err_msg=msg)
    assert _leaves_equal(tb, ta), msg                              # optimizer state, statistics, key
    assert _steps(runs.b) == [1, 2, 3] and (runs.b / "traces_last.npz").exists(), msg


def test_sigterm_saves_checkpoint_exits_143_and_resumes(runs, run_a, trainer1):
    """A real SIGTERM to a real CLI training process (after its first metrics row) is handled like
    SIGINT: the last finished update is checkpointed, exit status 143, and --resume ends where the
    uninterrupted run ends."""
    P, info = runs.procs, runs.info
    msg = f"{info}\n{P['c'].describe()}\n{P['c_resume'].describe()}"
    assert P["c"].rc == 143, msg
    assert "Traceback" not in P["c"].text(), msg
    # checkpoint_every=10: the only checkpoint when it stopped is the one the handler wrote,
    # at the last update whose row is in metrics.jsonl
    k = len(info["c_rows_at_exit"])
    # (a signal in the microseconds between row k's write and the state advance saves the state of
    # update k - 1 instead; row k is then recomputed on resume: nothing lost either way)
    assert k >= 1 and info["c_steps_at_exit"] in ([k], [k - 1] if k > 1 else []), msg
    done = info["c_steps_at_exit"][0] if info["c_steps_at_exit"] else 0
    assert f"terminated: checkpoint at update {done}; continue with --resume" in P["c"].text(), msg
    assert P["c_resume"].rc == 0, msg
    assert _rows(runs.c) == _rows(run_a), msg
    tc, step = checkpoint.restore_state(runs.c, trainer1.init_state())
    ta, _ = checkpoint.restore_state(run_a, trainer1.init_state())
    assert step == 3
    assert _leaves_equal(tc, ta), msg


def test_resume_with_changed_key_refuses_listing_it_force_proceeds(runs, capsys):
    before = _snapshot(runs.b)
    rc = cli.main(["train", "--resume", str(runs.b), "--no-progress", "--set", "gait.speed=0.5",
                   "--set", "enac.gamma=0.99"])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2, line
    assert "gait.speed" in line and "enac.gamma" in line and "--force" in line, line
    assert _snapshot(runs.b) == before                           # nothing touched
    # --force with a changed key proceeds (run c was resumed that way, to the same result)
    c = runs.procs["c_resume"]
    assert c.rc == 0 and "config differs" not in c.text(), c.describe()
    assert "compare.seeds=2" in c.args
    # ... and records the config it trained on: config.yaml rewritten, the changed key printed
    assert "config.yaml updated: compare.seeds 5 -> 2" in c.text(), c.describe()
    saved_c = config.load(runs.c / "config.yaml")
    assert saved_c.compare.seeds == 2
    started = config.load("quick", OVR + ["train.checkpoint_every=10"])
    assert config.diff(started, saved_c) == ["compare.seeds"]
    assert not (runs.c / "config.yaml.tmp").exists()


# --------------------------------------------------------------------------- reproducibility
def test_same_seed_reproducible_and_run_info(runs, run_a):
    rows_a = _rows(run_a)
    info = runs.info
    # b and c are separate CLI processes started from scratch: what they wrote before they were
    # stopped, and their files after resuming, equal the in-process run a's, bit for bit
    assert info["c_rows_at_exit"] == rows_a[:len(info["c_rows_at_exit"])]
    assert info["b_rows_at_kill"] == rows_a[:len(info["b_rows_at_kill"])]
    assert _rows(runs.b) == rows_a == _rows(runs.c)
    assert len(rows_a) == 3
    print("CLI runs:", json.dumps({k: v for k, v in info.items() if "rows" not in k}))
    metas = [json.loads((run / loop.MARKER).read_text()) for run in (run_a, runs.b, runs.c)]
    for run, meta in zip((run_a, runs.b, runs.c), metas):
        assert meta["seed"] == 0
        for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "orbax-checkpoint", "numpy", "optax", "flax"):
            assert meta["versions"].get(pkg), (pkg, meta)
        assert meta["device"] and meta["platform"] == jax.default_backend() and meta["python"]
        assert config.load(run / "config.yaml").train.seed == 0
    same = lambda m: {k: m[k] for k in ("seed", "versions", "device", "platform", "python")}
    assert same(metas[0]) == same(metas[1]) == same(metas[2])
