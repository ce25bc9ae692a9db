#!/usr/bin/env python
"""Throughput benchmark: env-steps/s of MEXONE's control step against the bare MJX step.

    python benchmarks/throughput.py [--batches 1,64,256] [--steps N] [--repeats 3]
        [--variants bare,full,ctc,dyn] [--mujoco-c] [--c-steps 2000] [--c-procs N]
        [--c-form paper|projected] [--config NAME|FILE] [--set k=v ...] [--out FILE.json]

(``enac-jax bench ARGS`` runs this file with the same arguments.)

Every JAX variant is one jitted function: ``jax.lax.scan`` over ``steps`` control steps of a
``jax.vmap``-ed step over ``B`` environments, all on the same MJX model of MEXONE built by
``enac_jax.biped.episode.Episode`` from the config (solver iterations, line-search iterations, joint limits
off, physics substeps per control step). Per (variant, batch): lower + compile time (reported
separately), one warm-up call, then ``--repeats`` timed calls with ``jax.block_until_ready``;
the rate is B × steps / median wall time. Variants:

* ``bare``  ``mjx.step`` (× ``sim.substeps``) with zero ctrl from the reset state (batched copies).
* ``full``  the training path, ``Episode.rollout(params, key, mode="stochastic")`` of the episode
  whose window is the reference's first ``steps`` samples (:func:`window`): per step ACTOR mean
  + SAM sample + vjp (∇θ log π) + CTC (P1 on the estimated model) + MJX + sole forces + ZMP
  + reward + the ψ, R and episode statistics accumulators.
* ``ctc``   the same rollout with ``mode="ctc"`` (u = 0, no ACTOR, no SAM): the CTC's share.
* ``full_projector``  ``full`` with ``controller.closed_form=false``: the stance rows through the
  general contact projector (42×42 projector, 36×36 solve) instead of the 6×6 closed form — the
  before/after of that optimisation in the same run.
* ``dyn``   dynamics evaluations/s at the same batch (``steps`` evaluations per env):
  ``dyn_ours`` = ``enac_jax.dynamics.mass_matrix`` + ``bias_forces`` (pure JAX, CRBA + RNEA);
  ``dyn_mjx_fwd`` = ``mjx.forward`` + ``mjx.full_m`` (what a naive CTC would add per step);
  ``dyn_mjx_smooth`` = ``mjx.kinematics, com_pos, crb, full_m, com_vel, rne`` (only what M and
  qfrc_bias need).
* ``--mujoco-c``  MuJoCo C (``mujoco.mj_step``) + the computed-torque controller in NumPy
  (``mj_rne`` with acceleration on the estimated model, the PD terms on the reference), episodes of
  ``steps`` control steps from the same reset state; one process, and one process per core.

Peak device memory: ``jax.devices()[0].memory_stats()['peak_bytes_in_use']`` after the variant (the
process-wide peak so far; None where the backend reports none, e.g. CPU) and, on every backend,
XLA's own estimate for the compiled function (arguments + outputs + temporaries − aliased).

The JSON (``--out``, default ``runs/bench/throughput_<platform>.json``) is rewritten atomically
after every measurement, so a run cut short keeps what it measured (``"complete": false``).
A markdown table is printed last.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import json
import os
import platform
import shlex
import statistics
import sys
import time
from pathlib import Path

STEP_VARIANTS = ("bare", "full", "ctc", "full_projector")
ALL_VARIANTS = ("bare", "full", "ctc", "dyn", "full_projector")
DYN_ROWS = ("dyn_ours", "dyn_mjx_fwd", "dyn_mjx_smooth")
REPO = Path(__file__).resolve().parent.parent


class BenchError(ValueError):
    """Bad command-line input: one line, exit status 2."""


# --------------------------------------------------------------------------- arguments
def _int_list(text: str, what: str) -> list[int]:
    try:
        vals = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise BenchError(f"{what}: expected comma-separated integers, got {text!r}") from None
    if not vals or any(v < 1 for v in vals):
        raise BenchError(f"{what}: expected positive integers, got {text!r}")
    return vals


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="throughput.py",
                                description="env-steps/s of MEXONE's control step vs bare MJX")
    p.add_argument("--batches", default="1,64,256", help="comma-separated batch sizes")
    p.add_argument("--steps", type=int, default=None,
                   help="control steps per timed call (default: the episode horizon)")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per measurement (median)")
    p.add_argument("--variants", default="bare,full,ctc,dyn",
                   help=f"comma-separated subset of {','.join(ALL_VARIANTS)}")
    p.add_argument("--mujoco-c", action="store_true", help="also run the MuJoCo C + NumPy baseline")
    p.add_argument("--c-steps", type=int, default=2000, help="MuJoCo C steps per process")
    p.add_argument("--c-procs", type=int, default=None,
                   help="processes of the all-cores MuJoCo C run (default: usable cores)")
    p.add_argument("--c-form", choices=("paper", "projected"), default="paper",
                   help="CTC form of the MuJoCo C baseline (paper: S(Ĥa*+ĥ−qfrc_constraint))")
    p.add_argument("--config", default="quick",
                   help="a packaged config's name (quick, gpu, ...) or a YAML file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default=None, help="JSON result file")
    a = p.parse_args(argv)           # argparse: one line and exit status 2 on a bad flag
    a.batches = _int_list(a.batches, "--batches")
    a.variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    bad = [v for v in a.variants if v not in ALL_VARIANTS]
    if bad or not a.variants:
        raise BenchError(f"--variants: {','.join(bad) or '(empty)'} not in {','.join(ALL_VARIANTS)}")
    for name in ("steps", "repeats", "c_steps", "c_procs"):
        v = getattr(a, name)
        if v is not None and v < 1:
            raise BenchError(f"--{name.replace('_', '-')}: must be >= 1, got {v}")
    return a


# --------------------------------------------------------------------------- setup
def build(config: str = "quick", overrides=()):
    """(cfg, Episode, Trainer) for the config (a packaged config's name, or a YAML path: relative
    to the working folder, else to the checkout); ConfigError on bad input."""
    from enac_jax.config import ConfigError, load, resolve_path
    from enac_jax.biped.episode import Episode
    from enac_jax.run.trainer import Trainer
    src = config
    if not Path(config).exists() and (REPO / config).is_file():
        src = REPO / config
    cfg = load(src, list(overrides))
    if not resolve_path(cfg.model.path).exists():
        raise ConfigError(f"model.path: {cfg.model.path}: model file not found")
    ep = Episode(cfg)
    return cfg, ep, Trainer(cfg, ep)


def reset_state(ep):
    """The episode's reset state (reference first state + initial deviation), unbatched."""
    import jax
    return jax.jit(ep.reset)(ep.params, jax.random.PRNGKey(0))


