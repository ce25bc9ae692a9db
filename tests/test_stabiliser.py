"""The balance stabiliser (controller.stabiliser: dcm): the DCM law on the linear inverted
pendulum, its caps, the estimated model's CoM against MuJoCo C, the config keys, and that
``stabiliser: none`` traces none of it. No episode compile (the 10-step walk is measured by
benchmarks/walk_stabiliser.py)."""
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from enac_jax import config
from enac_jax.biped import controller as ctl
from enac_jax.biped import robot
from enac_jax.biped import stabiliser as stab


def _lipm(sc, e0, v0, T=3.0, dt=0.002, omega=np.sqrt(9.81 / 0.48), ref_err=0.0):
    """CoM error e, ė of a linear inverted pendulum c̈ = ω²(c − z) whose ZMP follows the law's
    z_d exactly (the reference is an equilibrium, so errors are absolute); ``ref_err``: a constant
    offset of the measured CoM (a model error the integral must absorb)."""
    e, v, integ = np.array([e0]), np.array([v0]), np.zeros(1)
    out = []
    for _ in range(int(T / dt)):
        ddc, integ, dz = stab.dcm_correction(sc, omega, dt, e + ref_err, v, np.zeros(1), np.zeros(1),
                                             integ)
        a = omega ** 2 * (e - dz)                  # the pendulum under the ZMP z_d
        assert np.allclose(ddc, omega ** 2 * (e + ref_err - dz))
        v = v + a * dt
        e = e + v * dt
        out.append((float(e[0]), float(v[0]), float(dz[0]), float(integ[0])))
    return np.array(out)


def test_dcm_error_decays_at_kp():
    sc = config.StabiliserConfig(dcm_kp=4.0, dcm_ki=0.0, zmp_max=1.0)
    omega = np.sqrt(9.81 / 0.48)
    tr = _lipm(sc, 0.01, 0.05)
    xi = tr[:, 0] + tr[:, 1] / omega
    t = 0.5
    i = int(t / 0.002)
    assert xi[i] / (0.01 + 0.05 / omega) == pytest.approx(np.exp(-4.0 * (t + 0.002)), rel=0.03)
    assert abs(tr[-1, 0]) < 1e-4 and abs(tr[-1, 1]) < 1e-3
    # k_p = 0 (k = 1: the ZMP on the capture point) holds ξ where it is: no decay, no divergence
    tr0 = _lipm(config.StabiliserConfig(dcm_kp=0.0, dcm_ki=0.0, zmp_max=1.0), 0.0, 0.01, T=1.0)
    xi0 = tr0[:, 0] + tr0[:, 1] / omega
    np.testing.assert_allclose(xi0, 0.01 / omega, rtol=0.02)         # (Euler drift 0.9 %)


def test_caps():
    sc = config.StabiliserConfig(dcm_kp=20.0, dcm_ki=2.0, integral_max=0.01, zmp_max=0.03,
                                 integral_leak=0.0)
    _, integ, dz = stab.dcm_correction(sc, 4.5, 0.002, jnp.array([0.5, -0.5]), jnp.zeros(2),
                                       jnp.zeros(2), jnp.zeros(2), jnp.array([10.0, -10.0]))
    np.testing.assert_allclose(np.asarray(dz), [0.03, -0.03], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(integ) * sc.dcm_ki, [0.01, -0.01], rtol=1e-5)


def test_integral_takes_up_a_measurement_offset():
    """A constant CoM measurement offset b: with the integral the measured DCM error vanishes
    (the true CoM settles at −b); the proportional law alone leaves −k b / (k − 1)."""
    sc = config.StabiliserConfig(dcm_kp=4.0, dcm_ki=1.0, zmp_max=1.0, integral_leak=0.0,
                                 integral_max=1.0)
    tr = _lipm(sc, 0.0, 0.0, T=8.0, ref_err=0.005)
    assert np.all(np.isfinite(tr)) and abs(tr[-1, 1]) < 1e-3 and abs(tr[-1, 0] + 0.005) < 1e-3


