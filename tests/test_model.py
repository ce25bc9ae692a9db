"""Checks of the MEXONE MJCF model (the packaged models/mexone/scene.xml). Fast, CPU only."""

import copy

import numpy as np
import pytest
import mujoco

from enac_jax import config

SCENE = config.resource_path("models/mexone/scene.xml")

SIDES = ("left", "right")
JOINTS = (
    ["waist_roll", "waist_pitch", "neck_yaw", "neck_pitch", "eye_left_yaw", "eye_right_yaw"]
    + [f"{s}_{j}" for s in SIDES for j in (
        "shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_yaw",
        "thumb", "index", "middle", "ring")]
    + [f"{s}_{j}" for s in SIDES for j in (
        "hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")]
)
L1, L2, L3 = 0.06, 0.05, 0.06
SPHERE_R = 0.005
# eq. (2) layout, x forward, y left: F1 front-right, F2 front-left, F3 rear-right, F4 rear-left
SOLE_LAYOUT = {"F1": (L1, -L3 / 2), "F2": (L1, L3 / 2), "F3": (-L2, -L3 / 2), "F4": (-L2, L3 / 2)}
SOLE_GEOMS = [f"{s}_{n}" for s in SIDES for n in SOLE_LAYOUT]


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(SCENE))


def stand_data(m):
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_forward(m, d)
    return d


