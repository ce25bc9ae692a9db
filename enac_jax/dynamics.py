"""Rigid-body dynamics of a MuJoCo kinematic tree in pure JAX.

This module gives the terms of the joint-space equation of motion used by the
computed-torque controller, the paper's eq. (1)::

    P + J(q)^T F = H(q) q'' + h(q, q')

with ``H`` the joint-space inertia (mass) matrix and ``h`` the bias vector
(gravity + Coriolis/centrifugal terms). The algorithms are Featherstone's
(R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008):

* :func:`mass_matrix` -- the composite rigid-body algorithm (CRBA, ch. 6.2),
* :func:`bias_forces` -- the recursive Newton-Euler algorithm (RNEA, ch. 5.3)
  run with zero joint acceleration,
* :func:`inverse_dynamics` -- one RNEA pass with the given acceleration,
  ``H q'' + h``, without forming ``H``,
* :func:`point_jacobian` -- the translational Jacobian of a body-fixed point.

Conventions are MuJoCo's, so that the results equal ``mj_fullM`` (``qM``),
``qfrc_bias``, ``mj_rne(flg_acc=1) + armature * qacc`` and ``mj_jac``:

* quaternions are w-first; the free joint has ``qpos = (pos(3), quat(4))`` and
  ``qvel = (linear velocity of the body origin in the WORLD frame (3),
  angular velocity in the BODY frame (3))``; a ball joint has
  ``qvel = angular velocity in the child body's local frame``;
* hinge and slide axes (``jnt_axis``) and anchors (``jnt_pos``) are given in
  the body frame; hinge/slide displacements are measured from ``qpos0``
  (the ``ref`` attribute); several joints in one body are composed in order;
* the body frame (``xpos``/``xmat``) differs from the inertial frame
  (``body_ipos``/``body_iquat``, principal inertia ``body_inertia``);
* ``dof_armature`` is added to the diagonal of ``H`` and, times ``q''``, to the
  inverse dynamics; passive forces (damping, springs, gravity compensation) are
  *not* part of ``h`` (MuJoCo puts them in ``qfrc_passive``).

Spatial vectors are Plücker coordinates expressed in the world frame at the
world origin: a motion vector is ``(angular(3), linear velocity of the point at
the origin(3))`` and a force vector ``(moment about the origin(3), force(3))``.
Each degree of freedom has a world-frame motion axis ``S_j`` (MuJoCo's
``cdof``, up to the choice of reference point, which does not change any of the
results) and, as in MuJoCo's ``mj_comVel``, its rate
``dS_j/dt = v_before(j) x S_j`` where ``v_before`` is the spatial velocity of the
frame the joint hangs from (the three rotational dofs of a ball/free joint
share the velocity before that joint; the free joint's translations have zero
rate).

Implementation: forward kinematics is one :func:`jax.lax.scan` over the depth
of the tree (all bodies of one depth at once, their k-th joints together), and
the CRBA/RNEA sums over subtrees and paths are products with static 0/1
ancestor masks, so the traced graph (and XLA compile time) does not grow with
the number of bodies. MuJoCo takes a ball (or free) joint's rotation axes from
the body's final frame; it forbids any rotation after a ball joint in the same
body, so that is also the frame right after the ball rotation.

All functions are pure, take the (static-structure) model as their first
argument and work under :func:`jax.jit` and :func:`jax.vmap` (over states, and
over models sharing one structure, e.g. a batch of :func:`perturbed` models). Array leaves of
:class:`RigidBodyModel` are stored as numpy float64 and cast to the dtype of
``qpos`` inside every function, so the same model serves float32 and float64
(``with jax.enable_x64(True):``) computations.
"""

from __future__ import annotations

import functools
from typing import Any

import jax.numpy as jnp
import numpy as np
from jax import lax
from flax import struct

__all__ = [
    "RigidBodyModel",
    "mass_matrix",
    "bias_forces",
    "inverse_dynamics",
    "point_jacobian",
    "forward_kinematics",
    "body_frame",
    "perturbed",
    "inertial_errors",
    "JNT_FREE",
    "JNT_BALL",
    "JNT_SLIDE",
    "JNT_HINGE",
]

# MuJoCo's mjtJoint values.
JNT_FREE, JNT_BALL, JNT_SLIDE, JNT_HINGE = 0, 1, 2, 3
_JNT_NQ = {JNT_FREE: 7, JNT_BALL: 4, JNT_SLIDE: 1, JNT_HINGE: 1}
_JNT_NV = {JNT_FREE: 6, JNT_BALL: 3, JNT_SLIDE: 1, JNT_HINGE: 1}


# --------------------------------------------------------------------------- model