def broadcast(tree, B: int):
    """B materialised copies of every leaf (a batch of identical states)."""
    import jax
    import jax.numpy as jnp
    return jax.tree_util.tree_map(lambda x: jnp.array(jnp.broadcast_to(x, (B,) + x.shape)), tree)


def check_steps(ep, steps: int) -> None:
    """BenchError unless ``steps`` fits in the episode's window."""
    if steps > ep.horizon:
        raise BenchError(f"--steps: {steps} exceeds the episode horizon {ep.horizon}")


def cut_reference(ref, steps: int):
    """The reference window's first ``steps`` samples (every per-sample table sliced)."""
    import numpy as np
    T = ref.horizon
    cut = {f.name: getattr(ref, f.name)[:steps] for f in dataclasses.fields(ref)
           if isinstance(getattr(ref, f.name), np.ndarray) and getattr(ref, f.name).shape[:1] == (T,)}
    return dataclasses.replace(ref, **cut)


@functools.lru_cache(maxsize=8)
def window(ep, steps: int):
    """The episode of the config whose window is the first ``steps`` control steps of ``ep``'s:
    ``Episode(cfg, reference=<the reference cut to steps samples>)`` (``ep`` itself when
    ``steps`` is its horizon). ``Episode.rollout`` scans ``horizon`` steps, and the horizon is
    the reference's length, so a shorter timed call is a real Episode of a shorter reference:
    the same model, controller and per-step program (the tables are indexed the same way), its
    ``params`` the first ``steps`` rows of ``ep.params``'s tables. (A multi-step window cut
    inside its first step has no stance change, so its program has no per-sample stance
    lookup, as a one-step window.) Cached: ``full`` and ``ctc`` share one."""
    check_steps(ep, steps)
    if steps == ep.horizon:
        return ep
    from enac_jax.biped.episode import Episode
    return Episode(ep.cfg, reference=cut_reference(ep.ref, int(steps)))


