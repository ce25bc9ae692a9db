"""Balance feedback under the computed-torque controller (``controller.stabiliser: dcm``).

The CTC of :mod:`enac_jax.biped.controller` plays the reference open loop through joint and base
PD; this module adds, as an acceleration correction Δa (nv,) to its a*, three feedback laws (a
fourth, the stance-ankle CoP limit ``cop_limit``, acts on the torques:
:func:`enac_jax.biped.controller.clamp_cop`):

* **DCM / capture-point feedback** (Englsberger, Ott & Albu-Schäffer 2015, DCM tracking;
  Kajita et al. 2010, linear inverted pendulum tracking; the gains of Caron et al. 2019, ``lipm_walking_controller``). With the
  linear inverted pendulum ω = √(g / z_c) and the divergent component of motion ξ = c + ċ/ω,
  the desired ZMP is

      z_d = z_ref + k (ξ − ξ_ref) + k_i ∫(ξ − ξ_ref) dt,      k = 1 + k_p / ω,

  the integral leaky and capped (Caron: 5 cm), z_d − z_ref capped at ``zmp_max``; the CoM
  acceleration the pendulum then has, c̈_d = c̈_ref + ω² ((c − c_ref) − (z_d − z_ref)), replaces
  the CTC's base-position PD in x and y (the base carries the CoM task: in the stance rows of the
  inverse dynamics the base acceleration sets the contact wrench). The DCM error then decays as
  ė_ξ = −k_p e_ξ and the CoM follows it (ė_c = ω (e_ξ − e_c)). c and ċ are those of the
  *estimated* model (its link masses and CoM offsets on the measured kinematics): the controller
  knows no other model; the integral takes up the offset against the reference's CoM. The
  gains that walk here (k_p = 20) are far above Caron's 3–5: benchmarks/RESULTS.md §10.
* **trunk orientation feedback**: the base rows the DCM term leaves (height, roll, pitch, yaw)
  at the stabiliser's own PD frequency ``base_wn`` (the CTC's damping ratio), and an extra PD
  (``base_rot_wn``) on the base roll and pitch rows (a stiffer posture task, as the torso
  orientation task of Caron et al. 2019).
* **swing-foot levelling** (``swing_level_wn``): in single support the swing leg's ankle pitch and
  roll track a flat sole in the world instead of their joint references, so that a base tilt does
  not tilt the landing foot (a world-frame orientation target for the swing sole, as the
  swing-foot tasks of task-space walking controllers have, e.g. Caron et al. 2019; the ankle
  joints rotate only the foot, so the tilt error projected on an ankle axis is, to first order,
  the angle that joint must turn).

* **step adjustment** (``step_gain``): where the CoP limit leaves the DCM law no room (a DCM
  error beyond what the stance sole's CoP can pull back), the footstep moves: in single support
  the swing sole's landing point is offset by ``step_gain`` (ξ − ξ_ref), bounded per axis, the
  offset approached in the time left to touch-down and held through that foot's stance, so the
  next stance sole lies under the DCM (capture-point stepping: Pratt et al. 2006; Englsberger,
  Ott & Albu-Schäffer 2015, footstep adaptation from the DCM error). The CoM / DCM reference
  moves with the soles (their offsets weighted by their planned share of the load), so that the
  DCM law does not pull the CoM back to the old path within one step; the next footstep keeps
  ``step_keep`` of the stance sole's offset, so the path returns to the plan over the steps. The
  offsets act on the leg joints' references through the leg Jacobian (:func:`leg_offset`: each
  sole's offset from the shifted path), to first order; the sole's orientation and height keep
  the plan's.

* **double-support wrench split** (``ds_split: planned``, :func:`enac_jax.biped.controller.
  double_support_torque`): in double support the contact wrench is split between the soles as
  the plan's F0 has it (each sole's planned load at its planned CoP), the nearest split the base
  rows allow, each ankle within the CoP limit; without it the hybrid form takes the measured sole
  forces as given (eq. (3)), and the feet settle on a split of their own (the trailing sole
  carrying 62 % instead of 50 %, the leading sole's CoP 49 mm ahead of its plan: RESULTS §10).

With ``stabiliser: none`` none of this is traced: the episode's program is the paper's CTC.
"""
from __future__ import annotations

import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

G = 9.81


@struct.dataclass
class DcmIndices:
    """Static indices the stabiliser reads (built once from the model)."""
    ankle_dof: jnp.ndarray      # (2, 2) dof address of (ankle_pitch, ankle_roll), FEET order
    ankle_jnt: jnp.ndarray      # (2, 2) joint ids (for xaxis)
    foot_body: jnp.ndarray      # (2,)


