"""`enac-jax compare`: every learner × policy representation over several seeds, one rollout budget.

For each (learner, policy, seed) the training harness (:class:`enac_jax.run.trainer.Trainer`) runs
``train.updates`` updates of ``enac.batch_size`` rollouts each -- the same number of rollouts per
update for every learner: the action-space learners (enac, reinforce) take ψ and R of that many
SAM rollouts, the parameter-space learners (pi2, pi2cma, cmaes) run that many perturbed θ_n with
the deterministic ACTOR (σ = 0; CMA-ES population = batch size).  Two curves per run:

* ``zmp_rms_mm`` -- RMS ZMP error of the training batch of each update (for the action-space
  learners it includes the SAM's exploration noise, for the parameter-space learners the
  parameter perturbations), with ``return``, ``fell`` and ``wall_s`` per update (the first
  update of the first seed of a learner × policy includes its compile; ``seconds``: the run's
  total, evaluations included);
* ``eval_zmp_rms_mm`` -- RMS ZMP error of a deterministic evaluation (policy mean, σ = 0, the
  config's nominal initial deviation) of the current θ before training and every
  ``compare.eval_every`` updates (and after the last): the like-for-like measure of the learned
  policy.  Evaluation rollouts are not counted in ``rollouts``.

``grid`` (``--grid KEY=v1,v2,…``, repeatable; keys from :data:`enac_jax.run.trainer.HYPER_KEYS`: the
reward breakpoints, the SAM's σ scale and floor, α / ε_KL, γ, ridge, gate, forgetting, …) adds
config *variants*, the Cartesian product of the lists: every learner × policy × variant × seed is
a run, labelled ``variant`` (e.g. ``"enac.eps_kl=0.1,policy.sigma_scale=0.5"``; ``""`` without a
grid).  The variants differ only in numbers the Trainer takes as values (``TrainState.hp``), so
they share the compiled programs of their learner × policy, and with ``vmap_seeds`` all variants
× seeds of a learner × policy run as ONE program.

In a multi-process run (``jax.distributed``, the standard environment variables) every process
runs the study, whose programs are collective; process 0 alone writes and prints.

Outputs in ``--out``: ``compare.json`` (rewritten after every finished run, so a killed study
keeps its finished curves; ``resume=True`` skips the (learner, policy, seed) entries already in it),
``compare.png`` (mean and min–max over seeds against rollouts, CTC-alone line) and ``compare.md``
(:func:`summary_table`).
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
import warnings
from pathlib import Path

import jax
import numpy as np

from ..config import Config, ConfigError, from_dict, to_dict
from ..distributed import to_host
from ..biped.episode import summarize


# --------------------------------------------------------------------------- study
def _cfg_for(cfg: Config, learner: str, policy: str) -> Config:
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, learner=learner),
                               actor=dataclasses.replace(cfg.actor, kind=policy))


def _eval(tr, theta, hp=None):
    """σ = 0 rollout of θ at the config's nominal initial deviation: (RMS ZMP [mm], fell)."""
    st, fell, _ = tr.evaluate(theta, jax.random.PRNGKey(0), mode="mean", record=False, n=1,
                              params=tr.ep.params.nominal(), hp=hp)
    s = summarize(jax.device_get(st), np.asarray(fell), tr.ep.horizon)
    return s["zmp_rms_mm"], bool(s["fell"])


def _key(c):
    return (c["learner"], c["policy"], c.get("variant", ""), int(c["seed"]))


def grid_variants(cfg: Config, grid: dict | None) -> list[tuple[str, Config]]:
    """[(label, config)] of the Cartesian product of ``grid`` ({key: [values]}), in order; [("",
    cfg)] without a grid.  Keys must be in ``train.HYPER_KEYS`` (numbers the compiled update takes
    as values); each variant is validated like a ``--set`` (one-line ConfigError naming the key)."""
    import itertools

    from ..config import from_dict
    from ..run.trainer import HYPER_KEYS
    if not grid:
        return [("", cfg)]
    for k, vs in grid.items():
        if k not in HYPER_KEYS:
            raise ConfigError(f"grid {k}: not a sweepable number; one of {', '.join(HYPER_KEYS)}")
        if not vs:
            raise ConfigError(f"grid {k}: no values")
    keys = sorted(grid)
    base = to_dict(cfg)
    out = []
    for vals in itertools.product(*(grid[k] for k in keys)):
        sets = [f"{k}={v}" for k, v in zip(keys, vals)]
        out.append((",".join(sets), from_dict(base, sets)))
    return out