@struct.dataclass
class RigidBodyModel:
    """Kinematic tree and inertial parameters of a MuJoCo model.

    Static (hashable, ``pytree_node=False``) fields describe the tree; the
    remaining fields are array leaves (numpy float64 by default). Body 0 is the
    world body. Build it with :meth:`from_mujoco`.
    """

    # ---- array leaves (per body / joint / dof)
    body_pos: Any  # (nbody, 3) body frame offset in parent frame
    body_quat: Any  # (nbody, 4) body frame orientation in parent frame (w-first)
    body_ipos: Any  # (nbody, 3) centre of mass in body frame
    body_iquat: Any  # (nbody, 4) principal inertia frame in body frame
    body_mass: Any  # (nbody,)
    body_inertia: Any  # (nbody, 3) principal moments of inertia about the COM
    jnt_axis: Any  # (njnt, 3) hinge/slide axis in body frame
    jnt_pos: Any  # (njnt, 3) joint anchor in body frame
    qpos0: Any  # (nq,) reference configuration (hinge/slide zero)
    dof_armature: Any  # (nv,)
    gravity: Any  # (3,)

    # ---- static structure
    body_parent: tuple = struct.field(pytree_node=False, default=())
    jnt_type: tuple = struct.field(pytree_node=False, default=())
    jnt_body: tuple = struct.field(pytree_node=False, default=())
    jnt_qposadr: tuple = struct.field(pytree_node=False, default=())
    jnt_dofadr: tuple = struct.field(pytree_node=False, default=())
    dof_body: tuple = struct.field(pytree_node=False, default=())
    nq: int = struct.field(pytree_node=False, default=0)
    nv: int = struct.field(pytree_node=False, default=0)
    body_names: tuple = struct.field(pytree_node=False, default=())

    @property
    def nbody(self) -> int:
        return len(self.body_parent)

    @property
    def njnt(self) -> int:
        return len(self.jnt_type)

    @classmethod
    def from_mujoco(cls, mj_model) -> "RigidBodyModel":
        """Extract the tree and inertial parameters from a ``mujoco.MjModel``.

        Supports free, ball, slide and hinge joints, any number of joints per
        body (a free joint must be alone in its body, as MuJoCo requires) and
        welded bodies without joints. Mocap bodies are treated as fixed at their
        model pose; gravity is zeroed if MuJoCo's gravity disable flag is set.
        """
        m = mj_model
        f64 = lambda x: np.array(x, dtype=np.float64, copy=True)  # noqa: E731
        nbody, njnt = int(m.nbody), int(m.njnt)
        jnt_type = tuple(int(t) for t in m.jnt_type)
        for t in jnt_type:
            if t not in _JNT_NQ:
                raise ValueError(f"unsupported joint type {t}")
        jnt_body = tuple(int(b) for b in m.jnt_bodyid)
        for j, t in enumerate(jnt_type):
            if t == JNT_FREE and int(m.body_jntnum[jnt_body[j]]) != 1:
                raise ValueError("a free joint must be the only joint of its body")
        gravity = f64(m.opt.gravity)
        if int(m.opt.disableflags) & int(_mj_disable_gravity()):
            gravity[:] = 0.0
        names = [m.body(i).name for i in range(nbody)]
        return cls(
            body_pos=f64(m.body_pos).reshape(nbody, 3),
            body_quat=f64(m.body_quat).reshape(nbody, 4),
            body_ipos=f64(m.body_ipos).reshape(nbody, 3),
            body_iquat=f64(m.body_iquat).reshape(nbody, 4),
            body_mass=f64(m.body_mass).reshape(nbody),
            body_inertia=f64(m.body_inertia).reshape(nbody, 3),
            jnt_axis=f64(m.jnt_axis).reshape(njnt, 3),
            jnt_pos=f64(m.jnt_pos).reshape(njnt, 3),
            qpos0=f64(m.qpos0).reshape(int(m.nq)),
            dof_armature=f64(m.dof_armature).reshape(int(m.nv)),
            gravity=gravity,
            body_parent=tuple(int(p) for p in m.body_parentid),
            jnt_type=jnt_type,
            jnt_body=jnt_body,
            jnt_qposadr=tuple(int(a) for a in m.jnt_qposadr),
            jnt_dofadr=tuple(int(a) for a in m.jnt_dofadr),
            dof_body=tuple(int(b) for b in m.dof_bodyid),
            nq=int(m.nq),
            nv=int(m.nv),
            body_names=tuple(names),
        )

    def astype(self, dtype) -> "RigidBodyModel":
        """Return a copy whose array leaves are ``jnp`` arrays of ``dtype``."""
        leaves = {
            k: jnp.asarray(getattr(self, k), dtype=dtype) for k in _ARRAY_FIELDS
        }
        return self.replace(**leaves)

    def body_id(self, name: str) -> int:
        """Index of the body called ``name``."""
        return self.body_names.index(name)


_ARRAY_FIELDS = (
    "body_pos",
    "body_quat",
    "body_ipos",
    "body_iquat",
    "body_mass",
    "body_inertia",
    "jnt_axis",
    "jnt_pos",
    "qpos0",
    "dof_armature",
    "gravity",
)


def _mj_disable_gravity():
    import mujoco

    return mujoco.mjtDisableBit.mjDSBL_GRAVITY


# ----------------------------------------------------------------- static structure


