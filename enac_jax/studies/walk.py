"""`enac-jax walk`: S episodes of N consecutive steps, each seed its own model error and start.

Controllers (each on the config's gait, cut to an N-step window from ``gait.window_step`` on, in
a plan of ``window_step + N + 2`` steps):

``ctc``         the computed-torque controller alone (``controller.stabiliser: none``, u = 0);
``stabilised``  the same with the DCM stabiliser (``controller.stabiliser: dcm``, u = 0);
``learned``     a run's trained compensator at σ = 0 on top of the run's own controller (its
                ``controller.stabiliser``), mirrored on the other stance leg (``actor.mirror``).

Seed ``s`` (from ``--first-seed`` K on) draws the estimated model (``model_error.*_rel`` of the
config, ``model_error.seed = s``) and the initial deviation of the leg joints (uniform in
±``init.joint_dev`` / ±``init.vel_dev``, from ``PRNGKey(s)``). The default K lies above every
seed a training run or a study draws (``train.seed``, ``model_error.seed``, ``init.seed`` and the
held-out ones of ``eval`` and ``generalise`` are below 2000). ``--nominal``: the exact model and
no initial deviation.

The ZMP error is the paper's eq. (2) on each sole against that sole's own share of the nominal
forces (:func:`enac_jax.biped.zmp.sole_zmp_errors`): in single support the stance sole's eq. (2),
in double support both soles, weighted by their planned share of the load. ``zmp_rms_x_mm`` of an
episode is sqrt(Σ_k Σ_f w_f Δx_f² / n) over its n live control steps; the JSON gives the mean over
the episodes. The combined CoP of both feet (the training metric) is reported as ``cop_rms_*``;
``zmp_rms_by_phase_mm`` splits the per-sole RMS into single and double support (all episodes'
live samples pooled).

``--push-sweep``: a trunk push of 0.1 s (a constant force on the base body, world frame) in the
middle of the single support of the window's third step: ``forward`` (+x), ``outward`` (toward
the stance foot's outer side) and ``inward`` (toward the swing foot); ``lateral`` is the smaller
of the two sideways results. The footsteps are the controller's: the plan's for ``ctc``, moved
by the step adjustment (``controller.dcm.step_gain``) for the stabilised ones. The impulse
is bisected on a grid of ``PUSH_RESOLUTION`` N·s up to ``PUSH_MAX`` N·s; ``push_survived_ns`` is
the largest grid impulse that every seed walks the whole window through, among the
``push_seeds`` seeds that walk it unpushed (a seed that falls without a push says nothing about
pushes; the unpushed result already counts it) (the bisection assumes
that surviving a push means surviving every smaller one in the same direction). Falls can come
several steps after the push; a walk that ends fewer than ``PUSH_STEPS_AFTER`` steps after it
prints a note (``push_note`` in the JSON).

All episodes run as one batch (``jax.vmap`` over the seeds' EnvParams); one compiled program
serves the walk and every push of the sweep.
"""
from __future__ import annotations

import dataclasses
import sys
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..config import Config, ConfigError, PushConfig, from_dict, to_dict
from .generalise import step_ends

CONTROLLERS = ("ctc", "stabilised", "learned")
DEFAULT_FIRST_SEED = 10_000
PUSH_DURATION = 0.1          # s
PUSH_RESOLUTION = 0.25       # N·s
PUSH_MAX = 8.0               # N·s
PUSH_STEP = 2                # the window's step (0-based) whose single support is pushed
MAX_STEPS = 59               # gait.n_steps (<= 64) − window_step 3 − 2
# steps after the pushed one that a push sweep should walk: the stabilised CTC falls from
# outward pushes of 1 N·s two to four steps after the push (benchmarks/RESULTS.md §10)
PUSH_STEPS_AFTER = 7