def parse_grid(items, where: str = "--grid") -> dict:
    """``["KEY=v1,v2", …]`` (the CLI's ``--grid``, or ``compare.grid``: ``where``) → {key: [float,
    …]}; a bad item is a ConfigError naming it."""
    grid = {}
    for it in items or ():
        k, sep, vs = it.partition("=")
        try:
            if not sep or not k.strip():
                raise ValueError
            grid[k.strip()] = [float(v) for v in vs.split(",")]
        except ValueError:
            raise ConfigError(f"{where} {it!r}: expected KEY=v1,v2,… with numbers") from None
    return grid


def vmapped_seeds(tr, seeds, mesh=None, hypers=None):
    """(update, evaluate, state) running every seed of one learner × policy as ONE program.

    ``hypers`` (optional): one ``train.Hyper`` per seed (a grid variant's numbers, see
    :func:`grid_variants`); member i is (seeds[i], hypers[i]), so seeds × configs are one sweep
    axis.  Default: ``tr.hp`` for every member.  ``evaluate(theta, hp)`` takes the stacked θ and
    ``hp`` (``state.hp``).

    The TrainStates of the seeds are stacked on a leading axis S and ``Trainer.make_update(mesh)``
    runs under :func:`distributed.sweep_map` (``jax.vmap`` with
    ``spmd_axis_name="seeds"`` inside one ``jax.jit``) on a 2-D mesh ``("seeds", "batch")``
    (:func:`distributed.make_sweep_mesh`; ``mesh`` overrides it): the stacked state (θ, optimizer
    state, ENAC statistics, keys) is sharded over ``"seeds"`` (gcd(devices, S) devices; 1 on one
    device -- the same code, no branch), and inside, each seed's rollouts go through
    ``distributed.batch_map`` over ``"batch"`` (a rollout array is ``P("seeds", "batch")``).  The
    ENAC statistics stay per seed: ΦᵀΦ and ΦᵀR are reduced over the batch devices of each seed
    group only.  The σ = 0 evaluation is the same sweep of ``Trainer.make_evaluate(mesh)`` over
    the seeds' θ.  Same numbers as the seed-by-seed loop up to float32 reassociation
    (``tests/test_compare.py``, ``tests/test_distributed.py`` on 4 fake devices).

    Configs that change shapes or the program's structure (ACTOR layout or kind, learner,
    batch size, horizon, ``enac.step``) need separate programs.
    """
    import jax.numpy as jnp

    from .. import distributed
    seeds = [int(s) for s in seeds]
    mesh = distributed.make_sweep_mesh(len(seeds)) if mesh is None else mesh
    if tr.cfg.enac.mode != "sequential":
        distributed.check_batch(tr.batch, mesh, "enac.batch_size")
    hypers = [tr.hp] * len(seeds) if hypers is None else list(hypers)
    if len(hypers) != len(seeds):
        raise ValueError(f"vmapped_seeds: {len(seeds)} seeds but {len(hypers)} hypers")
    states = [tr.init_state().replace(key=jax.random.PRNGKey(s), hp=h) for s, h in zip(seeds, hypers)]
    ts = distributed.shard_sweep(jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states), mesh)
    # the Trainer's own update and evaluation, their rollouts over the sweep mesh's batch axis
    from ..run.trainer import compiler_options
    opts = compiler_options(tr.cfg)
    update = distributed.sweep_map(tr.make_update(mesh), mesh, compiler_options=opts)
    ev_fn = tr.make_evaluate(mesh)
    params = tr.ep.params.nominal()
    k0 = jax.random.PRNGKey(0)

    def ev(theta, hp):
        st, fell, _ = ev_fn(theta, k0, mode="mean", record=False, n=1, params=params, hp=hp)
        return st, fell
    evaluate = distributed.sweep_map(ev, mesh, compiler_options=opts)
    update.mesh = evaluate.mesh = mesh
    return update, evaluate, ts


def _name(c):
    v = c.get("variant", "")
    return f"{c['learner']}/{c['policy']}" + (f"/{v}" if v else "") + f"/seed {c['seed']}"


def _new_curve(learner, policy, seed, K, variant="", **extra):
    return {"learner": learner, "policy": policy, "variant": variant, "seed": int(seed), "K": K,
            **extra,
            "rollouts": [], "zmp_rms_mm": [], "return": [], "fell": [], "wall_s": [],
            "eval_update": [], "eval_rollouts": [], "eval_zmp_rms_mm": [], "eval_fell": []}