@functools.lru_cache(maxsize=64)
def _structure(body_parent, jnt_type, jnt_body, jnt_qposadr, jnt_dofadr, dof_body):
    """Static description of the tree (numpy), cached per structure.

    Holds 0/1 ancestor masks used to vectorise the CRBA/RNEA sums, and a
    level-by-level forward-kinematics plan (bodies of equal depth are
    processed together, their k-th joints together, as one lax.scan step per
    depth), so that the traced graph grows with the number of joints per body
    only, not with the number of bodies or the depth.
    """
    nbody, nv, njnt = len(body_parent), len(dof_body), len(jnt_type)
    # anc[b, a]: a is an ancestor of b or b itself (world included)
    anc = np.zeros((nbody, nbody), dtype=bool)
    depth = np.zeros(nbody, dtype=np.int64)
    for b in range(nbody):
        a = b
        while True:
            anc[b, a] = True
            if a == 0:
                break
            a = body_parent[a]
            depth[b] += 1
    dof_body_arr = np.asarray(dof_body, dtype=np.int32).reshape(nv)
    # body_dof[b, j]: dof j moves body b
    body_dof = anc[:, dof_body_arr]
    # m_mask[k, j]: dof k's body is an ancestor-or-self of dof j's body
    m_mask = anc[dof_body_arr][:, dof_body_arr].T
    # first dof of the "group" of each dof: a group is a hinge/slide dof, the
    # three rotations of a ball joint, or the three translations / three
    # rotations of a free joint.
    group_start = np.arange(nv)
    zero_rate = np.zeros(nv, dtype=bool)  # free-joint translations: dS/dt = 0
    # per-dof motion-axis recipe: kind 0 free translation along world axis k,
    # 1 rotation about the body's local axis k (ball/free), 2 hinge, 3 slide
    dof_kind = np.zeros(nv, dtype=np.int32)
    dof_k = np.zeros(nv, dtype=np.int32)
    dof_jnt = np.zeros(nv, dtype=np.int32)
    for j, t in enumerate(jnt_type):
        a = jnt_dofadr[j]
        n = _JNT_NV[t]
        dof_jnt[a : a + n] = j
        if t == JNT_FREE:
            group_start[a : a + 3] = a
            group_start[a + 3 : a + 6] = a + 3
            zero_rate[a : a + 3] = True
            dof_kind[a : a + 3] = 0
            dof_kind[a + 3 : a + 6] = 1
            dof_k[a : a + 6] = [0, 1, 2, 0, 1, 2]
        elif t == JNT_BALL:
            group_start[a : a + 3] = a
            dof_kind[a : a + 3] = 1
            dof_k[a : a + 3] = [0, 1, 2]
        elif t == JNT_HINGE:
            dof_kind[a] = 2
        else:
            dof_kind[a] = 3
    # before[j, k]: dof k is on the path from the world to the frame that dof
    # j's group hangs from (strict ancestors' dofs plus earlier dofs in the body)
    same = dof_body_arr[:, None] == dof_body_arr[None, :]
    strict_anc = anc[dof_body_arr][:, dof_body_arr] & ~same
    before = strict_anc | (same & (np.arange(nv)[None, :] < group_start[:, None]))
    before[zero_rate, :] = False

    # ---- level-by-level kinematics plan, padded to a (depth, width) grid so
    # that one lax.scan step processes all bodies of one depth: row i of level
    # L is body plan_body[L-1, i]; its k-th joint is plan_jid[L-1, k, i].
    body_jnts = [[] for _ in range(nbody)]
    for j, b in enumerate(jnt_body):
        body_jnts[b].append(j)
    is_free_body = [
        len(body_jnts[b]) == 1 and jnt_type[body_jnts[b][0]] == JNT_FREE for b in range(nbody)
    ]
    D = int(depth.max())
    levels = [[b for b in range(nbody) if depth[b] == lev] for lev in range(1, D + 1)]
    W = max([1] + [len(lv) for lv in levels])
    S = max([1] + [len(body_jnts[b]) for b in range(nbody) if not is_free_body[b]])
    nq = int(sum(_JNT_NQ[t] for t in jnt_type))
    plan_body = np.zeros((D, W), np.int32)  # padding: world body (identity pose)
    plan_parent = np.zeros((D, W), np.int32)  # row of the parent in the previous level
    plan_free = np.zeros((D, W), bool)
    plan_free_qadr = np.full((D, W), nq, np.int32)  # padding: zeros appended to qpos
    plan_jid = np.full((D, S, W), njnt, np.int32)  # padding: a zero joint row
    plan_type = np.full((D, S, W), -1, np.int32)
    plan_qadr = np.full((D, S, W), nq, np.int32)
    body_row = np.zeros(nbody, np.int32)  # row in (1 + D) * W stacked body outputs
    jnt_row = np.zeros(njnt, np.int32)  # row in D * (S + 1) * W stacked joint outputs
    prev_row = {0: 0}
    for L, bodies in enumerate(levels):
        row = {}
        for i, b in enumerate(bodies):
            row[b] = i
            body_row[b] = (L + 1) * W + i
            plan_body[L, i] = b
            plan_parent[L, i] = prev_row[body_parent[b]]
            if is_free_body[b]:
                j = body_jnts[b][0]
                plan_free[L, i] = True
                plan_free_qadr[L, i] = jnt_qposadr[j]
                jnt_row[j] = (L * (S + 1) + S) * W + i
            else:
                for k, j in enumerate(body_jnts[b]):
                    plan_jid[L, k, i] = j
                    plan_type[L, k, i] = jnt_type[j]
                    plan_qadr[L, k, i] = jnt_qposadr[j]
                    jnt_row[j] = (L * (S + 1) + k) * W + i
        prev_row = row
    plan = dict(
        body=plan_body,
        parent=plan_parent,
        free=plan_free,
        free_qadr=plan_free_qadr,
        jid=plan_jid,
        type=plan_type,
        qadr=plan_qadr,
    )
    return dict(
        anc=anc,
        subtree=anc.T.copy(),  # subtree[a, b]: b is in the subtree of a
        body_dof=body_dof,
        m_mask=m_mask,
        before=before,
        dof_kind=dof_kind,
        dof_k=dof_k,
        dof_jnt=dof_jnt,
        plan=plan,
        depth=D,
        width=W,
        slots=S,
        body_row=body_row,
        jnt_row=jnt_row,
    )


