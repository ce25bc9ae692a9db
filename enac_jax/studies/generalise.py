"""`enac-jax generalise --run RUN`: the trained policy (σ = 0) against CTC alone off the training set.

Conditions (held-out starts, model error and push are EnvParams values of the run's episode, so
they share its compiled σ = 0 and CTC-alone programs; another gait and the many-step window are
other windows, with programs of their own):

``nominal``   the training condition (the config's initial deviation);
``init``      held-out initial deviations: ``n_init`` random draws (seed ``init_seed``) of the same
              size as the training one (``init.joint_dev``, ``init.vel_dev``);
``model``     another estimated model: link masses, CoMs and inertias ±``model_error.*_rel``
              (10 % by default) drawn with ``model_error.seed + model_seed_offset``;
``push``      a constant push on the trunk (``push.*`` of the config: force in world x, y, start,
              duration) during single support;
``gait``      a step length and speed it was not trained on (a new reference; θ is reused: the
              ACTOR's parameter count does not depend on the gait);
``ten_steps`` ``n_walk`` consecutive steps as ONE episode: ``gait.window_steps = n_walk`` from the
              training window (``gait.window_step``) on, of a plan of ``window_step + n_walk + 2``
              steps (one plan, one IK solve: the reference is continuous across the step
              borders); the compensator acts at every step and the stance sole alternates.
              Reported besides the summary: ``steps_completed`` (of ``steps``) and the time of
              the fall ``fall_time_s`` (None: no fall).

Output: a JSON (per condition: ``learned`` and ``ctc_only`` summaries as
:func:`enac_jax.biped.episode.summarize`, plus the condition's settings) and a markdown table beside it.
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from ..config import Config, ConfigError
from ..biped.episode import summarize

CONDITIONS = ("nominal", "init", "model", "push", "gait", "ten_steps")


@dataclasses.dataclass(frozen=True)
class Settings:
    n_init: int = 8
    init_seed: int = 1001
    model_seed_offset: int = 17
    push_force: tuple = (10.0, 5.0)       # N, world x, y
    push_start: float = 0.15              # s (single support lasts 0.8 T = 0.53 s at the default)
    push_duration: float = 0.10           # s
    step_length: float = 0.30             # m (training: gait.step_length)
    speed: float = 0.50                   # m/s (training: gait.speed)
    n_walk: int = 10


def step_starts(ref) -> np.ndarray:
    """First control sample of each step of a reference window (the stance sole changes)."""
    st = np.asarray(ref.stance) if ref.stance is not None else np.zeros(ref.horizon, int)
    return np.concatenate([[0], np.flatnonzero(np.diff(st) != 0) + 1])


def step_ends(ref) -> np.ndarray:
    """The control sample after the last of each step of a reference window; a rollout that
    ran n control steps live has completed ``searchsorted(step_ends, n, "right")`` steps."""
    return np.append(step_starts(ref)[1:], ref.horizon)


def _episodes(tr, conditions, theta, mode):
    """Summary over the conditions (EnvParams of ``tr.ep``, one episode each, one or several
    steps) of θ at σ = 0 (mode 'mean') or of CTC alone ('ctc'), plus the steps of the window
    every episode completed and the earliest fall time (None: no fall)."""
    ep = tr.ep
    sts, fells = [], []
    for params in conditions:
        st, fell, _ = tr.evaluate(theta, jax.random.PRNGKey(0), mode=mode, n=1, params=params)
        sts.append(jax.device_get(st))
        fells.append(np.asarray(fell))
    st = jax.tree_util.tree_map(lambda *x: np.concatenate(x), *sts)
    fell = np.concatenate(fells)
    out = summarize(st, fell, ep.horizon)
    # a step is completed when all its samples ran live (st.n counts the live control steps)
    ends = step_ends(ep.ref)
    n_live = np.asarray(st.n)
    out["steps"] = int(len(ends))
    out["steps_completed"] = int(np.min(np.searchsorted(ends, n_live, side="right")))
    dt = float(ep.ref.dt)
    out["fall_time_s"] = float(np.min(n_live[fell]) * dt) if fell.any() else None
    return out


def _pair(tr, conditions, theta):
    learned = _episodes(tr, conditions, theta, "mean")
    ctc = _episodes(tr, conditions, theta, "ctc")
    return {"learned": learned, "ctc_only": ctc,
            "reduction_vs_ctc": 1.0 - learned["zmp_rms_mm"] / max(ctc["zmp_rms_mm"], 1e-9)}


# --------------------------------------------------------------------------- study
def condition_configs(cfg: Config, s: Settings) -> dict:
    """The config of each condition."""
    R = dataclasses.replace
    me = cfg.model_error
    out = {
        "nominal": cfg,
        "init": cfg,
        "model": R(cfg, model_error=R(me, seed=me.seed + s.model_seed_offset, random=True)),
        "push": R(cfg, push=R(cfg.push, force=tuple(map(float, s.push_force)),
                              start=s.push_start, duration=s.push_duration)),
        "gait": R(cfg, gait=R(cfg.gait, step_length=s.step_length, speed=s.speed)),
        # one n_walk-step window from the training step on; its last step 3 steps from the
        # plan's end (the IK fails in the plan's last steps, config gait.window_steps)
        "ten_steps": R(cfg, gait=R(cfg.gait, window_steps=s.n_walk,
                                   n_steps=cfg.gait.window_step + s.n_walk + 2)),
    }
    from ..config import from_dict, to_dict
    for name, c in out.items():
        try:
            from_dict(to_dict(c))          # the config's own checks (ranges, cross-checks)
        except ConfigError as e:
            raise ConfigError(f"generalise {name}: {e}") from None
    return out


def generalise(tr, theta, conditions=CONDITIONS, settings: Settings = Settings(),
               progress: bool = True) -> dict:
    """Evaluate θ (σ = 0) and CTC alone on each condition; returns the result dict.

    ``tr``: the run's :class:`enac_jax.run.trainer.Trainer`. The held-out deviations, the other
    model error and the push are EnvParams values of its episode (its compiled programs); a new
    gait and the many-step window change the window itself, so they get an episode of their
    own."""
    from ..biped.episode import Episode
    from ..run.evaluate import heldout_deviations
    from ..run.trainer import Trainer
    bad = [c for c in conditions if c not in CONDITIONS]
    if bad:
        raise ConfigError(f"--conditions: {bad[0]!r} is not one of {', '.join(CONDITIONS)}")
    cfg, ep = tr.cfg, tr.ep
    cfgs = condition_configs(cfg, settings)
    nominal = ep.params.nominal()
    result = {"settings": dataclasses.asdict(settings), "conditions": {}}
    for name in conditions:
        t0 = time.time()
        t = tr
        if name == "nominal":
            conds = [nominal]
        elif name == "init":
            conds = [ep.condition(deviation=d) for d in heldout_deviations(
                cfg.init, len(ep.leg_q), settings.n_init, settings.init_seed)]
        elif name == "model":
            conds = [ep.condition(nominal, model_error=cfgs[name].model_error)]
        elif name == "push":
            conds = [ep.condition(nominal, push=cfgs[name].push)]
        else:                       # another window: its own episode and programs
            c = dataclasses.replace(cfgs[name], train=cfg.train, actor=cfg.actor)
            t = Trainer(c, Episode(c))
            conds = [t.ep.params.nominal()]
        res = _pair(t, conds, theta)
        res["settings"] = _describe(name, cfgs[name], settings)
        res["seconds"] = time.time() - t0
        result["conditions"][name] = res
        if progress:
            print(f"generalise {name}: RMS ZMP learned {res['learned']['zmp_rms_mm']:.1f} mm, "
                  f"CTC {res['ctc_only']['zmp_rms_mm']:.1f} mm, falls "
                  f"{res['learned']['fell']}/{res['ctc_only']['fell']}, steps completed "
                  f"{res['learned']['steps_completed']}/{res['ctc_only']['steps_completed']} of "
                  f"{res['ctc_only']['steps']} ({res['seconds']:.0f} s)", file=sys.stderr)
    return result


def _describe(name, c, s: Settings):
    if name == "init":
        return {"n": s.n_init, "seed": s.init_seed}
    if name == "model":
        me = c.model_error
        return {"seed": me.seed, "mass_rel": me.mass_rel, "com_rel": me.com_rel,
                "inertia_rel": me.inertia_rel}
    if name == "push":
        return dataclasses.asdict(c.push)
    if name == "gait":
        return {"step_length": c.gait.step_length, "speed": c.gait.speed}
    if name == "ten_steps":
        return {"steps": c.gait.window_steps, "n_steps": c.gait.n_steps,
                "window_step": c.gait.window_step, "window_steps": c.gait.window_steps}
    return {}


def markdown(result: dict) -> str:
    lines = ["| condition | controller | RMS ZMP x [mm] | RMS ZMP y [mm] | RMS ZMP [mm] | "
             "max x [mm] | max y [mm] | falls | reduction |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in result["conditions"].items():
        for who in ("learned", "ctc_only"):
            s = r[who]
            red = f"{100 * r['reduction_vs_ctc']:.0f} %" if who == "learned" else ""
            lines.append(f"| {name} | {'learned' if who == 'learned' else 'CTC alone'} | "
                         f"{s['zmp_rms_x_mm']:.1f} | {s['zmp_rms_y_mm']:.1f} | {s['zmp_rms_mm']:.1f} | "
                         f"{s['zmp_max_x_mm']:.1f} | {s['zmp_max_y_mm']:.1f} | "
                         f"{s['fell']}/{s['episodes']} | {red} |")
    notes = []
    for name, r in result["conditions"].items():
        for who, label in (("learned", "learned"), ("ctc_only", "CTC alone")):
            s = r[who]
            if s.get("steps", 1) > 1:
                ft = s.get("fall_time_s")
                notes.append(f"- {name}, {label}: {s['steps_completed']}/{s['steps']} steps completed"
                             + (f", fell at {ft:.2f} s" if ft is not None else ", no fall"))
    return "\n".join(lines) + "\n" + ("\n" + "\n".join(notes) + "\n" if notes else "")


def main(args) -> int:
    """CLI entry (`enac-jax generalise`)."""
    from ..run.loop import load_run
    run = Path(args.run)
    cfg, tr, ts = load_run(run)
    conds = tuple(c.strip() for c in args.conditions.split(",")) if args.conditions else CONDITIONS
    if args.n_init < 1:
        raise ConfigError(f"--n-init: must be >= 1, got {args.n_init}")
    s = Settings(n_init=args.n_init)
    for ov in args.overrides:
        if "=" not in ov:
            raise ConfigError(f"--set {ov}: expected key=value")
        k, v = ov.split("=", 1)
        names = {f.name: f for f in dataclasses.fields(Settings)}
        if k not in names:
            raise ConfigError(f"--set {k}: unknown generalise setting ({', '.join(names)})")
        import yaml
        val = yaml.safe_load(v)
        d = getattr(s, k)
        if isinstance(d, tuple):
            val = tuple(float(x) for x in (val.split(",") if isinstance(val, str) else val))
            if len(val) != 2:
                raise ConfigError(f"--set {k}: expected 2 numbers")
        elif isinstance(d, int) and not (isinstance(val, int) and not isinstance(val, bool)):
            raise ConfigError(f"--set {k}: expected an integer, got {v!r}")
        elif isinstance(d, float):
            if isinstance(val, bool) or not isinstance(val, (int, float)):
                raise ConfigError(f"--set {k}: expected a number, got {v!r}")
            val = float(val)
        s = dataclasses.replace(s, **{k: val})
    out = Path(args.out) if args.out else run / "generalise.json"
    res = generalise(tr, ts.theta, conditions=conds, settings=s)
    res["run"] = str(run)
    res["device"] = str(jax.devices()[0])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    md = out.with_suffix(".md")
    md.write_text(markdown(res))
    print(markdown(res))
    print(f"-> {out}, {md}", file=sys.stderr)
    return 0


__all__ = ["generalise", "step_starts", "step_ends", "condition_configs", "markdown", "Settings",
           "CONDITIONS"]