def _add_eval(curve, update, rollouts, zmp_mm, fell):
    curve["eval_update"].append(update)
    curve["eval_rollouts"].append(rollouts)
    curve["eval_zmp_rms_mm"].append(zmp_mm)
    curve["eval_fell"].append(fell)


def _eval_rows(st, fell, horizon):
    """Per seed (RMS ZMP [mm], fell) from vmapped EpisodeStats of shape (S, 1)."""
    st, fell = to_host((st, fell))
    fell = np.asarray(fell)
    rows = []
    for i in range(fell.shape[0]):
        s = summarize(jax.tree_util.tree_map(lambda x: x[i], st), fell[i], horizon)
        rows.append((s["zmp_rms_mm"], bool(s["fell"])))
    return rows


def _run_vmapped(tr, learner, pol, seeds, cfg, eval_every, bar=None, members=None):
    """Curves of every seed in ``seeds`` from one vmapped program (see :func:`vmapped_seeds`);
    ``members`` (optional): [(variant label, train.Hyper)] per seed, for grid variants."""
    members = [("", tr.hp)] * len(seeds) if members is None else members
    update, evaluate, ts = vmapped_seeds(tr, seeds, hypers=[h for _, h in members])
    curves = [_new_curve(learner, pol, s, tr.K, variant=v, vmapped_seeds=len(seeds))
              for s, (v, _) in zip(seeds, members)]

    def do_eval(u):
        for c, (z, fl) in zip(curves, _eval_rows(*evaluate(ts.theta, ts.hp), tr.ep.horizon)):
            _add_eval(c, u, u * tr.batch, z, fl)

    t_run = time.time()
    do_eval(0)
    for u in range(cfg.train.updates):
        t0 = time.time()
        ts, m = update(ts)
        m = to_host(m)            # sharded over "seeds", which may span processes
        dt = time.time() - t0
        for i, c in enumerate(curves):
            c["rollouts"].append((u + 1) * tr.batch)
            c["zmp_rms_mm"].append(float(m["zmp_rms_mm"][i]) if int(m["fell"][i]) < tr.batch else None)
            c["return"].append(float(m["ret"][i]))
            c["fell"].append(int(m["fell"][i]))
            c["wall_s"].append(dt)    # the whole seed batch: the update of all seeds at once
        if (u + 1) % eval_every == 0 or u + 1 == cfg.train.updates:
            do_eval(u + 1)
        if bar is not None:
            bar.set_description(f"{learner}/{pol}/{len(seeds)} members")
            bar.update(len(seeds))
    for c in curves:
        c["seconds"] = time.time() - t_run
    return curves


