"""RobotSpec: what the controller, the gait generator and the episode need to know of an MJCF.

Read once from a MuJoCo model: the actuated hinge joints and their qpos/qvel addresses, the six
compensation joints (§3.2), the eight sole sensing points F1..F4 of each foot with l1, l2, l3 of
eq. (2) and their touch sensors, the foot bodies and sole sites, the joint groups that carry the
controller gains.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

FEET = ("right", "left")
LEG_JOINTS = ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")


class RobotError(ValueError):
    """A model problem; ``str(err)`` is one line naming the file, joint or point."""


@dataclass(frozen=True)
class RobotSpec:
    nq: int
    nv: int
    nu: int
    joint_names: tuple[str, ...]          # actuated joints, in actuator order
    joint_qpos: np.ndarray                # (nu,) qpos address of each actuated joint
    joint_dof: np.ndarray                 # (nu,) dof address
    torque_limit: np.ndarray              # (nu,) N·m
    groups: tuple[str, ...]               # (nu,) legs | waist | arms | head | hands
    comp_names: tuple[str, ...]
    comp_index: np.ndarray                # (n,) indices into the actuator vector
    leg_index: np.ndarray                 # (2, 6) actuator indices of each leg, FEET order
    base_body: int
    foot_bodies: np.ndarray               # (2,)
    sole_sites: np.ndarray                # (2,)
    sole_geoms: np.ndarray                # (2, 4) geom ids of F1..F4
    sole_radius: float
    sole_offsets: np.ndarray              # (4, 2) F1..F4 relative to the sole centre
    l1: float
    l2: float
    l3: float
    mass: float                           # kg, whole robot
    sole_sensors: np.ndarray              # (2, 4) sensordata address of the touch sensor of F1..F4


def _group(name: str) -> str:
    if any(k in name for k in LEG_JOINTS):
        return "legs"
    if name.startswith("waist"):
        return "waist"
    if name.startswith(("neck", "eye")):
        return "head"
    if any(k in name for k in ("thumb", "index", "middle", "ring")):
        return "hands"
    return "arms"


def load_model(path: str | Path) -> mujoco.MjModel:
    p = Path(path)
    if not p.exists():
        raise RobotError(f"{path}: model file not found")
    try:
        return mujoco.MjModel.from_xml_path(str(p))
    except Exception as e:  # mujoco raises ValueError with a multi-line message
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise RobotError(f"{path}: cannot load MJCF ({first})") from None


def _touch_sensor(m: mujoco.MjModel, name: str, body: int, centre, radius: float,
                  source: str) -> int:
    """sensordata address of the touch sensor ``name`` of one sole sphere (centre, radius: the
    sphere geom in the foot frame): its site must be on the foot body and hold the whole sphere,
    so that it reads the normal force of that sphere's floor contact."""
    s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if s < 0:
        raise RobotError(f"{source}: sole touch sensor {name!r} not found")
    site = int(m.sensor_objid[s])
    if (m.sensor_type[s] != mujoco.mjtSensor.mjSENS_TOUCH
            or m.sensor_objtype[s] != mujoco.mjtObj.mjOBJ_SITE or m.site_bodyid[site] != body
            or m.site_type[site] != mujoco.mjtGeom.mjGEOM_SPHERE
            or np.linalg.norm(m.site_pos[site] - centre) + radius > m.site_size[site, 0]):
        raise RobotError(f"{source}: sensor {name!r} is not a touch sensor on a sphere site of the "
                         "foot body holding its sole sphere")
    return int(m.sensor_adr[s])


def _check_only_soles_collide(m: mujoco.MjModel, soles, source: str) -> None:
    """Only the eight sole spheres may touch the floor (the MJX step's speed, and eq. (2)'s
    forces): no other geom of the robot takes part in collisions (contype | conaffinity 0 off
    the world body), and each sole sphere can collide with a geom of the world body (MuJoCo's
    rule: contype of one & conaffinity of the other, either way)."""
    soles = set(int(g) for g in soles)
    con = m.geom_contype | m.geom_conaffinity
    for g in range(m.ngeom):
        if con[g] and m.geom_bodyid[g] != 0 and g not in soles:
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"#{g}"
            raise RobotError(f"{source}: only the sole spheres F1..F4 may collide; geom {name!r} "
                             "has contype or conaffinity set")
    world = [g for g in range(m.ngeom) if m.geom_bodyid[g] == 0]
    for g in sorted(soles):
        if not any((m.geom_contype[g] & m.geom_conaffinity[w]) | (m.geom_contype[w] & m.geom_conaffinity[g])
                   for w in world):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
            raise RobotError(f"{source}: sole sphere {name!r} cannot collide with the floor "
                             "(contype / conaffinity)")


