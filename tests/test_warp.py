"""MJX's Warp backend (``sim.impl: warp``) against its JAX implementation: the same episode.

Warp runs its kernels on the CPU too (LLVM), so the same check runs here and in CI: one CTC
step of the quick config from the same state, stepped by each implementation, must give the
same trajectory, sole forces and ZMP error to float32 accuracy over the 333 control steps (the
controller reads the same public fields from both), with Warp stepped in MuJoCo Warp's two
phases around the controller (``sim.warp_kinematics: step1``) and by ``mjx.step`` after the
controller's own position stages (``warp``; its velocity stage ``controller.com_velocity``).

The Warp episode runs in a child process with XLA's CPU backend at -O1, started as soon as the
suite is collected (tests/conftest.py: it runs beside the other modules): under the suite's -O0
(tests/conftest.py) the Warp program's trajectory departs from both its own -O1 run and the JAX
implementation's (sole forces by up to 3.8 N, the ZMP by 2.2 mm, on jax 0.10.2, mujoco-mjx 3.17,
warp-lang 1.18), while the JAX implementation gives the same trajectory at -O0 and -O1 (qpos
within 1e-6). The JAX side is the suite's own program, in this process."""
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np
import pytest

from enac_jax import config
from enac_jax.config import ConfigError
from enac_jax.run.trainer import Trainer
from procenv import child_env

ROOT = Path(__file__).resolve().parent.parent
KEYS = ("qpos", "F", "dzmp")
_WARP_CHILD = """
import json, sys
import jax, numpy as np
from enac_jax import config
from enac_jax.run.trainer import Trainer
out, info = {}, {}
for wk in ("step1", "warp"):
    tr = Trainer(config.load("quick", ["sim.impl=warp", "sim.warp_worlds=64", "sim.warp_graph=none",
                                       "sim.warp_kinematics=" + wk]))
    st, fell, traj = tr.evaluate(tr.theta0, jax.random.PRNGKey(0), mode="ctc", record=True, n=1)
    out.update({wk + "_fell": np.asarray(fell)}, **{wk + "_" + k: np.asarray(traj[k])[0] for k in %r})
    info[wk] = dict(warp=bool(tr.ep.warp), own_sim_model=tr.ep.mx_sim is not tr.ep.mx,
                    graph=int(tr.ep.mx_sim.opt._impl.graph_mode), split=bool(tr.ep._split))
np.savez(sys.argv[1], **out)
print(json.dumps(info))
""" % (KEYS,)


_CHILD: dict = {}


def start_early():
    """Start the Warp episode's child process (once); tests/conftest.py calls this when the
    suite is collected, so that it runs beside the other modules on the second core."""
    if "p" in _CHILD:
        return
    out = Path(tempfile.mkdtemp(prefix="enac-jax-warp-test-")) / "warp.npz"
    o1 = os.environ.get("XLA_FLAGS", "").replace("--xla_backend_optimization_level=0",
                                                 "--xla_backend_optimization_level=1")
    _CHILD["out"] = out
    _CHILD["p"] = subprocess.Popen([sys.executable, "-c", _WARP_CHILD, str(out)], cwd=ROOT,
                                   env=child_env(XLA_FLAGS=o1), stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True)


def stop_early():
    """At the session's end: kill the child if the test never collected it, and remove its
    output folder."""
    p = _CHILD.get("p")
    if p is not None and p.poll() is None:
        p.kill()
        p.communicate()
    if "out" in _CHILD:
        shutil.rmtree(_CHILD["out"].parent, ignore_errors=True)


def _ctc_traj(tr):
    st, fell, traj = tr.evaluate(tr.theta0, jax.random.PRNGKey(0), mode="ctc", record=True, n=1)
    return np.asarray(fell), jax.tree_util.tree_map(lambda x: np.asarray(x)[0], traj)


def test_warp_episode_equals_jax_episode(quick_trainer):
    start_early()             # already running when the whole suite was collected
    p, out = _CHILD["p"], _CHILD["out"]
    stdout, stderr = p.communicate(timeout=900)
    assert p.returncode == 0, stderr[-3000:]
    # sim.warp_graph reaches the Warp model (none: warp.JaxCallableGraphMode.NONE, 0);
    # sim.warp_kinematics: step1 steps in MuJoCo Warp's two phases, warp by mjx.step
    info = json.loads(stdout.strip().splitlines()[-1])
    for wk, split in (("step1", True), ("warp", False)):
        assert info[wk] == {"warp": True, "own_sim_model": True, "graph": 0, "split": split}
    with np.load(out) as z:
        runs = {wk: (z[wk + "_fell"], {k: z[wk + "_" + k] for k in KEYS})
                for wk in ("step1", "warp")}
    # the JAX side: the quick config's own σ = 0 / CTC program (shared with the other modules)
    fell_j, a = _ctc_traj(quick_trainer)
    W = quick_trainer.ep.spec.mass * 9.81
    assert not fell_j.any()
    for fell_w, b in runs.values():
        assert not fell_w.any()
        np.testing.assert_allclose(b["qpos"], a["qpos"], rtol=0, atol=2e-5)
        np.testing.assert_allclose(b["F"], a["F"], rtol=0, atol=1e-3 * W)
        np.testing.assert_allclose(b["dzmp"], a["dzmp"], rtol=0, atol=1e-4)      # m
    # step1 + controller + step2 is mjx.step with the controller before it: one trajectory to
    # float32 rounding (the velocity stage Warp's own in one, controller.com_velocity's in the
    # other)
    b1, b2 = runs["step1"][1], runs["warp"][1]
    np.testing.assert_allclose(b1["qpos"], b2["qpos"], rtol=0, atol=5e-6)
    np.testing.assert_allclose(b1["F"], b2["F"], rtol=0, atol=1e-4 * W)
    np.testing.assert_allclose(b1["dzmp"], b2["dzmp"], rtol=0, atol=2e-5)
    # the sole forces are not trivially equal: they carry the weight and move over the step
    total = a["F"].sum(axis=(1, 2))
    assert abs(np.median(total) / W - 1) < 0.1 and np.ptp(a["F"][:, 0, 0]) > 0.1 * W

    # the contact buffer is sized for sim.warp_worlds episodes: a larger batch is refused
    with pytest.raises(ConfigError, match="sim.warp_worlds"):
        Trainer(config.load("quick", ["sim.impl=warp", "sim.warp_worlds=32",
                                      "enac.batch_size=64"]))
    # Warp's own CUDA graphs need a GPU: refused on the CPU, naming the field
    if jax.default_backend() == "cpu":
        with pytest.raises(ConfigError, match="sim.warp_graph"):
            Trainer(config.load("quick", ["sim.impl=warp", "sim.warp_worlds=64",
                                          "sim.warp_graph=warp"]))
