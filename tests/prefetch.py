"""The suite's largest MJX programs, built in one background thread from the start of the run.

XLA's CPU compile of a program runs on one core and releases the GIL, and most of the suite
runs on one core of the two: so tests/conftest.py starts :func:`start` once the tests are
collected, and the programs below compile beside the first modules. A test module takes what it
needs with :func:`get`, which waits for the thread if it is still on that program and builds it in
the calling thread if the thread was not started (one module run alone). What the thread
compiled is in the persistent cache too, for the CLI subprocesses of the tests.

* ``quick``: the quick config's Trainer with its σ = 0 / CTC evaluation program (record=True,
  n=1), the one eval, train()'s traces, render and test_env / test_warp run.
* ``reliability``: test_reliability.py's seed-1 Trainer of the small runs (tests/overrides.py),
  its update and its trace rollout compiled by ``Trainer.compile`` (what the module's CLI runs
  load).
* ``walk``: test_walk.py's stabilised 4-step walk of 2 seeds: (cfg, trainer, params, keys,
  compiled program).
"""
from __future__ import annotations

import threading

WALK_STEPS, WALK_SEEDS = 4, (10000, 10001)

_lock = threading.Lock()
_state: dict = {}          # name -> ("building", Event) | ("done", value) | ("error", exception)
_thread: threading.Thread | None = None


def _quick():
    from enac_jax import config
    from enac_jax.run.trainer import Trainer
    tr = Trainer(config.load("quick"))
    tr._trace_rollout(tr._ev.lower, tr.theta0).compile()
    return tr


def _reliability():
    from enac_jax import config
    from enac_jax.run.trainer import Trainer
    from overrides import SMALL_RUN
    tr = Trainer(config.load("quick", SMALL_RUN + ["train.seed=1"]))
    tr.compile(tr.init_state())
    return tr


def _walk():
    from enac_jax import config
    from enac_jax.biped.episode import Episode
    from enac_jax.run.trainer import Trainer
    from enac_jax.studies import walk
    assert walk.DEFAULT_FIRST_SEED == WALK_SEEDS[0]
    cfg = walk.window_config(config.load("walk", ["actor.double_support_input=soles"]),
                             "stabilised", WALK_STEPS)
    tr = Trainer(cfg, Episode(cfg))
    params, keys = walk.seed_conditions(tr.ep, cfg, list(WALK_SEEDS))
    f = walk.make_program(tr, "ctc", record=True)
    return cfg, tr, params, keys, f.lower(tr.theta0, params, keys).compile()


BUILDERS = {"quick": _quick, "reliability": _reliability, "walk": _walk}


def _claim(name):
    """Mark ``name`` as being built by the caller; None if it is built or being built already."""
    with _lock:
        if name in _state:
            return None
        ev = threading.Event()
        _state[name] = ("building", ev)
        return ev


def _build(name, ev):
    try:
        value = ("done", BUILDERS[name]())
    except BaseException as e:     # re-raised by get() in the test that needs it
        value = ("error", e)
    with _lock:
        _state[name] = value
    ev.set()


def start(names) -> None:
    """Build ``names`` one after another in a daemon thread (once per process)."""
    global _thread
    if _thread is not None:
        return

    def run():
        for n in names:
            ev = _claim(n)
            if ev is not None:
                _build(n, ev)
    _thread = threading.Thread(target=run, name="prefetch", daemon=True)
    _thread.start()


def get(name):
    """The built value of ``name``: waits for the background thread, or builds it here."""
    ev = _claim(name)
    if ev is not None:
        _build(name, ev)
    with _lock:
        kind, value = _state[name]
    if kind == "building":
        value.wait()
        with _lock:
            kind, value = _state[name]
    if kind == "error":
        raise value
    return value
