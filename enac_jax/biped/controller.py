"""Computed-torque controller P1 of eq. (3) on the *estimated* model.

    P1 = Ĥ(q) a* + ĥ(q, q̇) − Ĵᵀ(q) F,   a* = q̈0 + Kv (q̇0 − q̇) + Kp (q0 ⊖ q)

(the paper prints Kv(q̇ − q̇0) + Kp(q − q0), which destabilises with positive gains; we use the
stabilising sign). q0 ⊖ q is the joint difference, and for the floating base the position
difference and the rotation vector of q⁻¹ ⊗ q0 in the body frame (MuJoCo's free-joint convention).

Two forms, ``controller.form``:

* ``paper``: eq. (3) literally on the actuated rows S: τ = S(Ĥa* + ĥ − ĴᵀF), with F the measured
  contact forces of the previous physics step (ĴᵀF = MJX's qfrc_constraint: the estimated model
  differs only in inertial parameters, so Ĵ = J).
* ``projected`` (default): the constraint-consistent floating-base inverse dynamics (Aghili 2005;
  Mistry & Righetti 2011): with Jc the 6-row Jacobians of the soles in contact and
  P = I − Jc⁺Jc, τ = argmin ‖P(Sᵀτ − Ĥa* − ĥ)‖² + ε‖τ‖², i.e. (S P Sᵀ + εI) τ = S P (Ĥa* + ĥ).
  The unactuated base rows are not dropped but satisfied through the contact forces.

Hot loop: Ĥa* + ĥ is one recursive Newton-Euler pass of the estimated model with acceleration a*
(MuJoCo's ``mj_rne`` with ``flg_acc``); no mass matrix is formed. It reuses the kinematics MJX has
already computed for the true model (body poses are the same; only xipos moves with the
estimated CoM), and forms only the estimated link inertias (cinert): see :func:`estimated_rne`.
Only public ``mjx.Data`` fields and public ``mjx`` functions are used.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from ..dynamics import inertial_errors

from .robot import RobotSpec


# --------------------------------------------------------------------------- estimated model
@struct.dataclass
class EstimatedInertia:
    """The inertial parameters of the *estimated* model (the paper's Ĥ, ĥ of §3.1): link masses
    (nbody,), CoM offsets in the body frames (nbody, 3), principal inertias (nbody, 3). The
    estimated model is the true one with these three arrays replaced (same tree, same
    kinematics), so a model error is a value, and a batch of them vmaps."""
    mass: jax.Array
    ipos: jax.Array
    inertia: jax.Array

    def apply(self, mx):
        """The estimated MJX model: ``mx`` with these inertial parameters."""
        return mx.replace(body_mass=self.mass, body_ipos=self.ipos, body_inertia=self.inertia)

    def to_mujoco(self, m: mujoco.MjModel) -> mujoco.MjModel:
        """A copy of the MuJoCo model ``m`` carrying these parameters (for MuJoCo C)."""
        mh = copy.deepcopy(m)
        mh.body_mass[:] = np.asarray(self.mass, np.float64)
        mh.body_ipos[:] = np.asarray(self.ipos, np.float64)
        mh.body_inertia[:] = np.asarray(self.inertia, np.float64)
        return mh


def estimated_inertia(m: mujoco.MjModel, mass_rel=0.0, com_rel=0.0, inertia_rel=0.0,
                      seed: int | None = None, dtype=jnp.float32) -> EstimatedInertia:
    """Link masses, CoM offsets and inertias of ``m`` off by relative errors
    (:func:`enac_jax.dynamics.inertial_errors`: fixed with ``seed=None``, else drawn per link in
    [−rel, +rel]); the world body is untouched."""
    dm, dc, di = inertial_errors(m.nbody, mass_rel, com_rel, inertia_rel, seed)
    return perturbed_inertia(m, dm, dc, di, dtype)


def perturbed_inertia(m: mujoco.MjModel, dm, dc, di, dtype=jnp.float32) -> EstimatedInertia:
    """The inertial parameters of ``m`` with relative errors dm, dc, di (nbody,) on the link
    masses, CoM offsets and inertias (numpy: computed in float64, then cast; or traced JAX
    arrays)."""
    if any(isinstance(v, jax.Array) for v in (dm, dc, di)):   # traced values are jax.Arrays too
        cast = lambda a: jnp.asarray(a, dtype)
    else:   # numpy: cast on the host and transfer (jnp.asarray would compile a convert)
        cast = lambda a: jax.device_put(np.asarray(a, dtype))
    return EstimatedInertia(mass=cast(m.body_mass * (1 + dm)),
                            ipos=cast(m.body_ipos * (1 + dc)[:, None]),
                            inertia=cast(m.body_inertia * (1 + di)[:, None]))


# --------------------------------------------------------------------------- gains
@dataclass(frozen=True)
class Gains:
    kp: np.ndarray   # (nv,)
    kv: np.ndarray   # (nv,)


def make_gains(spec: RobotSpec, gcfg) -> Gains:
    """Diagonal Kp, Kv (acceleration units) per joint group: Kp = wn², Kv = 2ζ wn."""
    wn = np.full(spec.nv, gcfg.base_wn)
    for i, grp in enumerate(spec.groups):
        wn[spec.joint_dof[i]] = getattr(gcfg, f"{grp}_wn")
    return Gains(kp=wn ** 2, kv=2 * gcfg.zeta * wn)


def _quat_mul(u, v):
    """Hamilton product u ⊗ v of quaternions (w, x, y, z)."""
    return jnp.array([
        u[0] * v[0] - u[1] * v[1] - u[2] * v[2] - u[3] * v[3],
        u[0] * v[1] + u[1] * v[0] + u[2] * v[3] - u[3] * v[2],
        u[0] * v[2] - u[1] * v[3] + u[2] * v[0] + u[3] * v[1],
        u[0] * v[3] + u[1] * v[2] - u[2] * v[1] + u[3] * v[0],
    ])


def _quat_conj(q):
    """q⁻¹ of a unit quaternion."""
    return q * jnp.array([1, -1, -1, -1], q.dtype)


def _quat_err_body(q, q0):
    """Rotation vector r (body frame of q) with q ⊗ exp(r) = q0."""
    dq = _quat_mul(_quat_conj(q), q0)
    dq = jnp.where(dq[0] < 0, -dq, dq)
    v = dq[1:]
    s = jnp.linalg.norm(v)
    ang = 2 * jnp.arctan2(s, dq[0])
    return jnp.where(s > 1e-12, v * (ang / jnp.maximum(s, 1e-12)), 2 * v)


def position_error(spec: RobotSpec, qpos, q0):
    """q0 ⊖ q in velocity coordinates (nv,): base position, base rotation vector, joints."""
    base = jnp.concatenate([q0[0:3] - qpos[0:3], _quat_err_body(qpos[3:7], q0[3:7])])
    joints = q0[7:] - qpos[7:]
    return jnp.concatenate([base, joints])


def desired_acceleration(spec, gains, qpos, qvel, q0, dq0, ddq0):
    """a* = q̈0 + Kv(q̇0 − q̇) + Kp(q0 ⊖ q) (stabilising sign)."""
    return ddq0 + gains.kv * (dq0 - qvel) + gains.kp * position_error(spec, qpos, q0)


# --------------------------------------------------------------------------- the hot path
def _inert_com(inert, ximat, off, mass):
    """MuJoCo's cinert of one body: (triu of the rotational inertia about the frame point,
    mass × offset, mass), the body's inertia moved to a frame at ``off`` from its CoM."""
    h = jnp.cross(off, -jnp.eye(3, dtype=off.dtype))
    I = (ximat * inert) @ ximat.T + (h @ h.T) * mass
    return jnp.concatenate([I[jnp.array([0, 1, 2, 0, 0, 1]), jnp.array([0, 1, 2, 1, 2, 2])],
                            off * mass, mass[None]])


