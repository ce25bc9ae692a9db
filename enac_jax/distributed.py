"""Rollouts over every device and host, through JAX's own machinery (no home-made scheduler).

* :func:`maybe_initialize` joins a multi-host run with ``jax.distributed.initialize`` when the
  standard environment variables say so (``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``,
  ``JAX_PROCESS_ID``); without them it does nothing (one host).  It must run before anything
  touches the XLA backend (``jax.devices()``, an array, a model put on the device).
* :func:`make_mesh` is a ``jax.sharding.Mesh`` of all devices of all processes
  (``jax.devices()``), batch axis ``"batch"`` (or any shape: ``shape=``).  Its axes are
  ``AxisType.Auto``: XLA's SPMD partitioner inserts the collectives (so the sums over the batch
  in ``enac.stats_update``, ΦᵀΦ and ΦᵀR, become per-device partial sums plus one all-reduce
  inside the same jit).
* :func:`batch_map` is ``jax.vmap`` over the leading axis, partitioned over the mesh's batch axis
  with ``jax.shard_map``: each device vmaps its own N/D keys with no communication during the
  episode, and the outputs are batch-sharded global arrays.  The same code runs on one device (a
  mesh of one: the shard is the whole batch) and on many -- there is no branch for one.

  Why ``shard_map`` and not only ``with_sharding_constraint`` on the keys: with the constraint
  alone, XLA's partitioner also splits the vmapped MJX episode correctly, but it turns the
  batched solver ``while`` loop's "any rollout not converged" test into an all-reduce over the
  devices (checked on 4 CPU devices: one ``pred[] all-reduce`` in the loop condition), i.e. one
  cross-device synchronisation per solver iteration per physics step.  Inside ``shard_map`` that
  test stays per device.  The keys are still constrained to the batch sharding first.

Sweeps (several seeds of one learner × policy as one program, ``compare --vmap-seeds``):
:func:`make_sweep_mesh` is a 2-D mesh ``("seeds", "batch")`` whose seeds axis has
:func:`sweep_axis_size` = gcd(device count, number of seeds) devices -- the largest divisor of the
device count that divides the seeds (1 on one device, or when they share no factor: then every
device works on every seed's batch, as before).  :func:`sweep_map` is ``jax.vmap(fn,
spmd_axis_name="seeds")`` under one ``jax.jit``: the stacked per-seed states (leading axis S) are
placed with ``NamedSharding(mesh, P("seeds"))`` and the outputs keep that sharding; inside ``fn``,
:func:`batch_map` partitions each seed's rollouts over ``"batch"`` (the vmapped ``shard_map`` and
sharding constraints get ``"seeds"`` on the leading axis from ``spmd_axis_name``), so a rollout
array is ``P("seeds", "batch")`` and the sums over the batch (ΦᵀΦ, ΦᵀR) are per seed: partial
sums plus an all-reduce over the ``"batch"`` devices of each seed group only
(``tests/test_distributed.py`` checks the replica groups of the compiled update).

Batches that do not divide evenly: the *training* batch (``enac.batch_size``) must be a multiple
of the device count -- :func:`check_batch` raises :class:`~enac_jax.config.ConfigError` (padding
would silently spend up to D−1 rollouts per update on nothing).  Every other batch (evaluation
with ``n = 1``, held-out episodes, sequential mode's one rollout per update) is padded by
:func:`batch_map` up to the next multiple (duplicated inputs) and the padding is cut off again.
"""
from __future__ import annotations

import functools
import inspect
import math
import os
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec as P

from .config import ConfigError

BATCH = "batch"
SEEDS = "seeds"
ENV_COORDINATOR = "JAX_COORDINATOR_ADDRESS"
ENV_NUM_PROCESSES = "JAX_NUM_PROCESSES"
ENV_PROCESS_ID = "JAX_PROCESS_ID"

__all__ = ["BATCH", "SEEDS", "distributed_params", "maybe_initialize", "is_main_process",
           "batched_like", "make_mesh", "batch_sharding", "replicated_sharding", "shard_batch", "replicate",
           "constrain_batch", "constrain_replicated", "check_batch", "padded_size", "batch_map",
           "on_mesh", "n_devices", "model_device", "sweep_axis_size", "make_sweep_mesh",
           "sweep_sharding", "shard_sweep", "sweep_map"]


# --------------------------------------------------------------------------- multi-host
def _int_or_none(key: str, v):
    if v is None or v == "":
        return None
    try:
        return int(v)
    except (TypeError, ValueError):
        raise ConfigError(f"{key}: expected an integer, got {v!r}") from None


