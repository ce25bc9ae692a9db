"""benchmarks/throughput.py: argument checks and report, the guard that the timed rollout is really
batched, the timed window, and the MuJoCo C + NumPy baseline against the JAX controller. The
timed runs themselves (bare / full MJX compiles, minutes on 2 CPU cores) are measured where they
are reported (benchmarks/RESULTS.md), not here."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH_DIR = Path(__file__).resolve().parent.parent / "benchmarks"
if str(BENCH_DIR) not in sys.path:
    # importable by name, so that the spawned MuJoCo C workers can unpickle their target
    sys.path.insert(0, str(BENCH_DIR))
import throughput as tp  # noqa: E402

# --------------------------------------------------------------------------- fast
def test_parse_args_defaults():
    a = tp.parse_args([])
    assert a.batches == [1, 64, 256] and a.steps is None and a.repeats == 3
    assert a.variants == ["bare", "full", "ctc", "dyn"] and not a.mujoco_c and a.c_form == "paper"
    a = tp.parse_args(["--batches", "16,1", "--steps", "5", "--variants", "bare,full",
                       "--set", "sim.solver_iterations=1", "--set", "enac.gamma=0.99"])
    assert a.batches == [16, 1] and a.steps == 5 and a.variants == ["bare", "full"]
    assert a.overrides == ["sim.solver_iterations=1", "enac.gamma=0.99"]


@pytest.mark.parametrize("argv", [["--batches", "1,x"], ["--batches", "0"], ["--batches", ""],
                                  ["--variants", "bare,warp"], ["--steps", "0"], ["--repeats", "0"],
                                  ["--c-procs", "0"]])
def test_parse_args_rejects(argv):
    with pytest.raises(tp.BenchError):
        tp.parse_args(argv)


def test_bad_input_one_line_exit_2(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert tp.main(["--config", str(tmp_path / "missing.yaml"), "--out", str(out)]) == 2
    assert tp.main(["--variants", "nope", "--out", str(out)]) == 2
    assert tp.main(["--", "--batches", "1,x", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("throughput.py: error: ") for e in err)
    assert not out.exists()
    with pytest.raises(SystemExit) as e:
        tp.main(["--no-such-flag"])
    assert e.value.code == 2
    # main turns the persistent compile cache off for itself only: the suite keeps its cache
    import jax
    assert jax.config.jax_enable_compilation_cache


def test_ratios_and_table():
    rows = [dict(variant="bare", batch=16, rate=2000.0, compile_s=60.0, peak_bytes=None, xla_bytes=3 << 20),
            dict(variant="full", batch=16, rate=1500.0, compile_s=90.0, peak_bytes=5 << 20, xla_bytes=None),
            dict(variant="full", batch=64, rate=9000.0, compile_s=90.0, peak_bytes=None, xla_bytes=None),
            dict(variant="dyn_mjx_fwd", batch=16, rate=1000.0, compile_s=1.0),
            dict(variant="dyn_ours", batch=16, rate=4000.0, compile_s=1.0),
            dict(variant="ctc", batch=64, rate=None, error="XlaRuntimeError: RESOURCE_EXHAUSTED"),
            dict(variant="mujoco_c_2proc_paper", batch=2, rate=7000.0, compile_s=None)]
    tp.ratios(rows)
    r = {(x["variant"], x["batch"]): x for x in rows}
    assert r[("bare", 16)]["ratio"] == 1.0
    assert r[("full", 16)]["ratio"] == pytest.approx(0.75) and r[("full", 16)]["ratio_to"] == "bare"
    assert r[("full", 64)]["ratio"] is None          # no bare at that batch
    assert r[("dyn_ours", 16)]["ratio"] == pytest.approx(4.0)
    assert r[("dyn_ours", 16)]["ratio_to"] == "dyn_mjx_fwd"
    assert r[("mujoco_c_2proc_paper", 2)]["ratio"] is None
    t = tp.table(rows).splitlines()
    assert t[0].startswith("| variant | batch |") and len(t) == 2 + len(rows)
    assert "| full | 16 | 1.5 k | 0.75 | 90.0 | 5.00 | n/a |" in t
    assert "| ctc | 64 | error | — |" in tp.table(rows)


# --------------------------------------------------------------------------- the episode of the benchmark
@pytest.fixture(scope="module")
def setup():
    cfg, ep, tr = tp.build("quick")
    return cfg, ep, tr, tp.reset_state(ep)


def _scan_carry_shapes(jaxpr):
    out = []
    for eq in jaxpr.eqns:
        if eq.primitive.name == "scan":
            out += [tuple(v.aval.shape) for v in eq.outvars]
        for p in eq.params.values():
            for sub in (p if isinstance(p, (list, tuple)) else [p]):
                inner = getattr(sub, "jaxpr", None)
                if inner is not None:
                    out += _scan_carry_shapes(getattr(inner, "jaxpr", inner))
    return out


def test_rollout_really_batched(setup):
    """Every env is simulated: the scan carries a (B, nq) qpos even where nothing depends on the
    key (ctc mode, fixed initial deviation), instead of one env broadcast by vmap."""
    import jax
    cfg, ep, tr, s0 = setup
    fn = tp.make_rollout(ep, tr, 2, "ctc")
    jaxpr = jax.make_jaxpr(fn)(*tp.rollout_inputs(ep, tr, 3))
    assert (3, ep.mj_model.nq) in _scan_carry_shapes(jaxpr.jaxpr)


def test_window_is_the_cut_reference(setup):
    """A short timed window is the config's Episode of the reference's first steps: its condition
    is the first rows of every table of the full one (the rest of EnvParams unchanged), and the
    full window is the episode itself."""
    import jax
    cfg, ep, tr, s0 = setup
    e = tp.window(ep, 5)
    assert e.horizon == 5 and tp.window(ep, 5) is e and tp.window(ep, ep.horizon) is ep
    assert (e.stance, e.dynamic_stance) == (ep.stance, ep.dynamic_stance)
    for a, b in zip(jax.tree_util.tree_leaves(e.params), jax.tree_util.tree_leaves(ep.params)):
        b = np.asarray(b)
        np.testing.assert_array_equal(np.asarray(a), b if b.shape == np.shape(a) else b[:5])
    with pytest.raises(tp.BenchError):
        tp.window(ep, ep.horizon + 1)


def test_mujoco_c_controller_matches_jax(setup):
    """The NumPy CTC of the MuJoCo C baseline gives the JAX controller's torques (both forms)."""
    import jax
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx
    from enac_jax.biped import controller as ctl
    cfg, ep, tr, s0 = setup
    p = tp.c_payload(ep, "paper", s0)
    gains = ctl.Gains(kp=jnp.asarray(ep.gains.kp, jnp.float32), kv=jnp.asarray(ep.gains.kv, jnp.float32))
    stance = (jnp.arange(2) == ep.stance).astype(jnp.float32)
    mx_hat = ep.params.hat.apply(ep.mx)             # the estimated model
    r = ep.ref

    def jax_tau(d, form):
        d = mjx.fwd_velocity(ep.mx, mjx.fwd_position(ep.mx, d))
        return ctl.computed_torque(ep.spec, gains, ep.mx, mx_hat, d, jnp.asarray(r.q0[0], jnp.float32),
                                   jnp.asarray(r.dq0[0], jnp.float32), jnp.asarray(r.ddq0[0], jnp.float32),
                                   stance, form=form, contact_eps=cfg.controller.contact_eps)

    forms = ("paper", "projected")
    both = jax.jit(lambda d: [jax_tau(d, f) for f in forms])(s0.d)      # one compile
    for form, tj in zip(forms, both):
        tj = np.clip(np.asarray(tj), -p["lim"], p["lim"])
        seen = {}
        real = mujoco.mj_step
        mujoco.mj_step = lambda m, d: seen.setdefault("ctrl", d.ctrl.copy())
        try:
            tp.c_run(dict(p, form=form), 1, 5, warmup=0)
        finally:
            mujoco.mj_step = real
        tn = seen["ctrl"]
        assert np.linalg.norm(tj - tn) <= 1e-4 * np.linalg.norm(tn), form


