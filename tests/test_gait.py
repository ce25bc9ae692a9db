"""Reference gait: consistency against MuJoCo C kinematics and inverse dynamics."""
import mujoco
import numpy as np
import pytest

from enac_jax import config
from enac_jax.biped import gait, robot, zmp


@pytest.fixture(scope="module")
def setup():
    cfg = config.load("paper")
    m = robot.load_model(config.resource_path("models/mexone/scene.xml"))
    spec = robot.robot_spec(m, cfg.model.compensation_joints)
    ref = gait.build_reference(m, spec, cfg.gait)
    return cfg, m, spec, ref


def test_model_spec(setup):
    cfg, m, spec, ref = setup
    assert m.nu == 36 and spec.nu == 36
    assert abs(spec.mass - 8.36) < 0.05
    assert (spec.l1, spec.l2, spec.l3) == pytest.approx((0.06, 0.05, 0.06))
    with pytest.raises(robot.RobotError, match="nope"):
        robot.robot_spec(m, ["nope"] + list(cfg.model.compensation_joints[1:]))


def test_window_is_one_two_phase_step(setup):
    cfg, m, spec, ref = setup
    T = cfg.gait.step_length / cfg.gait.speed
    assert ref.horizon == int(round(T / ref.dt))
    assert ref.phase[0] == 0 and ref.phase[-1] == 1          # SSP ... strike ... DSP
    assert np.all(np.diff(ref.phase) >= 0)
    assert np.linalg.norm(ref.dq0[0, :3]) > 0.3              # starts mid-gait, base moving