def distributed_params(source=None) -> dict | None:
    """``dict(coordinator_address=, num_processes=, process_id=)`` of a multi-host run, or None.

    ``source``: None (``os.environ``), a mapping with the ``JAX_*`` keys (an environment), or a
    config object with a ``distributed`` section (``coordinator_address``, ``num_processes``,
    ``process_id``; enac_jax's Config has none today).  Environment variables win over a config.
    None when no coordinator address is given (a single-host run).
    """
    cfg = {}
    env = os.environ
    if isinstance(source, Mapping):
        env = source
    elif source is not None:
        d = getattr(source, "distributed", None)
        if d is not None:
            cfg = {k: getattr(d, k, None) for k in ("coordinator_address", "num_processes",
                                                      "process_id")}
    addr = env.get(ENV_COORDINATOR) or cfg.get("coordinator_address")
    if not addr:
        return None
    num = _int_or_none(ENV_NUM_PROCESSES, env.get(ENV_NUM_PROCESSES, cfg.get("num_processes")))
    pid = _int_or_none(ENV_PROCESS_ID, env.get(ENV_PROCESS_ID, cfg.get("process_id")))
    return dict(coordinator_address=str(addr), num_processes=num, process_id=pid)


def maybe_initialize(source=None, **kwargs) -> bool:
    """Call ``jax.distributed.initialize`` if a coordinator address is given; idempotent.

    Returns True when this process is part of a (now) initialised multi-process run.  A missing
    process count / id is left to JAX's cluster auto-detection (SLURM, Open MPI, ...).  ``kwargs``
    go to ``jax.distributed.initialize`` (e.g. ``initialization_timeout``, ``local_device_ids``).
    """
    if jax.distributed.is_initialized():
        return True
    p = distributed_params(source)
    if p is None:
        return False
    try:
        jax.distributed.initialize(**p, **kwargs)
    except RuntimeError as e:
        if "before" in str(e):
            raise RuntimeError(
                f"{ENV_COORDINATOR} is set but the XLA backend is already initialised: call "
                "enac_jax.distributed.maybe_initialize() at program start, before anything uses "
                "JAX (devices, arrays, Episode / Trainer)") from e
        raise
    return True


def is_main_process() -> bool:
    """True in process 0 (the one that writes metrics, logs and shared files)."""
    return jax.process_index() == 0