# --------------------------------------------------------------------------- the timed functions
def _jit(ep, fn):
    """``jax.jit`` with the XLA options of the config's Trainer programs
    (``train.xla_triton_gemm``), so that the bare and full steps compile as training does."""
    import jax
    from enac_jax.run.trainer import compiler_options
    return jax.jit(fn, compiler_options=compiler_options(ep.cfg))


def make_bare(ep, steps: int, s0=None):
    """jit(d -> d): scan over ``steps`` of vmap(mjx.step × substeps), zero ctrl. With
    ``sim.impl: warp``, jit((qpos, qvel) -> qpos) instead: vmap over the batch of a scan from
    ``s0.d`` at those positions and velocities (Warp's contact buffer is one per call, shared
    by the worlds, so the state is not a batch of whole copies); see :func:`bare_inputs`."""
    import jax
    from mujoco import mjx
    mx, sub = ep.mx_sim, ep.cfg.sim.substeps

    def one(d):
        for _ in range(sub):
            d = mjx.step(mx, d)
        return d

    if ep.warp:
        d0 = (reset_state(ep) if s0 is None else s0).d

        def world(q, v):
            d, _ = jax.lax.scan(lambda c, _: (one(c), None), d0.replace(qpos=q, qvel=v), None,
                                length=steps)
            return d.qpos
        return _jit(ep, jax.vmap(world))

    def run(d):
        d, _ = jax.lax.scan(lambda c, _: (jax.vmap(one)(c), None), d, None, length=steps)
        return d
    return _jit(ep, run)


def bare_inputs(ep, s0, B: int):
    """The arguments of :func:`make_bare`'s function for a batch of ``B`` copies of ``s0``."""
    if ep.warp:
        return (broadcast(s0.d.qpos, B), broadcast(s0.d.qvel, B))
    return (broadcast(s0.d, B),)


def make_rollout(ep, tr, steps: int, mode: str):
    """jit((theta, keys, deviation) -> (psi, R, stats, fell)): the training path's batched rollout
    over a window of ``steps`` control steps (vmap over envs of a scan over steps, as
    Trainer.rollouts): each env runs the window's condition (``params``, closed over as in
    ``Trainer.update``) at its own initial deviation. See :func:`rollout_inputs` for why the
    deviation is an argument."""
    import jax
    from enac_jax.learn.policy import sample_with_score
    e = window(ep, steps)
    gamma = tr.cfg.enac.gamma

    def run(theta, keys, dev):
        fn = lambda k, dq, dv: e.rollout(e.params.at_deviation((dq, dv)), k, tr.reward_fn,
                                         tr.apply, theta, tr.sigma_fn, sample_with_score,
                                         mode=mode, gamma=gamma)[:4]
        return jax.vmap(fn)(keys, *dev)
    return _jit(ep, run)


def rollout_inputs(ep, tr, B: int, seed: int = 1):
    """(theta0, keys (B,), deviation ((B, n), (B, n))) for :func:`make_rollout`.

    The deviation is exactly what ``Episode.reset`` would draw from each env's key (with
    ``init.mode: fixed`` the same for all envs, as in training), but passed in as a batched
    argument: otherwise, in ``ctc`` mode with fixed deviations nothing depends on the key, and
    ``jax.vmap`` would compute ONE env and broadcast it (B× too fast).
    """
    import jax
    import jax.numpy as jnp
    keys = jax.random.split(jax.random.PRNGKey(seed), B)
    # rollout(params, key) resets from the first half of split(key)
    dev = jax.vmap(lambda k: ep.initial_deviation(ep.params, jax.random.split(k)[0]))(keys)
    dev = tuple(jnp.array(jnp.broadcast_to(x, (B,) + x.shape[-1:])) for x in dev)
    return tr.theta0, keys, dev


def check_rollout_window(ep, tr, steps: int) -> None:
    """Trace (no compile) one recorded rollout and check it has ``steps`` steps."""
    import jax
    from enac_jax.learn.policy import sample_with_score
    e = window(ep, steps)
    out = jax.eval_shape(lambda k: e.rollout(e.params, k, tr.reward_fn, tr.apply, tr.theta0,
                                             tr.sigma_fn, sample_with_score, mode="stochastic",
                                             record=True),
                         jax.random.PRNGKey(0))
    n = out[4]["r"].shape[0]
    if n != steps:  # pragma: no cover - guards against Episode.rollout changing its window
        raise RuntimeError(f"rollout window has {n} steps, expected {steps}")