def _tree_levels(parent):
    """The bodies by depth in the tree (world first), each level in body order."""
    depth = np.zeros(len(parent), int)
    for b in range(1, len(parent)):
        depth[b] = depth[parent[b]] + 1
    return [np.nonzero(depth == k)[0] for k in range(depth.max() + 1)]


def _ancestry(parent) -> np.ndarray:
    """The tree's (body, ancestor) matrix A (nbody, nbody): A[b, a] = 1 where a is b or a body
    above it, the world included. A sum down the tree (each body its parent's value plus its
    own) is A x, a sum up the tree (each body its own plus its children's) Aᵀ x."""
    parent = np.asarray(parent)
    A = np.zeros((len(parent), len(parent)), np.float32)
    for b in range(len(parent)):
        a = b
        while a > 0:
            A[b, a] = 1.0
            a = parent[a]
        A[b, 0] = 1.0
    return A


def _tree_sum_masked(parent, x, down: bool):
    """:func:`_tree_sum` as one masked sum over the constant :func:`_ancestry` matrix."""
    A = _ancestry(parent)
    A = jnp.asarray(A if down else A.T, x.dtype)
    return jnp.sum(A[:, :, None] * x[None, :, :], axis=1)


def _tree_sum_levels(parent, x, down: bool):
    """:func:`_tree_sum` as a sweep over the tree's levels (a gather and a scatter each)."""
    parent = np.asarray(parent)
    levels = _tree_levels(parent)
    out = x
    if down:
        for ids in levels[1:]:
            out = out.at[ids].set(out[parent[ids]] + x[ids])
    else:
        for lo, hi in zip(levels[-2::-1], levels[:0:-1]):   # (parent level, child level), leaves up
            pos = np.searchsorted(lo, parent[hi])
            out = out.at[lo].set(x[lo] + jax.ops.segment_sum(out[hi], pos, len(lo)))
    return out


