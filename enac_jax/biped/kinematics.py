"""Forward kinematics as one loop over the tree's depth: MJX's ``kinematics`` stage, smaller.

``mjx.kinematics`` groups the bodies by depth and by their joints and traces each group's
joints in Python: for MEXONE (26 bodies, 36 hinges and a free joint) that is 12.8k instructions
and 338 fusions of optimised HLO, more than the rest of ``mjx.step`` together (~450 fusions), and
XLA compiles every fusion into a kernel of its own. Here the bodies of one depth are one row of
a padded plan, and ``lax.scan`` runs one row per iteration: one traced body for the whole tree
(4.2k instructions and 120 fusions at batch 64 on the CPU), the same formulas.

The quantities are MuJoCo's (``mj_kinematics``, in MJX's quaternion form): for each body, its
frame from the parent's, ``pos = pos_parent + rot(q_parent) body_pos`` and
``quat = q_parent ⊗ body_quat``; then each of its joints in order: a hinge's world anchor and
axis, then the rotation about the anchor by ``qpos − qpos0`` (``quat ⊗ q(axis, angle)``,
``pos = anchor − rot(quat) jnt_pos``); a free joint sets the pose from ``qpos`` (its
quaternion normalised, and written back to ``qpos``, as MuJoCo does). Then the inertial, geom and
site frames (``local_to_global``). Only hinge and free joints are planned (those of the models
here); :func:`supported` says whether a model has only those (``Episode`` uses
``mjx.fwd_position`` otherwise).

:func:`fwd_position` is ``mjx.fwd_position`` with this stage in place of ``mjx.kinematics``: the
other stages are MJX's own public functions, in MJX's order.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from jax import lax
from mujoco import mjx

from ..distributed import batched_like

_FREE, _HINGE = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_HINGE)


@struct.dataclass
class TreePlan:
    """The padded per-depth plan of a model (static integers and the model's constants).

    Rows are depths 1..D, columns the bodies of that depth (padded to W with the dummy body
    ``nbody``), slots the body's joints in order (padded to S with the dummy joint ``njnt``,
    of type -1, which leaves the frame as it is)."""
    body: np.ndarray = struct.field(pytree_node=False)        # (D, W) body ids
    parent: np.ndarray = struct.field(pytree_node=False)      # (D, W) parent body ids
    jnt: np.ndarray = struct.field(pytree_node=False)         # (D, W, S) joint ids
    jtype: np.ndarray = struct.field(pytree_node=False)       # (D, W, S) joint types (-1: none)
    qadr: np.ndarray = struct.field(pytree_node=False)        # (D, W, S) qpos addresses
    free_qadr: np.ndarray = struct.field(pytree_node=False)   # qpos addresses of free joints
    nbody: int = struct.field(pytree_node=False)
    njnt: int = struct.field(pytree_node=False)


def supported(m: mujoco.MjModel) -> bool:
    """Whether every joint of ``m`` is a hinge or a free joint, and it has no mocap bodies."""
    return bool(np.all(np.isin(m.jnt_type, (_FREE, _HINGE)))) and m.nmocap == 0


def plan(m: mujoco.MjModel) -> TreePlan:
    """The plan of ``m`` (see :class:`TreePlan`); ``m`` must be :func:`supported`."""
    if not supported(m):
        raise ValueError("tree kinematics: only hinge and free joints, and no mocap bodies")
    depth = np.zeros(m.nbody, int)
    for b in range(1, m.nbody):
        depth[b] = depth[m.body_parentid[b]] + 1
    D = int(depth.max())
    rows = [np.nonzero(depth == lvl)[0] for lvl in range(1, D + 1)]
    W = max(len(r) for r in rows)
    S = max(1, int(np.max(np.bincount(m.jnt_bodyid, minlength=m.nbody))))
    body = np.full((D, W), m.nbody, np.int32)
    parent = np.full((D, W), m.nbody, np.int32)
    jnt = np.full((D, W, S), m.njnt, np.int32)
    jtype = np.full((D, W, S), -1, np.int32)
    qadr = np.zeros((D, W, S), np.int32)
    for i, r in enumerate(rows):
        for j, b in enumerate(r):
            body[i, j], parent[i, j] = b, m.body_parentid[b]
            for k, jid in enumerate(np.nonzero(m.jnt_bodyid == b)[0]):
                jnt[i, j, k], jtype[i, j, k] = jid, m.jnt_type[jid]
                qadr[i, j, k] = m.jnt_qposadr[jid]
    free = np.asarray(m.jnt_qposadr[m.jnt_type == _FREE], np.int32)
    return TreePlan(body=body, parent=parent, jnt=jnt, jtype=jtype, qadr=qadr, free_qadr=free,
                    nbody=int(m.nbody), njnt=int(m.njnt))


# quaternion algebra, (w, x, y, z), the last axis; MuJoCo's conventions
def _qmul(a, b):
    w1, x1, y1, z1 = jnp.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = jnp.moveaxis(b, -1, 0)
    return jnp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                      w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                      w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def _rot(v, q):
    """v rotated by the unit quaternion q."""
    s, u = q[..., :1], q[..., 1:]
    r = 2 * jnp.sum(u * v, -1, keepdims=True) * u + (s * s - jnp.sum(u * u, -1, keepdims=True)) * v
    return r + 2 * s * jnp.cross(u, v)


def _mat(q):
    """The rotation matrix of the unit quaternion q: (..., 3, 3)."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    return jnp.stack([
        jnp.stack([w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z], -1),
    ], -2)


def _normalize(q):
    n = jnp.linalg.norm(q, axis=-1, keepdims=True)
    return q / jnp.where(n > 0, n, 1.0)