def _perturb(ep):
    """Hinge-joint qpos/dof addresses: the dyn loops feed each evaluation's result back into the
    next state (1e-7 scale), so XLA can neither hoist the evaluation out of the loop nor drop
    any entry of M or of the bias vector."""
    import jax.numpy as jnp
    qadr = jnp.asarray(ep.spec.joint_qpos)
    dadr = jnp.asarray(ep.spec.joint_dof)

    def feed(q, v, H, h):
        rows = jnp.tanh(jnp.sum(H, axis=-1))
        q = q.at[..., qadr].add(1e-7 * rows[..., dadr])
        v = v + 1e-7 * jnp.tanh(h)
        return q, v
    return feed


def make_dyn_ours(ep, steps: int):
    """jit((q, v) -> (q, v)): ``steps`` × vmap(mass_matrix + bias_forces) of the pure-JAX model."""
    import jax
    from enac_jax import dynamics
    rb = dynamics.RigidBodyModel.from_mujoco(ep.mj_model)
    feed = _perturb(ep)

    def ev(q, v):
        return dynamics.mass_matrix(rb, q), dynamics.bias_forces(rb, q, v)

    def run(q, v):
        def body(c, _):
            q, v = c
            H, h = jax.vmap(ev)(q, v)
            return feed(q, v, H, h), None
        c, _ = jax.lax.scan(body, (q, v), None, length=steps)
        return c
    return _jit(ep, run)


def make_dyn_mjx_fwd(ep, steps: int):
    """jit((d, q, v) -> (d, q, v)): ``steps`` × vmap(mjx.forward + mjx.full_m); the whole Data is
    carried, so nothing of forward (collision, constraints, solver) is dead code."""
    import jax
    from mujoco import mjx
    mx = ep.mx
    feed = _perturb(ep)

    def ev(d, q, v):
        d = mjx.forward(mx, d.replace(qpos=q, qvel=v))
        return d, mjx.full_m(mx, d), d.qfrc_bias

    def run(d, q, v):
        def body(c, _):
            d, q, v = c
            d, H, h = jax.vmap(ev)(d, q, v)
            q, v = feed(q, v, H, h)
            return (d, q, v), None
        c, _ = jax.lax.scan(body, (d, q, v), None, length=steps)
        return c
    return _jit(ep, run)


def make_dyn_mjx_smooth(ep, steps: int):
    """jit((q, v) -> (q, v)): ``steps`` × vmap(MJX kinematics, com_pos, crb, full_m, com_vel, rne)."""
    import jax
    from mujoco import mjx
    mx = ep.mx
    d0 = mjx.make_data(mx)
    feed = _perturb(ep)

    def ev(q, v):
        d = mjx.kinematics(mx, d0.replace(qpos=q, qvel=v))
        d = mjx.com_pos(mx, d)
        d = mjx.crb(mx, d)
        H = mjx.full_m(mx, d)
        d = mjx.com_vel(mx, d)
        d = mjx.rne(mx, d)
        return H, d.qfrc_bias

    def run(q, v):
        def body(c, _):
            q, v = c
            H, h = jax.vmap(ev)(q, v)
            return feed(q, v, H, h), None
        c, _ = jax.lax.scan(body, (q, v), None, length=steps)
        return c
    return _jit(ep, run)


def dyn_inputs(ep, s0, B: int, seed: int = 0):
    """(q, v) (B, nq), (B, nv): the reset state with random hinge-angle and velocity offsets."""
    import jax
    import jax.numpy as jnp
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    q = jnp.broadcast_to(s0.d.qpos, (B,) + s0.d.qpos.shape)
    qadr = jnp.asarray(ep.spec.joint_qpos)
    q = q.at[:, qadr].add(0.05 * jax.random.normal(k1, (B, qadr.shape[0]), q.dtype))
    v = s0.d.qvel + 0.3 * jax.random.normal(k2, (B,) + s0.d.qvel.shape, s0.d.qvel.dtype)
    return q, v