def _tree_sum(parent, x, down: bool):
    """Per body, the sum of ``x`` (nbody, k) over the bodies above it and itself (``down``:
    the root's value reaches every body) or below it and itself (up: the leaves' values reach
    the root). On a GPU one masked sum over the constant (nbody, nbody) ancestry matrix, which
    XLA fuses into a single reduction (a level-by-level sweep is a gather and a scatter per
    level, a gather over the (body, ancestor) pairs writes them all out: with the sweep the
    JAX implementation's full step is 7–9 % slower on an H100, the Warp path's 2–4 %, RESULTS
    §4); on the CPU the level sweep, where XLA does not fuse the masked sum's product into its
    reduction (the gpu config's update 1.9× slower on 2 cores)."""
    return jax.lax.platform_dependent(
        x, cpu=lambda x: _tree_sum_levels(parent, x, down),
        default=lambda x: _tree_sum_masked(parent, x, down))


def _inert_mul(i, v):
    """A cinert (10,) times a motion (6,): the force (torque, force)."""
    inr = i[jnp.array([[0, 3, 4], [3, 1, 5], [4, 5, 2]])]
    pos, mass = i[6:9], i[9]
    return jnp.concatenate((inr @ v[:3] + jnp.cross(pos, v[3:]), mass * v[3:] - jnp.cross(pos, v[:3])))


def _motion_cross_force(v, f):
    """The spatial cross product v ×* f of a motion and a force."""
    return jnp.concatenate((jnp.cross(v[:3], f[:3]) + jnp.cross(v[3:], f[3:]),
                            jnp.cross(v[:3], f[3:])))


def _rne(m, d, cinert, qacc):
    """Recursive Newton-Euler with link inertias ``cinert`` (nbody, 10): M qacc + c (nv,)
    (MuJoCo's mj_rne with flg_acc, without the armature), from the public kinematics of ``d``
    (cdof, cdof_dot, cvel, qvel: frames at each tree's subtree CoM). The two tree sweeps, the
    link accelerations down from the root and the link forces up from the leaves, are each one
    :func:`_tree_sum`."""
    parent = np.asarray(m.body_parentid)
    dof_body = np.asarray(m.dof_bodyid)
    nbody = len(parent)
    g = jnp.zeros(3, d.cdof.dtype) if m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_GRAVITY \
        else -m.opt.gravity
    g6 = jnp.concatenate([jnp.zeros(3, g.dtype), g])
    # per body: Σ over its dofs of cdof_dot q̇ + cdof q̈; the world's entry is gravity
    own = jax.ops.segment_sum(d.cdof_dot * d.qvel[:, None] + d.cdof * qacc[:, None],
                              jnp.asarray(dof_body), nbody)
    cacc = _tree_sum(parent, own.at[0].set(g6), down=True)
    loc = jax.vmap(lambda i, a, v: _inert_mul(i, a) + _motion_cross_force(v, _inert_mul(i, v)))(
        cinert, cacc, d.cvel)
    cfrc = _tree_sum(parent, loc, down=False)
    return jax.vmap(jnp.dot)(d.cdof, cfrc[dof_body])