def to_host(tree):
    """``jax.device_get`` that also works on arrays spread over processes (a sweep's ``P("seeds")``
    metrics when the seeds axis spans hosts): those are gathered to every process first
    (``multihost_utils.process_allgather``, a collective: every process must call this).  Arrays
    this process holds in full, replicated ones included, are read locally."""
    def get(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable and not x.is_fully_replicated:
            from jax.experimental import multihost_utils
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return jax.device_get(x)
    return jax.tree_util.tree_map(get, tree)


# --------------------------------------------------------------------------- mesh and shardings
def model_device():
    """Where to put the MJX model and data (``mjx.put_model`` / ``make_data``'s ``device``): in a
    multi-process run this process's first device (MJX's default, ``jax.devices()[0]``, belongs
    to process 0); one process: None, MJX's default, unchanged."""
    return jax.local_devices()[0] if jax.process_count() > 1 else None


def make_mesh(axis_names: Sequence[str] = (BATCH,), devices=None,
              shape: Sequence[int] | None = None) -> Mesh:
    """A mesh of all devices (``jax.devices()``: every process's).

    ``shape`` None: every device along the first axis name, further axis names get size 1.
    Otherwise one size per axis name, their product the device count (e.g. ``("seeds",
    "batch")``, ``(2, 2)``; see :func:`make_sweep_mesh`).  Axis types are ``Auto``: the
    partitioner places the collectives (explicit-sharding mode would reject the contraction
    over the sharded batch axis in ΦᵀΦ without an ``out_sharding``).
    """
    names = tuple(axis_names)
    if not names:
        raise ValueError("make_mesh: at least one axis name")
    devs = list(jax.devices() if devices is None else devices)
    if shape is None:
        shape = (len(devs),) + (1,) * (len(names) - 1)
    shape = tuple(int(n) for n in shape)
    if len(shape) != len(names) or math.prod(shape) != len(devs):
        raise ValueError(f"make_mesh: shape {shape} for axes {names} does not cover the "
                         f"{len(devs)} devices")
    return jax.make_mesh(shape, names, axis_types=(AxisType.Auto,) * len(names), devices=devs)


def n_devices(mesh: Mesh, axis: str = BATCH) -> int:
    return int(mesh.shape[axis])


def batch_sharding(mesh: Mesh, axis: str = BATCH) -> NamedSharding:
    """Leading (batch) axis split over ``axis``, the rest of each array whole on each device."""
    return NamedSharding(mesh, P(axis))


def replicated_sharding(mesh: Mesh) -> NamedSharding:
    """A full copy on every device of the mesh (θ, optimizer state, ENAC statistics)."""
    return NamedSharding(mesh, P())


def shard_batch(tree, mesh: Mesh, axis: str = BATCH):
    """``jax.device_put`` of every leaf with the batch sharding (outside jit).

    Multi-process: every process passes the same global value; each puts its own shards.
    """
    return jax.device_put(tree, batch_sharding(mesh, axis))


def replicate(tree, mesh: Mesh):
    """``jax.device_put`` of every leaf replicated over the mesh (outside jit)."""
    return jax.device_put(tree, replicated_sharding(mesh))


def constrain_batch(tree, mesh: Mesh, axis: str = BATCH):
    """``jax.lax.with_sharding_constraint`` to the batch sharding (inside jit)."""
    s = batch_sharding(mesh, axis)
    return jax.tree_util.tree_map(lambda x: jax.lax.with_sharding_constraint(x, s), tree)


def constrain_replicated(tree, mesh: Mesh):
    """``jax.lax.with_sharding_constraint`` to replication (inside jit)."""
    s = replicated_sharding(mesh)
    return jax.tree_util.tree_map(lambda x: jax.lax.with_sharding_constraint(x, s), tree)


def check_batch(n: int, mesh: Mesh, key: str = "enac.batch_size", axis: str = BATCH) -> None:
    """ConfigError unless the batch ``n`` is a positive multiple of the mesh's batch-axis size."""
    d = n_devices(mesh, axis)
    if n < 1 or n % d:
        lo = (n // d) * d
        hint = f"{lo} or {lo + d}" if lo > 0 else f"{d}"
        raise ConfigError(f"{key}: {n} rollouts per update do not divide over the {d} devices "
                          f"of the mesh (use a multiple of {d}, e.g. {hint})")


def padded_size(n: int, mesh: Mesh, axis: str = BATCH) -> int:
    d = n_devices(mesh, axis)
    return -(-n // d) * d


def batch_map(fn: Callable, mesh: Mesh, *args, axis: str = BATCH, replicated=()):
    """``jax.vmap(fn)(*args)`` with the leading axis partitioned over ``mesh[axis]``.

    ``args`` are pytrees batched along their leading axis (size n); ``replicated`` a tuple of
    pytrees passed whole to every device (θ) after the batched arguments:
    ``fn(*batched_leaves_i, *replicated)``.  Inside a jit the outputs are batch-sharded global
    arrays: a following reduction over the batch (``Φᵀ Φ``) is compiled as local partial sums and
    one all-reduce.  n not a multiple of the device count: the inputs are padded by repeating the
    first rows and the outputs cut back to n.

    Inside a jit, ``fn`` must not close over traced values of the enclosing function (θ of the
    update): pass them in ``replicated``.  A closed-over tracer keeps the outer (Auto) mesh in its
    type and e.g. ``jnp.where`` inside the per-device (Manual) region then raises "Context mesh
    ... should match the mesh of sharding".  Concrete constants (the MJX model) may be closed over.
    """
    leaves = jax.tree_util.tree_leaves(args)
    if not leaves:
        raise ValueError("batch_map: no batched argument")
    n = int(leaves[0].shape[0])
    n_pad = padded_size(n, mesh, axis)
    if n_pad != n:
        idx = jnp.arange(n_pad) % n
        args = jax.tree_util.tree_map(lambda x: jnp.take(x, idx, axis=0), args)
    args = constrain_batch(args, mesh, axis)
    replicated = constrain_replicated(tuple(replicated), mesh)
    nb = len(args)

    def local(*a):
        return jax.vmap(lambda *b: fn(*b, *a[nb:]), in_axes=(0,) * nb)(*a[:nb])

    in_specs = (P(axis),) * nb + (P(),) * len(replicated)
    out = jax.shard_map(local, mesh=mesh, in_specs=in_specs, out_specs=P(axis),
                        check_vma=False)(*args, *replicated)
    if n_pad != n:
        out = jax.tree_util.tree_map(lambda x: x[:n], out)
    return out


def on_mesh(jitted: Callable, mesh: Mesh, static_argnames: Sequence[str] = (),
            sharding: NamedSharding | None = None):
    """``jitted`` with its array arguments placed on ``mesh`` first (``jax.device_put``).

    ``sharding`` None: replicated over the mesh (θ, optimizer state); :func:`sweep_map` passes the
    sweep sharding ``P("seeds")``.  A jit's cache key includes where its inputs live: a fresh state
    (uncommitted single-device arrays) and the state an update returns (on the mesh) would
    otherwise compile the same program twice.  Arguments already placed like that pass through
    untouched; ``None`` and the ``static_argnames`` are left alone.  ``.lower`` and ``.jitted``
    are kept.
    """
    rep = replicated_sharding(mesh) if sharding is None else sharding
    static = frozenset(static_argnames)
    try:
        sig = inspect.signature(jitted)
    except (TypeError, ValueError):
        sig = None

    names = list(sig.parameters) if sig is not None else []
    put = lambda t: jax.device_put(t, rep)

    def place(args, kwargs):
        pos = names[:len(args)] + [None] * (len(args) - len(names))
        a = tuple(x if n in static else put(x) for n, x in zip(pos, args))
        return a, {n: x if n in static else put(x) for n, x in kwargs.items()}

    @functools.wraps(jitted)
    def call(*args, **kwargs):
        a, k = place(args, kwargs)
        return jitted(*a, **k)

    def lower(*args, **kwargs):
        a, k = place(args, kwargs)
        return jitted.lower(*a, **k)

    call.lower = lower
    call.jitted = jitted
    return call


# --------------------------------------------------------------------------- sweeps
def sweep_axis_size(n_sweep: int, n_devices_total: int) -> int:
    """Devices on the seeds axis: the largest divisor of the device count that divides
    ``n_sweep`` (= gcd; 1 on one device)."""
    if n_sweep < 1 or n_devices_total < 1:
        raise ValueError(f"sweep_axis_size: need n_sweep, devices >= 1, got {n_sweep}, "
                         f"{n_devices_total}")
    return math.gcd(int(n_sweep), int(n_devices_total))


def make_sweep_mesh(n_sweep: int, devices=None) -> Mesh:
    """2-D mesh ``("seeds", "batch")`` of all devices: :func:`sweep_axis_size` devices on the
    seeds axis, the rest on the batch axis (seeds outermost: each seed's batch group is a block
    of consecutive devices -- on a multi-host mesh, the same host where it fits)."""
    devs = list(jax.devices() if devices is None else devices)
    g = sweep_axis_size(n_sweep, len(devs))
    return make_mesh((SEEDS, BATCH), devs, shape=(g, len(devs) // g))


def sweep_sharding(mesh: Mesh, axis: str = SEEDS) -> NamedSharding:
    """Leading (sweep) axis split over ``axis``, replicated over the other axes."""
    return NamedSharding(mesh, P(axis))


def shard_sweep(tree, mesh: Mesh, axis: str = SEEDS):
    """``jax.device_put`` of every leaf (leading axis S) with the sweep sharding (outside jit)."""
    return jax.device_put(tree, sweep_sharding(mesh, axis))


def batched_like(tree, ref):
    """``tree`` with a zero (``False`` for booleans) that depends on ``ref`` added to every leaf,
    the same values (the zero is 0 for any ``ref``, NaN included). Under ``jax.vmap`` each leaf
    is then batched like ``ref``: a ``lax.scan`` started from such a carry is batched once by
    JAX's scan rule, which otherwise batches the body a second time when outputs come back
    batched where the carry was not (in the update: the accumulators, the last action, MJX's
    solver count and contact indices, the kinematics' frames; ~25 % of its trace)."""
    r = jnp.ravel(ref)[0]
    zero = jnp.where(r == r, 0, 0)

    def add(x):
        if x.dtype == jnp.bool_:
            return x | zero.astype(bool)
        return x + zero.astype(x.dtype)
    return jax.tree_util.tree_map(add, tree)


def sweep_map(fn: Callable, mesh: Mesh, axis: str = SEEDS, compiler_options: dict | None = None):
    """``jax.jit(jax.vmap(fn, spmd_axis_name=axis))`` over the leading axis of every argument.

    Inputs are placed with :func:`sweep_sharding` (on the call, like :func:`on_mesh`), outputs
    keep it (``out_shardings``; every output must have the leading sweep axis).  ``fn`` may use
    :func:`batch_map` over the same mesh's ``"batch"`` axis: each sweep member's batch is then
    partitioned over the batch devices of its own seeds group.  The sweep size must be a multiple
    of ``mesh.shape[axis]`` (:func:`make_sweep_mesh` makes it so).  Static arguments: bind
    them with ``functools.partial`` first (every argument of ``fn`` is vmapped).

    CPU fake devices (``--xla_force_host_platform_device_count``): with more than one sweep
    member per device, a batched LAPACK kernel of each member (``eigh`` of the critic solve) can
    deadlock: jaxlib's ``ParallelBatchMap`` schedules its pieces onto XLA's CPU intra-op pool and
    blocks the calling pool thread until they are done, and the pool has max(cores, devices)
    threads, so when every fake device is inside that kernel at once nothing runs the pieces.
    One CPU device and GPUs are not affected; on fake devices keep one member per device.
    """
    s = sweep_sharding(mesh, axis)
    jitted = jax.jit(jax.vmap(fn, spmd_axis_name=axis), out_shardings=s,
                     compiler_options=compiler_options)
    return on_mesh(jitted, mesh, sharding=s)