def window_config(cfg: Config, controller: str, steps: int, nominal: bool = False) -> Config:
    """The config of an N-step walk of ``controller`` (checked like a loaded config)."""
    R = dataclasses.replace
    c = R(cfg, gait=R(cfg.gait, window_steps=steps, n_steps=cfg.gait.window_step + steps + 2),
          # each seed's own estimated model (seed_conditions), not one per rollout key
          model_error=R(cfg.model_error, per_rollout=False))
    if controller in ("ctc", "stabilised"):
        c = R(c, controller=R(c.controller,
                              stabiliser="none" if controller == "ctc" else "dcm"))
    if nominal:
        c = R(c, model_error=R(c.model_error, mass_rel=0.0, com_rel=0.0, inertia_rel=0.0),
              init=R(c.init, joint_dev=0.0, vel_dev=0.0))
    try:
        return from_dict(to_dict(c))
    except ConfigError as e:
        raise ConfigError(f"walk --controller {controller} --steps {steps}: {e}") from None


def feedforward_notice(cfg: Config, steps: int) -> str | None:
    """The line ``walk`` prints when a run's feedforward (``actor.time_basis``) was learned on
    one-step episodes and is walked for several steps: its torques are the trained step's, from
    that step's start, and they repeat on every step (benchmarks/RESULTS.md §2); else None."""
    if steps > 1 and cfg.actor.time_basis > 0 and cfg.gait.window_steps == 1:
        return (f"note: this run's feedforward (actor.time_basis {cfg.actor.time_basis}) was "
                f"learned on one step; the walk repeats it on each of the {steps} steps "
                "(train on walking episodes, --config walk, for a walk)")
    return None


def push_notice(steps: int) -> str | None:
    """The line ``walk --push-sweep`` prints when the walk ends fewer than PUSH_STEPS_AFTER steps
    after the pushed one (a fall that comes later is not counted); else None."""
    after = steps - (PUSH_STEP + 1)
    if after < PUSH_STEPS_AFTER:
        return (f"note: the walk ends {after} step(s) after the push; falls can come several "
                f"steps later, so push_survived_ns can be too high (use --steps "
                f"{PUSH_STEP + 1 + PUSH_STEPS_AFTER} or more)")
    return None


def seed_conditions(ep, cfg: Config, seeds) -> tuple:
    """(a batch of EnvParams, a batch of keys): seed s's estimated model and its random start."""
    R = dataclasses.replace
    ps = []
    for s in seeds:
        p = ep.condition(model_error=R(cfg.model_error, seed=int(s), random=True))
        ps.append(p.replace(init_random=jnp.ones((), bool)))
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *ps)
    keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])
    return batch, keys


def make_program(tr, mode: str, record: bool = False):
    """``f(θ, params batch, keys) -> per-episode sums``: the walk's rollouts (``mode`` 'ctc':
    u = 0, 'mean': the ACTOR at σ = 0) reduced to what the JSON reports, jitted; with
    ``record`` also the per-sample sole forces ``F`` (H, 2, 4), ``live``, the reward ``r`` and
    the per-sole error ``dzmp`` (H, 2), the ACTOR's input for the next step ``actor_in`` (H, 2)
    (``actor.double_support_input``), the sensing points ``sole_pts`` (H, 2, 4, 3), the state
    after each step ``qpos`` (H, nq) and the return ``R``."""
    from ..biped import zmp
    ep = tr.ep
    sp = ep.spec
    H = ep.horizon
    reward_fn, _ = tr.reward_sigma(tr.hp)

    def one(theta, p, key):
        _, R, st, fell, traj = ep.rollout(p, key, reward_fn, tr.apply, theta, mode=mode,
                                          record=True)
        dz, w = zmp.sole_zmp_errors(traj["F"], p.F0.reshape(H, 2, 4), sp.l1, sp.l2, sp.l3)
        live = traj["live"].astype(jnp.float32)
        e2 = jnp.sum(w[..., None] * dz ** 2, axis=-2)            # (H, 2)
        # the combined CoP of both feet against that of F0 (whatever reward.zmp the ACTOR sees)
        cop = zmp.zmp_error(traj["F"].reshape(H, 8), p.F0,
                            traj["sole_pts"][..., :2].reshape(H, 8, 2))
        ds = live * (p.phase == 1).astype(jnp.float32)               # live double support
        out = dict(n=st.n, fell=fell, sx2=jnp.sum(live * e2[:, 0]),
                   sy2=jnp.sum(live * e2[:, 1]), n_ds=jnp.sum(ds),
                   ds_sx2=jnp.sum(ds * e2[:, 0]), ds_sy2=jnp.sum(ds * e2[:, 1]),
                   cx2=jnp.sum(live * cop[:, 0] ** 2),
                   cy2=jnp.sum(live * cop[:, 1] ** 2),
                   max_x=jnp.max(live * jnp.sqrt(e2[:, 0])),
                   max_y=jnp.max(live * jnp.sqrt(e2[:, 1])))
        if record:
            out.update(F=traj["F"], live=traj["live"], r=traj["r"], dzmp=traj["dzmp"], R=R,
                       actor_in=traj["actor_in"],
                       sole_pts=traj["sole_pts"], qpos=traj["qpos"])
        return out
    from ..run.trainer import compiler_options
    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0)), compiler_options=compiler_options(tr.cfg))