def _motion_cross(v, a):
    """The spatial cross product v × a of two motions (angular, linear): MuJoCo's mju_crossMotion."""
    return jnp.concatenate((jnp.cross(v[:3], a[:3]), jnp.cross(v[:3], a[3:]) + jnp.cross(v[3:], a[:3])))


def _velocity_plan(m):
    """Static index plan of :func:`com_velocity`: per dof the dofs of its
    body that come before its joint group (padded with ``nv``). A joint group is a hinge or
    slide dof, a ball joint's three dofs, or a free joint's translation or rotation (mj_comVel
    moves the velocity on between groups, not between the dofs of one group)."""
    dof_body = np.asarray(m.dof_bodyid)
    dof_jnt = np.asarray(m.dof_jntid)
    jnt_type = np.asarray(m.jnt_type)
    jnt_dof = np.asarray(m.jnt_dofadr)
    nv = len(dof_body)
    free = jnt_type[dof_jnt] == int(mujoco.mjtJoint.mjJNT_FREE)
    sub = np.where(free & (np.arange(nv) - jnt_dof[dof_jnt] >= 3), 1, 0)
    group = dof_jnt * 2 + sub                                   # increasing along the dofs
    before = [np.nonzero((dof_body == dof_body[i]) & (group < group[i]))[0] for i in range(nv)]
    width = max([1] + [len(b) for b in before])
    idx = np.full((nv, width), nv)
    for i, b in enumerate(before):
        idx[i, :len(b)] = b
    free_lin = free & (sub == 0)
    return idx, free_lin


def com_velocity(m, d):
    """``d`` with ``cvel`` and ``cdof_dot`` (MuJoCo's mj_comVel, MJX's ``com_vel``) from its
    public ``cdof`` and ``qvel``: the link velocities summed down the tree (one
    :func:`_tree_sum`), and
    each dof's cdof_dot the cross product of the velocity before its joint group with its cdof
    (zero for a free joint's translation). Pure JAX on public fields, for an implementation
    whose position stages leave these to the caller (MJX's Warp backend exposes ``kinematics``
    and ``com_pos``, not ``com_vel``)."""
    idx, free_lin = _velocity_plan(m)
    parent = np.asarray(m.body_parentid)
    dof_body = np.asarray(m.dof_bodyid)
    nbody = len(parent)
    v = d.cdof * d.qvel[:, None]                                     # (nv, 6)
    body_v = jax.ops.segment_sum(v, jnp.asarray(dof_body), nbody)
    cvel = _tree_sum(parent, body_v, down=True)                     # the world's row is zero
    vpad = jnp.concatenate([v, jnp.zeros((1, 6), v.dtype)])
    pre = cvel[parent[dof_body]] + jnp.sum(vpad[idx], axis=1)
    cdof_dot = jax.vmap(_motion_cross)(pre, d.cdof)
    cdof_dot = jnp.where(jnp.asarray(free_lin)[:, None], 0.0, cdof_dot)
    return d.replace(cvel=cvel, cdof_dot=cdof_dot)


def _link_inertias(m, d, xipos):
    """MuJoCo's cinert (nbody, 10) of the links of ``m`` with CoMs at ``xipos``, in the frames
    of ``d`` (one flat pass over the bodies, as mj_comPos forms them)."""
    off = xipos - d.subtree_com[np.asarray(m.body_rootid)]
    return jax.vmap(_inert_com)(m.body_inertia, d.ximat, off, m.body_mass)