def run_compare(cfg: Config, out: str | Path, learners=None, policies=None, seeds=None,
                eval_every=None, progress: bool = True, resume: bool = False,
                vmap_seeds: bool = False, grid: dict | None = None) -> dict:
    """Run the study into ``out`` (see the module docstring); returns the result dict.

    ``learners`` / ``policies`` / ``seeds`` / ``eval_every`` / ``grid`` ({key: [values]}, see
    :func:`parse_grid`) default to ``cfg.compare``; seeds are
    0 .. seeds-1 (the seed of the rollout keys; the initial θ of every policy is "no compensation").
    """
    from .. import distributed
    from ..biped.episode import Episode
    from ..run.evaluate import ctc_summary
    from ..run.trainer import Trainer, hyper
    # multi-process (jax.distributed): every process runs the study (its programs are
    # collective); only process 0 writes the files and prints
    distributed.maybe_initialize()
    main = distributed.is_main_process()
    progress = progress and main
    write = _write_json if main else (lambda result, path: None)
    c = cfg.compare
    learners = tuple(learners or c.learners)
    policies = tuple(policies or c.policies)
    seeds = int(seeds or c.seeds)
    eval_every = int(eval_every or c.eval_every)
    # validate names with the config's own checks (one-line ConfigError naming the key)
    from_dict({"compare": {"learners": list(learners), "policies": list(policies)}})
    grid = parse_grid(c.grid, "compare.grid") if grid is None else grid
    variants = [(v, hyper(vc)) for v, vc in grid_variants(cfg, grid)]
    out = Path(out)
    path = out / "compare.json"
    cfg_dict = to_dict(cfg)
    result = None
    if resume and path.exists():
        try:
            result = json.loads(path.read_text())
        except json.JSONDecodeError:
            raise ConfigError(f"{path}: not valid JSON (delete it or run without --resume)") from None
        old = dict(result.get("config", {}))
        changed = sorted(k for k in set(old) | set(cfg_dict)
                         if k != "compare" and old.get(k) != cfg_dict.get(k))
        if changed:
            raise ConfigError(f"{path}: config differs from the study's ({', '.join(changed)}); "
                              "use another --out")
    if main:
        out.mkdir(parents=True, exist_ok=True)
    ep = Episode(cfg)     # one episode (reference, true and estimated model) for every run
    if result is None:
        ctc, _, _ = ctc_summary(cfg, Trainer(cfg, ep))
        result = {"config": cfg_dict, "ctc_only": ctc,
                  "target_zmp_rms_mm": 0.5 * ctc["zmp_rms_mm"],
                  "budget": {"rollouts_per_update": None, "updates": cfg.train.updates},
                  "device": str(jax.devices()[0]), "curves": []}
    done = {_key(cv) for cv in result["curves"]}
    todo = [(l, p, (v, h), s) for l in learners for p in policies for v, h in variants
            for s in range(seeds) if (l, p, v, s) not in done]
    total = len(todo) * cfg.train.updates
    bar = None
    if progress and total:
        from tqdm import tqdm
        bar = tqdm(total=total, desc="compare", unit="upd", file=sys.stderr)
    evaluators = {}
    trainers = {}
    if vmap_seeds:    # one program per learner × policy, every missing seed at once
        groups = {}
        for learner, pol, var, seed in todo:
            groups.setdefault((learner, pol), []).append((var, seed))
        todo = []
        for (learner, pol), ms in groups.items():
            tr = Trainer(_cfg_for(cfg, learner, pol), ep)
            result["budget"]["rollouts_per_update"] = tr.batch
            cs = _run_vmapped(tr, learner, pol, [s for _, s in ms], cfg, eval_every, bar,
                              members=[var for var, _ in ms])
            result["curves"].extend(cs)
            write(result, path)
            del tr
            if progress:
                for c in cs:
                    print(f"{_name(c)}: σ=0 RMS ZMP {c['eval_zmp_rms_mm'][0]:.1f}"
                          f" -> {c['eval_zmp_rms_mm'][-1]:.1f} mm, {c['seconds']:.0f} s (vmapped)",
                          file=sys.stderr)
    for learner, pol, (variant, hp), seed in todo:
        cl = _cfg_for(cfg, learner, pol)
        if (learner, pol) not in trainers:
            trainers.clear()          # one learner × policy at a time: compiled programs freed
            trainers[(learner, pol)] = Trainer(cl, ep)
        tr = trainers[(learner, pol)]
        if pol not in evaluators:     # the σ = 0 program depends on the policy only
            evaluators[pol] = tr
        ev = evaluators[pol]
        result["budget"]["rollouts_per_update"] = tr.batch
        # the seed only sets the rollout keys (the learners' init takes no key; θ0 is the same)
        # a grid variant's numbers are values of the state: the same compiled update
        ts = tr.init_state().replace(key=jax.random.PRNGKey(seed), hp=hp)
        curve = _new_curve(learner, pol, seed, tr.K, variant=variant)

        def evaluate(u):
            _add_eval(curve, u, u * tr.batch, *_eval(ev, ts.theta, hp))

        t_run = time.time()
        evaluate(0)
        for u in range(cfg.train.updates):
            t0 = time.time()
            ts, m = tr.update(ts)
            m = jax.device_get(m)
            curve["rollouts"].append((u + 1) * tr.batch)
            # None: every rollout of the batch fell (the masked mean would read 0)
            curve["zmp_rms_mm"].append(float(m["zmp_rms_mm"]) if int(m["fell"]) < tr.batch else None)
            curve["return"].append(float(m["ret"]))
            curve["fell"].append(int(m["fell"]))
            curve["wall_s"].append(time.time() - t0)
            if (u + 1) % eval_every == 0 or u + 1 == cfg.train.updates:
                evaluate(u + 1)
            if bar is not None:
                bar.set_description(_name(curve))
                bar.update(1)
                bar.set_postfix(batch=_fmt(curve['zmp_rms_mm'][-1]) + "mm",
                                eval=f"{curve['eval_zmp_rms_mm'][-1]:.1f}mm")
        curve["seconds"] = time.time() - t_run
        result["curves"].append(curve)
        write(result, path)           # after every finished run: a killed study keeps it
        if progress:
            print(f"{_name(curve)}: σ=0 RMS ZMP {curve['eval_zmp_rms_mm'][0]:.1f} -> "
                  f"{curve['eval_zmp_rms_mm'][-1]:.1f} mm, {curve['seconds']:.0f} s", file=sys.stderr)
    if bar is not None:
        bar.close()
    if not main:
        return result
    _write_json(result, path)
    (out / "compare.md").write_text(summary_markdown(result))
    try:
        _figure(result, out / "compare.png")
    except ImportError as e:      # no matplotlib (GPU image): the JSON and table are written
        print(f"warning: no compare.png ({e})", file=sys.stderr)
    return result


