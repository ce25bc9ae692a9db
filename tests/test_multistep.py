"""Multi-step episode windows (gait.window_steps): one plan, one IK solve, continuous tables.

MuJoCo C / numpy only (no MJX compile): the reference of a 3-step window against the plan, its
continuity across the step borders (against two separately solved one-step windows, which do jump),
its first step against the one-step window of the same plan, and the per-sample stance sole.
"""
import dataclasses

import numpy as np
import pytest

from enac_jax import config
from enac_jax.biped import gait, robot

W = 3


@pytest.fixture(scope="module")
def setup():
    cfg = config.load("paper", ["gait.n_steps=8", f"gait.window_steps={W}"])
    m = robot.load_model(config.resource_path("models/mexone/scene.xml"))
    spec = robot.robot_spec(m, cfg.model.compensation_joints)
    ref = gait.build_reference(m, spec, cfg.gait)
    one = gait.build_reference(m, spec, dataclasses.replace(cfg.gait, window_steps=1))
    return cfg, m, spec, ref, one


def _starts(ref):
    return np.concatenate([[0], np.flatnonzero(np.diff(ref.stance) != 0) + 1])


def test_config_window_steps():
    cfg = config.load("quick")
    assert cfg.gait.window_steps == 1
    config.load("quick", ["gait.window_steps=10", "gait.n_steps=15"])
    with pytest.raises(config.ConfigError, match=r"^gait\.window_steps:.*<= gait\.n_steps - 2 = 12"):
        config.load("quick", ["gait.window_steps=10", "gait.n_steps=14"])
    with pytest.raises(config.ConfigError, match=r"^gait\.window_steps"):
        config.load("quick", ["gait.window_steps=0"])


def test_window_spans_consecutive_steps_and_stance_alternates(setup):
    cfg, m, spec, ref, one = setup
    T = cfg.gait.step_length / cfg.gait.speed
    assert ref.horizon == int(round(W * T / ref.dt)) and ref.info["window_steps"] == W
    assert ref.info["stance"] == one.info["stance"] == "right"       # window_step 3: right stands
    starts = _starts(ref)
    assert len(starts) == W
    assert np.allclose(np.diff(np.append(starts, ref.horizon)) * ref.dt, T, atol=ref.dt)
    first = np.asarray(ref.stance[starts])
    assert first.tolist() == [0, 1, 0]                                 # right, left, right
    assert (one.stance == 0).all() and one.stance.shape == (one.horizon,)
    # each step: SSP then DSP; the stance sole stays on the floor through its step (SSP and DSP),
    # the other foot swings to the clearance in the SSP and has landed by the DSP
    for a, b in zip(starts, np.append(starts[1:], ref.horizon)):
        ph, s = ref.phase[a:b], ref.stance[a]
        assert ph[0] == 0 and ph[-1] == 1 and np.all(np.diff(ph) >= 0)
        assert (ref.stance[a:b] == s).all() and ref.contact[a:b, s].all()
        assert np.abs(ref.feet[a:b, s, 2]).max() < 1e-9
        assert abs(ref.feet[a:b, 1 - s, 2].max() - cfg.gait.clearance) < 5e-3
        assert not ref.contact[a:b][ph == 0, 1 - s].any() and ref.contact[a:b][ph == 1].all()
    # the step borders are the DSP -> SSP switches (lift-off of the new swing foot)
    assert np.array_equal(starts[1:], np.flatnonzero(np.diff(ref.phase) < 0) + 1)


def test_forward_kinematics_tracks_plan(setup):
    from test_gait import fk_errors
    cfg, m, spec, ref, one = setup
    worst_feet, worst_com, worst_tilt = fk_errors(m, spec, ref)
    assert worst_feet < 1e-3 and worst_com < 1e-3 and worst_tilt < 1e-4


def _acc_mismatch(q0, ddq0, i, dt, nq, nv):
    """|second difference of q0 at sample i − ddq0[i]| (base position + joints) [m/s², rad/s²]."""
    cq, cv = np.r_[0:3, 7:nq], np.r_[0:3, 6:nv]
    return np.abs((q0[i + 1, cq] - 2 * q0[i, cq] + q0[i - 1, cq]) / dt ** 2 - ddq0[i, cv]).max()