def velocity_stage_supported(m: mujoco.MjModel) -> bool:
    """Whether :func:`fwd_velocity` equals MJX's for this model: no tendons, and actuators and
    sensors that do not read an actuator's velocity (MJX's stage also sets its private
    actuator and tendon velocities, which only those read)."""
    plain = (np.all(m.actuator_gaintype == int(mujoco.mjtGain.mjGAIN_FIXED))
             and np.all(m.actuator_biastype == int(mujoco.mjtBias.mjBIAS_NONE))
             and np.all(m.actuator_dyntype == int(mujoco.mjtDyn.mjDYN_NONE)))
    return bool(m.ntendon == 0 and plain
                and not np.any(m.sensor_type == int(mujoco.mjtSensor.mjSENS_ACTUATORVEL)))


def fwd_velocity(mx, d):
    """MJX's velocity stage (``mjx.fwd_velocity``, JAX implementation) on public fields, for a
    model of :func:`velocity_stage_supported`: :func:`com_velocity`, ``mjx.passive``, and the
    bias forces ``qfrc_bias`` (mj_rne without acceleration: gravity, Coriolis and centrifugal)
    from one Newton-Euler pass of ``mx`` (:func:`_rne`, each tree sum one :func:`_tree_sum`,
    where MJX traces each level of the tree on its own). ``d``: after the position stage."""
    d = mjx.passive(mx, com_velocity(mx, d))
    cinert = _link_inertias(mx, d, d.xipos)
    return d.replace(qfrc_bias=_rne(mx, d, cinert, jnp.zeros_like(d.qvel)))


def estimated_rne(mx_hat, d, qacc):
    """Ĥ qacc + ĥ of the estimated model, reusing everything kinematic that MJX has computed.

    d must hold the true model's position and velocity stages of the current state (after
    ``mjx.fwd_position`` and ``mjx.fwd_velocity``); only its public fields are read. MJX
    expresses spatial quantities in a frame at each tree's subtree CoM; the frame point is a
    convention, not physics, so the true model's point serves the estimated model too: ``cdof``,
    ``cvel`` and ``cdof_dot`` are pure kinematics in that frame and are reused as they are. Only
    the estimated link inertias (MuJoCo's cinert: one flat pass over the bodies, as mj_comPos
    forms them) are formed, then one Newton-Euler pass (two tree sweeps) gives Ĥ qacc + ĥ. Not
    needed, and not computed: the estimated model's ``com_pos`` and ``com_vel`` (two more tree
    sweeps). Returns (Ĥ qacc + ĥ, d with that qacc and the estimated qfrc_bias).
    """
    xipos = d.xpos + jnp.einsum("bij,bj->bi", d.xmat, mx_hat.body_ipos)
    cinert = _link_inertias(mx_hat, d, xipos)
    bias = _rne(mx_hat, d, cinert, qacc)
    return bias + mx_hat.dof_armature * qacc, d.replace(qacc=qacc, qfrc_bias=bias)


def contact_jacobian(spec: RobotSpec, mx, d, in_contact):
    """(12, nv) Jacobian of both soles (translation + rotation), rows of feet not in contact zeroed."""
    rows = []
    for k in range(2):
        body = int(spec.foot_bodies[k])
        jp_, jr = mjx.jac(mx, d, d.site_xpos[int(spec.sole_sites[k])], body)
        J = jnp.concatenate([jp_.T, jr.T], axis=0) * in_contact[k]
        rows.append(J)
    return jnp.concatenate(rows, axis=0)


def clamp_cop(lam, R, box):
    """The sole wrench ``lam`` = (force, torque about the sole site; world) with its centre of
    pressure moved into ``box`` = (lo (2,), hi (2,)) of the sole frame ``R`` (3×3, world from
    sole): the moments about the horizontal axes are those of the normal force at the clamped CoP
    (the CoP of a wrench: r_x = −τ_y / f_z, r_y = τ_x / f_z; Sardain & Bessonnet 2004); the forces
    and the vertical moment are kept. A wrench that does not push (f_z ≤ 1 N) is left as it is.
    The rigid-contact inverse dynamics asks the sole for any wrench; a CoP outside the support
    polygon is one the foot cannot give, and it tips onto an edge instead (Caron et al. 2015,
    the contact wrench cone; here only its CoP conditions)."""
    f, t = lam[:3], lam[3:]
    fz = f[2]
    safe = jnp.where(fz > 1.0, fz, 1.0)
    r = jnp.stack([-t[1] / safe, t[0] / safe, jnp.zeros((), lam.dtype)])
    rl = R.T @ r
    rc = jnp.concatenate([jnp.clip(rl[:2], box[0], box[1]), rl[2:]])
    rw = R @ rc
    t_new = jnp.stack([rw[1] * fz, -rw[0] * fz, t[2]])
    return jnp.where(fz > 1.0, jnp.concatenate([f, t_new]), lam)