def _write_json(result, path: Path):
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(path)


# --------------------------------------------------------------------------- table
def rollouts_to_target(rollouts, values, target):
    """First rollout count at which ``values`` ≤ ``target``; None if never."""
    for n, v in zip(rollouts, values):
        if v is not None and v <= target:
            return n
    return None


def _fmt(x, nd=1):
    return "–" if x is None else f"{x:.{nd}f}"


def summary_table(result: dict, curve: str = "eval") -> list[dict]:
    """One row per learner × policy (in the order of ``result["curves"]``).

    ``curve``: "eval" (σ = 0 evaluations; default) or "batch" (training-batch RMS) for the
    rollouts-to-target.  Row fields: final σ = 0 and batch RMS ZMP (mean, std over seeds),
    ``to_target`` per seed (None: not reached), its median over seeds with not-reached counted as
    +∞ (None if that median is +∞) and range over the seeds that reached it, falls in training
    rollouts and in σ = 0 evaluations, and for ENAC rows ``ratio_vs_reinforce`` (see
    :func:`enac_reinforce_ratio`).
    """
    target = result["target_zmp_rms_mm"]
    rows = []
    for (l, p, var), cs in _groups(result).items():
        if curve == "eval":
            # a σ = 0 evaluation that fell never counts as reaching the target
            hits = [rollouts_to_target(c["eval_rollouts"],
                                       [None if f else v for v, f in zip(c["eval_zmp_rms_mm"],
                                                                         c["eval_fell"])], target)
                    for c in cs]
        else:
            hits = [rollouts_to_target(c["rollouts"], c["zmp_rms_mm"], target) for c in cs]
        fin_e = np.array([c["eval_zmp_rms_mm"][-1] for c in cs], float)
        fin_b = np.array([np.nan if c["zmp_rms_mm"][-1] is None else c["zmp_rms_mm"][-1]
                          for c in cs], float)          # None: every rollout of the batch fell
        reached = [h for h in hits if h is not None]
        med = float(np.median([math.inf if h is None else h for h in hits]))
        rows.append({
            "learner": l, "policy": p, "variant": var, "seeds": len(cs),
            "final_eval_mm": (float(fin_e.mean()), float(fin_e.std())),
            "final_batch_mm": ((float(np.nanmean(fin_b)), float(np.nanstd(fin_b)))
                               if np.isfinite(fin_b).any() else (None, None)),
            "to_target": hits, "to_target_median": None if math.isinf(med) else med,
            "to_target_range": (min(reached), max(reached)) if reached else None,
            "not_reached": sum(h is None for h in hits),
            "falls_train": int(sum(sum(c["fell"]) for c in cs)),
            "falls_eval": int(sum(sum(bool(x) for x in c["eval_fell"]) for c in cs)),
            "budget": max(max(c["rollouts"]) for c in cs),
        })
    by = {(r["learner"], r["policy"], r["variant"]): r for r in rows}
    for r in rows:
        other = by.get(("reinforce", r["policy"], r["variant"]))
        if r["learner"] == "enac" and other is not None:
            r["ratio_vs_reinforce"] = enac_reinforce_ratio(r, other)
    return rows


def _groups(result) -> dict:
    """{(learner, policy, variant): [curves]} in the order of ``result["curves"]``."""
    groups: dict = {}
    for c in result["curves"]:
        groups.setdefault((c["learner"], c["policy"], c.get("variant", "")), []).append(c)
    return groups


def enac_reinforce_ratio(enac_row: dict, reinforce_row: dict) -> dict:
    """ENAC / REINFORCE rollouts-to-target (medians over seeds, not-reached = +∞).

    ``{"value": v, "bound": b}``: both medians finite → v = ratio, b = "="; ENAC reached and
    REINFORCE not → an upper bound v = median_enac / budget (REINFORCE would need more than the
    budget), b = "<"; ENAC not and REINFORCE reached → a lower bound v = budget / median_reinforce,
    b = ">"; neither → v = None, b = "n/a".
    """
    a, b = enac_row["to_target_median"], reinforce_row["to_target_median"]
    budget = max(enac_row["budget"], reinforce_row["budget"])
    if a is not None and b is not None:
        return {"value": a / b, "bound": "="}
    if a is not None:
        return {"value": a / budget, "bound": "<"}
    if b is not None:
        return {"value": budget / b, "bound": ">"}
    return {"value": None, "bound": "n/a"}