def test_continuous_across_step_borders(setup):
    cfg, m, spec, ref, one = setup
    dt, nq, nv = ref.dt, m.nq, m.nv
    borders = _starts(ref)[1:]
    dq = np.abs(np.diff(ref.q0, axis=0)).max(axis=1)                   # dq[i] = |q0[i+1] − q0[i]|
    inside = np.delete(dq, borders - 1)
    assert dq[borders - 1].max() <= 2 * inside.max()
    dv = np.abs(np.diff(ref.dq0, axis=0)).max(axis=1)
    assert dv[borders - 1].max() <= 2 * np.delete(dv, borders - 1).max()
    # sharper: the positions' second difference across a border agrees with the tables'
    # acceleration no worse than inside a step (where the designed lift-off/strike kinks are)
    mis = np.array([_acc_mismatch(ref.q0, ref.ddq0, i, dt, nq, nv) for i in range(1, ref.horizon - 1)])
    at_border = np.r_[borders - 1, borders] - 1                        # samples b−1 and b
    assert mis[at_border].max() <= np.delete(mis, at_border).max()
    # negative control: two separately solved one-step windows (chained one-step windows) jump
    g2 = dataclasses.replace(cfg.gait, window_steps=1, window_step=cfg.gait.window_step + 1)
    two = gait.build_reference(m, spec, g2)
    assert two.info["window_start"] == pytest.approx(ref.info["window_start"] + borders[0] * dt)
    q, a = np.concatenate([one.q0, two.q0]), np.concatenate([one.ddq0, two.ddq0])
    chained = _acc_mismatch(q, a, one.horizon, dt, nq, nv)
    assert chained > 10 * mis[at_border].max()


def test_first_step_close_to_the_one_step_window(setup):
    """Same plan, same first step; only the two-stage ZMP correction spans differ (the multi-step
    one runs gait.preview_time past a later window end), so the tables agree closely, not exactly."""
    cfg, m, spec, ref, one = setup
    n = one.horizon
    assert _starts(ref)[1] == n and ref.info["window_start"] == one.info["window_start"]
    np.testing.assert_array_equal(ref.feet[:n], one.feet)
    np.testing.assert_array_equal(ref.phase[:n], one.phase)
    np.testing.assert_array_equal(ref.contact[:n], one.contact)
    np.testing.assert_array_equal(ref.zmp_plan[:n], one.zmp_plan)
    np.testing.assert_array_equal(ref.stance[:n], one.stance)
    assert np.abs(ref.com[:n] - one.com).max() < 5e-5                   # m (measured 1.2e-5)
    assert np.abs(ref.q0[:n] - one.q0).max() < 3e-4                     # rad (measured 7.6e-5)
    assert np.abs(ref.zmp_mb[:n] - one.zmp_mb).max() < 5e-5              # m
    # and the correction does its job over the whole window
    assert np.linalg.norm(ref.zmp_mb - ref.zmp_plan, axis=1).max() < 0.02


def test_mirrored_policy_on_the_other_stance_leg():
    """actor.mirror (multi-step window): on the second step (the other stance sole) the ACTOR sees
    (Δx, −Δy) and its torques land on the mirrored joints; on the first step it is unchanged; with
    actor.mirror=false it is never changed. Eager JAX on a numpy-checked toy actor (no MJX compile)."""
    import jax.numpy as jnp

    from enac_jax.biped import episode as env

    cfg = config.load("quick", ["gait.window_steps=2", "gait.n_steps=7", "actor.time_basis=0"])
    ep = env.Episode(cfg)
    names = list(ep.spec.comp_names)
    perm = [names.index(n.replace("right_", "L").replace("left_", "right_").replace("L", "left_", 1))
            for n in names]
    W = np.arange(12, dtype=np.float32).reshape(6, 2) - 5.0
    actor = lambda th, x: th * (jnp.asarray(W) @ x)          # distinct output per joint
    th = jnp.float32(0.5)
    x = np.array([0.01, 0.02], np.float32)
    k0 = int(np.flatnonzero(ep.ref.stance == ep.stance)[5])
    k1 = int(np.flatnonzero(ep.ref.stance != ep.stance)[5])
    act = ep.policy(actor)
    p = ep.params
    np.testing.assert_allclose(np.asarray(act(p, th, x, k0)), 0.5 * W @ x, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(act(p, th, x, k1)), (0.5 * W @ (x * [1, -1]))[perm],
                               rtol=1e-6)
    assert sorted(perm) == list(range(6)) and perm != list(range(6))
    off = env.Episode(dataclasses.replace(cfg, actor=dataclasses.replace(cfg.actor, mirror=False)),
                      reference=ep.ref)
    np.testing.assert_allclose(np.asarray(off.policy(actor)(off.params, th, x, k1)), 0.5 * W @ x,
                               rtol=1e-6)