def _struct_of(rb: RigidBodyModel):
    return _structure(
        rb.body_parent,
        rb.jnt_type,
        rb.jnt_body,
        rb.jnt_qposadr,
        rb.jnt_dofadr,
        rb.dof_body,
    )


# ------------------------------------------------------------------ small algebra


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


def _cross(a, b):
    """Batched 3-vector cross product as one contraction (keeps the traced
    graph small, which matters for XLA compile time)."""
    eps = jnp.asarray(_LEVI_CIVITA, dtype=jnp.result_type(a, b))
    return jnp.sum(eps * a[..., None, :, None] * b[..., None, None, :], axis=(-2, -1))


def _quat_mul_tensor():
    # (a * b)_i = sum_jk T[i, j, k] a_j b_k for w-first Hamilton products
    T = np.zeros((4, 4, 4))
    e = np.eye(4)
    for j in range(4):
        for k in range(4):
            aw, ax, ay, az = e[j]
            bw, bx, by, bz = e[k]
            T[:, j, k] = [
                aw * bw - ax * bx - ay * by - az * bz,
                aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw,
            ]
    return T


def _quat_mat_tensor():
    # R(q)_ij = sum_ab T[i, j, a, b] q_a q_b for a unit w-first quaternion
    T = np.zeros((3, 3, 4, 4))
    w, x, y, z = range(4)
    terms = {
        (0, 0): [(1, w, w), (1, x, x), (-1, y, y), (-1, z, z)],
        (1, 1): [(1, w, w), (-1, x, x), (1, y, y), (-1, z, z)],
        (2, 2): [(1, w, w), (-1, x, x), (-1, y, y), (1, z, z)],
        (0, 1): [(2, x, y), (-2, w, z)],
        (1, 0): [(2, x, y), (2, w, z)],
        (0, 2): [(2, x, z), (2, w, y)],
        (2, 0): [(2, x, z), (-2, w, y)],
        (1, 2): [(2, y, z), (-2, w, x)],
        (2, 1): [(2, y, z), (2, w, x)],
    }
    for (i, j), ts in terms.items():
        for c, a, b in ts:
            T[i, j, a, b] += 0.5 * c
            T[i, j, b, a] += 0.5 * c
    return T


_QMUL = _quat_mul_tensor()
_QMAT = _quat_mat_tensor()


def _dot(a, b):
    """Matrix product at full float precision (no TF32/bf16 passes on GPU)."""
    return jnp.matmul(a, b, precision=lax.Precision.HIGHEST)


def _mv(R, v):
    """Batched matrix-vector product as multiply-and-reduce: tiny 3x3
    contractions compile far faster this way than as dot_general."""
    return jnp.sum(R * v[..., None, :], axis=-1)


def _mm(A, B):
    """Batched 3x3 matrix product as multiply-and-reduce."""
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def _quat_mul(a, b):
    """Hamilton product of w-first quaternions (batched over leading axes)."""
    T = jnp.asarray(_QMUL, dtype=jnp.result_type(a, b))
    return jnp.sum(T * a[..., None, :, None] * b[..., None, None, :], axis=(-2, -1))


def _quat_to_mat(q):
    """Rotation matrix of unit w-first quaternion(s) (batched)."""
    T = jnp.asarray(_QMAT, dtype=q.dtype)
    return jnp.sum(T * q[..., None, None, :, None] * q[..., None, None, None, :], axis=(-2, -1))


def _quat_rot(q, v):
    """Rotate vectors ``v`` by unit quaternions ``q`` (batched)."""
    return _mv(_quat_to_mat(q), v)