def summary_markdown(result: dict, curve: str = "eval") -> str:
    rows = summary_table(result, curve)
    ctc = result["ctc_only"]["zmp_rms_mm"]
    lines = [
        f"CTC alone: RMS ZMP error {ctc:.1f} mm; target = half of it, "
        f"{result['target_zmp_rms_mm']:.1f} mm. Budget: {result['budget']['updates']} updates × "
        f"{result['budget']['rollouts_per_update']} rollouts. Rollouts-to-target from the "
        f"{'σ = 0 evaluations' if curve == 'eval' else 'training batches'}: median over seeds "
        "(not reached counted as ∞) [range over the seeds that reached it].",
        "",
    ]
    var = any(r["variant"] for r in rows)      # a grid: one column naming each variant
    lines += ["| learner | policy | " + ("variant | " if var else "") + "K | final RMS ZMP σ=0 [mm] | "
              "final RMS ZMP batch [mm] | rollouts to target | not reached | falls (train / σ=0) |",
              "|---|---|---|---|---|---|---|---|" + ("---|" if var else "")]
    K = {(c["learner"], c["policy"]): c.get("K") for c in result["curves"]}
    for r in rows:
        rng = r["to_target_range"]
        tt = (f"{r['to_target_median']:.0f}" if r["to_target_median"] is not None else "not reached")
        if rng is not None:
            tt += f" [{rng[0]}–{rng[1]}]"
        fe, fb = r["final_eval_mm"], r["final_batch_mm"]
        lines.append(f"| {r['learner']} | {r['policy']} | "
                     + (f"{r['variant'] or 'config'} | " if var else "")
                     + f"{K[(r['learner'], r['policy'])]} | "
                     f"{fe[0]:.1f} ± {fe[1]:.1f} | "
                     + ("all fell" if fb[0] is None else f"{fb[0]:.1f} ± {fb[1]:.1f}")
                     + f" | {tt} | "
                     f"{r['not_reached']}/{r['seeds']} | {r['falls_train']} / {r['falls_eval']} |")
    ratios = [r for r in rows if "ratio_vs_reinforce" in r]
    if ratios:
        lines.append("")
        for r in ratios:
            q = r["ratio_vs_reinforce"]
            v = "n/a (neither reached the target)" if q["value"] is None else \
                f"{'' if q['bound'] == '=' else q['bound'] + ' '}{q['value']:.2f}"
            lines.append(f"ENAC / REINFORCE rollouts-to-target ({r['policy']}"
                         + (f", {r['variant']}" if r["variant"] else "") + f"): {v}")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- figure
def _figure(result, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for (l, p, var), cs in _groups(result).items():
        ls = "-" if p == "fuzzy" else "--"
        for ax, xk, yk in ((axes[0], "rollouts", "zmp_rms_mm"),
                           (axes[1], "eval_rollouts", "eval_zmp_rms_mm")):
            n = min(len(c[yk]) for c in cs)
            x = np.array(cs[0][xk][:n])
            y = np.array([[np.nan if v is None else v for v in c[yk][:n]] for c in cs], float)
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN columns: a gap
                label = f"{l} / {p}" + (f" / {var}" if var else "") + f" (n={len(cs)})"
                line, = ax.plot(x, np.nanmean(y, 0), ls, label=label)
                ax.fill_between(x, np.nanmin(y, 0), np.nanmax(y, 0), alpha=0.15,
                                color=line.get_color())
    for ax, title in ((axes[0], "training batch"), (axes[1], "σ = 0 evaluation")):
        ax.axhline(result["ctc_only"]["zmp_rms_mm"], color="k", ls=":", lw=1, label="CTC alone")
        ax.axhline(result["target_zmp_rms_mm"], color="grey", ls=":", lw=0.8, label="target")
        ax.set_xlabel("rollouts used")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("RMS ZMP error [mm] (mean, min–max over seeds)")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


__all__ = ["run_compare", "grid_variants", "parse_grid", "rollouts_to_target", "summary_table",
           "summary_markdown", "enac_reinforce_ratio"]