def clamp_yaw(lam, R, centre, half, mu, frac):
    """The sole wrench ``lam`` (force, torque about the sole site; world) with its vertical
    moment clamped into ``frac`` of the yaw bounds of the contact wrench cone of a rectangular
    sole (Caron, Pham & Nakamura 2015, "Stability of surface contacts for humanoid robots:
    closed-form formulae of the contact wrench cone"): in the sole frame, about the rectangle's
    centre, with half-sizes X, Y and friction μ,

        τ_min = −μ(X+Y) f_z + |Y f_x − μ τ_x| + |X f_y − μ τ_y|
        τ_max = +μ(X+Y) f_z − |Y f_x + μ τ_x| − |X f_y + μ τ_y|

    (0 where τ_min > τ_max). ``centre`` (2,) and ``half`` (2,): the rectangle in the sole frame
    ``R`` (3×3, world from sole). The forces and the horizontal moments are kept; a wrench that
    does not push (f_z ≤ 1 N) is left as it is."""
    f, t = R.T @ lam[:3], R.T @ lam[3:]
    c = jnp.concatenate([centre, jnp.zeros((1,), lam.dtype)])
    tc = t - jnp.cross(c, f)                       # the moment about the rectangle's centre
    X, Y = half[0], half[1]
    fx, fy, fz = f[0], f[1], f[2]
    tmax = mu * (X + Y) * fz - jnp.abs(Y * fx + mu * tc[0]) - jnp.abs(X * fy + mu * tc[1])
    tmin = -mu * (X + Y) * fz + jnp.abs(Y * fx - mu * tc[0]) + jnp.abs(X * fy - mu * tc[1])
    tz = jnp.where(tmax >= tmin, jnp.clip(tc[2], frac * tmin, frac * tmax), 0.0)
    t_new = R @ (tc.at[2].set(tz) + jnp.cross(c, f))
    return jnp.where(fz > 1.0, jnp.concatenate([lam[:3], t_new]), lam)


def stance_torque(spec: RobotSpec, mx, d, b, stance: int, cop_box=None, yaw=None):
    """The projected form for one rigid stance sole, in closed form (no projector, no 36×36 solve).

    With one sole's 6-row Jacobian Jc = [Jb Jj] (Jb: the 6 base columns, always invertible for a
    free base), Sᵀτ + Jcᵀλ = Ĥa* + ĥ = b has the unique solution λ = Jb⁻ᵀ b_base,
    τ = b_joints − Jjᵀλ: the constraint-consistent inverse dynamics of the ``projected`` form,
    which reaches the same τ through P = I − Jc⁺Jc and (S P Sᵀ) τ = S P b (up to its ridge).

    cop_box: (lo, hi) of the sole's support polygon in the sole frame (:func:`clamp_cop`): the
    stance ankle's pitch and roll torques are those of the wrench with its CoP inside it, the
    other joints' those of λ (None: λ as solved for all). yaw: (centre, half, μ, fraction) of
    :func:`clamp_yaw` (with cop_box): the stance hip yaw torque is that of the wrench with its
    vertical moment (too) inside the friction bound (None: as solved).
    """
    body = int(spec.foot_bodies[stance])
    jp_, jr = mjx.jac(mx, d, d.site_xpos[int(spec.sole_sites[stance])], body)
    Jc = jnp.concatenate([jp_.T, jr.T], axis=0)                 # (6, nv)
    lam = jnp.linalg.solve(Jc[:, :6].T, b[:6])
    dof = jnp.asarray(spec.joint_dof)
    tau = b[dof] - Jc[:, dof].T @ lam
    if cop_box is not None:
        # the stance ankle gives only the moment of a CoP inside the sole (ankle torque
        # saturation: the foot stays flat, the rest of the leg holds the trunk as solved)
        lam_c = clamp_cop(lam, d.site_xmat[int(spec.sole_sites[stance])], cop_box)
        ankle = jnp.asarray(spec.leg_index[stance, 4:6])
        tau = tau.at[ankle].set((b[dof] - Jc[:, dof].T @ lam_c)[ankle])
        if yaw is not None:
            lam_y = clamp_yaw(lam_c, d.site_xmat[int(spec.sole_sites[stance])], *yaw)
            hip = jnp.asarray(spec.leg_index[stance, :1])
            tau = tau.at[hip].set((b[dof] - Jc[:, dof].T @ lam_y)[hip])
    return tau