def _normalize(q):
    """Unit quaternion(s) along the last axis (a zero input stays zero, so that
    masked-out padding rows cannot produce NaNs)."""
    n = jnp.sqrt(jnp.sum(q * q, axis=-1, keepdims=True))
    tiny = jnp.asarray(np.finfo(np.float32).tiny, q.dtype)
    return q / jnp.maximum(n, tiny)


def _cross_motion(v, m):
    """Spatial motion cross product ``v x m`` (batched over leading axes)."""
    w, u = v[..., :3], v[..., 3:]
    mw, mu = m[..., :3], m[..., 3:]
    return jnp.concatenate(
        [_cross(w, mw), _cross(w, mu) + _cross(u, mw)], axis=-1
    )


def _cross_force(v, f):
    """Spatial force cross product ``v x* f`` (batched over leading axes)."""
    w, u = v[..., :3], v[..., 3:]
    n, fl = f[..., :3], f[..., 3:]
    return jnp.concatenate(
        [_cross(w, n) + _cross(u, fl), _cross(w, fl)], axis=-1
    )


def _inert_mul(mass, h, J, v):
    """Spatial inertia (mass, first moment h = m c, rotational inertia J about
    the origin) times motion vector ``v``; batched over leading axes."""
    w, u = v[..., :3], v[..., 3:]
    ang = _mv(J, w) + _cross(h, u)
    lin = mass[..., None] * u - _cross(h, w)
    return jnp.concatenate([ang, lin], axis=-1)


def _dtype_of(x):
    dt = jnp.asarray(x).dtype
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.result_type(float)


def _cast(rb: RigidBodyModel, dtype):
    return {k: jnp.asarray(getattr(rb, k), dtype=dtype) for k in _ARRAY_FIELDS}


# ------------------------------------------------------------------- kinematics


def _kinematics(rb: RigidBodyModel, qpos, p):
    """Forward kinematics (MuJoCo's ``mj_kinematics``) and dof motion axes
    (MuJoCo's ``cdof`` from ``mj_comPos``, here about the world origin).

    Returns body ``xpos`` (nbody, 3), ``xmat`` (nbody, 3, 3) and the motion
    axes ``S`` (nv, 6). Bodies of one depth are processed together; within a
    body the joints are applied in order: a slide moves the frame along its
    axis by ``q - qpos0``, a hinge (by ``q - qpos0``) or ball rotates it about
    the joint anchor; a free joint sets the body pose from ``qpos`` directly.
    """
    dtype = qpos.dtype
    st = _struct_of(rb)
    D, W, S = st["depth"], st["width"], st["slots"]
    # zero rows appended so that padded plan entries index valid, inert data
    qpos_x = jnp.concatenate([qpos, jnp.zeros(7, dtype)])
    qpos0_x = jnp.concatenate([p["qpos0"], jnp.zeros(7, dtype)])
    jnt_axis = jnp.concatenate([p["jnt_axis"], jnp.zeros((1, 3), dtype)])
    jnt_pos = jnp.concatenate([p["jnt_pos"], jnp.zeros((1, 3), dtype)])
    body_pos = p["body_pos"]
    body_rot = _quat_to_mat(p["body_quat"])  # (nbody, 3, 3) frame in parent

    def level(carry, x):
        pos_prev, R_prev = carry
        Rp = R_prev[x["parent"]]
        pos = pos_prev[x["parent"]] + _mv(Rp, body_pos[x["body"]])
        R = _mm(Rp, body_rot[x["body"]])
        axes, anchors = [], []
        for k in range(S):  # k-th joint of every body of this level
            jt, qa = x["type"][k], x["qadr"][k]
            ja, jp = jnt_axis[x["jid"][k]], jnt_pos[x["jid"][k]]
            xaxis = _mv(R, ja)
            xanchor = _mv(R, jp) + pos
            axes.append(xaxis)
            anchors.append(xanchor)
            is_slide = (jt == JNT_SLIDE)[:, None]
            is_ball = (jt == JNT_BALL)[:, None]
            is_rot = (jt == JNT_HINGE) | (jt == JNT_BALL)
            dq = (qpos_x[qa] - qpos0_x[qa])[:, None]
            half = 0.5 * dq
            qloc_hinge = jnp.concatenate([jnp.cos(half), jnp.sin(half) * ja], axis=-1)
            qloc_ball = _normalize(qpos_x[qa[:, None] + jnp.arange(4)])
            qloc = jnp.where(is_ball, qloc_ball, qloc_hinge)
            R_rot = _mm(R, _quat_to_mat(qloc))
            pos_rot = xanchor - _mv(R_rot, jp)  # rotation about the anchor
            pos = jnp.where(is_slide, pos + xaxis * dq, jnp.where(is_rot[:, None], pos_rot, pos))
            R = jnp.where(is_rot[:, None, None], R_rot, R)
        # free joint: pose straight from qpos
        qf = qpos_x[x["free_qadr"][:, None] + jnp.arange(7)]
        pos = jnp.where(x["free"][:, None], qf[:, :3], pos)
        R = jnp.where(x["free"][:, None, None], _quat_to_mat(_normalize(qf[:, 3:])), R)
        axes.append(jnp.zeros_like(pos))  # free joint: axis unused
        anchors.append(pos)  # free joint: anchor = body origin
        return (pos, R), (pos, R, jnp.stack(axes), jnp.stack(anchors))

    pos0 = jnp.zeros((W, 3), dtype)
    R0 = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (W, 3, 3))
    if D > 0:
        _, (pos_l, R_l, axis_l, anchor_l) = lax.scan(level, (pos0, R0), st["plan"])
        pos_all = jnp.concatenate([pos0, pos_l.reshape(D * W, 3)])
        R_all = jnp.concatenate([R0, R_l.reshape(D * W, 3, 3)])
        axis_all = axis_l.reshape(-1, 3)
        anchor_all = anchor_l.reshape(-1, 3)
    else:
        pos_all, R_all = pos0, R0
        axis_all = anchor_all = jnp.zeros((1, 3), dtype)
    xpos = pos_all[st["body_row"]]
    xmat = R_all[st["body_row"]]
    if rb.nv == 0:
        return xpos, xmat, jnp.zeros((0, 6), dtype)

    # dof motion axes, world frame at the origin: S = (w, anchor x w) for a
    # rotation about an axis w through `anchor`, S = (0, e) for a translation.
    rows = st["jnt_row"][st["dof_jnt"]]
    kind, k = st["dof_kind"], st["dof_k"]
    db = np.asarray(rb.dof_body, dtype=np.int32)
    jaxis = axis_all[rows]  # (nv, 3) hinge/slide world axis
    janchor = anchor_all[rows]  # (nv, 3) joint anchor
    body_axis = xmat[db, :, k]  # (nv, 3): local axis k of the (final) body frame
    w = jnp.where((kind == 1)[:, None], body_axis, jaxis)
    rot = ((kind == 1) | (kind == 2))[:, None]
    e_k = jnp.asarray(np.eye(3)[k], dtype)
    lin = jnp.where(rot, _cross(janchor, w), jnp.where((kind == 3)[:, None], jaxis, e_k))
    ang = jnp.where(rot, w, jnp.zeros_like(w))
    S = jnp.concatenate([ang, lin], axis=-1)
    return xpos, xmat, S