def capture_offset(impulse, mass, omega, room, t_land):
    """The landing offset [m] a push needs, on the linear inverted pendulum (numpy, float64).

    A trunk impulse J [N·s] moves the DCM ξ = c + ċ/ω by e₀ = J / (m ω). With the CoP held at
    the edge of the stance sole's room ``room`` [m] (its CoP limit beyond the planned ZMP in the
    push's direction) the error then obeys ė = ω (e − room): it decays when e₀ ≤ room (the ankle
    alone catches the push, offset 0) and otherwise grows as (e₀ − room) e^{ω t}, so the next
    support in that direction, landing ``t_land`` [s] after the push, has to land
    (e₀ − room) e^{ω t_land} beyond its plan for its own room to hold the DCM (capture-point
    stepping, Pratt et al. 2006; the error dynamics of Englsberger, Ott & Albu-Schäffer 2015).
    The largest impulse the ankle alone absorbs is ``mass · omega · room``. Arrays broadcast."""
    e0 = np.asarray(impulse, np.float64) / (mass * omega)
    return np.maximum(e0 - room, 0.0) * np.exp(omega * np.asarray(t_land, np.float64))


def dcm_indices(m: mujoco.MjModel, spec) -> DcmIndices:
    dof, jnt = [], []
    for side in ("right", "left"):
        jd, jj = [], []
        for name in ("ankle_pitch", "ankle_roll"):
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{side}_{name}")
            jj.append(j)
            jd.append(int(m.jnt_dofadr[j]))
        dof.append(jd)
        jnt.append(jj)
    return DcmIndices(ankle_dof=jnp.asarray(np.array(dof)), ankle_jnt=jnp.asarray(np.array(jnt)),
                      foot_body=jnp.asarray(np.asarray(spec.foot_bodies)))


def estimated_com(mx_hat, d):
    """CoM position and velocity (3,), (3,) of the estimated model on the measured kinematics.

    Each link's CoM x̂_i = x_i + R_i p̂_i (its estimated offset p̂_i); its velocity from MJX's
    ``cvel`` (angular, linear at the tree's subtree CoM, world axes): v_i = v + ω × (x̂_i − o).
    """
    mass = mx_hat.body_mass
    xipos = d.xpos + jnp.einsum("bij,bj->bi", d.xmat, mx_hat.body_ipos)
    o = d.subtree_com[np.asarray(mx_hat.body_rootid)]
    v = d.cvel[:, 3:] + jnp.cross(d.cvel[:, :3], xipos - o)
    M = jnp.sum(mass)
    return (mass @ xipos) / M, (mass @ v) / M


def dcm_error(omega, c, cd, c_ref, cd_ref):
    """ξ − ξ_ref of the divergent component of motion ξ = c + ċ/ω."""
    return (c + cd / omega) - (c_ref + cd_ref / omega)


def dcm_correction(sc, omega, dt, c, cd, c_ref, cd_ref, integ):
    """(Δc̈ (2,), new integral (2,), Δz (2,)): the CoM-acceleration correction of the DCM law
    (module docstring) in x, y, its integral state ∫(ξ − ξ_ref) dt and z_d − z_ref."""
    e_xi = dcm_error(omega, c, cd, c_ref, cd_ref)
    k = 1.0 + sc.dcm_kp / omega
    integ = integ * (1.0 - sc.integral_leak * dt) + e_xi * dt
    if sc.dcm_ki > 0:
        cap = sc.integral_max / sc.dcm_ki
        integ = jnp.clip(integ, -cap, cap)
    dz = jnp.clip(k * e_xi + sc.dcm_ki * integ, -sc.zmp_max, sc.zmp_max)
    ddc = omega ** 2 * ((c - c_ref) - dz)
    return ddc, integ, dz


def step_offset(sc, off, e_xi, swing, single_support, left):
    """The soles' landing offsets (2, 2) (world x, y from the plan's footsteps; FEET order)
    after one control step: in single support the swing sole's offset moves toward
    ``step_keep`` × the stance sole's offset + ``step_gain`` e_xi (clipped: ± ``step_max_x`` in
    x, ``step_max_out`` outward of the plan, and no more than ``step_max_in`` inward of the
    stance sole's own offset) by 1/``left`` of the way (``left``: control steps to touch-down,
    ≥ 1), so that it arrives at touch-down; the stance sole's offset is held."""
    stance_off = off[1 - swing]
    target = sc.step_keep * stance_off + sc.step_gain * e_xi
    right = swing == 0                                   # the right sole's outside is −y
    lo = jnp.where(right, -sc.step_max_out, stance_off[1] - sc.step_max_in)
    hi = jnp.where(right, stance_off[1] + sc.step_max_in, sc.step_max_out)
    target = jnp.stack([jnp.clip(target[0], -sc.step_max_x, sc.step_max_x),
                        jnp.clip(target[1], lo, hi)])
    cur = off[swing]
    new = cur + (target - cur) / jnp.maximum(left, 1).astype(off.dtype)
    return jnp.where(single_support, off.at[swing].set(new), off)