def compile_program(f, args, progress: bool, desc: str):
    """``f.lower(*args).compile()`` in a thread, the seconds shown while it runs."""
    box: dict = {}

    def work():
        try:
            box["c"] = f.lower(*args).compile()
        except BaseException as e:          # re-raised in the caller's thread
            box["e"] = e
    th = threading.Thread(target=work, daemon=True)
    th.start()
    if progress:
        from tqdm import tqdm
        with tqdm(desc=desc, bar_format="{desc}: {elapsed}", file=sys.stderr) as bar:
            while th.is_alive():
                th.join(0.5)
                bar.refresh()
    th.join()
    if "e" in box:
        raise box["e"]
    return box["c"]


def episode_rows(sums, seeds, ends) -> list[dict]:
    """Per-seed rows of the reduced sums."""
    s = jax.device_get(sums)
    n = np.maximum(np.asarray(s["n"]), 1.0)
    rows = []
    for i, seed in enumerate(seeds):
        rows.append(dict(
            seed=int(seed), fell=bool(s["fell"][i]),
            steps_completed=int(np.searchsorted(ends, s["n"][i], side="right")),
            zmp_rms_x_mm=float(np.sqrt(s["sx2"][i] / n[i]) * 1e3),
            zmp_rms_y_mm=float(np.sqrt(s["sy2"][i] / n[i]) * 1e3),
            zmp_max_x_mm=float(s["max_x"][i] * 1e3), zmp_max_y_mm=float(s["max_y"][i] * 1e3),
            cop_rms_x_mm=float(np.sqrt(s["cx2"][i] / n[i]) * 1e3),
            cop_rms_y_mm=float(np.sqrt(s["cy2"][i] / n[i]) * 1e3)))
    return rows


def phase_rms(sums) -> dict:
    """``zmp_rms_by_phase_mm``: the per-sole ZMP RMS [x, y] (mm) over the live samples of all the
    episodes together, single support (gait phase 0) and double support (phase 1) apart."""
    s = jax.device_get(sums)
    n, n_ds = float(np.sum(s["n"])), float(np.sum(s["n_ds"]))
    rms = lambda e2, k: float(np.sqrt(e2 / max(k, 1.0)) * 1e3)
    return {"single": [rms(np.sum(s["sx2"]) - np.sum(s["ds_sx2"]), n - n_ds),
                       rms(np.sum(s["sy2"]) - np.sum(s["ds_sy2"]), n - n_ds)],
            "double": [rms(np.sum(s["ds_sx2"]), n_ds), rms(np.sum(s["ds_sy2"]), n_ds)],
            "double_fraction": n_ds / max(n, 1.0)}


def summary(rows: list[dict]) -> dict:
    mean = lambda k: float(np.mean([r[k] for r in rows]))
    return {"episodes": len(rows), "fell": int(sum(r["fell"] for r in rows)),
            "steps_completed_mean": mean("steps_completed"),
            "steps_completed_min": int(min(r["steps_completed"] for r in rows)),
            "zmp_rms_x_mm": mean("zmp_rms_x_mm"), "zmp_rms_y_mm": mean("zmp_rms_y_mm"),
            "zmp_rms_mm": float(np.mean([np.hypot(r["zmp_rms_x_mm"], r["zmp_rms_y_mm"])
                                         for r in rows])),
            "cop_rms_x_mm": mean("cop_rms_x_mm"), "cop_rms_y_mm": mean("cop_rms_y_mm")}