def robot_spec(m: mujoco.MjModel, compensation_joints=None, source: str = "model") -> RobotSpec:
    """Build the RobotSpec; raises RobotError naming a missing joint, site or sole point."""
    if m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_SENSOR:
        raise RobotError(f"{source}: sensors are disabled (the sole forces are touch sensors)")
    free = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if len(free) != 1:
        raise RobotError(f"{source}: expected one free joint (floating base), found {len(free)}")
    base_body = int(m.jnt_bodyid[free[0]])
    names, qadr, dadr, lim = [], [], [], []
    for a in range(m.nu):
        if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            raise RobotError(f"{source}: actuator {m.actuator(a).name} does not drive a joint")
        j = int(m.actuator_trnid[a, 0])
        names.append(m.joint(j).name)
        qadr.append(int(m.jnt_qposadr[j]))
        dadr.append(int(m.jnt_dofadr[j]))
        lim.append(float(m.actuator_ctrlrange[a, 1]) if m.actuator_ctrllimited[a] else np.inf)
    names = tuple(names)
    comp = tuple(compensation_joints) if compensation_joints is not None else (
        "right_hip_pitch", "right_knee", "right_ankle_pitch",
        "left_hip_pitch", "left_knee", "left_ankle_pitch")
    for c in comp:
        if c not in names:
            raise RobotError(f"model.compensation_joints: {c!r} is not an actuated joint of {source}")
    comp_index = np.array([names.index(c) for c in comp])
    leg_index = []
    for s in FEET:
        row = []
        for jn in LEG_JOINTS:
            n = f"{s}_{jn}"
            if n not in names:
                raise RobotError(f"{source}: leg joint {n!r} not found")
            row.append(names.index(n))
        leg_index.append(row)
    foot_bodies, sites, geoms, touch = [], [], [], []
    for s in FEET:
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{s}_foot")
        st = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{s}_sole")
        if b < 0:
            raise RobotError(f"{source}: foot body '{s}_foot' not found")
        if st < 0:
            raise RobotError(f"{source}: sole site '{s}_sole' not found")
        row = []
        for i in range(1, 5):
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{s}_F{i}")
            if g < 0:
                raise RobotError(f"{source}: sole sensing point '{s}_F{i}' not found")
            row.append(g)
        foot_bodies.append(b)
        sites.append(st)
        geoms.append(row)
        touch.append([_touch_sensor(m, f"{s}_F{i}_touch", b, m.geom_pos[g], m.geom_size[g, 0],
                                    source) for i, g in enumerate(row, 1)])
    geoms = np.array(geoms)
    _check_only_soles_collide(m, geoms.ravel(), source)
    # sensor layout relative to the sole site, in the foot frame (site and geoms on the foot body)
    rel = []
    for k, s in enumerate(FEET):
        site_pos = m.site_pos[sites[k]]
        rel.append([m.geom_pos[g][:2] - site_pos[:2] for g in geoms[k]])
    rel = np.array(rel)                       # (2, 4, 2)
    off = rel.mean(axis=0)
    l1 = float(0.5 * (off[0, 0] + off[1, 0]))
    l2 = float(-0.5 * (off[2, 0] + off[3, 0]))
    l3 = float(0.5 * ((off[1, 1] - off[0, 1]) + (off[3, 1] - off[2, 1])))
    if not (l1 > 0 and l2 > 0 and l3 > 0):
        raise RobotError(f"{source}: sole points F1..F4 are not laid out as eq. (2) implies "
                         "(F1 front-right, F2 front-left, F3 rear-right, F4 rear-left)")
    spec = RobotSpec(
        nq=m.nq, nv=m.nv, nu=m.nu, joint_names=names, joint_qpos=np.array(qadr),
        joint_dof=np.array(dadr), torque_limit=np.array(lim), groups=tuple(_group(n) for n in names),
        comp_names=comp, comp_index=comp_index, leg_index=np.array(leg_index), base_body=base_body,
        foot_bodies=np.array(foot_bodies), sole_sites=np.array(sites), sole_geoms=geoms,
        sole_radius=float(m.geom_size[geoms[0, 0], 0]), sole_offsets=off, l1=l1, l2=l2, l3=l3,
        mass=float(np.sum(m.body_mass)), sole_sensors=np.array(touch))
    return spec