# --------------------------------------------------------------------------- measurement
def device_memory():
    """(bytes_in_use, peak_bytes_in_use) of device 0, or (None, None) where not reported."""
    import jax
    try:
        st = jax.devices()[0].memory_stats()
    except Exception:
        st = None
    if not st:
        return None, None
    return st.get("bytes_in_use"), st.get("peak_bytes_in_use")


def measure(fn, args, repeats: int = 3) -> dict:
    """Compile (timed separately), warm up once, time ``repeats`` calls; seconds per call."""
    import jax
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    xla_bytes = None
    try:
        ma = compiled.memory_analysis()
        if ma is not None:
            xla_bytes = int(ma.argument_size_in_bytes + ma.output_size_in_bytes
                            + ma.temp_size_in_bytes - ma.alias_size_in_bytes)
    except Exception:
        pass
    cost = {}
    try:   # XLA's static estimate; a while loop (the scan, the solver) counts its body once
        ca = compiled.cost_analysis()
        ca = ca[0] if isinstance(ca, (list, tuple)) else ca
        cost = {"cost_flops": float(ca.get("flops", 0.0)),
                "cost_bytes": float(ca.get("bytes accessed", 0.0))}
    except Exception:
        pass
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    first_s = time.perf_counter() - t0
    del out
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
        del out
    _, peak = device_memory()
    return dict(compile_s=compile_s, warmup_s=first_s, times_s=times,
                median_s=statistics.median(times), xla_bytes=xla_bytes, peak_bytes=peak, **cost)


def bench_jax(ep, tr, batches, steps: int, variants, repeats: int = 3, on_row=None,
              s0=None) -> list[dict]:
    """Rows {variant, batch, steps, rate, ...} for every batch and variant (batches ascending)."""
    rows = []
    s0 = reset_state(ep) if s0 is None else s0
    fns = {}
    if "bare" in variants:
        fns["bare"] = make_bare(ep, steps, s0)
    if "full" in variants:
        fns["full"] = make_rollout(ep, tr, steps, "stochastic")
    if "ctc" in variants:
        fns["ctc"] = make_rollout(ep, tr, steps, "ctc")
    if "full_projector" in variants:
        from enac_jax.biped.episode import Episode
        from enac_jax.run.trainer import Trainer
        c = ep.cfg
        c2 = dataclasses.replace(c, controller=dataclasses.replace(c.controller, closed_form=False))
        ep2 = Episode(c2, reference=window(ep, steps).ref)    # already the cut window
        fns["full_projector"] = make_rollout(ep2, Trainer(c2, ep2), steps, "stochastic")
    if "dyn" in variants:
        fns["dyn_ours"] = make_dyn_ours(ep, steps)
        fns["dyn_mjx_fwd"] = make_dyn_mjx_fwd(ep, steps)
        fns["dyn_mjx_smooth"] = make_dyn_mjx_smooth(ep, steps)
    for B in sorted(batches):
        for name, fn in fns.items():
            if name == "bare":
                args = bare_inputs(ep, s0, B)
            elif name in ("full", "ctc", "full_projector"):
                args = rollout_inputs(ep, tr, B)
            elif name == "dyn_mjx_fwd":
                args = (broadcast(s0.d, B),) + dyn_inputs(ep, s0, B)
            else:
                args = dyn_inputs(ep, s0, B)
            row = dict(variant=name, batch=B, steps=steps,
                       unit="evals/s" if name.startswith("dyn") else "env-steps/s")
            try:
                ep.check_worlds(B, f"batch {B}")
                m = measure(fn, args, repeats)
                row.update(m, rate=B * steps / m["median_s"])
                if m.get("cost_flops"):   # the scan body = one step of B envs (see measure)
                    row.update(flops_per_env_step=m["cost_flops"] / B,
                               bytes_per_env_step=m["cost_bytes"] / B)
            except Exception as e:  # e.g. out of device memory at a large batch: keep going
                row.update(rate=None, error=f"{type(e).__name__}: {str(e).splitlines()[0][:300]}")
            del args
            rows.append(row)
            if on_row:
                on_row(row, rows)
    return rows