def _body_inertias(xpos, xmat, p):
    """Per-body spatial inertia at the world origin: (mass, h = m c, J)."""
    ximat = _mm(xmat, _quat_to_mat(p["body_iquat"]))
    c = xpos + _mv(xmat, p["body_ipos"])  # xipos
    m = p["body_mass"]
    Ic = _mm(ximat * p["body_inertia"][:, None, :], jnp.swapaxes(ximat, -1, -2))
    eye = jnp.eye(3, dtype=xpos.dtype)
    J = Ic + m[:, None, None] * (
        jnp.sum(c * c, -1)[:, None, None] * eye - c[:, :, None] * c[:, None, :]
    )
    # the world body carries no inertia
    keep = jnp.asarray(np.arange(len(m)) > 0, dtype=xpos.dtype)
    return m * keep, (m * keep)[:, None] * c, J * keep[:, None, None]


def forward_kinematics(rb: RigidBodyModel, qpos):
    """Body frames in the world: ``(xpos (nbody, 3), xmat (nbody, 3, 3))``,
    equal to MuJoCo's ``d.xpos`` / ``d.xmat`` after ``mj_kinematics``."""
    qpos = jnp.asarray(qpos)
    dtype = _dtype_of(qpos)
    qpos = qpos.astype(dtype)
    xpos, xmat, _ = _kinematics(rb, qpos, _cast(rb, dtype))
    return xpos, xmat


def body_frame(rb: RigidBodyModel, qpos, body: int):
    """The world frame of one body, ``(xpos (3,), xmat (3, 3))``: :func:`forward_kinematics`'s
    row ``body``, computed along the path from the world to that body only.

    The path is static, so the traced graph is a few products per joint on it (a leg's sole:
    the free joint and six hinges), where the whole tree's scan is a program of its own
    (~60 fusions on the CPU, once per batch)."""
    qpos = jnp.asarray(qpos)
    dtype = _dtype_of(qpos)
    qpos = qpos.astype(dtype)
    p = _cast(rb, dtype)
    path, b = [], int(body)
    while b > 0:
        path.append(b)
        b = rb.body_parent[b]
    joints = {}
    for j, jb in enumerate(rb.jnt_body):
        joints.setdefault(jb, []).append(j)
    pos, R = jnp.zeros(3, dtype), jnp.eye(3, dtype=dtype)
    for b in reversed(path):
        pos = pos + _mv(R, p["body_pos"][b])
        R = _mm(R, _quat_to_mat(p["body_quat"][b]))
        for j in joints.get(b, ()):
            t, qa = rb.jnt_type[j], rb.jnt_qposadr[j]
            axis, anchor = p["jnt_axis"][j], p["jnt_pos"][j]
            if t == JNT_FREE:
                pos, R = qpos[qa:qa + 3], _quat_to_mat(_normalize(qpos[qa + 3:qa + 7]))
            elif t == JNT_SLIDE:
                pos = pos + _mv(R, axis) * (qpos[qa] - p["qpos0"][qa])
            else:                 # hinge or ball: a rotation about the anchor
                if t == JNT_BALL:
                    qloc = _normalize(qpos[qa:qa + 4])
                else:
                    half = 0.5 * (qpos[qa] - p["qpos0"][qa])
                    qloc = jnp.concatenate([jnp.cos(half)[None], jnp.sin(half) * axis])
                xanchor = _mv(R, anchor) + pos
                R = _mm(R, _quat_to_mat(qloc))
                pos = xanchor - _mv(R, anchor)
    return pos, R


