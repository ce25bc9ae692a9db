"""Walking-pattern generator: the reference gait q0, dq0, ddq0 and nominal sole forces F0.

Pipeline (paper §2.2 and §4; Kajita et al. 2003 for the preview control):

1. footsteps: sagittal walking at ``gait.speed`` with ``gait.step_length`` steps, feet
   ``gait.foot_spread`` apart; the right foot stands first, the left swings first;
2. ZMP reference: the stance-sole centre in single support (SSP), shifting linearly to the next
   stance sole in double support (DSP);
3. centre of mass by ZMP preview control on the cart-table (linear inverted pendulum) model at
   constant height ``gait.com_height`` (jerk input, integral action, preview ``gait.preview_time``);
4. swing foot: minimum-jerk forward motion and a 16 τ²(1−τ)² lift of ``gait.clearance``, both with
   zero velocity at lift-off and touch-down; feet stay flat;
5. whole-body inverse kinematics on the MJCF's own kinematics (MuJoCo C): the base position and
   the 12 leg joints solve "sole sites at the planned feet poses, centre of mass of the whole
   multibody at the planned CoM" with the base upright; arms, waist and head at the nominal pose
   (or an arm swing); velocities by the same Jacobian (velocity IK), accelerations by central
   differences of the velocities;
6. F0: MuJoCo's inverse dynamics (contacts off) of q0, dq0, ddq0 gives the ground wrench the
   reference needs; its ZMP (the full multibody ZMP, not the cart-table one) and vertical force
   are spread over the sensing points F1..F4 of the feet in contact (bilinear weights in a sole,
   a linear split between the soles in DSP).

The episode window is one two-phase step of the plan (``gait.window_step``): the SSP of one leg,
the swing foot's strike and the following DSP, starting mid-gait with the base already moving; or
``gait.window_steps`` consecutive such steps cut from the same plan and the same IK solve (the
tables are continuous across the step borders; ``Reference.stance`` gives the stance sole of each
sample, alternating from step to step).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import copy

import mujoco
import numpy as np

from .robot import FEET, RobotSpec

G = 9.81
T_INIT = 1.0   # s of double support at the start: the ZMP shifts onto the right sole


@dataclass(frozen=True)
class Plan:
    """Task-space plan at the control rate over the whole walk."""
    dt: float
    t: np.ndarray          # (M,)
    zmp: np.ndarray        # (M, 2) ZMP reference
    com: np.ndarray        # (M, 3) cart-table CoM (x, y, z)
    com_vel: np.ndarray    # (M, 3)
    com_acc: np.ndarray    # (M, 3)
    feet: np.ndarray       # (M, 2, 3) sole-centre positions, FEET order
    feet_vel: np.ndarray   # (M, 2, 3)
    contact: np.ndarray    # (M, 2) bool: foot on the floor
    phase: np.ndarray      # (M,) 0 = SSP, 1 = DSP
    step: np.ndarray       # (M,) index of the step (0 = initial DSP)
    arm: np.ndarray        # (M,) arm-swing angle
    arm_vel: np.ndarray    # (M,)


@dataclass(frozen=True)
class Reference:
    """Reference tables of the episode window (T samples at ``dt``)."""
    dt: float
    t: np.ndarray          # (T,) time from the window start
    q0: np.ndarray         # (T, nq) MuJoCo qpos (base position, base quaternion, joints)
    dq0: np.ndarray        # (T, nv) qvel (base linear velocity in world, angular in body frame)
    ddq0: np.ndarray       # (T, nv)
    F0: np.ndarray         # (T, 2, 4) nominal vertical forces F1..F4 of each foot
    phase: np.ndarray      # (T,) 0 = SSP, 1 = DSP
    contact: np.ndarray    # (T, 2) bool
    zmp_plan: np.ndarray   # (T, 2) planned (cart-table) ZMP
    zmp_mb: np.ndarray     # (T, 2) ZMP of the full multibody model along the reference
    com: np.ndarray        # (T, 3) planned CoM
    feet: np.ndarray       # (T, 2, 3) planned sole centres
    sole_points: np.ndarray  # (T, 2, 4, 2) planned world xy of F1..F4
    vertical_force: np.ndarray  # (T,) total ground reaction the reference needs
    # (T,) int: stance sole of each sample, 0 right / 1 left: the sole that carries the SSP of the
    # step the sample belongs to, kept through that step's DSP (the new stance sole takes over at
    # the next step's lift-off). Constant over a one-step window (= info["stance"]).
    stance: np.ndarray | None = None
    com_vel: np.ndarray | None = None   # (T, 3) planned CoM velocity (None: differences of com)
    # (T,) int: control samples to the end of the sample's single support in the plan (0 in
    # double support; the stabiliser's step adjustment; None: from ``phase``)
    ss_left: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @property
    def horizon(self) -> int:
        return int(self.t.shape[0])


# --------------------------------------------------------------------------- task-space plan
def preview_gains(dt: float, zc: float, horizon: int, q_e: float = 1.0, r: float = 1e-6):
    """Kajita 2003 / Katayama 1985 preview servo gains of the cart-table model.

    State (c, ċ, c̈), input jerk; output ZMP p = c − (zc/g) c̈. Augmented with the integrated
    ZMP error. Returns (Gi, Gx (3,), Gd (horizon,)) for u_k = −Gi Σe − Gx x_k − Σ_j Gd_j p_ref(k+j).
    """
    A = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    B = np.array([[dt ** 3 / 6], [dt * dt / 2], [dt]])
    C = np.array([[1.0, 0.0, -zc / G]])
    At = np.block([[np.eye(1), C @ A], [np.zeros((3, 1)), A]])
    Bt = np.vstack([C @ B, B])
    Q = np.zeros((4, 4))
    Q[0, 0] = q_e
    P = Q.copy()
    for _ in range(200000):  # Riccati iteration to the stationary solution
        S = r + (Bt.T @ P @ Bt)[0, 0]
        Pn = At.T @ P @ At - (At.T @ P @ Bt) @ (Bt.T @ P @ At) / S + Q
        if np.max(np.abs(Pn - P)) < 1e-12 * max(1.0, np.max(np.abs(P))):
            P = Pn
            break
        P = Pn
    S = r + (Bt.T @ P @ Bt)[0, 0]
    K = (Bt.T @ P @ At) / S                     # (1, 4)
    Gi, Gx = K[0, 0], K[0, 1:]
    Ac = At - Bt @ K
    I1 = np.array([[1.0], [0.0], [0.0], [0.0]])
    X = -Ac.T @ P @ I1
    Gd = np.zeros(horizon)
    Gd[0] = -Gi
    for j in range(1, horizon):
        Gd[j] = ((Bt.T @ X) / S)[0, 0]
        X = Ac.T @ X
    return Gi, Gx, Gd


def preview_com(zmp_ref: np.ndarray, dt: float, zc: float, preview_time: float, x0=None):
    """CoM trajectory (pos, vel, acc) following a 1-D ZMP reference by preview control."""
    N = max(1, int(round(preview_time / dt)))
    Gi, Gx, Gd = preview_gains(dt, zc, N)
    A = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    B = np.array([dt ** 3 / 6, dt * dt / 2, dt])
    C = np.array([1.0, 0.0, -zc / G])
    M = len(zmp_ref)
    pad = np.concatenate([zmp_ref, np.full(N + 1, zmp_ref[-1])])
    x = np.array([zmp_ref[0], 0.0, 0.0]) if x0 is None else np.asarray(x0, float)
    esum = 0.0
    out = np.zeros((M, 3))
    for k in range(M):
        out[k] = x
        esum += C @ x - pad[k]
        u = -Gi * esum - Gx @ x - Gd @ pad[k + 1:k + 1 + N]
        x = A @ x + B * u
    return out[:, 0], out[:, 1], out[:, 2]


def _min_jerk(tau):
    s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    ds = 30 * tau ** 2 - 60 * tau ** 3 + 30 * tau ** 4
    return s, ds


def _lift(tau):
    """Swing height profile 16 τ²(1−τ)²: peak 1 at τ = ½, zero velocity at lift-off and touch-down.

    (64 τ³(1−τ)³ would also zero the accelerations, but it stays within 4 mm of the floor for the
    last 10 % of the swing and the foot, lagging its reference by millimetres, strikes early.)
    """
    z = 16 * tau ** 2 * (1 - tau) ** 2
    dz = 32 * tau * (1 - tau) * (1 - 2 * tau)
    return z, dz


def plan_walk(cfg_gait) -> Plan:
    """Footsteps → ZMP reference → CoM (preview control) → swing-foot paths, at the control rate."""
    g = cfg_gait
    dt = g.control_dt
    T = g.step_length / g.speed                 # one step: SSP + DSP
    Td = g.dsp_fraction * T
    Ts = T - Td
    T_init = T_INIT
    T_end = 1.5
    ns = g.n_steps
    y = np.array([-0.5 * g.foot_spread, 0.5 * g.foot_spread])   # right, left
    # segments: (kind, t0, t1, step, stance)
    t_total = T_init + ns * T + T_end
    M = int(round(t_total / dt)) + 1
    t = np.arange(M) * dt
    feet = np.zeros((M, 2, 3))
    feet_vel = np.zeros((M, 2, 3))
    feet[:, :, 1] = y
    zmp = np.zeros((M, 2))
    contact = np.ones((M, 2), bool)
    phase = np.ones(M, int)
    step = np.zeros(M, int)
    fx = np.zeros(2)                             # current foot x positions
    # initial DSP: ZMP from the middle onto the right sole (smoothly)
    k_init = t < T_init
    tau = np.clip(t / T_init, 0, 1)
    s, _ = _min_jerk(tau)
    zmp[k_init, 0] = 0.0
    zmp[k_init, 1] = (1 - s[k_init]) * 0.0 + s[k_init] * y[0]
    for k in range(1, ns + 1):
        swing = 1 if k % 2 == 1 else 0          # left swings on odd steps
        stance = 1 - swing
        t0 = T_init + (k - 1) * T
        x_from = fx[swing]
        x_to = k * g.step_length
        ssp = (t >= t0 - 1e-12) & (t < t0 + Ts - 1e-12)
        dsp = (t >= t0 + Ts - 1e-12) & (t < t0 + T - 1e-12)
        tau = (t[ssp] - t0) / Ts
        s, ds = _min_jerk(tau)
        z, dz = _lift(tau)
        feet[ssp, swing, 0] = x_from + (x_to - x_from) * s
        feet_vel[ssp, swing, 0] = (x_to - x_from) * ds / Ts
        feet[ssp, swing, 2] = g.clearance * z
        feet_vel[ssp, swing, 2] = g.clearance * dz / Ts
        feet[ssp, stance, 0] = fx[stance]
        contact[ssp, swing] = False
        phase[ssp] = 0
        step[ssp | dsp] = k
        zmp[ssp] = [fx[stance], y[stance]]
        fx[swing] = x_to
        after = t >= t0 + Ts - 1e-12
        feet[after, swing, 0] = x_to
        feet[after, swing, 2] = 0.0
        feet_vel[after, swing] = 0.0
        # DSP: ZMP from the old stance sole to the new one
        tau = (t[dsp] - (t0 + Ts)) / Td
        a = np.array([fx[stance], y[stance]])
        b = np.array([fx[swing], y[swing]])
        zmp[dsp] = a + (b - a) * tau[:, None]
        # keep later samples initialised (overwritten by later steps)
        later = t >= t0 + T - 1e-12
        zmp[later] = b
    # final: ZMP to the middle of both soles
    t_fin = T_init + ns * T
    fin = t >= t_fin - 1e-12
    tau = np.clip((t[fin] - t_fin) / 0.5, 0, 1)
    s, _ = _min_jerk(tau)
    last = 1 if ns % 2 == 1 else 0
    a = np.array([fx[last], y[last]])
    mid = np.array([fx.mean(), 0.0])
    zmp[fin] = a + (mid - a) * s[:, None]
    com = np.zeros((M, 3))
    com_vel = np.zeros((M, 3))
    com_acc = np.zeros((M, 3))
    for ax in range(2):
        c, dc, ddc = preview_com(zmp[:, ax], dt, g.com_height, g.preview_time)
        com[:, ax], com_vel[:, ax], com_acc[:, ax] = c, dc, ddc
    com[:, 2] = g.com_height
    w = np.pi / T
    arm = g.arm_swing * np.sin(w * np.maximum(t - T_init, 0.0))
    arm_vel = g.arm_swing * w * np.cos(w * np.maximum(t - T_init, 0.0)) * (t > T_init)
    return Plan(dt=dt, t=t, zmp=zmp, com=com, com_vel=com_vel, com_acc=com_acc, feet=feet,
                feet_vel=feet_vel, contact=contact, phase=phase, step=step, arm=arm, arm_vel=arm_vel)


# --------------------------------------------------------------------------- whole-body IK
class _IK:
    def __init__(self, m: mujoco.MjModel, spec: RobotSpec):
        self.m = m
        self.spec = spec
        self.d = mujoco.MjData(m)
        legs = spec.leg_index.reshape(-1)
        self.leg_q = spec.joint_qpos[legs]
        self.leg_v = spec.joint_dof[legs]
        self.cols = np.concatenate([[0, 1, 2], self.leg_v])      # base linear dofs + legs
        self.qcols = np.concatenate([[0, 1, 2], self.leg_q])
        names = spec.joint_names
        self.arm_q = np.array([spec.joint_qpos[names.index(n)] for n in
                               ("right_shoulder_pitch", "left_shoulder_pitch") if n in names])
        self.arm_v = np.array([spec.joint_dof[names.index(n)] for n in
                               ("right_shoulder_pitch", "left_shoulder_pitch") if n in names])
        self.jp = np.zeros((3, m.nv))
        self.jr = np.zeros((3, m.nv))
        self.jc = np.zeros((3, m.nv))

    def _fk(self, q):
        d = self.d
        d.qpos[:] = q
        mujoco.mj_kinematics(self.m, d)
        mujoco.mj_comPos(self.m, d)

    def residual_jac(self, q, feet_pos, com):
        m, d, spec = self.m, self.d, self.spec
        self._fk(q)
        res, rows = [], []
        for k in range(2):
            s = spec.sole_sites[k]
            mujoco.mj_jacSite(m, d, self.jp, self.jr, s)
            R = d.site_xmat[s].reshape(3, 3)
            res.append(d.site_xpos[s] - feet_pos[k])
            res.append(0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]))
            rows += [self.jp.copy(), self.jr.copy()]
        mujoco.mj_jacSubtreeCom(m, d, self.jc, spec.base_body)
        res.append(d.subtree_com[spec.base_body] - com)
        rows.append(self.jc.copy())
        return np.concatenate(res), np.vstack(rows)

    def solve(self, q, feet_pos, com, tol=1e-10, iters=100):
        q = q.copy()
        for _ in range(iters):
            r, J = self.residual_jac(q, feet_pos, com)
            if np.max(np.abs(r)) < tol:
                break
            Jc = J[:, self.cols]
            dq = np.linalg.solve(Jc.T @ Jc + 1e-10 * np.eye(Jc.shape[1]), -Jc.T @ r)
            step = np.max(np.abs(dq))
            q[self.qcols] += dq * min(1.0, 0.2 / step)      # damped, step-limited Newton
        else:
            if np.max(np.abs(r)) < 1e-7:
                return q, J
            raise RuntimeError(f"gait IK did not converge (residual {np.max(np.abs(r)):.2e} m); "
                               "the plan is out of the legs' reach (lower gait.com_height?)")
        return q, J

    def velocity(self, J, feet_vel, com_vel, arm_dq):
        """Velocity IK: J_cols dq = task velocity − (arm contribution)."""
        v = np.concatenate([feet_vel[0], np.zeros(3), feet_vel[1], np.zeros(3), com_vel])
        qd = np.zeros(self.m.nv)
        if len(self.arm_v):
            qd[self.arm_v] = arm_dq
            v = v - J @ qd
        qd[self.cols] = np.linalg.solve(J[:, self.cols], v)
        return qd


def _initial_guess(m: mujoco.MjModel, spec: RobotSpec, com_height: float):
    q = m.key("stand").qpos.copy() if m.nkey and mujoco.mj_name2id(
        m, mujoco.mjtObj.mjOBJ_KEY, "stand") >= 0 else m.qpos0.copy()
    names = spec.joint_names
    for s in FEET:
        for jn, v in (("hip_pitch", -0.4), ("knee", 0.8), ("ankle_pitch", -0.4)):
            q[spec.joint_qpos[names.index(f"{s}_{jn}")]] = v
    q[2] = com_height + 0.05
    q[3:7] = [1, 0, 0, 0]
    return q


def _distribute(Fz, p, contact, centres, offsets):
    """Spread a vertical force Fz with CoP p over the sensing points of the feet in contact.

    centres: (2, 2) sole centres xy; offsets (4, 2) F1..F4 relative to a sole centre. Returns (2, 4).
    """
    out = np.zeros((2, 4))
    x_lo, x_hi = -offsets[2, 0], offsets[0, 0]        # l2, l1
    y_hi = offsets[1, 1]

    def bilinear(local, total):
        u = np.clip((local[0] + x_lo) / (x_hi + x_lo), 0, 1)     # 0 rear, 1 front
        v = np.clip((local[1] + y_hi) / (2 * y_hi), 0, 1)        # 0 right, 1 left
        return total * np.array([u * (1 - v), u * v, (1 - u) * (1 - v), (1 - u) * v])

    if contact[0] and contact[1]:
        a, b = centres[0], centres[1]
        ab = b - a
        lam = float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0, 1))
        delta = p - (a + lam * ab)
        out[0] = bilinear(delta, (1 - lam) * Fz)
        out[1] = bilinear(delta, lam * Fz)
    else:
        k = 0 if contact[0] else 1
        out[k] = bilinear(p - centres[k], Fz)
    return out


def multibody_wrench(m: mujoco.MjModel, spec: RobotSpec, q, dq, ddq):
    """Ground wrench (force, torque about the base origin, world frame) the motion needs.

    MuJoCo's inverse dynamics with contacts disabled: the free-joint rows of qfrc_inverse are the
    external wrench on the unactuated base (linear part world frame, angular part body frame).
    """
    m2 = _contactless(m) if not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT) else m
    d = mujoco.MjData(m2)
    d.qpos[:], d.qvel[:], d.qacc[:] = q, dq, ddq
    mujoco.mj_inverse(m2, d)
    f = d.qfrc_inverse[0:3].copy()
    R = d.xmat[spec.base_body].reshape(3, 3)
    tau = R @ d.qfrc_inverse[3:6]
    return f, tau, d.xpos[spec.base_body].copy()


def _contactless(m):
    m2 = copy.deepcopy(m)
    m2.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return m2


def multibody_zmp_np(f, tau, b):
    """numpy twin of zmp.multibody_zmp: ZMP on z = 0 of the wrench (f, τ about b)."""
    return np.array([b[0] - (tau[1] + b[2] * f[0]) / f[2], b[1] + (tau[0] - b[2] * f[1]) / f[2]])


def _solve_span(m, spec, plan, ik, idx, q):
    """IK (positions and velocities) at plan samples ``idx`` (increasing), warm-started from q."""
    Q = np.zeros((len(idx), m.nq))
    V = np.zeros((len(idx), m.nv))
    for i, k in enumerate(idx):
        if len(ik.arm_q):
            q[ik.arm_q] = [plan.arm[k], -plan.arm[k]]
        q, J = ik.solve(q, plan.feet[k], plan.com[k])
        Q[i] = q
        V[i] = ik.velocity(J, plan.feet_vel[k], plan.com_vel[k],
                           [plan.arm_vel[k], -plan.arm_vel[k]] if len(ik.arm_v) else [])
    return Q, V


def _mb_zmp(m_free, spec, Q, V, A):
    out = np.zeros((len(Q), 2))
    fz = np.zeros(len(Q))
    for i in range(len(Q)):
        f, tau, b = multibody_wrench(m_free, spec, Q[i], V[i], A[i])
        out[i] = multibody_zmp_np(f, tau, b)
        fz[i] = f[2]
    return out, fz


def build_reference(m: mujoco.MjModel, spec: RobotSpec, cfg_gait) -> Reference:
    """Plan the walk, solve the whole-body IK along it and cut out the episode window.

    The cart-table CoM is corrected by Kajita's two-stage preview control: the ZMP error of the
    full multibody model along the IK solution (MuJoCo inverse dynamics, on a 10 ms grid) is fed
    back through the same preview servo ``gait.zmp_iterations`` times.
    """
    import dataclasses
    g = cfg_gait
    plan = plan_walk(g)
    ik = _IK(m, spec)
    m_free = _contactless(m)
    T = g.step_length / g.speed
    t0 = T_INIT + (g.window_step - 1) * T
    W = int(getattr(g, "window_steps", 1))
    i0 = int(round(t0 / plan.dt))
    i1 = int(round((t0 + W * T) / plan.dt))
    q_start = _initial_guess(m, spec, g.com_height)
    # correction span: from one step before the window to the end of the plan's preview
    stride = max(1, int(round(0.01 / plan.dt)))
    a0 = max(0, i0 - int(round(T / plan.dt)))
    a1 = min(len(plan.t) - 1, i1 + int(round(g.preview_time / plan.dt)))
    coarse = np.arange(a0, a1 + 1, stride)
    for _ in range(g.zmp_iterations):
        q, _ = ik.solve(q_start, plan.feet[coarse[0]], plan.com[coarse[0]], iters=200)
        Qc, Vc = _solve_span(m, spec, plan, ik, coarse, q)
        Ac = np.gradient(Vc, plan.dt * stride, axis=0, edge_order=2)
        zc, _ = _mb_zmp(m_free, spec, Qc, Vc, Ac)
        err = np.zeros((len(plan.t), 2))
        for ax in range(2):
            err[a0:a1 + 1, ax] = np.interp(np.arange(a0, a1 + 1), coarse, zc[:, ax] - plan.zmp[coarse, ax])
        com, vel, acc = plan.com.copy(), plan.com_vel.copy(), plan.com_acc.copy()
        for ax in range(2):
            c, dc, ddc = preview_com(-err[:, ax], plan.dt, g.com_height, g.preview_time, x0=[0, 0, 0])
            com[:, ax] += c
            vel[:, ax] += dc
            acc[:, ax] += ddc
        plan = dataclasses.replace(plan, com=com, com_vel=vel, com_acc=acc)
    # final IK on the window at the control rate (two samples of margin for the differences)
    j0, j1 = i0 - 2, min(len(plan.t), i1 + 2)
    q, _ = ik.solve(q_start, plan.feet[j0], plan.com[j0], iters=200)
    Q, V = _solve_span(m, spec, plan, ik, np.arange(j0, j1), q)
    A = np.gradient(V, plan.dt, axis=0, edge_order=2)
    sl = slice(i0 - j0, i1 - j0)
    idx = np.arange(i0, i1)
    q0, dq0, ddq0 = Q[sl], V[sl], A[sl]
    zmp_mb, fz = _mb_zmp(m_free, spec, q0, dq0, ddq0)
    offsets = spec.sole_offsets
    F0 = np.stack([_distribute(fz[i], zmp_mb[i], plan.contact[k], plan.feet[k, :, :2], offsets)
                   for i, k in enumerate(idx)])
    pts = plan.feet[idx][:, :, None, :2] + offsets[None, None, :, :]
    return Reference(
        dt=plan.dt, t=plan.t[idx] - plan.t[i0], q0=q0, dq0=dq0, ddq0=ddq0, F0=F0,
        phase=plan.phase[idx], contact=plan.contact[idx], zmp_plan=plan.zmp[idx], zmp_mb=zmp_mb,
        com=plan.com[idx], com_vel=plan.com_vel[idx], feet=plan.feet[idx], sole_points=pts,
        vertical_force=fz, ss_left=single_support_left(plan.phase)[idx],
        stance=stance_of_step(np.clip(plan.step[idx], g.window_step, g.window_step + W - 1)),
        info={"step_period": T, "ssp": (1 - g.dsp_fraction) * T, "dsp": g.dsp_fraction * T,
              "window_start": float(plan.t[i0]), "stance": "right" if g.window_step % 2 == 1 else "left",
              "window_steps": W})


def single_support_left(phase) -> np.ndarray:
    """Per sample of a phase table (0 SSP, 1 DSP): the samples to the end of its SSP, itself
    included (0 in DSP; an SSP that runs to the table's end counts to that end)."""
    ph = np.asarray(phase)
    left = np.zeros(len(ph), np.int32)
    for k in range(len(ph) - 1, -1, -1):
        left[k] = 0 if ph[k] else (left[k + 1] if k + 1 < len(ph) else 0) + 1
    return left


def stance_of_step(step) -> np.ndarray:
    """Stance sole (0 right, 1 left) of plan step(s) ``step``: the right foot stands on odd steps
    (the left swings first), through the step's SSP and its DSP."""
    return (np.asarray(step, int) + 1) % 2