# --------------------------------------------------------------------------- MuJoCo C baseline
def c_payload(ep, form: str = "paper", s0=None) -> dict:
    """Everything a MuJoCo C + NumPy process needs (picklable: MjModel, numpy arrays)."""
    import numpy as np
    s0 = reset_state(ep) if s0 is None else s0
    sp, cfg = ep.spec, ep.cfg
    lim = np.where(np.isfinite(sp.torque_limit), sp.torque_limit, 1e9) * cfg.controller.torque_limit_scale
    return dict(model=ep.mj_model, model_hat=ep.estimated_mj_model(),
                qpos0=np.asarray(s0.d.qpos, np.float64), qvel0=np.asarray(s0.d.qvel, np.float64),
                q0=np.asarray(ep.ref.q0, np.float64), dq0=np.asarray(ep.ref.dq0, np.float64),
                ddq0=np.asarray(ep.ref.ddq0, np.float64),
                kp=np.asarray(ep.gains.kp, np.float64), kv=np.asarray(ep.gains.kv, np.float64),
                dof=np.asarray(sp.joint_dof), lim=np.asarray(lim, np.float64),
                substeps=int(cfg.sim.substeps), form=form,
                sole_site=int(sp.sole_sites[ep.stance]), contact_eps=float(cfg.controller.contact_eps))


def c_run(p: dict, n_steps: int, window_steps: int, warmup: int = 20, barrier=None) -> dict:
    """MuJoCo C + NumPy CTC for ``n_steps`` control steps (episodes of ``window_steps``, each
    from the reset state). Returns {steps, t0, t1, last_k, qpos}: time.time() around the timed
    steps (after ``warmup`` untimed ones), the last state's step index in its window and qpos."""
    import mujoco
    import numpy as np
    m, mh = p["model"], p["model_hat"]
    d, dh = mujoco.MjData(m), mujoco.MjData(mh)
    nv = m.nv
    q0, dq0, ddq0, kp, kv = p["q0"], p["dq0"], p["ddq0"], p["kp"], p["kv"]
    dof, lim, arm = p["dof"], p["lim"], np.array(mh.dof_armature)
    projected = p["form"] == "projected"
    err, rne = np.zeros(nv), np.zeros(nv)
    jac = np.zeros((6, nv))
    eye = np.eye(nv)

    def reset():
        mujoco.mj_resetData(m, d)
        d.qpos[:] = p["qpos0"]
        d.qvel[:] = p["qvel0"]

    def step(k):
        mujoco.mj_differentiatePos(m, err, 1.0, d.qpos, q0[k])          # q0 ⊖ q
        a = ddq0[k] + kv * (dq0[k] - d.qvel) + kp * err
        dh.qpos[:] = d.qpos
        dh.qvel[:] = d.qvel
        dh.qacc[:] = a
        mujoco.mj_kinematics(mh, dh)
        mujoco.mj_comPos(mh, dh)
        mujoco.mj_comVel(mh, dh)
        mujoco.mj_rne(mh, dh, 1, rne)                                  # Ĥa* + ĥ
        b = rne + arm * a
        if projected:                                                  # stance sole rigid
            mujoco.mj_jacSite(mh, dh, jac[:3], jac[3:], p["sole_site"])
            P = eye - jac.T @ np.linalg.solve(jac @ jac.T + p["contact_eps"] * np.eye(6), jac)
            PS = P[:, dof]
            A = PS.T @ PS
            A += 1e-6 * np.trace(A) / A.shape[0] * np.eye(A.shape[0])
            tau = np.linalg.solve(A, PS.T @ b)
        else:
            tau = (b - d.qfrc_constraint)[dof]
        d.ctrl[:] = np.clip(tau, -lim, lim)
        for _ in range(p["substeps"]):
            mujoco.mj_step(m, d)

    reset()
    for k in range(min(warmup, window_steps)):
        step(k)
    reset()
    if barrier is not None:
        barrier.wait()
    t0 = time.time()
    k = 0
    for _ in range(n_steps):
        if k == window_steps:
            reset()
            k = 0
        step(k)
        k += 1
    t1 = time.time()
    return dict(steps=n_steps, t0=t0, t1=t1, last_k=k, qpos=d.qpos.tolist())