def double_support_torque(spec: RobotSpec, mx, d, b, F0, cop_box=None, arm: float = 0.05):
    """The joint torques of double support with the contact wrench split as planned, in closed
    form: the wrench-distribution step of task-space walking controllers (Kajita et al. 2010,
    the ZMP distributor; Caron et al. 2019, lipm_walking_controller's double-support wrench
    distribution QP), here as its equality-constrained least-squares special case.

    Both soles are rigid contacts: Sᵀτ + Jcᵀλ = b with λ = (λ_right, λ_left), each a wrench
    (force, moment about the sole site; world) on the robot. The six base rows Jbᵀλ = b_base fix
    the total contact wrench; the split between the feet is free (the closed chain's internal
    wrench), and the measured-force form (eq. (3)) leaves it to whatever the feet happen to push.
    Here λ is the wrench nearest to the plan's, λ_p (each sole's F0 as a vertical force at its
    own planned CoP), that the base rows allow:

        λ = λ_p + W⁻¹ Jb (Jbᵀ W⁻¹ Jb)⁻¹ (b_base − Jbᵀ λ_p),   W = diag(1, 1, 1, arm⁻², arm⁻², arm⁻²)

    (moments weighted as forces at the lever ``arm`` [m], so a ZMP the base rows ask for away from
    the plan's is taken up by the split of the vertical forces before the soles' CoPs move);
    then τ = b_joints − Jjᵀλ. With ``cop_box`` each ankle's pitch and roll torques are those of
    its sole's wrench with the CoP clamped into the box (:func:`clamp_cop`), as in single
    support. F0: (2, 4) the plan's sensing-point forces of this sample (FEET order)."""
    off = jnp.asarray(spec.sole_offsets, b.dtype)                     # (4, 2), sole frame
    lam_p = []
    for j in range(2):
        fz = jnp.sum(F0[j])
        c = (F0[j] @ off) / jnp.maximum(fz, 1e-6)                     # planned CoP (2,)
        r = d.site_xmat[int(spec.sole_sites[j])] @ jnp.concatenate([c, jnp.zeros(1, b.dtype)])
        f = jnp.stack([jnp.zeros((), b.dtype), jnp.zeros((), b.dtype), fz])
        lam_p.append(jnp.concatenate([f, jnp.cross(r, f)]))
    Jc = contact_jacobian(spec, mx, d, jnp.ones(2, b.dtype))         # (12, nv), both soles
    lp = jnp.concatenate(lam_p)                                        # (12,)
    Jb = Jc[:, :6]
    winv = jnp.tile(jnp.asarray([1.0, 1.0, 1.0, arm ** 2, arm ** 2, arm ** 2], b.dtype), 2)
    M = (Jb.T * winv) @ Jb                                             # Jbᵀ W⁻¹ Jb (6, 6)
    lam = lp + winv * (Jb @ jnp.linalg.solve(M, b[:6] - Jb.T @ lp))
    dof = jnp.asarray(spec.joint_dof)
    tau = b[dof] - Jc[:, dof].T @ lam
    if cop_box is not None:
        for j in range(2):
            lj = clamp_cop(lam[6 * j:6 * j + 6], d.site_xmat[int(spec.sole_sites[j])], cop_box)
            lam_c = lam.at[6 * j:6 * j + 6].set(lj)
            ankle = jnp.asarray(spec.leg_index[j, 4:6])
            tau = tau.at[ankle].set((b[dof] - Jc[:, dof].T @ lam_c)[ankle])
    return tau