def test_estimated_com_matches_mujoco():
    """CoM and CoM velocity of the estimated model (its masses and CoM offsets) on MJX's
    kinematics equal MuJoCo C's subtree CoM / subtree linear velocity of the estimated model."""
    from mujoco import mjx
    m = robot.load_model(config.resource_path("models/mexone/scene.xml"))
    spec = robot.robot_spec(m)
    hat = ctl.estimated_inertia(m, 0.1, 0.1, 0.1, seed=5)
    rng = np.random.default_rng(0)
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[:3] = [0.1, -0.2, 0.5]
    d.qpos[7:] += rng.uniform(-0.3, 0.3, m.nq - 7)
    d.qvel[:] = rng.uniform(-1, 1, m.nv)
    mh = hat.to_mujoco(m)
    dh = mujoco.MjData(mh)
    mujoco.mj_setConst(mh, dh)        # body_subtreemass of the estimated masses (C divides by it)
    dh.qpos[:], dh.qvel[:] = d.qpos, d.qvel
    mujoco.mj_forward(mh, dh)
    mujoco.mj_subtreeVel(mh, dh)
    root = int(spec.base_body)
    mx = mjx.put_model(m)

    @jax.jit
    def f(qpos, qvel):
        dx = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel)
        dx = mjx.fwd_velocity(mx, mjx.fwd_position(mx, dx))
        return stab.estimated_com(hat.apply(mx), dx)

    c, cd = f(jnp.asarray(d.qpos, jnp.float32), jnp.asarray(d.qvel, jnp.float32))
    np.testing.assert_allclose(np.asarray(c), dh.subtree_com[root], atol=2e-5)
    np.testing.assert_allclose(np.asarray(cd), dh.subtree_linvel[root], atol=5e-4)


def test_config_keys():
    cfg = config.load("quick")
    assert cfg.controller.stabiliser == "none"          # the paper's CTC is the default
    c = config.load("quick", ["controller.stabiliser=dcm", "controller.dcm.dcm_kp=5"])
    assert c.controller.stabiliser == "dcm" and c.controller.dcm.dcm_kp == 5.0
    with pytest.raises(config.ConfigError, match=r"^controller\.stabiliser: 'lqr' is not one of"):
        config.load("quick", ["controller.stabiliser=lqr"])
    with pytest.raises(config.ConfigError, match=r"^controller\.dcm\.dcm_kp: .*out of range"):
        config.load("quick", ["controller.dcm.dcm_kp=-1"])
    with pytest.raises(config.ConfigError, match=r"^controller\.dcm\.bogus: unknown key"):
        config.load("quick", ["controller.dcm.bogus=1"])
    with pytest.raises(config.ConfigError, match=r"^controller\.dcm\.cop_limit: needs"):
        config.load("quick", ["controller.stabiliser=dcm", "controller.contacts=reference"])
    with pytest.raises(config.ConfigError, match=r"^controller\.dcm\.ds_split: planned needs"):
        config.load("quick", ["controller.stabiliser=dcm", "controller.contacts=reference",
                              "controller.dcm.cop_limit=0"])
    config.load("quick", ["controller.stabiliser=dcm", "controller.contacts=reference",
                          "controller.dcm.cop_limit=0", "controller.dcm.ds_split=measured"])
    config.load("quick", ["controller.contacts=reference"])      # none: the dcm keys unread
    with pytest.raises(config.ConfigError, match=r"^actor\.double_support_input: soles needs"):
        config.load("quick", ["actor.double_support_input=soles", "reward.zmp=combined"])
    with pytest.raises(config.ConfigError, match=r"^actor\.double_support: 'off' is not one of"):
        config.load("walk", ["actor.double_support='off'"])


def test_none_traces_no_stabiliser():
    """With stabiliser none the step's program does not depend on the dcm gains, and the dcm
    program differs (the law is traced only when chosen). Jaxprs only, no compile."""
    from enac_jax.biped import episode as env
    cfg = config.load("quick")
    ep = env.Episode(cfg)
    R = dataclasses.replace
    s0 = jax.eval_shape(ep.reset, ep.params, jax.random.PRNGKey(0))   # shapes only (eager: ~50 s)

    def program(c):
        e = env.Episode(c, reference=ep.ref)
        return str(jax.make_jaxpr(lambda p, s: e.step(p, s, jnp.zeros(6), lambda x, y: -x * x)[0])(
            e.params, s0))

    other = R(cfg, controller=R(cfg.controller, dcm=R(cfg.controller.dcm, dcm_kp=9.0,
                                                       base_rot_wn=3.0, swing_level_wn=7.0, base_wn=4.0,
                                                       cop_limit=0.5, step_gain=1.0)))
    base = program(cfg)
    assert program(other) == base
    dcm = R(other, controller=R(other.controller, stabiliser="dcm"))
    assert program(dcm) != base


