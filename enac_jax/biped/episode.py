"""The episode: one two-phase step of MEXONE under CTC + compensator, as pure JAX functions
(or ``gait.window_steps`` consecutive steps: the stance sole of the contact model and of the
closed-form stance rows then follows the reference's per-sample ``stance``).

``Episode(cfg)`` builds (once, in Python) the MuJoCo/MJX models (true and estimated), the
reference gait and the gains; its methods are pure functions of arrays:

* ``reset(key) -> EnvState``: the reference's first state plus the initial deviations of the leg
  joint angles and velocities (the same in every episode, as the paper's §4, or drawn per episode:
  ``init.mode``); the base is shifted vertically so the stance sole stays on the floor.
* ``step(state, u) -> (state, out)``: P1 (eq. 3) + the compensation torques u on the six
  compensation joints → actuators → MJX step(s) → sole forces → ZMP deviation → reward. A fall
  (base too low or tilted, a non-foot body near the floor) or a non-finite state ends the episode:
  the state is frozen at its last finite value and ``done`` is set; NaN never propagates.
* ``rollout(theta, key, ...)``: ``lax.scan`` over the window with the SAM policy (eq. 4), and the
  ENAC statistics ψ = Σ γᵏ ∇θ log π(u_k|x_k) and R = Σ γᵏ r_k accumulated inside the scan.
  Batch with ``jax.vmap`` over keys.
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from . import controller as ctl
from .. import distributed
from . import zmp
from ..config import Config, ConfigError, resolve_path
from .gait import build_reference
from .robot import robot_spec, load_model


@struct.dataclass
class EnvState:
    d: mjx.Data
    k: jax.Array          # step index into the reference
    F: jax.Array          # (2, 4) sole forces of the last physics step
    dzmp: jax.Array       # (2,) last ZMP deviation (the ACTOR's input)
    r: jax.Array          # last reward (the SAM's r̂)
    done: jax.Array       # episode over (fell or non-finite)
    fell: jax.Array


@struct.dataclass
class EpisodeStats:
    """Per-episode accumulators (sums over the steps before a fall)."""
    n: jax.Array
    sx2: jax.Array
    sy2: jax.Array
    max_x: jax.Array
    max_y: jax.Array
    inside: jax.Array
    qerr2: jax.Array      # sum of mean-square leg joint angle errors
    verr2: jax.Array      # sum of mean-square leg joint velocity errors
    ret: jax.Array        # undiscounted return
    sig: jax.Array        # sum of the SAM σ over the steps


def _zeros_stats(dtype):
    z = jnp.zeros((), dtype)
    return EpisodeStats(n=z, sx2=z, sy2=z, max_x=z, max_y=z, inside=z, qerr2=z, verr2=z, ret=z, sig=z)


def _accumulate(st: EpisodeStats, out: dict, sigma) -> EpisodeStats:
    """The episode's running statistics after one control step's outputs ``out`` (Episode.step)."""
    dz = out["dzmp"]
    lf = out["live"].astype(jnp.float32)
    return EpisodeStats(
        n=st.n + lf, sx2=st.sx2 + lf * dz[0] ** 2, sy2=st.sy2 + lf * dz[1] ** 2,
        max_x=jnp.maximum(st.max_x, jnp.abs(dz[0])), max_y=jnp.maximum(st.max_y, jnp.abs(dz[1])),
        inside=st.inside + out["inside"].astype(jnp.float32),
        qerr2=st.qerr2 + lf * jnp.mean(out["qerr_leg"] ** 2),
        verr2=st.verr2 + lf * jnp.mean(out["verr_leg"] ** 2),
        ret=st.ret + out["r"], sig=st.sig + lf * sigma)


class Episode:
    def __init__(self, cfg: Config, reference=None):
        self.cfg = cfg
        path = resolve_path(cfg.model.path)
        m = load_model(path)
        m.opt.timestep = cfg.sim.timestep
        m.opt.iterations = cfg.sim.solver_iterations
        m.opt.ls_iterations = cfg.sim.ls_iterations
        if not cfg.sim.joint_limits:
            m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
        self.mj_model = m
        spec = robot_spec(m, cfg.model.compensation_joints, source=str(path))
        me = cfg.model_error
        self.mj_model_hat = ctl.estimated_model(
            m, me.mass_rel, me.com_rel, me.inertia_rel, seed=me.seed if me.random else None)
        dev = distributed.model_device()     # this process's own device in a multi-process run
        self.mx = mjx.put_model(m, device=dev)
        self.mx_hat = mjx.put_model(self.mj_model_hat, device=dev)
        self.spec = spec.with_contacts(self.mx, m)
        self.ref = reference if reference is not None else build_reference(m, spec, cfg.gait)
        self.gains = ctl.make_gains(self.spec, cfg.controller.gains)
        self.horizon = self.ref.horizon
        r = self.ref
        f32 = jnp.float32
        self._q0 = jnp.asarray(r.q0, f32)
        self._dq0 = jnp.asarray(r.dq0, f32)
        self._ddq0 = jnp.asarray(r.ddq0, f32)
        self._F0 = jnp.asarray(r.F0.reshape(r.horizon, 8), f32)
        self._contact = jnp.asarray(r.contact, f32)
        self._phase = jnp.asarray(r.phase, jnp.int32)
        self._kp = jnp.asarray(self.gains.kp, f32)
        self._kv = jnp.asarray(self.gains.kv, f32)
        sp = self.spec
        self._comp_dof = jnp.asarray(sp.joint_dof[sp.comp_index])
        legs = sp.leg_index.reshape(-1)
        self._leg_q = jnp.asarray(sp.joint_qpos[legs])
        self._leg_v = jnp.asarray(sp.joint_dof[legs])
        pos_joints = [i for i in legs if i not in set(sp.comp_index.tolist())]
        self._pos_q = jnp.asarray(sp.joint_qpos[pos_joints])
        self._pos_v = jnp.asarray(sp.joint_dof[pos_joints])
        self._comp_q = jnp.asarray(sp.joint_qpos[sp.comp_index])
        self._comp_v = jnp.asarray(sp.joint_dof[sp.comp_index])
        foot_tree = set()
        for b in range(m.nbody):
            a = b
            while a > 0:
                if a in set(sp.foot_bodies.tolist()):
                    foot_tree.add(b)
                    break
                a = int(m.body_parentid[a])
        self._check_bodies = jnp.asarray([b for b in range(1, m.nbody) if b not in foot_tree])
        self.stance = 0 if r.info["stance"] == "right" else 1
        # stance sole per control sample (gait.window_steps > 1: it alternates step by step);
        # a one-step window keeps the static self.stance in step(), the program as before
        st_k = getattr(r, "stance", None)
        st_k = np.full(r.horizon, self.stance) if st_k is None else np.asarray(st_k)
        self._dynamic_stance = bool(np.any(st_k != self.stance))
        self._stance = jnp.asarray(st_k, jnp.int32)
        rng = np.random.default_rng(cfg.init.seed)
        self._fixed_dev = (jnp.asarray(rng.uniform(-1, 1, len(legs)) * cfg.init.joint_dev, f32),
                           jnp.asarray(rng.uniform(-1, 1, len(legs)) * cfg.init.vel_dev, f32))
        self._weight = float(self.spec.mass * 9.81)
        self._lim = jnp.asarray(np.where(np.isfinite(sp.torque_limit), sp.torque_limit, 1e9)
                                * cfg.controller.torque_limit_scale, f32)
        self._d0 = mjx.make_data(self.mx, device=dev)
        # optional push on the trunk (config push.*): a constant world-frame force on the base
        # body's centre of mass while s.k·control_dt ∈ [start, start + duration); None (default):
        # step() is traced exactly as without the feature
        pc = cfg.push
        self._push = None
        if pc.duration > 0 and any(v != 0.0 for v in pc.force):
            xf = np.zeros((m.nbody, 6), np.float32)
            xf[self.spec.base_body, :2] = pc.force
            dt = cfg.gait.control_dt
            k0 = int(round(pc.start / dt))
            self._push = (jnp.asarray(xf, self._d0.xfrc_applied.dtype), k0,
                          k0 + max(1, int(round(pc.duration / dt))))

    def policy(self, actor_apply):
        """act(θ, x, k): the ACTOR at control step k. Multi-step windows with ``actor.mirror``: on
        a step whose stance sole is not the first step's, the input is (Δx, −Δy) and the six
        torques are swapped right_* ↔ left_*; otherwise (and always in a one-step window) it is
        ``actor_apply(θ, x)``."""
        if not (self._dynamic_stance and self.cfg.actor.mirror):
            return lambda th, x, k: actor_apply(th, x)
        perm, flip = self._mirror_perm(), jnp.asarray([1.0, -1.0], jnp.float32)

        def act(th, x, k):
            mir = self._stance[jnp.minimum(k, self.horizon - 1)] != self.stance
            u = actor_apply(th, jnp.where(mir, x * flip, x))
            return jnp.where(mir, u[perm], u)
        return act

    def _mirror_perm(self):
        """Index permutation of the six compensation torques swapping right_* and left_*."""
        names = list(self.spec.comp_names)
        swap = lambda n: ("left_" + n[6:] if n.startswith("right_") else
                          "right_" + n[5:] if n.startswith("left_") else n)
        try:
            return jnp.asarray([names.index(swap(n)) for n in names])
        except ValueError:
            raise ConfigError("actor.mirror: model.compensation_joints must pair right_*/left_* "
                              "joints (or set actor.mirror=false)") from None

    # ------------------------------------------------------------------ reset
    def initial_deviation(self, key):
        c = self.cfg.init
        if c.mode == "fixed":
            return self._fixed_dev
        k1, k2 = jax.random.split(key)
        n = self._leg_q.shape[0]
        return (jax.random.uniform(k1, (n,), minval=-1, maxval=1) * c.joint_dev,
                jax.random.uniform(k2, (n,), minval=-1, maxval=1) * c.vel_dev)

    def reset(self, key, deviation=None) -> EnvState:
        dq, dv = self.initial_deviation(key) if deviation is None else deviation
        qpos = self._q0[0].at[self._leg_q].add(dq)
        qvel = self._dq0[0].at[self._leg_v].add(dv)
        d = self._d0.replace(qpos=qpos, qvel=qvel)
        d = mjx.kinematics(self.mx, d)
        site = int(self.spec.sole_sites[self.stance])
        # the stance sole starts at the static penetration of the soft contact under the weight
        dz = d.site_xpos[site, 2] - (float(self.ref.feet[0, self.stance, 2]) - self.cfg.init.sole_penetration)
        qpos = qpos.at[2].add(-dz)
        d = self._d0.replace(qpos=qpos, qvel=qvel)
        F0 = self._F0[0].reshape(2, 4)
        z = jnp.zeros((), jnp.float32)
        return EnvState(d=d, k=jnp.zeros((), jnp.int32), F=F0, dzmp=jnp.zeros(2, jnp.float32),
                        r=z, done=jnp.zeros((), bool), fell=jnp.zeros((), bool))

    # ------------------------------------------------------------------ step
    def _fallen(self, d):
        c = self.cfg.fall
        zb = d.qpos[2]
        up = d.xmat[self.spec.base_body][:, 2]
        tilt = jnp.arccos(jnp.clip(up[2], -1.0, 1.0))
        low = jnp.min(d.xpos[self._check_bodies, 2])
        return (zb < c.min_base_height) | (tilt > c.max_tilt) | (low < c.min_body_height)

    def step(self, s: EnvState, u, reward_fn: Callable):
        """One control step. u: (6,) compensation torques on the compensation joints."""
        mx, sp = self.mx, self.spec
        k = jnp.minimum(s.k, self.horizon - 1)
        d = mjx.fwd_position(mx, s.d)
        d = mjx.fwd_velocity(mx, d)
        loaded = jnp.sum(s.F, axis=1) > 0.02 * self._weight
        sk = self._stance[k] if self._dynamic_stance else self.stance   # this sample's stance sole
        if self.cfg.controller.contacts == "reference":
            # a sole the plan puts on the floor counts once it carries load; the stance sole of
            # the window always counts (a landing foot is not treated as rigid before it lands)
            stance = jnp.arange(2) == sk
            in_contact = ((self._contact[k] > 0) & (loaded | stance)).astype(jnp.float32)
        elif self.cfg.controller.contacts == "blend":
            # the landing sole fades in with its planned share of the load (F0)
            share = jnp.sum(self._F0[k].reshape(2, 4), axis=1) / self._weight
            stance = jnp.arange(2) == sk
            in_contact = jnp.where(stance, 1.0, jnp.clip(self.cfg.controller.blend_gain * share, 0, 1))
        elif self.cfg.controller.contacts == "stance":
            in_contact = (jnp.arange(2) == sk).astype(jnp.float32)
        else:
            in_contact = loaded.astype(jnp.float32)
        gains = ctl.Gains(kp=self._kp, kv=self._kv)
        p1 = ctl.computed_torque(sp, gains, mx, self.mx_hat, d, self._q0[k], self._dq0[k],
                                 self._ddq0[k], in_contact, form=self.cfg.controller.form,
                                 contact_eps=self.cfg.controller.contact_eps,
                                 double_support=self._phase[k] == 1,
                                 stance=(sk if self.cfg.controller.contacts == "stance"
                                         and self.cfg.controller.closed_form else None))
        tau = p1.at[jnp.asarray(sp.comp_index)].add(u)
        tau = jnp.clip(tau, -self._lim, self._lim)
        d = d.replace(ctrl=tau)
        if self._push is not None:
            xf, k0, k1 = self._push
            on = (s.k >= k0) & (s.k < k1)
            d = d.replace(xfrc_applied=jnp.where(on, xf, jnp.zeros_like(xf)))
        d = mjx.fwd_actuation(mx, d)
        d = mjx.fwd_acceleration(mx, d)
        d = mjx.solve(mx, d)
        d = mjx.euler(mx, d)
        for _ in range(self.cfg.sim.substeps - 1):
            d = mjx.step(mx, d)
        F = zmp.sole_forces(sp, mx, d)
        pts = zmp.sole_points_world(sp, d)[..., :2].reshape(8, 2)
        dz = zmp.zmp_error(F.reshape(8), self._F0[k], pts)
        r = reward_fn(dz[0], dz[1])
        finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)) & jnp.all(jnp.isfinite(F))
        fell_now = ~finite | self._fallen(d)
        live = ~s.done & ~fell_now
        new_d = jax.tree_util.tree_map(lambda a, b: jnp.where(live, a, b), d, s.d)
        cop, Fr = zmp.center_of_pressure(F.reshape(8), pts)
        active = F.reshape(8) > 0.01 * self._weight
        margin = zmp.support_polygon_margin(cop, pts, active)
        q, v = new_d.qpos, new_d.qvel
        kk = jnp.minimum(k + 1, self.horizon - 1)
        out = dict(
            dzmp=jnp.where(live, dz, 0.0), r=jnp.where(live, r, 0.0),
            inside=live & (margin >= 0.002),
            qerr_pos=self._q0[kk][self._pos_q] - q[self._pos_q],
            qerr_comp=self._q0[kk][self._comp_q] - q[self._comp_q],
            verr_comp=self._dq0[kk][self._comp_v] - v[self._comp_v],
            qerr_leg=self._q0[kk][self._leg_q] - q[self._leg_q],
            verr_leg=self._dq0[kk][self._leg_v] - v[self._leg_v],
            tau_comp=tau[jnp.asarray(sp.comp_index)], live=live, phase=self._phase[k],
            F=F, base_err=ctl.position_error(sp, q, self._q0[kk])[:6],
        )
        ns = EnvState(d=new_d, k=s.k + 1,
                      F=jnp.where(live, F, s.F), dzmp=jnp.where(live, dz, s.dzmp),
                      r=jnp.where(live, r, s.r), done=s.done | fell_now,
                      fell=s.fell | (fell_now & ~s.done))
        return ns, out

    # ------------------------------------------------------------------ rollout
    def rollout(self, key, reward_fn, actor_apply=None, theta=None, sigma_fn=None,
                mode: str = "stochastic", gamma: float = 1.0, record: bool = False,
                deviation=None, explore=None):
        """One episode. mode: 'stochastic' (SAM sampling, ψ and R), 'mean' (σ = 0), 'ctc' (u = 0).

        Returns (psi, R, stats: EpisodeStats, fell, traj) where traj holds per-step records if
        ``record`` else None. Pure; vmap over ``key`` for a batch. explore (stochastic mode): a
        scalar multiplying the exploration noise (0: the mean action; ψ is then meaningless).
        """
        k_reset, k_run = jax.random.split(key)
        s0 = self.reset(k_reset, deviation)
        K = 0 if theta is None else theta.shape[0]
        psi0 = jnp.zeros((K,), jnp.float32)
        keys = jax.random.split(k_run, self.horizon)

        hold = max(1, int(self.cfg.policy.action_hold))
        act = self.policy(actor_apply) if actor_apply is not None else None

        def body(carry, xs):
            s, psi, R, st, disc, u_prev = carry
            kk = xs
            sigma = jnp.zeros((), jnp.float32)
            decide = (s.k % hold) == 0          # the compensator acts every `hold` control steps
            if mode == "ctc":
                u = jnp.zeros(6, jnp.float32)
                g = psi0
            else:
                x = s.dzmp
                if mode == "mean":
                    u = jnp.where(decide, act(theta, x, s.k), u_prev)
                    g = psi0
                else:
                    mu, vjp = jax.vjp(lambda th: act(th, x, s.k), theta)
                    sigma = sigma_fn(s.r)
                    eps = jax.random.normal(kk, mu.shape, mu.dtype)
                    noise = sigma * eps if explore is None else explore * sigma * eps
                    u = jnp.where(decide, mu + noise, u_prev)
                    (g,) = vjp(eps / sigma)          # ∇θ log π = J_μᵀ (u − μ)/σ²
                    g = jnp.where(decide, g, 0.0)
            was_live = ~s.done
            s, out = self.step(s, u, reward_fn)
            live = out["live"]
            w = jnp.where(was_live, disc, 0.0)
            psi = psi + w * g
            R = R + jnp.where(live, disc * out["r"], 0.0)
            st = _accumulate(st, out, sigma)
            rec = out if record else None
            return (s, psi, R, st, disc * gamma, u), rec

        init = (s0, psi0, jnp.zeros((), jnp.float32), _zeros_stats(jnp.float32),
                jnp.ones((), jnp.float32), jnp.zeros(6, jnp.float32))
        (s, psi, R, st, _, _), traj = jax.lax.scan(body, init, keys)
        return psi, R, st, s.fell, traj


def summarize(stats: EpisodeStats, fell, horizon: int) -> dict:
    """Episode metrics in the units of the eval JSON (arrays over a batch → means)."""
    n = np.maximum(np.asarray(stats.n), 1.0)
    rx = np.sqrt(np.asarray(stats.sx2) / n)
    ry = np.sqrt(np.asarray(stats.sy2) / n)
    return {
        "episodes": int(np.size(n)),
        "fell": int(np.sum(np.asarray(fell))),
        "zmp_rms_x_mm": float(np.mean(rx) * 1e3),
        "zmp_rms_y_mm": float(np.mean(ry) * 1e3),
        "zmp_rms_mm": float(np.mean(np.sqrt(rx ** 2 + ry ** 2)) * 1e3),
        "zmp_max_x_mm": float(np.max(np.asarray(stats.max_x)) * 1e3),
        "zmp_max_y_mm": float(np.max(np.asarray(stats.max_y)) * 1e3),
        "zmp_inside_fraction": float(np.mean(np.asarray(stats.inside) / horizon)),
        "joint_pos_rms_rad": float(np.mean(np.sqrt(np.asarray(stats.qerr2) / n))),
        "joint_vel_rms_rad_s": float(np.mean(np.sqrt(np.asarray(stats.verr2) / n))),
        "return": float(np.mean(np.asarray(stats.ret))),
    }