def kinematics(p: TreePlan, mx, d):
    """``mjx.kinematics(mx, d)`` for a model of plan ``p``: d with ``qpos`` (free joints'
    quaternions normalised), ``xanchor``, ``xaxis``, ``xpos``, ``xquat``, ``xmat``, ``xipos``,
    ``ximat``, ``geom_xpos``, ``geom_xmat``, ``site_xpos`` and ``site_xmat``. Pure; vmap over
    ``d`` for a batch."""
    dt = d.qpos.dtype
    qpos = d.qpos
    for a in p.free_qadr.tolist():
        qpos = qpos.at[a + 3:a + 7].set(_normalize(qpos[a + 3:a + 7]))
    dq = qpos - mx.qpos0.astype(dt)
    # seven zeros appended: a slot's 7-number read at any qpos address stays in range
    qpos_x = jnp.concatenate([qpos, jnp.zeros(7, dt)])
    pad3 = jnp.zeros((1, 3), dt)
    body_pos = jnp.concatenate([mx.body_pos.astype(dt), pad3])
    body_quat = jnp.concatenate([mx.body_quat.astype(dt), jnp.zeros((1, 4), dt)])
    jnt_pos = jnp.concatenate([mx.jnt_pos.astype(dt), pad3])
    jnt_axis = jnp.concatenate([mx.jnt_axis.astype(dt), pad3])
    nb, nj = p.nbody, p.njnt
    # the world body (0) at the origin; the dummy row (nbody / njnt) takes the padding's writes
    pos0 = jnp.zeros((nb + 1, 3), dt)
    quat0 = jnp.zeros((nb + 1, 4), dt).at[:, 0].set(1.0)
    anc0 = jnp.zeros((nj + 1, 3), dt)
    ax0 = jnp.zeros((nj + 1, 3), dt)

    def level(carry, x):
        pos_all, quat_all, anc_all, ax_all = carry
        b = x["body"]
        qp = quat_all[x["parent"]]
        pos = pos_all[x["parent"]] + _rot(body_pos[b], qp)
        quat = _qmul(qp, body_quat[b])
        for k in range(p.jtype.shape[2]):
            jt, jid, qa = x["jtype"][:, k], x["jnt"][:, k], x["qadr"][:, k]
            hinge, free = (jt == _HINGE)[:, None], (jt == _FREE)[:, None]
            jp, ja = jnt_pos[jid], jnt_axis[jid]
            qf = qpos_x[qa[:, None] + jnp.arange(7)]           # a free joint's 7 numbers
            anchor = jnp.where(free, qf[:, :3], _rot(jp, quat) + pos)
            axis = jnp.where(free, jnp.asarray([0.0, 0.0, 1.0], dt), _rot(ja, quat))
            half = 0.5 * dq[qa][:, None]
            q_h = _qmul(quat, jnp.concatenate([jnp.cos(half), jnp.sin(half) * ja], -1))
            quat_new = jnp.where(hinge, q_h, jnp.where(free, qf[:, 3:], quat))
            pos = jnp.where(hinge, anchor - _rot(jp, q_h), jnp.where(free, qf[:, :3], pos))
            quat = quat_new
            anc_all = anc_all.at[jid].set(anchor)
            ax_all = ax_all.at[jid].set(axis)
        pos_all = pos_all.at[b].set(pos)
        quat_all = quat_all.at[b].set(quat)
        return (pos_all, quat_all, anc_all, ax_all), None

    xs = dict(body=p.body, parent=p.parent, jnt=p.jnt, jtype=p.jtype, qadr=p.qadr)
    # the carry batched like qpos from the start: the scan's body is batched once under vmap
    init = batched_like((pos0, quat0, anc0, ax0), qpos)
    (pos_all, quat_all, anc_all, ax_all), _ = lax.scan(level, init, xs)
    xpos, xquat = pos_all[:nb], quat_all[:nb]
    xipos = xpos + _rot(mx.body_ipos.astype(dt), xquat)
    ximat = _mat(_qmul(xquat, mx.body_iquat.astype(dt)))
    out = dict(qpos=qpos, xanchor=anc_all[:nj], xaxis=ax_all[:nj], xpos=xpos, xquat=xquat,
               xmat=_mat(xquat), xipos=xipos, ximat=ximat)
    if mx.ngeom:
        gb = np.asarray(mx.geom_bodyid)
        out.update(geom_xpos=xpos[gb] + _rot(mx.geom_pos.astype(dt), xquat[gb]),
                   geom_xmat=_mat(_qmul(xquat[gb], mx.geom_quat.astype(dt))))
    if mx.nsite:
        sb = np.asarray(mx.site_bodyid)
        out.update(site_xpos=xpos[sb] + _rot(mx.site_pos.astype(dt), xquat[sb]),
                   site_xmat=_mat(_qmul(xquat[sb], mx.site_quat.astype(dt))))
    return d.replace(**out)


def fwd_position(p: TreePlan | None, mx, d):
    """``mjx.fwd_position(mx, d)`` (MJX's JAX implementation) with :func:`kinematics` as its
    first stage (``p`` None: ``mjx.fwd_position`` itself)."""
    if p is None:
        return mjx.fwd_position(mx, d)
    d = kinematics(p, mx, d)
    for stage in (mjx.com_pos, mjx.camlight, mjx.tendon, mjx.crb, mjx.tendon_armature,
                  mjx.factor_m, mjx.collision, mjx.make_constraint, mjx.transmission):
        d = stage(mx, d)
    return d


__all__ = ["TreePlan", "supported", "plan", "kinematics", "fwd_position"]