# ---------------------------------------------------------------------- dynamics


def mass_matrix(rb: RigidBodyModel, qpos):
    """Joint-space inertia matrix ``H(q)`` of eq. (1), shape ``(nv, nv)``.

    Composite rigid-body algorithm (Featherstone 2008, sec. 6.2; MuJoCo's
    ``mj_crb``): with ``I^c_i`` the spatial inertia of the subtree rooted at
    body ``i`` and ``S_j`` the world-frame motion axis of dof ``j``,
    ``H[k, j] = S_k . (I^c_{body(j)} S_j)`` when dof ``k`` is on the path of dof
    ``j`` (zero otherwise), plus ``dof_armature`` on the diagonal. Equals
    MuJoCo's dense ``mj_fullM``.
    """
    qpos = jnp.asarray(qpos)
    dtype = _dtype_of(qpos)
    qpos = qpos.astype(dtype)
    p = _cast(rb, dtype)
    st = _struct_of(rb)
    xpos, xmat, S = _kinematics(rb, qpos, p)
    m, h, J = _body_inertias(xpos, xmat, p)
    sub = jnp.asarray(st["subtree"], dtype)
    mc, hc = _dot(sub, m), _dot(sub, h)
    Jc = _dot(sub, J.reshape(-1, 9)).reshape(-1, 3, 3)
    db = np.asarray(rb.dof_body, dtype=np.int32)
    F = _inert_mul(mc[db], hc[db], Jc[db], S)  # (nv, 6): I^c_{body(j)} S_j
    A = _dot(S, F.T)  # A[k, j] = S_k . F_j
    mask = jnp.asarray(st["m_mask"])
    zero = jnp.zeros_like(A)
    H = jnp.where(mask, A, jnp.where(mask.T, A.T, zero))
    H = 0.5 * (H + H.T)
    return H + jnp.diag(p["dof_armature"])


def _rnea(rb: RigidBodyModel, qpos, qvel, qacc):
    """Recursive Newton-Euler (Featherstone 2008, sec. 5.3; MuJoCo's
    ``mj_rne``) in world-origin Plücker coordinates, gravity entered as a base
    acceleration ``-g``. Returns ``(tau (nv,), params)``."""
    qpos = jnp.asarray(qpos)
    dtype = _dtype_of(qpos)
    qpos = qpos.astype(dtype)
    qvel = jnp.asarray(qvel, dtype)
    p = _cast(rb, dtype)
    st = _struct_of(rb)
    xpos, xmat, S = _kinematics(rb, qpos, p)
    m, h, J = _body_inertias(xpos, xmat, p)

    Sv = S * qvel[:, None]  # (nv, 6) per-dof velocity contribution
    body_dof = jnp.asarray(st["body_dof"], dtype)  # (nbody, nv)
    vel = _dot(body_dof, Sv)  # (nbody, 6) body spatial velocities
    v_before = _dot(jnp.asarray(st["before"], dtype), Sv)  # (nv, 6)
    dS_qv = _cross_motion(v_before, Sv)  # (dS_j/dt) qvel_j
    acc_terms = dS_qv if qacc is None else dS_qv + S * jnp.asarray(qacc, dtype)[:, None]
    a0 = jnp.concatenate([jnp.zeros(3, dtype), -p["gravity"]])
    acc = a0[None, :] + _dot(body_dof, acc_terms)  # (nbody, 6)

    f = _inert_mul(m, h, J, acc) + _cross_force(vel, _inert_mul(m, h, J, vel))
    F = _dot(jnp.asarray(st["subtree"], dtype), f)  # subtree force sums
    db = np.asarray(rb.dof_body, dtype=np.int32)
    tau = jnp.sum(S * F[db], axis=-1)
    return tau, p


def bias_forces(rb: RigidBodyModel, qpos, qvel):
    """Bias vector ``h(q, q')`` of eq. (1), shape ``(nv,)``: gravity plus
    Coriolis/centrifugal forces, i.e. RNEA with zero joint acceleration.
    Equals MuJoCo's ``qfrc_bias``."""
    tau, _ = _rnea(rb, qpos, qvel, None)
    return tau