def fk_errors(m, spec, ref, every=7):
    """Worst |FK − plan| of the soles and the CoM [m], and the worst sole tilt ‖R − I‖ (MuJoCo C)."""
    d = mujoco.MjData(m)
    worst_feet = worst_com = worst_tilt = 0.0
    for i in range(0, ref.horizon, every):
        d.qpos[:] = ref.q0[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        for k in range(2):
            s = spec.sole_sites[k]
            worst_feet = max(worst_feet, np.abs(d.site_xpos[s] - ref.feet[i, k]).max())
            worst_tilt = max(worst_tilt, np.abs(d.site_xmat[s].reshape(3, 3) - np.eye(3)).max())
        worst_com = max(worst_com, np.abs(d.subtree_com[spec.base_body] - ref.com[i]).max())
    return worst_feet, worst_com, worst_tilt


def test_forward_kinematics_matches_plan(setup):
    cfg, m, spec, ref = setup
    worst_feet, worst_com, worst_tilt = fk_errors(m, spec, ref)
    assert worst_feet < 1e-3 and worst_com < 1e-3
    assert worst_tilt < 1e-4                                  # soles flat
    stance = 0 if ref.info["stance"] == "right" else 1
    assert np.abs(ref.feet[:, stance, 2]).max() < 1e-9
    assert abs(ref.feet[:, 1 - stance, 2].max() - cfg.gait.clearance) < 5e-3


def test_joint_ranges_respected(setup):
    cfg, m, spec, ref = setup
    for a in range(m.nu):
        j = m.actuator_trnid[a, 0]
        q = ref.q0[:, spec.joint_qpos[a]]
        lo, hi = m.jnt_range[j]
        assert q.min() >= lo - 1e-9 and q.max() <= hi + 1e-9, spec.joint_names[a]


def test_derivatives_are_consistent(setup):
    cfg, m, spec, ref = setup
    dt = ref.dt
    # joints and base position: finite differences of q0 (central, O(dt^2))
    cols_q = np.r_[0:3, 7:m.nq]
    cols_v = np.r_[0:3, 6:m.nv]
    fd = (ref.q0[2:, cols_q] - ref.q0[:-2, cols_q]) / (2 * dt)
    scale = np.abs(ref.dq0[:, cols_v]).max()
    err = np.abs(fd - ref.dq0[1:-1, cols_v]).max(axis=1)
    # O(dt²) everywhere but at the lift-off/strike samples, where the 16τ²(1−τ)² lift has a
    # (designed) jump in acceleration and the central difference straddles the kink
    assert np.quantile(err, 0.98) < 1e-3 * scale and err.max() < 5e-3 * scale
    # accelerations: the CoM acceleration J_com q̈0 + J̇_com q̇0 equals the second difference of
    # the CoM positions of the plan (independent of how q̈0 was computed)
    d = mujoco.MjData(m)
    jc = np.zeros((3, m.nv))

    def jcom(q):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSubtreeCom(m, d, jc, spec.base_body)
        return jc.copy()

    worst = 0.0
    for i in range(5, ref.horizon - 5, 13):
        jdot = (jcom(ref.q0[i + 1]) - jcom(ref.q0[i - 1])) / (2 * dt)
        a = jcom(ref.q0[i]) @ ref.ddq0[i] + jdot @ ref.dq0[i]
        a_plan = (ref.com[i + 1] - 2 * ref.com[i] + ref.com[i - 1]) / dt ** 2
        worst = max(worst, np.abs(a - a_plan).max())
    assert worst < 0.05                                        # m/s², against |a| ~ 1–5 m/s²
    # velocity IK: the sole and CoM velocities of dq0 equal the plan's (independent of q0's FD)
    d = mujoco.MjData(m)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for i in range(0, ref.horizon, 11):
        d.qpos[:] = ref.q0[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSubtreeCom(m, d, jp, spec.base_body)
        vc = jp @ ref.dq0[i]
        vplan = (ref.com[min(i + 1, ref.horizon - 1)] - ref.com[max(i - 1, 0)]) / (
            dt * (min(i + 1, ref.horizon - 1) - max(i - 1, 0)))
        assert np.abs(vc - vplan).max() < 5e-3


def test_multibody_zmp_inside_support_polygon(setup):
    cfg, m, spec, ref = setup
    pts = ref.sole_points.reshape(ref.horizon, 8, 2)
    act = np.repeat(ref.contact, 4, axis=1)
    margin = np.asarray(zmp.support_polygon_margin(ref.zmp_mb, pts, act))
    assert margin.min() > 0.0
    err = np.linalg.norm(ref.zmp_mb - ref.zmp_plan, axis=1)
    assert err.max() < 0.02                                   # two-stage preview correction
    # independent check of the ground force the reference needs: Newton's law on the bodies'
    # CoM accelerations by second differences of their positions (no inverse dynamics involved)
    d = mujoco.MjData(m)
    for i in (1, ref.horizon // 2, ref.horizon - 2):
        x = []
        for k in (i - 1, i, i + 1):
            d.qpos[:] = ref.q0[k]
            mujoco.mj_kinematics(m, d)
            x.append(d.xipos.copy())
        acc = (x[2] - 2 * x[1] + x[0]) / ref.dt ** 2
        f = (m.body_mass[:, None] * (acc + np.array([0, 0, 9.81]))).sum(0)
        assert abs(f[2] - ref.vertical_force[i]) < 0.03 * ref.vertical_force[i]


def test_F0_reproduces_multibody_zmp(setup):
    cfg, m, spec, ref = setup
    pts = ref.sole_points.reshape(ref.horizon, 8, 2)
    F0 = ref.F0.reshape(ref.horizon, 8)
    cop = (F0[:, :, None] * pts).sum(1) / F0.sum(1)[:, None]
    assert np.abs(cop - ref.zmp_mb).max() < 1e-6
    np.testing.assert_allclose(F0.sum(1), ref.vertical_force, rtol=1e-9)
    assert (F0 >= -1e-12).all()


def _servo_replay(m, spec, ref, wn=60.0, sub=4):
    """MuJoCo C replay of the reference with a stiff joint servo (gains wn² M_ii, 2 wn M_ii) and the
    reference joint torques as feed-forward (inverse dynamics with the nominal sole forces F0).
    Returns the measured normal forces (T, 8) at the sole spheres."""
    import copy
    mm = copy.deepcopy(m)
    mm.opt.timestep = ref.dt / sub
    mm.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
    mm.actuator_ctrlrange[:] *= 100
    mf = gait._contactless(m)
    d, di = mujoco.MjData(mm), mujoco.MjData(mf)
    d.qpos[:] = ref.q0[0]
    d.qpos[2] -= 0.0006
    d.qvel[:] = ref.dq0[0]
    dof, qa = spec.joint_dof, spec.joint_qpos
    mujoco.mj_forward(mm, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(mm, d, M)
    kp, kd = wn ** 2 * np.diag(M)[dof], 2 * wn * np.diag(M)[dof]
    geoms = spec.sole_geoms.reshape(-1)
    jp = np.zeros((3, m.nv))
    Fm = np.zeros((ref.horizon, 8))
    f6 = np.zeros(6)
    for i in range(ref.horizon):
        di.qpos[:], di.qvel[:], di.qacc[:] = ref.q0[i], ref.dq0[i], ref.ddq0[i]
        mujoco.mj_inverse(mf, di)
        g = di.qfrc_inverse.copy()
        F0 = ref.F0[i].reshape(8)
        for p, gid in enumerate(geoms):
            if F0[p] > 0:
                pt = di.geom_xpos[gid] - np.array([0, 0, spec.sole_radius])
                mujoco.mj_jac(mf, di, jp, None, pt, m.geom_bodyid[gid])
                g -= jp.T @ np.array([0, 0, F0[p]])
        for _ in range(sub):
            d.ctrl[:] = g[dof] + kp * (ref.q0[i, qa] - d.qpos[qa]) + kd * (ref.dq0[i, dof] - d.qvel[dof])
            mujoco.mj_step(mm, d)
        for c in range(d.ncon):
            con = d.contact[c]
            for p, gid in enumerate(geoms):
                if gid in (con.geom1, con.geom2):
                    mujoco.mj_contactForce(mm, d, c, f6)
                    Fm[i, p] += f6[0]
    return Fm


def test_servo_replay_reads_F0(setup):
    """Replaying the reference with a stiff servo, the sole sensors read F0 in single support."""
    cfg, m, spec, ref = setup
    Fm = _servo_replay(m, spec, ref)
    F0 = ref.F0.reshape(-1, 8)
    pts = ref.sole_points.reshape(-1, 8, 2)
    mid = slice(ref.horizon // 6, int(0.6 * ref.horizon))   # single support, after the start transient
    cop = lambda F: (F[mid, :, None] * pts[mid]).sum(1) / F[mid].sum(1)[:, None]
    e = np.linalg.norm(cop(Fm) - cop(F0), axis=1)
    assert np.sqrt(np.mean(e ** 2)) < 0.01                    # CoP within 1 cm RMS
    assert np.abs(Fm[mid].sum(1) / F0[mid].sum(1) - 1).mean() < 0.15