def push_window(ep, step: int) -> tuple[float, int]:
    """(start [s] of a PUSH_DURATION push centred in the single support of the window's step
    ``step``, that step's stance sole: 0 right, 1 left)."""
    ref = ep.ref
    ends = step_ends(ref)
    a, b = (0 if step == 0 else int(ends[step - 1])), int(ends[step])
    ss = np.flatnonzero(np.asarray(ref.phase)[a:b] == 0) + a
    mid = 0.5 * (ss[0] + ss[-1]) if len(ss) else 0.5 * (a + b)
    dt = float(ref.dt)
    return max(0.0, mid * dt - PUSH_DURATION / 2), int(np.asarray(ep.params.stance)[a])


def with_push(ep, params, push):
    """The batch of conditions ``params`` with one push (a ``push`` config section) in all."""
    one = ep.condition(jax.tree_util.tree_map(lambda x: x[0], params), push=push)
    return params.replace(
        push_force=jnp.broadcast_to(one.push_force, params.push_force.shape),
        push_window=jnp.broadcast_to(one.push_window, params.push_window.shape))


DIRECTIONS = ("forward", "outward", "inward")


def push_sweep(run_batch, ep, params, step: int = PUSH_STEP, progress: bool = False,
               directions=DIRECTIONS, among=None) -> dict:
    """The largest impulse [N·s] on the grid that every seed survives, per direction
    (``run_batch(params) -> {"fell": (S,), …}`` runs the batch of conditions ``params``);
    ``among``: (S,) bool, the seeds that count (default all; the walk passes those that walk the
    window unpushed)."""
    start, stance = push_window(ep, step)
    out_y = -1.0 if stance == 0 else 1.0        # the stance foot's outer side
    dirs = {"forward": (1.0, 0.0), "outward": (0.0, out_y), "inward": (0.0, -out_y)}
    dirs = {k: dirs[k] for k in directions}
    levels = np.arange(0.0, PUSH_MAX + 1e-9, PUSH_RESOLUTION)
    result, tried = {}, {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(desc="push sweep", unit="batch", file=sys.stderr)
    for name, (ux, uy) in dirs.items():
        def survives(i):
            imp = float(levels[i])
            f = imp / PUSH_DURATION
            pc = PushConfig(force=(f * ux, f * uy), start=start, duration=PUSH_DURATION)
            fell = np.asarray(jax.device_get(run_batch(with_push(ep, params, pc))["fell"]))
            if among is not None:
                fell = fell & np.asarray(among)
            tried.setdefault(name, []).append({"impulse_ns": imp, "fell": int(fell.sum())})
            if bar is not None:
                bar.update(1)
            return not fell.any()
        lo, hi = 0, len(levels)                 # levels[lo] survived (the unpushed walk)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if survives(mid):
                lo = mid
            else:
                hi = mid
        result[name] = float(levels[lo])
    if bar is not None:
        bar.close()
    lateral = [result[k] for k in ("outward", "inward") if k in result]
    return {"push_survived_ns": {**({"forward": result["forward"]} if "forward" in result else {}),
                                 **({"lateral": min(lateral)} if lateral else {})},
            "push_survived_by_direction_ns": result, "push_capped_at_ns": PUSH_MAX,
            "push": {"duration_s": PUSH_DURATION, "start_s": round(start, 4), "step": step,
                     "lateral_sign_y": out_y, "tried": tried}}


def walk(cfg: Config, controller: str, steps: int, seeds, run=None, theta=None,
         push: bool = False, nominal: bool = False, progress: bool = True) -> dict:
    """The walk study (module docstring). The learned controller's θ: ``theta``, or the last
    checkpoint of the run folder ``run`` (whose config ``cfg`` is)."""
    from ..biped.episode import Episode
    from ..run.trainer import Trainer
    t0 = time.time()
    wcfg = window_config(cfg, controller, steps, nominal)
    note = feedforward_notice(cfg, steps) if controller == "learned" else None
    if note:
        print(note, file=sys.stderr, flush=True)
    if progress:
        print(f"building the {steps}-step gait …", file=sys.stderr, flush=True)
    tr = Trainer(wcfg, Episode(wcfg))
    ep = tr.ep
    if run is not None and theta is None:
        from ..run import checkpoint
        ts, _ = checkpoint.restore_state(run, tr.init_state())
        if ts is None:
            raise ConfigError(f"--run {run}: no readable checkpoint for this config")
        theta = ts.theta
    if theta is None:
        theta = tr.theta0
    elif np.shape(theta) != np.shape(tr.theta0):
        raise ConfigError(f"walk: the run's θ has {np.shape(theta)[0]} parameters, the ACTOR of "
                          f"its config {np.shape(tr.theta0)[0]}")
    ep.check_worlds(len(seeds), "the walk")
    params, keys = seed_conditions(ep, wcfg, seeds)
    if nominal:
        params = params.replace(init_random=jnp.zeros_like(params.init_random))
    f = make_program(tr, "mean" if controller == "learned" else "ctc")
    fc = compile_program(f, (theta, params, keys), progress, "compiling the walk")
    run_batch = lambda p: fc(theta, p, keys)
    t1 = time.time()
    sums = run_batch(params)
    rows = episode_rows(sums, seeds, step_ends(ep.ref))
    t_walk = time.time() - t1
    out = {"controller": controller, "stabiliser": wcfg.controller.stabiliser, "steps": steps,
           "first_seed": int(seeds[0]), "nominal": nominal, **summary(rows),
           "zmp_rms_by_phase_mm": phase_rms(sums)}
    if note:
        out["note"] = note
    if push:
        pnote = push_notice(steps)
        if pnote:
            print(pnote, file=sys.stderr, flush=True)
            out["push_note"] = pnote
        walked = np.array([not r["fell"] for r in rows])
        out["push_seeds"] = int(walked.sum())       # the seeds the sweep counts
        if walked.any():
            out.update(push_sweep(run_batch, ep, params, PUSH_STEP, progress, among=walked))
        else:
            out.update(push_survived_ns={"forward": 0.0, "lateral": 0.0})
    out.update(per_seed=rows, walk_s=round(t_walk, 2), seconds=round(time.time() - t0, 1),
               device=str(jax.devices()[0]))
    return out


def main(args) -> int:
    """CLI entry (``enac-jax walk``): every argument checked (one line, exit status 2, nothing
    written) before the gait is built."""
    import json
    from ..config import load, resolve_path
    from ..run.files import check_run_folder, parse_number
    controller = str(args.controller)
    if controller not in CONTROLLERS:
        raise ConfigError(f"--controller {controller!r}: one of {', '.join(CONTROLLERS)}")
    if args.run and args.config:
        raise ConfigError("walk: give --run DIR or --config NAME|FILE, not both (--set changes "
                          "the run's config)")
    if controller == "learned" and not args.run:
        raise ConfigError("walk --controller learned: give --run DIR (the trained θ)")
    steps = parse_number("--steps", args.steps, 1, MAX_STEPS, True)
    n_seeds = parse_number("--seeds", args.seeds, 1, 100_000, True)
    first = parse_number("--first-seed", args.first_seed, 0, 2 ** 31 - 1 - n_seeds, True)
    if args.push_sweep and steps < PUSH_STEP + 2:
        raise ConfigError(f"--push-sweep: needs --steps >= {PUSH_STEP + 2} (the push comes in "
                          f"step {PUSH_STEP + 1}, and a step after it must be walked)")
    run = check_run_folder(args.run) if args.run else None
    cfg = load(run / "config.yaml" if run else (args.config or "quick"), list(args.overrides))
    if not resolve_path(cfg.model.path).exists():
        raise ConfigError(f"model.path: {cfg.model.path}: model file not found")
    window_config(cfg, controller, steps, args.nominal)        # the window's own checks
    seeds = list(range(first, first + n_seeds))
    res = walk(cfg, controller, steps, seeds, run=run if controller == "learned" else None,
               push=args.push_sweep,
               nominal=args.nominal, progress=not args.no_progress)
    res["config"] = str(run / "config.yaml") if run else (args.config or "quick")
    print(json.dumps(res, indent=1))
    return 0


__all__ = ["walk", "window_config", "feedforward_notice", "seed_conditions", "make_program",
           "summary", "push_sweep", "push_notice", "episode_rows", "with_push", "compile_program",
           "DIRECTIONS", "CONTROLLERS", "DEFAULT_FIRST_SEED"]