def inverse_dynamics(rb: RigidBodyModel, qpos, qvel, qacc):
    """Generalised force ``H(q) q'' + h(q, q')`` of eq. (1), shape ``(nv,)``,
    from one RNEA pass with acceleration (``H`` is not formed), armature
    included (``+ dof_armature * qacc``). Equals MuJoCo's
    ``mj_rne(flg_acc=1) + dof_armature * qacc``."""
    tau, p = _rnea(rb, qpos, qvel, qacc)
    return tau + p["dof_armature"] * jnp.asarray(qacc, tau.dtype)


def point_jacobian(rb: RigidBodyModel, qpos, body_id, point_local):
    """Translational Jacobian ``(3, nv)`` of the point ``point_local`` (body-frame
    coordinates, relative to the body origin ``xpos``) fixed in body
    ``body_id``: ``d(point_world)/dt = J qvel``. Equals ``mj_jac`` at the
    corresponding world point. ``body_id`` may be a Python int or an integer
    array (it indexes a static mask)."""
    qpos = jnp.asarray(qpos)
    dtype = _dtype_of(qpos)
    qpos = qpos.astype(dtype)
    p = _cast(rb, dtype)
    st = _struct_of(rb)
    xpos, xmat, S = _kinematics(rb, qpos, p)
    point = xpos[body_id] + _mv(xmat[body_id], jnp.asarray(point_local, dtype))
    jac = S[:, 3:] + _cross(S[:, :3], point[None, :])  # (nv, 3)
    mask = jnp.asarray(st["body_dof"])[body_id]
    return jnp.where(mask[:, None], jac, jnp.zeros_like(jac)).T


# ------------------------------------------------------------------ estimation


def inertial_errors(nbody: int, mass_rel: float = 0.0, com_rel: float = 0.0,
                    inertia_rel: float = 0.0, seed: int | None = None):
    """Relative errors (dm, dc, dI), each of shape (nbody,), of an *estimated* model's link
    masses, CoM offsets and inertias; the world body (index 0) gets none.

    ``seed=None``: every body gets +mass_rel, +com_rel, +inertia_rel. An integer ``seed``: each
    body's errors are drawn uniformly in [−rel, +rel] with ``numpy.random.default_rng(seed)``,
    one array of ``nbody`` values per quantity in the order dm, dc, dI (the world's draw is then
    zeroed). The one generator of model errors: :func:`perturbed` and
    :func:`enac_jax.biped.controller.estimated_inertia` both use it, so a seed means the same
    estimated model everywhere.
    """
    if seed is None:
        dm, dc, dI = (np.full(nbody, float(r)) for r in (mass_rel, com_rel, inertia_rel))
    else:
        rng = np.random.default_rng(seed)
        dm, dc, dI = (rng.uniform(-abs(r), abs(r), nbody) for r in (mass_rel, com_rel, inertia_rel))
    for e in (dm, dc, dI):
        e[0] = 0.0
    return dm, dc, dI


def perturbed(
    rb: RigidBodyModel,
    mass_rel: float = 0.0,
    com_rel: float = 0.0,
    inertia_rel: float = 0.0,
    seed: int | None = None,
) -> RigidBodyModel:
    """The *estimated* model used by the computed-torque controller: same tree,
    wrong inertial parameters.

    For every body except the world body (index 0, left untouched):

    * mass ``body_mass *= 1 + dm``,
    * centre-of-mass offset in the body frame ``body_ipos *= 1 + dc``,
    * principal inertia ``body_inertia *= 1 + dI`` (all three moments by the
      same factor, so the triangle inequality is kept).

    With ``seed=None`` the relative errors are applied as given:
    ``dm = mass_rel``, ``dc = com_rel``, ``dI = inertia_rel`` for every body
    (a fixed error of the same sign for all bodies). With an integer ``seed``
    each body's ``dm, dc, dI`` are drawn independently and uniformly from
    ``[-mass_rel, mass_rel]``, ``[-com_rel, com_rel]``,
    ``[-inertia_rel, inertia_rel]`` by :func:`inertial_errors`, the same draws
    as the episode's estimated model, so a seed reproduces the same model.
    Computed host-side with numpy; the result's array leaves are numpy float64.
    """
    mass = np.array(rb.body_mass, dtype=np.float64, copy=True)
    ipos = np.array(rb.body_ipos, dtype=np.float64, copy=True)
    inertia = np.array(rb.body_inertia, dtype=np.float64, copy=True)
    dm, dc, dI = (e[1:] for e in inertial_errors(rb.nbody, mass_rel, com_rel, inertia_rel, seed))
    if np.any(dm <= -1.0) or np.any(dI <= -1.0):
        raise ValueError("relative mass/inertia errors must be > -1")
    mass[1:] *= 1.0 + dm
    ipos[1:] *= (1.0 + dc)[:, None]
    inertia[1:] *= (1.0 + dI)[:, None]
    return rb.replace(body_mass=mass, body_ipos=ipos, body_inertia=inertia)