def test_mujoco_c_tracks_reference(setup):
    """The baseline controller (paper form) carries MEXONE through the window in MuJoCo C."""
    cfg, ep, tr, s0 = setup
    p = tp.c_payload(ep, "paper", s0)
    res = tp.c_run(p, ep.horizon, ep.horizon, warmup=0)
    q = np.asarray(res["qpos"])
    assert res["last_k"] == ep.horizon
    assert abs(q[2] - ep.ref.q0[-1][2]) < 0.03
    assert np.sqrt(np.mean((q[7:] - ep.ref.q0[-1][7:]) ** 2)) < 0.05


# --------------------------------------------------------------------------- profile_step.py
def test_profile_trace_summary(tmp_path):
    """summarize_trace on a hand-made perfetto trace: only device stream events count, overlapping
    kernels are counted once in the busy time, and the shares add up."""
    import gzip

    import profile_step as ps
    ev = [dict(ph="M", pid=1, name="process_name", args=dict(name="/host:CPU")),
          dict(ph="M", pid=2, name="process_name", args=dict(name="/device:GPU:0")),
          dict(ph="M", pid=2, tid=7, name="thread_name", args=dict(name="Stream #13(Compute)")),
          dict(ph="M", pid=2, tid=8, name="thread_name", args=dict(name="XLA Ops")),
          dict(ph="X", pid=1, tid=1, ts=0, dur=1000, name="host"),
          dict(ph="X", pid=2, tid=8, ts=0, dur=1000, name="op view"),
          dict(ph="X", pid=2, tid=7, ts=0, dur=10, name="fusion_a"),
          dict(ph="X", pid=2, tid=7, ts=5, dur=10, name="fusion_b"),     # overlaps a by 5
          dict(ph="X", pid=2, tid=7, ts=40, dur=20, name="fusion_a"),
          dict(ph="X", pid=2, tid=7, ts=90, dur=10, name="fusion_c")]
    d = tmp_path / "plugins" / "profile" / "x"
    d.mkdir(parents=True)
    with gzip.open(d / "perfetto_trace.json.gz", "wt") as fh:
        json.dump(dict(traceEvents=ev), fh)
    r = ps.summarize_trace(tmp_path, steps=2)
    assert r["kernels"] == 4 and r["kernels_per_step"] == 2
    assert r["span_us"] == 100 and r["busy_us"] == 15 + 20 + 10
    assert r["busy_fraction"] == pytest.approx(0.45)
    assert r["mean_kernel_us"] == pytest.approx(50 / 4)
    assert [t["name"] for t in r["top"]] == ["fusion_a", "fusion_b", "fusion_c"]
    assert r["top"][0]["calls"] == 2 and sum(t["share"] for t in r["top"]) == pytest.approx(1.0)
    assert ps.summarize_trace(tmp_path / "none", steps=1)["kernels"] is None
    # per stage: a fusion's stage from its HLO metadata (kernel names: "." and "-" as "_"),
    # MuJoCo Warp's kernels by their name, the rest as library kernels
    hlo = """
  %fusion.a = f32[4]{0} fusion(f32[4]{0} %p), kind=kLoop, metadata={op_name="jit(run)/vmap()/while/body/closed_call/vmap(computed_torque)/mul"}
  ROOT %fusion-b = f32[4]{0} fusion(f32[4]{0} %p), kind=kLoop, metadata={op_name="jit(run)/while/body/readout/add"}
"""
    st = ps.kernel_stages(hlo)
    assert st == {"fusion_a": "computed_torque", "fusion_b": "readout"}
    ev[-1]["name"] = "kinematics_body_1f2e_cuda_kernel_forward"
    with gzip.open(d / "perfetto_trace.json.gz", "wt") as fh:
        json.dump(dict(traceEvents=ev), fh)
    r = ps.summarize_trace(tmp_path, steps=2, stages=st)
    assert r["by_stage"] == {"computed_torque": dict(us_per_step=15.0, share=0.6),
                             "readout": dict(us_per_step=5.0, share=0.2),
                             "warp": dict(us_per_step=5.0, share=0.2)}
    # a kernel launched from two stages counts in each (the event's HLO op, where it has one)
    ev[-1]["args"] = dict(hlo_op="fusion-b")
    ev.append(dict(ph="X", pid=2, tid=7, ts=95, dur=5, name=ev[-1]["name"],
                   args=dict(hlo_op="fusion.a")))
    with gzip.open(d / "perfetto_trace.json.gz", "wt") as fh:
        json.dump(dict(traceEvents=ev), fh)
    r = ps.summarize_trace(tmp_path, steps=1, stages=st)
    assert r["by_stage"]["computed_torque"]["us_per_step"] == 35.0
    assert r["by_stage"]["readout"]["us_per_step"] == 20.0 and "warp" not in r["by_stage"]
    assert {t["name"]: t["stage"] for t in r["top"]}[ev[-1]["name"]] == "readout+computed_torque"