def test_clamp_cop():
    """A sole wrench whose CoP lies in the box is unchanged; one outside gets the moments of its
    normal force at the nearest box point, in the sole's own (yawed) frame; forces and the vertical
    moment are kept; a wrench that does not push is left alone."""
    lo, hi = jnp.array([-0.05, -0.03]), jnp.array([0.06, 0.03])

    def wrench(fz, r, f_xy=(1.0, -2.0), tz=0.3):
        return jnp.array([f_xy[0], f_xy[1], fz, r[1] * fz, -r[0] * fz, tz])

    def cop(lam):
        return np.array([-lam[4] / lam[2], lam[3] / lam[2]])

    I = jnp.eye(3)
    inside = wrench(80.0, (0.02, -0.01))
    np.testing.assert_allclose(np.asarray(ctl.clamp_cop(inside, I, (lo, hi))), np.asarray(inside),
                               rtol=1e-6)
    out = ctl.clamp_cop(wrench(80.0, (0.10, -0.05)), I, (lo, hi))
    np.testing.assert_allclose(cop(np.asarray(out)), [0.06, -0.03], atol=1e-7)
    np.testing.assert_allclose(np.asarray(out)[[0, 1, 2, 5]], [1.0, -2.0, 80.0, 0.3], rtol=1e-6)
    yaw = np.pi / 2                                   # sole x along world y
    R = jnp.asarray([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    out = ctl.clamp_cop(wrench(80.0, (0.0, 0.10)), R, (lo, hi))   # 0.10 m ahead of the sole
    np.testing.assert_allclose(cop(np.asarray(out)), [0.0, 0.06], atol=1e-7)
    lift = wrench(0.5, (0.3, 0.3))
    np.testing.assert_array_equal(np.asarray(ctl.clamp_cop(lift, I, (lo, hi))), np.asarray(lift))


def test_step_offset_reaches_its_bounded_target_at_touch_down():
    """The swing sole's offset arrives at step_keep × the stance sole's offset + step_gain × the
    DCM error (clipped: forward/back and outward of the plan, inward of the stance sole's own
    offset) exactly when the time left runs out, whatever it started from; the stance sole's
    offset is held, and nothing moves in double support."""
    sc = config.StabiliserConfig(step_gain=2.0, step_keep=0.5, step_max_x=0.05, step_max_out=0.04,
                                 step_max_in=0.01)
    start = jnp.array([[0.01, -0.02], [0.004, 0.006]])
    # (swing sole, DCM error, where it must land): 0.5 × the stance offset + 2 × the error
    for swing, e, want in ((0, (0.01, -0.015), (0.022, -0.027)),   # right sole: outside is −y
                           (0, (0.04, -0.03), (0.05, -0.04)),      # clipped forward, outward
                           (0, (-0.01, 0.02), (-0.018, 0.016)),    # inward: stance's 6 mm + 1 cm
                           (1, (0.0, 0.03), (0.005, 0.04)),        # left sole: outside is +y
                           (1, (0.0, -0.03), (0.005, -0.03))):     # inward: −2 cm − 1 cm
        off = start
        for left in range(7, 0, -1):           # 7 control steps to touch-down
            off = stab.step_offset(sc, off, jnp.asarray(e), swing, True, left)
        np.testing.assert_allclose(np.asarray(off[swing]), want, atol=1e-7)
        np.testing.assert_array_equal(np.asarray(off[1 - swing]), np.asarray(start[1 - swing]))
        half = stab.step_offset(sc, start, jnp.asarray(e), swing, True, 2)   # halfway there
        np.testing.assert_allclose(np.asarray(half[swing]),
                                   (np.asarray(start[swing]) + np.asarray(want)) / 2, atol=1e-7)
    ds = stab.step_offset(sc, start, jnp.array([0.03, 0.03]), 0, False, 0)
    np.testing.assert_array_equal(np.asarray(ds), np.asarray(start))


def test_leg_offset_moves_the_sole_against_mujoco():
    """The leg joints' offsets of :func:`stab.leg_offset`, put into MuJoCo C's kinematics (float64),
    move each sole by its offset in world x, y, its height and orientation kept, to first order:
    the error is under 1.5 mm at 2.5 cm and shrinks with the square of the offset (halved: about a
    quarter), the sole turns by less than 1 mrad; the base and the other joints stay; the velocity offsets are those whose sole
    velocity J Δq̇ (MuJoCo's site Jacobian) is the offset rate, with no rotation."""
    from mujoco import mjx
    m = robot.load_model(config.resource_path("models/mexone/scene.xml"))
    spec = robot.robot_spec(m)
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[2] = 0.45
    for f, sign in ((0, 1.0), (1, -1.0)):             # bent knees, as in the gait
        q = spec.joint_qpos[spec.leg_index[f]]
        d.qpos[q[2]], d.qpos[q[3]], d.qpos[q[4]] = -0.4, 0.8, -0.4
        d.qpos[q[1]] = 0.05 * sign
    mujoco.mj_forward(m, d)
    off = np.array([[0.02, -0.015], [-0.01, 0.02]])
    rate = np.array([[0.1, 0.0], [0.0, -0.2]])
    legs = np.concatenate([spec.joint_qpos[spec.leg_index[f]] for f in range(2)])

    def moved(scale):
        with jax.enable_x64(True):
            dq, dv = stab.leg_offset(spec, mjx.put_model(m), mjx.put_data(m, d),
                                     jnp.asarray(off * scale), jnp.asarray(rate))
            dq, dv = np.asarray(dq), np.asarray(dv)
        d2 = mujoco.MjData(m)
        d2.qpos[:] = d.qpos
        d2.qpos[legs] += dq.reshape(-1)
        mujoco.mj_forward(m, d2)
        keep = np.setdiff1d(np.arange(m.nq), legs)
        np.testing.assert_array_equal(d2.qpos[keep], d.qpos[keep])
        err, tilt = [], []
        for f in range(2):
            site = int(spec.sole_sites[f])
            err.append(np.linalg.norm(d2.site_xpos[site] - d.site_xpos[site] - [*off[f] * scale, 0.0]))
            R = d.site_xmat[site].reshape(3, 3).T @ d2.site_xmat[site].reshape(3, 3)
            tilt.append(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
        return np.array(err), np.array(tilt), dv

    err, tilt, dv = moved(1.0)
    err2, tilt2, _ = moved(0.5)
    assert np.all(err < 1.5e-3) and np.all(tilt < 1e-3) and np.all(tilt2 < 1e-3), (err, tilt)
    assert np.all(err2 < 0.35 * err), (err, err2)
    for f in range(2):
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, int(spec.sole_sites[f]))
        cols = spec.joint_dof[spec.leg_index[f]]
        np.testing.assert_allclose(jp[:, cols] @ dv[f], [*rate[f], 0.0], atol=1e-9)
        np.testing.assert_allclose(jr[:, cols] @ dv[f], 0.0, atol=1e-9)


def test_clamp_yaw_bounds_are_those_of_four_corner_forces():
    """The yaw bounds of :func:`ctl.clamp_yaw` (the closed form of Caron et al. 2015) equal the
    largest and smallest vertical moment that four corner forces of the rectangle, each in its
    friction pyramid (|f_x|, |f_y| ≤ μ f_z), give together with the wrench's forces and horizontal
    moments: a linear program (scipy) for each of several random wrenches, the rectangle off the
    sole site and the sole yawed; a moment inside is kept, the forces and horizontal moments too."""
    from scipy.optimize import linprog
    X, Y, mu = 0.055, 0.03, 0.8
    centre = np.array([0.005, -0.002])
    yaw = 0.4
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    corners = np.array([[sx * X, sy * Y, 0.0] for sx in (1, -1) for sy in (1, -1)])
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(40):
        fz = rng.uniform(20, 80)
        f = np.array([*rng.uniform(-0.3, 0.3, 2) * fz, fz])               # sole frame
        cop = rng.uniform(-0.6, 0.6, 2) * [X, Y]
        t_c = np.array([cop[1] * fz, -cop[0] * fz, 0.0])                  # about the centre
        # the LP: 12 corner-force unknowns; Σ f_i = f, Σ c_i × f_i = (τx, τy); max / min τz
        A_eq = np.zeros((5, 12))
        tz_row = np.zeros(12)
        for i, c in enumerate(corners):
            A_eq[0:3, 3 * i:3 * i + 3] = np.eye(3)
            cross = np.array([[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]])
            A_eq[3:5, 3 * i:3 * i + 3] = cross[0:2]
            tz_row[3 * i:3 * i + 3] = cross[2]
        b_eq = np.concatenate([f, t_c[:2]])
        A_ub, b_ub = [], []
        for i in range(4):
            for a in (0, 1):
                for s in (1, -1):
                    row = np.zeros(12)
                    row[3 * i + a], row[3 * i + 2] = s, -mu
                    A_ub.append(row)
                    b_ub.append(0.0)
        bounds = [(None, None), (None, None), (0, None)] * 4
        hi = linprog(-tz_row, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds)
        lo = linprog(tz_row, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds)
        if not (hi.success and lo.success):
            continue                        # outside the cone whatever τz (the closed form: 0)
        tmax, tmin = -hi.fun, lo.fun
        # the wrench in the world, about the sole site (the rectangle's centre is off it)
        cw = np.array([*centre, 0.0])
        t_site = t_c + np.cross(cw, f)
        for tz_in, want in ((tmax + 5.0, tmax), (tmin - 5.0, tmin), (0.5 * (tmin + tmax), None)):
            t_in = t_site + [0, 0, tz_in]                 # τz about the centre: tz_in
            lam = jnp.asarray(np.concatenate([R @ f, R @ t_in]))
            out = np.asarray(ctl.clamp_yaw(lam, jnp.asarray(R), jnp.asarray(centre),
                                           jnp.asarray([X, Y]), mu, 1.0), np.float64)
            np.testing.assert_allclose(out[:3], R @ f, rtol=1e-5)
            t_out = R.T @ out[3:] - np.cross(cw, f)         # back to the centre
            np.testing.assert_allclose(t_out[:2], t_c[:2], rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(t_out[2], tz_in if want is None else want, atol=2e-4)
        checked += 1
    assert checked >= 20
    lift = jnp.asarray([0.1, 0.2, 0.5, 0.0, 0.0, 3.0])
    np.testing.assert_array_equal(np.asarray(ctl.clamp_yaw(lift, jnp.eye(3), jnp.zeros(2),
                                                           jnp.asarray([X, Y]), mu, 1.0)), lift)


def _pendulum(v0, omega, room, T, gain=None, dt=1e-4):
    """The linear inverted pendulum c̈ = ω² (c − p) from c = 0, ċ = v0 (a push), RK4 in float64;
    the CoP p at the room's edge (gain None), or the capture law p = min(gain · ξ, room).
    Returns the DCM ξ = c + ċ/ω at T."""
    def f(x):
        c, cd = x
        xi = c + cd / omega
        p = room if gain is None else min(gain * xi, room)
        return np.array([cd, omega ** 2 * (c - p)])
    x = np.array([0.0, v0])
    for _ in range(int(round(T / dt))):
        k1 = f(x); k2 = f(x + dt / 2 * k1); k3 = f(x + dt / 2 * k2); k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x[0] + x[1] / omega


def test_capture_offset_against_the_integrated_pendulum():
    """capture_offset against the pendulum integrated numerically: with the CoP at the room's
    edge the DCM ends capture_offset beyond it, and m ω room is the ankle's limit (a push just
    below it is caught by a saturated capture law, one just above is not)."""
    m, omega, room = 8.36, np.sqrt(9.81 / 0.48), 0.021
    for J, t in ((2.0, 0.266), (1.2, 0.5), (0.9, 0.9)):
        xi = _pendulum(J / m, omega, room, t)
        assert abs((xi - room) - stab.capture_offset(J, m, omega, room, t)) < 1e-8
    limit = m * omega * room
    assert stab.capture_offset(0.99 * limit, m, omega, room, 5.0) == 0.0
    assert abs(_pendulum(0.99 * limit / m, omega, room, 5.0, gain=2.0)) < 1e-3
    assert _pendulum(1.01 * limit / m, omega, room, 5.0, gain=2.0) > 0.1