def _c_worker(p, n_steps, window_steps, barrier, queue):
    queue.put(c_run(p, n_steps, window_steps, barrier=barrier))


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def bench_mujoco_c(p: dict, n_steps: int, window_steps: int, procs: int) -> dict:
    """Total steps/s of ``procs`` fresh processes (spawned, one BLAS thread each) started together."""
    import multiprocessing as mp
    keep = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    os.environ.update({k: "1" for k in keep})
    try:
        ctx = mp.get_context("spawn")
        barrier, queue = ctx.Barrier(procs), ctx.Queue()
        ps = [ctx.Process(target=_c_worker, args=(p, n_steps, window_steps, barrier, queue))
              for _ in range(procs)]
        for pr in ps:
            pr.start()
        res = []
        while len(res) < procs:          # never hang on a worker that died
            try:
                res.append(queue.get(timeout=5.0))
            except Exception:
                dead = [pr for pr in ps if pr.exitcode not in (None, 0)]
                if dead:
                    for pr in ps:
                        if pr.is_alive():
                            pr.terminate()
                    raise RuntimeError(f"MuJoCo C worker failed (exit status {dead[0].exitcode})")
        for pr in ps:
            pr.join()
    finally:
        for k, v in keep.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    total = sum(r["steps"] for r in res)
    wall = max(r["t1"] for r in res) - min(r["t0"] for r in res)
    per = [r["steps"] / (r["t1"] - r["t0"]) for r in res]
    return dict(procs=procs, steps_per_proc=n_steps, wall_s=wall, rate=total / wall,
                per_proc_rate=per)


# --------------------------------------------------------------------------- report
def _fmt_rate(r):
    if r is None:
        return "—"
    return f"{r / 1e6:.3f} M" if r >= 1e6 else (f"{r / 1e3:.1f} k" if r >= 1e3 else f"{r:.1f}")


def _mb(b):
    if b is None:
        return "n/a"
    mb = b / 2 ** 20
    return f"{mb:.0f}" if mb >= 10 else f"{mb:.2f}"


def ratios(rows) -> None:
    """Add ``ratio``: step variants ÷ bare, dyn rows ÷ dyn_mjx_fwd, at the same batch."""
    ref = {}
    for r in rows:
        if r["variant"] in ("bare", "dyn_mjx_fwd") and r.get("rate"):
            ref[(r["variant"], r["batch"])] = r["rate"]
    for r in rows:
        base = "dyn_mjx_fwd" if r["variant"].startswith("dyn") else "bare"
        b = ref.get((base, r["batch"]))
        r["ratio"] = (r["rate"] / b) if (b and r.get("rate") and not r["variant"].startswith("mujoco_c")) else None
        r["ratio_to"] = base if r["ratio"] is not None else None


