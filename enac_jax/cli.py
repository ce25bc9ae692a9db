"""enac-jax command line: train, eval, plot, gait, bench, compare, generalise, walk, render, report.

Bad input (config key, type, range, missing file, model without sole points, output folder not
ours) is one line on stderr and exit status 2, with nothing written.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


CFG_HELP = "a packaged config by name (compare, gpu, paper, quick, walk) or a YAML file"


def _parser():
    p = argparse.ArgumentParser(prog="enac-jax", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train the compensator with ENAC")
    t.add_argument("--config", default=None, help=CFG_HELP + " (default quick; with --resume: "
                   "the run's own config.yaml)")
    t.add_argument("--out", default=None, help="run folder (default runs/<config name>)")
    t.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    t.add_argument("--resume", default=None, metavar="DIR", help="continue a run to train.updates")
    t.add_argument("--force", action="store_true", help="resume even if the config changed")
    t.add_argument("--init-from", default=None, metavar="DIR", help="start from another run's θ")
    t.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    t.add_argument("--seeds", default=None, metavar="N", help="N runs, seeds K..K+N-1 "
                   "(train.seed = model_error.seed), into OUT/seed-K… (default OUT: "
                   "runs/<config name>-seeds), their summary in OUT/seeds.json and on stdout "
                   "(mean ± sd of learned / CTC alone)")
    t.add_argument("--first-seed", default="0", metavar="K", help="the first seed of --seeds "
                   "(default 0)")
    t.add_argument("--no-progress", action="store_true")
    e = sub.add_parser("eval", help="evaluate a run (or CTC alone) and print JSON")
    e.add_argument("--run", default=None)
    e.add_argument("--config", default=None, help=CFG_HELP)
    e.add_argument("--controller", choices=["ctc", "learned"], default=None)
    e.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    e.add_argument("--out", default=None, help="folder for the CTC figures (eval --controller ctc)")
    e.add_argument("--no-heldout-model", action="store_true")
    pl = sub.add_parser("plot", help="redraw a run's figures from its files")
    pl.add_argument("--run", required=True)
    g = sub.add_parser("gait", help="write the reference gait figure and JSON summary")
    g.add_argument("--config", default="paper", help=CFG_HELP)
    g.add_argument("--out", default="runs/gait")
    g.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    b = sub.add_parser("bench", help="throughput benchmark (benchmarks/throughput.py)")
    b.add_argument("args", nargs=argparse.REMAINDER)
    c = sub.add_parser("compare", help="every learner over several seeds, same rollout budget")
    c.add_argument("--config", default="compare", help=CFG_HELP)
    c.add_argument("--out", default="runs/compare")
    c.add_argument("--learners", default=None, help="comma list (default: compare.learners)")
    c.add_argument("--policies", default=None, help="fuzzy,rbf (default: compare.policies)")
    c.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 (default: compare.seeds)")
    c.add_argument("--eval-every", type=int, default=None, help="updates between σ=0 evaluations")
    c.add_argument("--resume", action="store_true",
                   help="keep the finished runs of OUT/compare.json, run the missing ones")
    c.add_argument("--no-progress", action="store_true")
    c.add_argument("--vmap-seeds", action="store_true",
                   help="run all seeds of a learner × policy as one vmapped program (GPU)")
    c.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    c.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="config variants (product over repeated --grid), e.g. "
                        "enac.eps_kl=0.05,0.1; keys: train.HYPER_KEYS (default: compare.grid)")
    gz = sub.add_parser("generalise", help="σ=0 learned policy vs CTC alone on unseen conditions")
    gz.add_argument("--run", required=True)
    gz.add_argument("--out", default=None, help="JSON file (default RUN/generalise.json; .md beside)")
    gz.add_argument("--conditions", default=None,
                    help="comma list of nominal,init,model,push,gait,ten_steps (default: all)")
    gz.add_argument("--n-init", type=int, default=8, help="held-out initial deviations")
    gz.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="condition settings of generalise.Settings, e.g. push_force=20,0 "
                         "push_start=0.15 push_duration=0.1 step_length=0.3 speed=0.5 n_walk=10 "
                         "init_seed=1001 model_seed_offset=17")
    rd = sub.add_parser("render", help="a video (MP4 or GIF) of one episode, rendered by MuJoCo")
    rd.add_argument("--run", default=None, metavar="DIR", help="a run folder (its trained θ)")
    rd.add_argument("--config", default=None, help=CFG_HELP + " (learned: the untrained θ0)")
    rd.add_argument("--controller", default="both", help="ctc | stabilised | learned | both "
                    "(default: both, CTC alone and learned side by side on the same condition; "
                    "stabilised: CTC with the DCM balance stabiliser)")
    rd.add_argument("--seed", default=None, help="a held-out initial deviation drawn from this "
                    "seed (default: the config's own)")
    rd.add_argument("--steps", default=None, help="a window of N consecutive steps "
                    "(gait.window_steps=N, gait.n_steps long enough)")
    rd.add_argument("--size", default="640x480", help="one view WxH, even (default 640x480; "
                    "both: two views side by side)")
    rd.add_argument("--fps", default="30", help="video frames per second (default 30)")
    rd.add_argument("--speed", default="0.25", help="sim seconds per video second (default "
                    "0.25: a quarter of real time; 1: real time)")
    rd.add_argument("--frames", default=None, help="only the first N frames")
    rd.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="config overrides (with --run: the run's θ on that condition)")
    rd.add_argument("--out", default=None, help="FILE.mp4 (H.264) or FILE.gif")
    rd.add_argument("--no-progress", action="store_true")
    wk = sub.add_parser("walk", help="S seeds of N consecutive steps: falls, steps walked, "
                        "per-sole ZMP error, pushes survived (JSON)")
    wk.add_argument("--config", default=None, help=CFG_HELP + " (default quick)")
    wk.add_argument("--run", default=None, metavar="DIR", help="a run folder: its config (and, "
                    "for --controller learned, its trained θ)")
    wk.add_argument("--controller", default="stabilised",
                    help="ctc | stabilised | learned (default stabilised)")
    wk.add_argument("--steps", default="20", help="consecutive steps per episode (default 20)")
    wk.add_argument("--seeds", default="32", help="episodes, one per seed (default 32)")
    from .studies.walk import DEFAULT_FIRST_SEED
    wk.add_argument("--first-seed", default=str(DEFAULT_FIRST_SEED),
                    help=f"the first seed (default {DEFAULT_FIRST_SEED}: no training run's)")
    wk.add_argument("--push-sweep", action="store_true",
                    help="the largest 0.1 s trunk push, forward and lateral, all seeds survive")
    wk.add_argument("--nominal", action="store_true",
                    help="the exact model and no initial deviation (every seed the same)")
    wk.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    wk.add_argument("--no-progress", action="store_true")
    rp = sub.add_parser("report", help="one self-contained HTML page of a run")
    rp.add_argument("--run", default=None, metavar="DIR")
    rp.add_argument("--out", default=None, help="FILE.html")
    rp.add_argument("--video", default=None, help="an MP4 or GIF to embed (enac-jax render)")
    return p


def _fail(msg: str) -> int:
    print(f"enac-jax: error: {msg}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["bench"]:
        from .config import checkout_path
        script = checkout_path("benchmarks/throughput.py")
        if script is None:             # a non-editable install has no benchmarks/
            return _fail("bench: benchmarks/throughput.py is not installed with the package; "
                         "run it from a source checkout (pip install -e .)")
    if argv[:1] == ["render"]:
        from .report.video import select_gl
        select_gl()                    # MUJOCO_GL, before anything imports mujoco
    from .runtime import configure
    configure()                        # compile cache and GPU compile flags, before JAX starts
    # mujoco.mjx prints "Failed to import warp" on STDOUT when MuJoCo Warp is absent; keep
    # stdout for results (`enac-jax eval … > summary.json` must be valid JSON)
    import contextlib
    import importlib
    with contextlib.redirect_stdout(sys.stderr):
        importlib.import_module("mujoco.mjx")
    if argv[:1] == ["bench"]:          # pass every flag through to benchmarks/throughput.py
        import runpy
        sys.argv = ["throughput.py"] + argv[1:]
        runpy.run_path(str(script), run_name="__main__")
        return 0
    args = _parser().parse_args(argv)
    from .config import ConfigError
    from .biped.robot import RobotError
    try:
        return _dispatch(args)
    except (ConfigError, RobotError) as e:
        return _fail(str(e))
    except OSError as e:       # e.g. run.checkpoint.CheckpointWriteError: a full disk
        from .run.checkpoint import CheckpointWriteError
        if not isinstance(e, CheckpointWriteError):
            raise
        print(f"enac-jax: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as e:
        from .run.loop import Terminated
        if isinstance(e, Terminated):          # SIGTERM (a scheduler's stop): 128 + 15
            print("enac-jax: terminated", file=sys.stderr)
            return 143
        print("enac-jax: interrupted", file=sys.stderr)
        return 130


def _load_cfg(path, overrides):
    from .config import load
    cfg = load(path, overrides)
    from .config import resolve_path
    mp = resolve_path(cfg.model.path)
    if not mp.exists():
        from .config import ConfigError
        raise ConfigError(f"model.path: {cfg.model.path}: model file not found")
    return cfg


def _dispatch(args) -> int:
    if args.cmd == "train":
        from .run.loop import resume_config_check, train
        if args.resume:
            run = Path(args.resume)
            from .config import ConfigError
            if args.seeds is not None:
                raise ConfigError("--seeds: not with --resume (resume each OUT/seed-K run)")
            if not (run / "enac_run.json").exists():
                raise ConfigError(f"{run}: not an enac-jax run folder (nothing to resume)")
            cfg_path = run / "config.yaml" if args.config is None else args.config
            cfg = _load_cfg(cfg_path, args.overrides)
            resume_config_check(run, cfg, args.force)
            train(cfg, run, resume=True, progress=not args.no_progress)
            return 0
        name = args.config or "quick"
        cfg = _load_cfg(name, args.overrides)
        out = Path(args.out) if args.out else Path("runs") / Path(name).stem
        if args.seeds is not None:
            out = Path(args.out) if args.out else Path("runs") / f"{Path(name).stem}-seeds"
            from .config import ConfigError
            from .run.files import parse_number
            from .run.seeds import train_seeds
            n = parse_number("--seeds", args.seeds, 1, 100_000, True)
            k = parse_number("--first-seed", args.first_seed, 0, 2 ** 31 - 1 - n, True)
            if args.init_from:
                raise ConfigError("--seeds: not with --init-from (every seed starts from θ0)")
            summary = train_seeds(name, args.overrides, out, list(range(k, k + n)),
                                  overwrite=args.overwrite, progress=not args.no_progress)
            print(json.dumps(summary, indent=1))
            return 0
        train(cfg, out, init_from=args.init_from, overwrite=args.overwrite,
              progress=not args.no_progress)
        return 0
    if args.cmd == "eval":
        if args.run and args.controller != "ctc":
            from .run.evaluate import evaluate_run
            from .run.loop import load_run
            cfg, tr, ts = load_run(args.run)
            print(json.dumps(evaluate_run(cfg, tr, ts, heldout_model=not args.no_heldout_model), indent=1))
            return 0
        from .config import ConfigError
        if args.run:      # CTC alone on the run's own condition
            from .run.loop import MARKER
            if not (Path(args.run) / MARKER).exists():
                raise ConfigError(f"{args.run}: not an enac-jax run folder")
            cfg = _load_cfg(Path(args.run) / "config.yaml", args.overrides)
        elif not args.config:
            raise ConfigError("eval: give --run DIR, or --config NAME|FILE --controller ctc")
        else:
            cfg = _load_cfg(args.config, args.overrides)
        from .run.evaluate import ctc_summary
        s, traj, tr = ctc_summary(cfg)
        if args.out:
            _ctc_figures(Path(args.out), traj, tr)
        print(json.dumps(s, indent=1))
        return 0
    if args.cmd == "plot":
        from .report.figures import plot_run
        from .config import ConfigError
        run = Path(args.run)
        if not (run / "metrics.jsonl").exists():
            raise ConfigError(f"{run}: no metrics.jsonl (not an enac-jax run folder)")
        for p in plot_run(run):
            print(p)
        return 0
    if args.cmd == "gait":
        return _gait(args)
    if args.cmd == "compare":
        from .studies.compare import parse_grid, run_compare
        from .config import ConfigError
        cfg = _load_cfg(args.config, args.overrides)
        split = lambda v: tuple(x.strip() for x in v.split(",") if x.strip()) if v else None
        for flag, v in (("--seeds", args.seeds), ("--eval-every", args.eval_every)):
            if v is not None and v < 1:
                raise ConfigError(f"{flag}: must be >= 1, got {v}")
        run_compare(cfg, Path(args.out), learners=split(args.learners),
                    policies=split(args.policies), seeds=args.seeds, eval_every=args.eval_every,
                    progress=not args.no_progress, resume=args.resume, vmap_seeds=args.vmap_seeds,
                    grid=parse_grid(args.grid) if args.grid else None)
        return 0
    if args.cmd == "generalise":
        from .studies.generalise import main as generalise_main
        return generalise_main(args)
    if args.cmd == "render":
        from .report.video import main as render_main
        return render_main(args)
    if args.cmd == "walk":
        from .studies.walk import main as walk_main
        return walk_main(args)
    if args.cmd == "report":
        from .report.page import main as report_main
        return report_main(args)
    return 2


def _ctc_figures(out: Path, traj, tr):
    import numpy as np
    from .report.figures import plot_run
    out.mkdir(parents=True, exist_ok=True)
    keep = ("dzmp", "qerr_pos", "qerr_comp", "verr_comp", "tau_comp", "phase", "live", "F")
    np.savez(out / "traces_first.npz", dt=tr.ep.ref.dt, **{k: traj[k] for k in keep})
    (out / "metrics.jsonl").touch()
    plot_run(out)


def _gait(args) -> int:
    import numpy as np
    from .config import resolve_path
    from .biped.gait import build_reference
    from .report.figures import plot_reference
    from .biped.robot import load_model, robot_spec
    from .biped.zmp import support_polygon_margin
    cfg = _load_cfg(args.config, args.overrides)
    m = load_model(resolve_path(cfg.model.path))
    spec = robot_spec(m, cfg.model.compensation_joints, source=cfg.model.path)
    ref = build_reference(m, spec, cfg.gait)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig = plot_reference(ref, spec, out / "reference.png")
    pts = ref.sole_points.reshape(ref.horizon, 8, 2)
    act = np.repeat(ref.contact, 4, axis=1)
    margin = np.asarray(support_polygon_margin(ref.zmp_mb, pts, act))
    e = ref.zmp_mb - ref.zmp_plan
    summary = {
        "samples": ref.horizon, "dt": ref.dt, **ref.info,
        "zmp_multibody_vs_plan_max_mm": float(np.max(np.linalg.norm(e, axis=1)) * 1e3),
        "zmp_multibody_vs_plan_rms_mm": float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))) * 1e3),
        "zmp_min_margin_mm": float(margin.min() * 1e3),
        "swing_clearance_m": float(ref.feet[:, :, 2].max()),
        "vertical_force_N": [float(ref.vertical_force.min()), float(ref.vertical_force.max())],
        "figure": str(fig),
    }
    (out / "gait.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