def geom_top_z(m, d, g):
    """Highest world z of geom g (sphere, capsule, box, cylinder, ellipsoid)."""
    R = d.geom_xmat[g].reshape(3, 3)
    s = m.geom_size[g]
    t = m.geom_type[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_SPHERE:
        ext = s[0]
    elif t == G.mjGEOM_CAPSULE:
        ext = abs(R[2, 2]) * s[1] + s[0]
    elif t == G.mjGEOM_CYLINDER:
        ext = abs(R[2, 2]) * s[1] + s[0] * np.sqrt(max(0.0, 1 - R[2, 2] ** 2))
    elif t == G.mjGEOM_BOX:
        ext = np.sum(np.abs(R[2, :]) * s)
    elif t == G.mjGEOM_ELLIPSOID:
        ext = np.sqrt(np.sum((R[2, :] * s) ** 2))
    else:
        raise AssertionError(f"unexpected geom type {t}")
    return d.geom_xpos[g][2] + ext


def test_joints_and_actuators(model):
    m = model
    types = list(m.jnt_type)
    assert types.count(mujoco.mjtJoint.mjJNT_FREE) == 1
    assert m.jnt_type[m.joint("root").id] == mujoco.mjtJoint.mjJNT_FREE
    assert m.body(int(m.jnt_bodyid[m.joint("root").id])).name == "pelvis"
    hinges = [m.joint(i).name for i in range(m.njnt) if m.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]
    assert len(hinges) == 36 == m.njnt - 1
    assert sorted(hinges) == sorted(JOINTS)
    assert m.nq == 43 and m.nv == 42 and m.nu == 36
    for i in range(m.nu):
        assert m.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
        jname = m.joint(m.actuator_trnid[i, 0]).name
        assert m.actuator(i).name == jname
        assert m.actuator_gear[i, 0] == 1.0
        assert m.actuator_ctrllimited[i]
        lo, hi = m.actuator_ctrlrange[i]
        assert lo < 0 < hi and lo == -hi
    assert len({m.actuator_trnid[i, 0] for i in range(m.nu)}) == 36
    for j in JOINTS:
        jid = m.joint(j).id
        assert m.jnt_limited[jid]
        lo, hi = m.jnt_range[jid]
        assert lo <= 0.0 <= hi and lo < hi
        assert m.dof_armature[m.jnt_dofadr[jid]] > 0
    # actuator order follows dof order (ctrl[i] drives qvel[6 + i])
    assert [m.jnt_dofadr[m.actuator_trnid[i, 0]] for i in range(m.nu)] == list(range(6, 42))
    assert m.body("left_foot").id == m.jnt_bodyid[m.joint("left_ankle_roll").id]
    assert m.body("right_foot").id == m.jnt_bodyid[m.joint("right_ankle_roll").id]


def test_mass_and_inertia(model):
    m = model
    assert abs(m.body_subtreemass[0] - 8.36) < 0.05
    assert abs(np.sum(m.body_mass) - 8.36) < 0.05
    for b in range(1, m.nbody):
        assert m.body_mass[b] >= 0.002 - 1e-9, m.body(b).name
        assert np.min(m.body_inertia[b]) >= 1e-7 * 0.999, m.body(b).name


def test_options(model):
    m = model
    assert m.opt.timestep == pytest.approx(0.002)
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert m.opt.iterations == 2 and m.opt.ls_iterations == 4
    assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP


def test_standing_height_and_contact_geoms(model):
    m = model
    d = stand_data(m)
    floor = m.geom("floor").id
    tops = [geom_top_z(m, d, g) for g in range(m.ngeom) if g != floor]
    assert abs(max(tops) - 1.026) < 0.01 * 1.026
    for g in range(m.ngeom):
        name = m.geom(g).name
        if g == floor:
            assert (m.geom_contype[g], m.geom_conaffinity[g]) == (0, 1)
        elif name in SOLE_GEOMS:
            assert (m.geom_contype[g], m.geom_conaffinity[g]) == (1, 0)
            assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
            assert m.geom_size[g][0] == pytest.approx(SPHERE_R)
            assert m.geom_condim[g] == 3 and m.geom_friction[g][0] == pytest.approx(1.0)
            bottom = d.geom_xpos[g][2] - m.geom_size[g][0]
            assert -1e-3 <= bottom <= 1e-3, (name, bottom)
        else:
            assert (m.geom_contype[g], m.geom_conaffinity[g]) == (0, 0), name


def test_sole_layout(model):
    m = model
    d = stand_data(m)
    for s in SIDES:
        site = m.site(f"{s}_sole").id
        assert m.site_bodyid[site] == m.body(f"{s}_foot").id
        R = d.site_xmat[site].reshape(3, 3)
        for n, (x, y) in SOLE_LAYOUT.items():
            g = m.geom(f"{s}_{n}").id
            assert m.geom_bodyid[g] == m.body(f"{s}_foot").id
            rel = R.T @ (d.geom_xpos[g] - d.site_xpos[site])
            np.testing.assert_allclose(rel, [x, y, SPHERE_R], atol=1e-9)
        # sole site directly below ankle centre, on the sole plane
        ankle = d.xanchor[m.joint(f"{s}_ankle_roll").id]
        np.testing.assert_allclose(ankle[:2], d.site_xpos[site][:2], atol=1e-9)
        np.testing.assert_allclose(d.xanchor[m.joint(f"{s}_ankle_pitch").id], ankle, atol=1e-9)
        hip = [d.xanchor[m.joint(f"{s}_hip_{a}").id] for a in ("yaw", "roll", "pitch")]
        np.testing.assert_allclose(hip[0], hip[1], atol=1e-9)
        np.testing.assert_allclose(hip[0], hip[2], atol=1e-9)
        assert abs(abs(hip[0][1]) - 0.05) < 1e-9


def test_pd_stand_contacts(model):
    m = model
    d = stand_data(m)
    lim = m.actuator_ctrlrange[:, 1]
    qadr = m.jnt_qposadr[m.actuator_trnid[:, 0]]
    dadr = m.jnt_dofadr[m.actuator_trnid[:, 0]]
    kp = 2.5 * lim          # 50 N·m/rad on the 20 N·m leg joints
    # damping ratio 0.7 on the joint-space inertia diagonal; explicit Euler needs kd*dt/M < 2
    # (the eyes and fingers have M ~ 1e-4 kg·m², mostly armature)
    M = np.zeros((m.nv, m.nv))
    try:
        mujoco.mj_fullM(m, d, M)          # mujoco >= 4
    except TypeError:
        mujoco.mj_fullM(m, M, d.qM)       # mujoco 3.x
    kd = 1.4 * np.sqrt(kp * np.diag(M)[dadr])
    sole_ids = {m.geom(n).id for n in SOLE_GEOMS}
    floor = m.geom("floor").id
    for _ in range(500):
        d.ctrl[:] = -kp * d.qpos[qadr] - kd * d.qvel[dadr]
        mujoco.mj_step(m, d)
        for c in d.contact[: d.ncon]:
            assert {c.geom1, c.geom2} - {floor} <= sole_ids
    assert np.all(np.isfinite(d.qpos))
    touching = {int(c.geom1) for c in d.contact[: d.ncon]} | {int(c.geom2) for c in d.contact[: d.ncon]}
    assert sole_ids <= touching
    fz = 0.0
    f = np.zeros(6)
    for i in range(d.ncon):
        mujoco.mj_contactForce(m, d, i, f)
        fz += f[0] * abs(d.contact[i].frame[2])
    mg = m.body_subtreemass[0] * -m.opt.gravity[2]
    assert abs(fz - mg) < 0.05 * mg, (fz, mg)
    assert abs(d.qpos[2] - m.key("stand").qpos[2]) < 0.01   # still standing


def test_sole_touch_sensors(model):
    """One touch sensor per sole sphere, sensordata order right F1..F4, left F1..F4; each on a
    sphere site of the foot body, concentric with its sphere and holding it; sensors enabled."""
    from enac_jax.biped import robot
    m = model
    assert not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_SENSOR
    names = [f"{s}_{n}" for s in ("right", "left") for n in SOLE_LAYOUT]
    assert m.nsensor == 8
    for k, n in enumerate(names):
        s = m.sensor(f"{n}_touch")
        assert s.id == k and m.sensor_adr[k] == k and m.sensor_dim[k] == 1
        assert m.sensor_type[k] == mujoco.mjtSensor.mjSENS_TOUCH
        assert m.sensor_objtype[k] == mujoco.mjtObj.mjOBJ_SITE
        site, g = int(m.sensor_objid[k]), m.geom(n).id
        assert m.site_bodyid[site] == m.geom_bodyid[g]
        assert m.site_type[site] == mujoco.mjtGeom.mjGEOM_SPHERE
        np.testing.assert_allclose(m.site_pos[site], m.geom_pos[g], atol=1e-12)
        assert SPHERE_R < m.site_size[site, 0] < 0.025    # holds the sphere, not its neighbours
    np.testing.assert_array_equal(robot.robot_spec(m).sole_sensors, np.arange(8).reshape(2, 4))


def test_only_the_soles_collide(model):
    """robot_spec refuses a model where another robot geom may collide, or a sole sphere cannot
    touch the floor (MuJoCo's contype / conaffinity rule), naming the geom."""
    from enac_jax.biped import robot
    shin = next(g for g in range(model.ngeom) if model.geom_bodyid[g] != 0
                and not model.geom_contype[g] and not model.geom_conaffinity[g])
    m = copy.copy(model)
    m.geom_contype[shin] = 1
    with pytest.raises(robot.RobotError, match=r"only the sole spheres .* geom '"):
        robot.robot_spec(m)
    m = copy.copy(model)
    m.geom_contype[m.geom("left_F2").id] = 2          # no bit in common with the floor's
    with pytest.raises(robot.RobotError, match=r"sole sphere 'left_F2' cannot collide"):
        robot.robot_spec(m)


def test_estimated_rne_and_base_error_against_mujoco(model):
    """The CTC's Ĥ a + ĥ of the estimated model (controller.estimated_rne, on the true model's
    kinematics) against MuJoCo C's mj_rne of the estimated model plus the armature, float64, on
    random states; and the base rotation error of controller.position_error against
    mju_subQuat."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from enac_jax.biped import controller, robot
    m = model
    spec = robot.robot_spec(m)
    rng = np.random.default_rng(5)
    with jax.enable_x64(True):
        hat = controller.estimated_inertia(m, 0.2, 0.2, 0.2, seed=11, dtype=jnp.float64)
        mh = hat.to_mujoco(m)
        mx_hat = hat.apply(mjx.put_model(m))
        d, dh = mujoco.MjData(m), mujoco.MjData(mh)
        xs, refs, errs = [], [], []
        for _ in range(3):
            q = m.key("stand").qpos.copy()
            q[:3] += rng.normal(0, 0.1, 3)
            quat = rng.normal(size=4)
            q[3:7] = quat / np.linalg.norm(quat)
            q[7:] += rng.uniform(-0.4, 0.4, m.nq - 7)
            v, a = rng.normal(0, 1, m.nv), rng.normal(0, 3, m.nv)
            for dd, mm in ((d, m), (dh, mh)):
                dd.qpos[:], dd.qvel[:] = q, v
                mujoco.mj_forward(mm, dd)
            dh.qacc[:] = a
            ref = np.zeros(m.nv)
            mujoco.mj_rne(mh, dh, 1, ref)
            refs.append(ref + mh.dof_armature * a)
            xs.append((mjx.put_data(m, d), a))
            q0 = q.copy()
            quat0 = q[3:7] + rng.normal(0, 0.3, 4)
            q0[3:7] = quat0 / np.linalg.norm(quat0)
            r = np.zeros(3)
            mujoco.mju_subQuat(r, q0[3:7], q[3:7])
            errs.append((q, q0, r))
        ds = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[x[0] for x in xs])
        got = jax.jit(jax.vmap(lambda dx, a: controller.estimated_rne(mx_hat, dx, a)[0]))(
            ds, jnp.asarray(np.stack([x[1] for x in xs])))
        for g, ref in zip(np.asarray(got), refs):
            np.testing.assert_allclose(g, ref, rtol=0, atol=1e-11 * np.max(np.abs(ref)))
        for q, q0, r in errs:
            e = np.asarray(controller.position_error(spec, jnp.asarray(q), jnp.asarray(q0)))
            np.testing.assert_allclose(e[3:6], r, atol=1e-12)
            np.testing.assert_allclose(e[:3], q0[:3] - q[:3], atol=1e-15)


def test_com_velocity_against_mujoco(model):
    """controller.com_velocity (cvel and cdof_dot from the public cdof and qvel, for MJX's Warp
    backend, which exposes no velocity stage) against MuJoCo C's mj_comVel, float64, on random
    states with the base free joint moving."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from enac_jax.biped import controller
    m = model
    rng = np.random.default_rng(7)
    d = mujoco.MjData(m)
    with jax.enable_x64(True):
        mx = mjx.put_model(m)
        f = jax.jit(lambda dx: controller.com_velocity(mx, dx))
        for _ in range(3):
            q = m.key("stand").qpos.copy()
            quat = rng.normal(size=4)
            q[3:7] = quat / np.linalg.norm(quat)
            q[7:] += rng.uniform(-0.4, 0.4, m.nq - 7)
            d.qpos[:], d.qvel[:] = q, rng.normal(0, 1, m.nv)
            mujoco.mj_forward(m, d)
            dx = mjx.put_data(m, d).replace(cvel=jnp.zeros((m.nbody, 6)),
                                            cdof_dot=jnp.zeros((m.nv, 6)))
            got = f(dx)
            for name in ("cvel", "cdof_dot"):
                ref = getattr(d, name)
                np.testing.assert_allclose(np.asarray(getattr(got, name)), ref, rtol=0,
                                           atol=1e-12 * np.max(np.abs(ref)), err_msg=name)