def leg_offset(spec, mx, d, off, off_vel):
    """(Δq (2, 6), Δq̇ (2, 6)) of the two legs' joints (``spec.leg_index`` order) that move each
    sole by its offset ``off`` (2, 2) (world x, y) at the rate ``off_vel``, sole orientation and
    height kept, the base fixed: J⁻¹ [Δp; 0] with J the (6, 6) Jacobian of the sole site in the
    leg's own joints (first order)."""
    dq, dv = [], []
    for f in range(2):
        cols = jnp.asarray(spec.joint_dof[spec.leg_index[f]])
        jp, jr = mjx.jac(mx, d, d.site_xpos[int(spec.sole_sites[f])], int(spec.foot_bodies[f]))
        J = jnp.concatenate([jp[cols].T, jr[cols].T], axis=0)          # (6, 6)
        z = jnp.zeros(4, off.dtype)
        rhs = jnp.stack([jnp.concatenate([off[f], z]), jnp.concatenate([off_vel[f], z])], axis=1)
        x = jnp.linalg.solve(J, rhs)
        dq.append(x[:, 0])
        dv.append(x[:, 1])
    return jnp.stack(dq), jnp.stack(dv)


def _rotation_pd(wn, e, w):
    return wn ** 2 * e - 2.0 * wn * w


def stabiliser_acceleration(sc, idx: DcmIndices, omega, dt, mx_hat, d, q0, dq0, kp, kv, pos_err,
                            c_ref, cd_ref, integ, swing, single_support, com=None):
    """Δa (nv,) added to the CTC's a*, the new DCM integral and a dict of diagnostics (the
    estimated CoM ``com``, its velocity ``com_vel``, z_d − z_ref ``dcm_dz``); see the module
    docstring.

    pos_err: q0 ⊖ q (controller.position_error); kp, kv: the CTC's gains (nv,); swing: the swing
    sole's index (traced or static); single_support: bool (the swing levelling acts only then);
    com: (c, ċ) of :func:`estimated_com` where the caller has them.
    """
    nv = d.qvel.shape[0]
    c, cd = estimated_com(mx_hat, d) if com is None else com
    ddc, integ, dz = dcm_correction(sc, omega, dt, c[:2], cd[:2], c_ref[:2], cd_ref[:2], integ)
    da = jnp.zeros(nv, d.qvel.dtype)
    # the CoM task replaces the base-position PD in x, y
    base_pd = kp[:2] * pos_err[:2] + kv[:2] * (dq0[:2] - d.qvel[:2])
    da = da.at[:2].set(ddc - base_pd)
    if sc.base_wn > 0:      # the other base rows at the stabiliser's own base PD
        wn, z = sc.base_wn, slice(2, 6)
        ctc = kp[z] * pos_err[z] + kv[z] * (dq0[z] - d.qvel[z])
        zeta = kv[z] / (2.0 * jnp.sqrt(jnp.maximum(kp[z], 1e-12)))
        own = wn ** 2 * pos_err[z] + 2.0 * zeta * wn * (dq0[z] - d.qvel[z])
        da = da.at[z].add(own - ctc)
    if sc.base_rot_wn > 0:
        da = da.at[3:5].add(_rotation_pd(sc.base_rot_wn, pos_err[3:5], d.qvel[3:5] - dq0[3:5]))
    if sc.swing_level_wn > 0:
        foot = idx.foot_body[swing]
        z = d.xmat[foot][:, 2]                                 # sole normal, world
        tilt = jnp.cross(z, jnp.array([0.0, 0.0, 1.0], z.dtype))   # rotation taking it upright
        w = d.cvel[foot, :3]
        w_tilt = w - z * jnp.dot(w, z)                          # the tilting part of its rate
        dof = idx.ankle_dof[swing]                              # (2,)
        axes = d.xaxis[idx.ankle_jnt[swing]]                    # (2, 3) world axes
        target = _rotation_pd(sc.swing_level_wn, axes @ tilt, axes @ w_tilt)
        joint_pd = kp[dof] * pos_err[dof] + kv[dof] * (dq0[dof] - d.qvel[dof])
        da = da.at[dof].add(jnp.where(single_support, target - joint_pd, 0.0))
    return da, integ, dict(com=c, com_vel=cd, dcm_dz=dz)


__all__ = ["DcmIndices", "capture_offset", "dcm_indices", "estimated_com", "dcm_error", "dcm_correction",
           "stabiliser_acceleration", "step_offset", "leg_offset"]