def computed_torque(spec: RobotSpec, gains: Gains, mx, mx_hat, d, q0, dq0, ddq0, in_contact,
                    form: str = "projected", ridge: float = 1e-6, contact_eps: float = 1e-9,
                    double_support=False, stance: int | None = None, da=None, cop_box=None,
                    yaw=None, ds_F0=None):
    """P1 (nu,) in actuator order, before the torque limits. ``d``: fresh kinematics.

    stance: a static sole index when exactly that sole is the rigid contact of the projected
    rows (``controller.contacts = stance``): the closed form of :func:`stance_torque` replaces
    the general weighted projector (``in_contact`` is then ignored for those rows). A traced
    integer array (a multi-step window, the stance sole alternating) evaluates the closed form
    for both soles and selects.

    da: an acceleration correction (nv,) added to a* (the balance feedback of
    :mod:`enac_jax.biped.stabiliser`); None: a* alone. cop_box: the closed-form stance rows'
    CoP limit, yaw its yaw-moment limit (:func:`stance_torque`). ds_F0: the plan's sole forces
    (2, 4) of this sample: with ``stance`` and form ``hybrid``, double support then takes
    :func:`double_support_torque` (the planned split) instead of eq. (3) with the measured
    forces.
    """
    a = desired_acceleration(spec, gains, d.qpos, d.qvel, q0, dq0, ddq0)
    if da is not None:
        a = a + da
    b, _ = estimated_rne(mx_hat, d, a)
    dof = jnp.asarray(spec.joint_dof)
    paper = (b - d.qfrc_constraint)[dof]
    if form == "paper":
        return paper
    if form not in ("projected", "hybrid"):
        raise ValueError(f"controller.form: {form!r} is not one of projected, paper, hybrid")
    if stance is not None:
        if isinstance(stance, (int, np.integer)):
            projected = stance_torque(spec, mx, d, b, int(stance), cop_box, yaw)
        else:
            projected = jnp.where(stance == 0, stance_torque(spec, mx, d, b, 0, cop_box, yaw),
                                  stance_torque(spec, mx, d, b, 1, cop_box, yaw))
        if form != "hybrid":
            return projected
        ds = paper if ds_F0 is None else double_support_torque(spec, mx, d, b, ds_F0, cop_box)
        return jnp.where(double_support, ds, projected)
    # in_contact: a weight in [0, 1] per sole; rows are scaled by it and the projector is
    # regularised, P = I − Jcᵀ(JcJcᵀ + εI)⁻¹Jc, so a sole fades in continuously (ε = 1e-9: exact)
    Jc = contact_jacobian(spec, mx, d, in_contact)
    nv = b.shape[0]
    JJt = Jc @ Jc.T + contact_eps * jnp.eye(Jc.shape[0], dtype=b.dtype) + jnp.diag(
        (jnp.repeat(in_contact, 6) <= 0).astype(b.dtype))
    P = jnp.eye(nv, dtype=b.dtype) - Jc.T @ jnp.linalg.solve(JJt, Jc)
    PS = P[:, dof]                                   # P Sᵀ  (nv, nu)
    A = PS.T @ PS                                    # S P Sᵀ  (P symmetric idempotent)
    A = A + ridge * (jnp.trace(A) / A.shape[0]) * jnp.eye(A.shape[0], dtype=b.dtype)
    projected = jnp.linalg.solve(A, PS.T @ b)
    if form == "hybrid":  # projected in single support, eq. (3) with measured F in double support
        return jnp.where(double_support, paper, projected)
    return projected


__all__ = ["EstimatedInertia", "estimated_inertia", "perturbed_inertia", "make_gains", "computed_torque",
           "estimated_rne", "position_error", "desired_acceleration", "contact_jacobian",
           "stance_torque", "double_support_torque", "clamp_cop", "clamp_yaw", "com_velocity",
           "fwd_velocity", "velocity_stage_supported"]