def table(rows) -> str:
    lines = ["| variant | batch | rate /s | ratio | compile s | peak MB | XLA MB |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        ratio = "—" if r.get("ratio") is None else f"{r['ratio']:.2f}"
        comp = "—" if r.get("compile_s") is None else f"{r['compile_s']:.1f}"
        rate = _fmt_rate(r.get("rate")) if not r.get("error") else "error"
        lines.append(f"| {r['variant']} | {r['batch']} | {rate} | {ratio} | {comp} | "
                     f"{_mb(r.get('peak_bytes'))} | {_mb(r.get('xla_bytes'))} |")
    return "\n".join(lines)


def environment() -> dict:
    import importlib.metadata as md
    import jax
    vers = {}
    for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "flax"):
        try:
            vers[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return dict(device=str(jax.devices()[0]), platform=jax.default_backend(),
                device_count=jax.device_count(), host=platform.node(), cores=usable_cores(),
                versions=vers, python=platform.python_version(),
                xla_flags=os.environ.get("XLA_FLAGS", ""),
                date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"))


def write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


# --------------------------------------------------------------------------- main
def main(argv=None) -> int:
    """The benchmark with no persistent compile cache
    (also under `enac-jax bench`, after the CLI's own call): compile times are cold. The cache
    setting is restored on return, so an in-process caller (the test suite) keeps its cache."""
    import jax
    from enac_jax.runtime import configure
    was = jax.config.jax_enable_compilation_cache
    configure(cache=False)
    try:
        return _main(argv)
    finally:
        jax.config.update("jax_enable_compilation_cache", was)


def _main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--"]:           # `enac-jax bench -- ARGS` passes the separator through
        argv = argv[1:]
    try:
        a = parse_args(argv)
        from enac_jax.config import ConfigError
        try:
            cfg, ep, tr = build(a.config, a.overrides)
        except ConfigError as e:
            raise BenchError(str(e)) from None
        steps = a.steps or ep.horizon
        check_steps(ep, steps)
    except BenchError as e:
        print(f"throughput.py: error: {e}", file=sys.stderr)
        return 2
    import jax
    env = environment()
    out = Path(a.out) if a.out else REPO / "runs" / "bench" / f"throughput_{env['platform']}.json"
    result = dict(complete=False, command=" ".join(shlex.quote(x) for x in [sys.argv[0]] + argv),
                  config=a.config, overrides=a.overrides, steps=steps, horizon=ep.horizon,
                  batches=sorted(a.batches), repeats=a.repeats, variants=a.variants,
                  model=dict(nq=ep.mj_model.nq, nv=ep.mj_model.nv, nu=ep.mj_model.nu,
                             timestep=cfg.sim.timestep, substeps=cfg.sim.substeps,
                             solver_iterations=cfg.sim.solver_iterations,
                             ls_iterations=cfg.sim.ls_iterations, joint_limits=cfg.sim.joint_limits,
                             controller_form=cfg.controller.form, actor_params=tr.K),
                  x64=bool(jax.config.jax_enable_x64), **env, rows=[], mujoco_c=None)
    print(f"# {env['device']} ({env['platform']}), jax {env['versions'].get('jax')}, "
          f"mujoco {env['versions'].get('mujoco')}, mjx {env['versions'].get('mujoco-mjx')}; "
          f"steps {steps} (horizon {ep.horizon}), repeats {a.repeats}", flush=True)
    if any(v in a.variants for v in ("full", "ctc")):
        check_rollout_window(ep, tr, steps)

    def on_row(row, rows):
        ratios(rows)
        result["rows"] = rows
        write_json(out, result)
        if row.get("error"):
            print(f"  {row['variant']:>15} B={row['batch']:<6} ERROR {row['error']}", flush=True)
        else:
            print(f"  {row['variant']:>15} B={row['batch']:<6} {_fmt_rate(row['rate']):>10} {row['unit']}"
                  f"  compile {row['compile_s']:.1f}s  median {row['median_s'] * 1e3:.1f} ms"
                  f"  peak {_mb(row['peak_bytes'])} MB  xla {_mb(row['xla_bytes'])} MB", flush=True)

    s0 = reset_state(ep)
    rows = bench_jax(ep, tr, a.batches, steps, a.variants, a.repeats, on_row=on_row, s0=s0)
    if a.mujoco_c:
        p = c_payload(ep, a.c_form, s0)
        procs = a.c_procs or usable_cores()
        one = bench_mujoco_c(p, a.c_steps, steps, 1)
        many = bench_mujoco_c(p, a.c_steps, steps, procs)
        result["mujoco_c"] = dict(form=a.c_form, window_steps=steps, one=one, all=many)
        for name, r in ((f"mujoco_c_1proc_{a.c_form}", one), (f"mujoco_c_{procs}proc_{a.c_form}", many)):
            rows.append(dict(variant=name, batch=r["procs"], steps=a.c_steps, unit="env-steps/s",
                             rate=r["rate"], compile_s=None, peak_bytes=None, xla_bytes=None))
            print(f"  {name:>15} {_fmt_rate(r['rate']):>10} env-steps/s", flush=True)
    ratios(rows)
    notes = []
    full = [r for r in rows if r["variant"] == "full" and r.get("rate")]
    if full:
        best = max(full, key=lambda r: r["batch"])
        notes.append(f"full/bare at batch {best['batch']}: "
                     + ("—" if best.get("ratio") is None else f"{best['ratio']:.2f}"))
        if result["mujoco_c"]:
            c_all = result["mujoco_c"]["all"]["rate"]
            notes.append(f"full at batch {best['batch']} / MuJoCo C on {result['mujoco_c']['all']['procs']} "
                         f"processes: {best['rate'] / c_all:.2f}x")
    result.update(rows=rows, notes=notes, complete=True)
    write_json(out, result)
    print()
    for n in notes:
        print(f"- {n}")
    print(f"- rows: step variants in env-steps/s (ratio vs bare); dyn_* in evaluations/s (ratio vs "
          f"dyn_mjx_fwd); peak MB = device peak so far (n/a on CPU); XLA MB = compiled estimate")
    print(f"- {env['device']}, {env['date']}; JSON: {out}")
    print()
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
