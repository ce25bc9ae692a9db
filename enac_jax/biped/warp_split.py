"""MuJoCo Warp's step in its two phases, as MJX calls ``mjx.step`` on the Warp backend.

MuJoCo splits a step around the controller: ``mj_step1`` runs the position and velocity stages
(kinematics, CoM frames, inertia, collisions, constraints, the bias forces, the position and
velocity sensors), the controller reads them and writes ``ctrl`` (and ``xfrc_applied``), and
``mj_step2`` runs actuation, acceleration, the constraint solver, the acceleration sensors and
the integrator. MuJoCo Warp has the same pair (``step1``, ``step2``). MJX exposes ``step`` (and
``kinematics``, ``com_pos``, ``tendon``, ``forward``) for its Warp backend, not the two phases,
so a controller on ``mjx.step`` computes the position stages twice each control step: once
before the step for itself (two more FFI calls) and again inside it.

:func:`step1` and :func:`step2` are MJX's own FFI binding of ``step`` (the generated shim and its
call, with every Data field in and out) with the shim's one call of ``step`` made to call
``step1`` or ``step2`` instead: same fields, same graph mode, same batching. Nothing of MJX is
edited; the two functions are built once, on the first use. ``step2(m, step1(m, d))`` with
``ctrl`` set in between is ``mjx.step(m, d)`` (``tests/test_warp.py`` checks the episode).

The construction reads two private names of ``mujoco.mjx.warp.forward`` (``_step_shim``, the
generated function before ``ffi.format_args_for_warp``, and ``_step_jax_impl``); where they are
missing, :func:`available` says so (the Episode then refuses ``sim.warp_kinematics: step1``
with a ConfigError; ``warp`` keeps ``mjx.step``).
"""
from __future__ import annotations

import functools
import types

import jax


def _rebind(fn, **names):
    """``fn`` with some of its module's global names bound to other values."""
    g = dict(fn.__globals__)
    g.update(names)
    out = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)
    out.__annotations__ = dict(fn.__annotations__)
    out.__kwdefaults__ = fn.__kwdefaults__
    return out


@functools.lru_cache(maxsize=None)
def _phase(name: str):
    from mujoco.mjx.warp import ffi
    from mujoco.mjx.warp import forward as wf
    import mujoco.mjx.third_party.mujoco_warp as mjwarp

    # a namespace that is MuJoCo Warp's package except that its `step` is the phase
    ns = types.SimpleNamespace(**{k: getattr(mjwarp, k) for k in dir(mjwarp)
                                  if not k.startswith("__")})
    ns.step = getattr(mjwarp, name)
    shim = ffi.format_args_for_warp(_rebind(wf._step_shim.__wrapped__, mjwarp=ns))
    impl = _rebind(wf._step_jax_impl, _step_shim=shim)

    @jax.custom_batching.custom_vmap
    @ffi.marshal_jax_warp_callable
    def phase(m, d):
        return impl(m, d)

    @phase.def_vmap
    @ffi.marshal_custom_vmap
    def _phase_vmap(unused_axis_size, is_batched, m, d):
        return phase(m, d), is_batched[1]

    return phase


def available() -> bool:
    """Whether this MJX has the names :func:`step1` and :func:`step2` are built from."""
    try:
        from mujoco.mjx.warp import forward as wf
        import mujoco.mjx.third_party.mujoco_warp as mjwarp
    except ImportError:
        return False
    return (hasattr(getattr(wf, "_step_shim", None), "__wrapped__")
            and hasattr(wf, "_step_jax_impl") and hasattr(mjwarp, "step1")
            and hasattr(mjwarp, "step2"))


def step1(m, d):
    """MuJoCo Warp's ``step1`` on an MJX Warp Model and Data: the position and velocity stages
    (and their sensors) of the state in ``d``."""
    return _phase("step1")(m, d)


def step2(m, d):
    """MuJoCo Warp's ``step2``: actuation, acceleration, the constraint solver, the acceleration
    sensors and the integrator, after :func:`step1` and the controller's ``ctrl``."""
    return _phase("step2")(m, d)


__all__ = ["available", "step1", "step2"]
