"""The episode: one two-phase step of MEXONE under CTC + compensator (or ``gait.window_steps``
consecutive steps: the stance sole of the contact model and of the closed-form stance rows then
follows the reference's per-sample ``stance``), as data plus pure functions.

* :class:`EnvParams` (a pytree) holds everything an experimental condition changes: the reference
  tables, the gains and torque limits, the estimated model's inertial parameters (the model
  error), the initial deviation, the push, the stance schedule. A condition is an ``EnvParams``
  value (:meth:`Episode.condition`), a batch of conditions is a batched ``EnvParams`` under
  ``jax.vmap``; nothing is copied or patched.
* :class:`Episode` holds what fixes the compiled program: the true MuJoCo / MJX model, the robot's
  index maps, the controller and contact options of the config, the window's length and whether
  its stance sole alternates. ``Episode(cfg).params`` is the config's own condition.
* ``reset(params, key) -> EnvState``: the reference's first state plus the initial deviation of the
  leg joint angles and velocities (``params.init_dev``, or drawn from ``key`` when
  ``params.init_random``); the base is shifted vertically so the stance sole stays on the floor.
* ``step(params, state, u, reward_fn) -> (state, out)``: P1 (eq. 3) + the compensation torques u on
  the six compensation joints → actuators → MJX step(s) → sole forces → ZMP deviation → reward. A
  fall (base too low or tilted, a non-foot body near the floor) or a non-finite state ends the
  episode: the state is frozen at its last finite value and ``done`` is set; NaN never propagates.
* ``rollout(params, key, ...)``: ``lax.scan`` over the window with the SAM policy (eq. 4; the
  caller passes the ACTOR, σ(r̂) and the sampler with its score, so the biped does not import
  the learners), accumulating the ENAC statistics ψ = Σ γᵏ ∇θ log π(u_k|x_k) and R = Σ γᵏ r_k.
  Batch with ``jax.vmap`` over keys (and over params for a sweep of conditions).
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from . import controller as ctl
from . import kinematics as kin
from .. import distributed
from .. import dynamics
from . import stabiliser as stab
from . import warp_split
from . import zmp
from ..config import Config, ConfigError, resolve_path
from ..learn.policy import time_basis
from .gait import build_reference, single_support_left
from .robot import robot_spec, load_model


def _ix(a):
    """An int32 index array on the default device, cast on the host: ``jax.device_put`` runs no
    XLA program, where ``jnp.asarray`` compiles one small program per new shape."""
    return jax.device_put(np.asarray(a, np.int32))


def _f32(a):
    """A float32 array on the default device, rounded on the host as XLA's convert rounds
    (``jnp.asarray(x, float32)`` of a float64 array compiles one small XLA program per shape,
    each a kernel compile on a cold GPU cache; ``jax.device_put`` compiles none)."""
    return jax.device_put(np.asarray(a, np.float32))


def _warp_model(m: mujoco.MjModel, device, graph: str = "auto"):
    """MJX's Warp backend of ``m`` (``mjx.put_model(m, impl="warp")``; ``graph``: ``sim.warp_graph``),
    or a ConfigError naming ``sim.impl`` when warp-lang is missing."""
    try:
        import warp
        # Warp prints its start-up banner and a line per kernel module on stdout, which carries
        # the commands' JSON results; its cache directory is runtime.configure's
        warp.config.log_level = warp.LOG_WARNING
        if graph == "warp" and (device or jax.devices()[0]).platform != "gpu":
            raise ConfigError("sim.warp_graph: warp (Warp's own CUDA graphs) needs a GPU; "
                              "auto, jax or none run on the CPU")
        mode = None if graph == "auto" else warp.JaxCallableGraphMode[graph.upper()]
        mx = mjx.put_model(m, device=device, impl="warp", graph_mode=mode)
    except (RuntimeError, ImportError) as e:
        raise ConfigError(f"sim.impl: warp needs the warp-lang package "
                          f"(pip install 'mujoco-mjx[warp]'): {e}") from None
    # Warp's kernels print a warning per world and step when the solver stops at its iteration
    # limit, which this project's few solver iterations do by design (RESULTS §1); the contact
    # and constraint buffer overflow warnings stay on. (The switch is Warp's own option, not in
    # MuJoCo's MjOption: MJX keeps it in the option's implementation part.)
    from mujoco.mjx.third_party.mujoco_warp import OverflowType
    quiet = ~int(OverflowType.ITERATIONS) & ~int(OverflowType.LS_ITERATIONS)
    return mx.tree_replace({"opt._impl.warn_overflow": int(mx.opt._impl.warn_overflow) & quiet})


def _warp_data(m: mujoco.MjModel, device, worlds: int, ncon: int):
    """Warp ``Data`` whose buffers hold ``worlds`` episodes stepped at once: the contact buffer is
    shared by all the worlds of a call (``naconmax`` in all, one per colliding sole sphere and
    world: ``ncon``), the constraint rows are per world (``njmax``: each contact's pyramid, plus the
    joint ranges when they are on)."""
    condim = int(np.max(m.geom_condim))
    rows = 2 * (condim - 1) if m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL else condim
    limits = 0 if m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_LIMIT else 2 * m.njnt
    return mjx.make_data(m, device=device, impl="warp", naconmax=ncon * worlds,
                         njmax=ncon * rows + limits)


def _in_program(d):
    """``d`` with its large constant-valued arrays (Warp's contact buffer) made inside the
    program (``jnp.full``) instead of embedded in it as literals of many megabytes."""
    def leaf(x):
        if x.size < (1 << 16):
            return x
        a = np.asarray(x)
        v = a.reshape(-1)[0]
        return jnp.full(a.shape, v, a.dtype) if np.all(a == v) else x
    return jax.tree_util.tree_map(leaf, d)


# the fields that carry a Warp world's state from one step to the next (and what the next step's
# controller reads before it recomputes the rest)
_STATE_FIELDS = ("qpos", "qvel", "act", "qacc_warmstart", "time", "ctrl", "qfrc_constraint",
                 "sensordata")


def _freeze(live, d, old, warp: bool):
    """``d`` where ``live``, else ``old``: a fallen episode stays at its last finite state. For
    MJX's JAX implementation every field; for Warp the per-world state fields (its contact
    buffer is shared by the worlds of a call and must not be selected per world)."""
    if not warp:
        return jax.tree_util.tree_map(lambda a, b: jnp.where(live, a, b), d, old)
    return d.replace(**{f: jnp.where(live, getattr(d, f), getattr(old, f)) for f in _STATE_FIELDS})


@struct.dataclass
class EnvState:
    d: mjx.Data
    k: jax.Array          # step index into the reference
    F: jax.Array          # (2, 4) sole forces of the last physics step
    dzmp: jax.Array       # (2,) last ZMP deviation (the ACTOR's input)
    r: jax.Array          # last reward (the SAM's r̂)
    done: jax.Array       # episode over (fell or non-finite)
    fell: jax.Array
    dcm_int: jax.Array    # (2,) the stabiliser's DCM integral ∫(ξ − ξ_ref) dt (zero without one)
    foot_off: jax.Array   # (2, 2) the soles' landing offsets of the step adjustment (world x, y)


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


def zero_stats(dtype):
    z = jnp.zeros((), dtype)
    return EpisodeStats(n=z, sx2=z, sy2=z, max_x=z, max_y=z, inside=z, qerr2=z, verr2=z, ret=z, sig=z)


def accumulate(st: EpisodeStats, out: dict, sigma) -> EpisodeStats:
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


@struct.dataclass
class EnvParams:
    """Everything an experimental condition changes, as arrays (a pytree; vmap a batch of them).

    Reference tables over the window's H control samples: ``q0`` (H, nq), ``dq0``, ``ddq0``
    (H, nv), nominal sole forces ``F0`` (H, 8), planned contacts ``contact`` (H, 2), gait phase
    ``phase`` (H,) (1 = double support), stance sole ``stance`` (H,) (0 right, 1 left), control
    samples to the end of the single support ``ss_left`` (H,) (0 in double support), the
    planned centre of mass ``com_ref`` and its velocity ``com_vel_ref`` (H, 3) (the stabiliser's);
    ``sole_z0``: the height the first stance sole starts at (plan minus the static penetration).
    Controller: ``kp``, ``kv`` (nv,), ``torque_limit`` (nu,). Model error: ``hat``, the estimated
    model's inertial parameters; with ``hat_random`` every rollout draws its own instead (per
    link, the true mass, CoM offset and inertia × (1 + U(−1, 1) × ``hat_scale`` = (mass, com,
    inertia) relative errors), from its key. Initial state: ``init_dev`` = (Δq, Δq̇) of the leg joints,
    used when ``init_random`` is false; else drawn uniformly in ±``init_scale`` = (joint, velocity)
    from the reset key. Push: the world wrench ``push_force`` (nbody, 6) on while the control step
    k is in [``push_window[0]``, ``push_window[1]``) (an empty window: no push).
    """
    q0: jax.Array
    dq0: jax.Array
    ddq0: jax.Array
    F0: jax.Array
    contact: jax.Array
    phase: jax.Array
    stance: jax.Array
    ss_left: jax.Array
    com_ref: jax.Array
    com_vel_ref: jax.Array
    sole_z0: jax.Array
    kp: jax.Array
    kv: jax.Array
    torque_limit: jax.Array
    hat: ctl.EstimatedInertia
    hat_random: jax.Array
    hat_scale: jax.Array
    init_dev: tuple
    init_random: jax.Array
    init_scale: jax.Array
    push_force: jax.Array
    push_window: jax.Array

    @property
    def horizon(self) -> int:
        return self.q0.shape[-2]

    def at_deviation(self, deviation) -> "EnvParams":
        """This condition from the initial deviation ``deviation`` = (Δq, Δq̇), every episode."""
        dq, dv = deviation
        return self.replace(init_dev=(jnp.asarray(dq, jnp.float32), jnp.asarray(dv, jnp.float32)),
                            init_random=jnp.zeros((), bool))

    def nominal(self) -> "EnvParams":
        """This condition from its fixed initial deviation (``init_dev``), whatever ``init.mode``."""
        return self.replace(init_random=jnp.zeros((), bool))


class Episode:
    """The program-fixing part of the episode (see the module docstring); ``self.params`` is the
    config's condition. Methods are pure functions of their array arguments."""

    def __init__(self, cfg: Config, reference=None):
        self.cfg = cfg
        path = resolve_path(cfg.model.path)
        m = load_model(path)
        m.opt.timestep = cfg.sim.timestep
        m.opt.iterations = cfg.sim.solver_iterations
        m.opt.ls_iterations = cfg.sim.ls_iterations
        m.opt.solver = {"newton": mujoco.mjtSolver.mjSOL_NEWTON,
                        "cg": mujoco.mjtSolver.mjSOL_CG}[cfg.sim.solver]
        m.opt.jacobian = {"auto": mujoco.mjtJacobian.mjJAC_AUTO,
                          "dense": mujoco.mjtJacobian.mjJAC_DENSE,
                          "sparse": mujoco.mjtJacobian.mjJAC_SPARSE}[cfg.sim.jacobian]
        if not cfg.sim.warmstart:
            m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)
        if not cfg.sim.joint_limits:
            m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
        self.mj_model = m
        spec = robot_spec(m, cfg.model.compensation_joints, source=str(path))
        dev = distributed.model_device()     # this process's own device in a multi-process run
        # self.mx (MJX's JAX implementation) serves the controller, the estimated model and
        # the Jacobians; self.mx_sim steps the physics (the same model, or MJX's Warp backend)
        self.mx = mjx.put_model(m, device=dev)
        self.warp = cfg.sim.impl == "warp"
        self.mx_sim = _warp_model(m, dev, cfg.sim.warp_graph) if self.warp else self.mx
        # sim.warp_kinematics: step1: the physics' position and velocity stages serve the
        # controller (MuJoCo Warp's step1 before it, step2 after it)
        self._split = self.warp and cfg.sim.warp_kinematics == "step1"
        if self._split and not warp_split.available():
            raise ConfigError("sim.warp_kinematics: step1 needs MJX's Warp step binding "
                              "(mujoco.mjx.warp.forward._step_shim); this mujoco-mjx has none: "
                              "use warp")
        self.spec = spec
        self.ref = reference if reference is not None else build_reference(m, spec, cfg.gait)
        self.gains = ctl.make_gains(self.spec, cfg.controller.gains)
        self.horizon = self.ref.horizon
        r = self.ref
        sp = self.spec
        legs = sp.leg_index.reshape(-1)
        self.leg_q = _ix(sp.joint_qpos[legs])
        self.leg_v = _ix(sp.joint_dof[legs])
        comp = set(sp.comp_index.tolist())
        pos_joints = [i for i in legs if i not in comp]
        self._pos_q = _ix(sp.joint_qpos[pos_joints])
        self._comp_q = _ix(sp.joint_qpos[sp.comp_index])
        self._comp_v = _ix(sp.joint_dof[sp.comp_index])
        feet = set(sp.foot_bodies.tolist())
        foot_tree = set()
        for b in range(m.nbody):
            a = b
            while a > 0:
                if a in feet:
                    foot_tree.add(b)
                    break
                a = int(m.body_parentid[a])
        self._check_bodies = _ix([b for b in range(1, m.nbody) if b not in foot_tree])
        # the first step's stance sole; a one-step window keeps it static in step() (the program
        # then has no per-sample stance lookup), a multi-step window reads params.stance
        self.stance = 0 if r.info["stance"] == "right" else 1
        st_k = getattr(r, "stance", None)
        st_k = np.full(r.horizon, self.stance) if st_k is None else np.asarray(st_k)
        self.dynamic_stance = bool(np.any(st_k != self.stance))
        self._weight = float(self.spec.mass * 9.81)
        self._cop_box = self._yaw = None
        # double support with the plan's wrench split (controller.dcm.ds_split: planned)
        self._ds_planned = (cfg.controller.stabiliser == "dcm"
                            and cfg.controller.dcm.ds_split == "planned")
        if cfg.controller.stabiliser == "dcm":
            self._dcm_idx = stab.dcm_indices(m, self.spec)
            self._omega = float(np.sqrt(stab.G / cfg.gait.com_height))
            lim = cfg.controller.dcm.cop_limit
            if lim > 0:
                off = np.asarray(self.spec.sole_offsets)
                lo, hi = off.min(axis=0), off.max(axis=0)
                mid, half = (lo + hi) / 2, (hi - lo) / 2 * lim
                self._cop_box = (_f32(mid - half),
                                 _f32(mid + half))
                if cfg.controller.dcm.yaw_limit > 0:
                    geoms = np.asarray(self.spec.sole_geoms).reshape(-1)
                    self._yaw = (_f32(mid),
                                 _f32((hi - lo) / 2),
                                 float(np.max(m.geom_friction[geoms, 0])),
                                 float(cfg.controller.dcm.yaw_limit))
        com_ref = np.asarray(r.com, np.float64)
        com_vel_ref = getattr(r, "com_vel", None)
        if com_vel_ref is None:
            com_vel_ref = (np.gradient(com_ref, r.dt, axis=0) if r.horizon > 1
                           else np.zeros_like(com_ref))
        # the reset's stance-sole height from the package's own forward kinematics (one loop
        # over the tree's depth in the program) rather than mjx.kinematics, whose per-level
        # batches are about a third of the update's HLO for that one number
        self._rb = dynamics.RigidBodyModel.from_mujoco(m)
        site = int(self.spec.sole_sites[self.stance])
        self._sole_body = int(m.site_bodyid[site])
        self._sole_local = _f32(m.site_pos[site])
        # sim.kinematics: tree: the kinematics stage as one scan over the tree's depth
        self._tree = (kin.plan(m) if cfg.sim.kinematics == "tree" and kin.supported(m) else None)
        self._velocity = (ctl.fwd_velocity if cfg.sim.velocity == "tree"
                          and ctl.velocity_stage_supported(m) else mjx.fwd_velocity)
        self._d0 = (_warp_data(m, dev, cfg.sim.warp_worlds, int(np.size(spec.sole_geoms))) if self.warp
                    else mjx.make_data(self.mx, device=dev))
        # sim.warp_kinematics: jax: a JAX-implementation Data the controller's position stages
        # fill from the Warp state (the fields it does not read are dead code to XLA)
        self._dj0 = (mjx.make_data(self.mx, device=dev)
                     if self.warp and cfg.sim.warp_kinematics == "jax" else None)
        rng = np.random.default_rng(cfg.init.seed)
        fixed_dev = (_f32(rng.uniform(-1, 1, len(legs)) * cfg.init.joint_dev),
                     _f32(rng.uniform(-1, 1, len(legs)) * cfg.init.vel_dev))
        me = cfg.model_error
        ss_left = r.ss_left if r.ss_left is not None else single_support_left(r.phase)
        self.params = EnvParams(
            q0=_f32(r.q0), dq0=_f32(r.dq0), ddq0=_f32(r.ddq0),
            F0=_f32(r.F0.reshape(r.horizon, 8)), contact=_f32(r.contact),
            phase=_ix(r.phase), stance=_ix(st_k),
            ss_left=_ix(ss_left),
            com_ref=_f32(com_ref), com_vel_ref=_f32(com_vel_ref),
            sole_z0=_f32(float(r.feet[0, self.stance, 2]) - cfg.init.sole_penetration),
            kp=_f32(self.gains.kp), kv=_f32(self.gains.kv),
            torque_limit=_f32(np.where(np.isfinite(sp.torque_limit), sp.torque_limit, 1e9)
                             * cfg.controller.torque_limit_scale),
            **self._model_error_arrays(me),
            init_dev=fixed_dev, init_random=jax.device_put(np.asarray(cfg.init.mode == "random")),
            init_scale=_f32([cfg.init.joint_dev, cfg.init.vel_dev]),
            **self._push_arrays(cfg.push))

    # ------------------------------------------------------------------ conditions
    def _push_arrays(self, pc) -> dict:
        """``push_force``, ``push_window`` of a push config: a constant world-frame force on the
        base body's centre of mass while k·control_dt ∈ [start, start + duration)."""
        xf = np.zeros((self.mj_model.nbody, 6), np.float32)
        window = np.zeros(2, np.int32)
        if pc.duration > 0 and any(v != 0.0 for v in pc.force):
            xf[self.spec.base_body, :2] = pc.force
            dt = self.cfg.gait.control_dt
            k0 = int(round(pc.start / dt))
            window[:] = (k0, k0 + max(1, int(round(pc.duration / dt))))
        return dict(push_force=jax.device_put(xf.astype(self._d0.xfrc_applied.dtype)),
                    push_window=_ix(window))

    def _model_error_arrays(self, me) -> dict:
        """``hat``, ``hat_random``, ``hat_scale`` of a model_error config: the estimated model
        it draws (from ``me.seed``), and, with ``me.per_rollout``, the errors each rollout draws
        its own from."""
        return dict(hat=ctl.estimated_inertia(self.mj_model, me.mass_rel, me.com_rel,
                                              me.inertia_rel, seed=me.seed if me.random else None),
                    hat_random=jax.device_put(np.asarray(me.per_rollout)),
                    hat_scale=_f32([me.mass_rel, me.com_rel, me.inertia_rel]))

    def condition(self, params: EnvParams | None = None, *, deviation=None, model_error=None,
                  push=None) -> EnvParams:
        """``params`` (default: the config's) with another initial deviation (Δq, Δq̇), model
        error (a ``model_error`` config section: the estimated model it draws) or push (a
        ``push`` config section). The result runs in the same compiled programs."""
        p = self.params if params is None else params
        if deviation is not None:
            p = p.at_deviation(deviation)
        if model_error is not None:
            p = p.replace(**self._model_error_arrays(model_error))
        if push is not None:
            p = p.replace(**self._push_arrays(push))
        return p

    def estimated_mj_model(self, params: EnvParams | None = None) -> mujoco.MjModel:
        """The estimated model of ``params`` as a MuJoCo model (for MuJoCo C baselines)."""
        return (self.params if params is None else params).hat.to_mujoco(self.mj_model)

    def mirror_perm(self):
        """Index permutation (numpy) of the compensation torques swapping right_* and left_*."""
        names = list(self.spec.comp_names)
        swap = lambda n: ("left_" + n[6:] if n.startswith("right_") else
                          "right_" + n[5:] if n.startswith("left_") else n)
        try:
            return np.asarray([names.index(swap(n)) for n in names])
        except ValueError:
            raise ConfigError("actor.mirror: model.compensation_joints must pair right_*/left_* "
                              "joints (or set actor.mirror=false)") from None

    def mirror_sign(self):
        """(n,) ±1 per compensation torque under the mirror of :meth:`mirror_perm`: the reflection
        y → −y takes a rotation about a joint's axis a to one about −M a (M = diag(1, −1, 1); an
        angular velocity is a pseudovector), so the torque keeps its sign where the partner
        joint's axis is −M a (pitch: y axes) and flips where it is M a (roll, yaw: x, z axes).
        The axes are the world axes at the model's qpos0."""
        m = self.mj_model
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        names = list(self.spec.comp_names)
        perm = self.mirror_perm()
        axis = lambda n: d.xaxis[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]
        M = np.array([1.0, -1.0, 1.0])
        sign = []
        for i, n in enumerate(names):
            a, b = axis(n), axis(names[int(perm[i])])
            s = float(np.dot(b, -M * a))
            if abs(abs(s) - 1.0) > 1e-6:
                raise ConfigError(f"actor.mirror: {n} and {names[int(perm[i])]} are not mirror "
                                  "images of each other (or set actor.mirror=false)")
            sign.append(np.sign(s))
        return jnp.asarray(np.array(sign), jnp.float32)

    def policy(self, actor_apply):
        """act(params, θ, x, k): the ACTOR at control step k, plus the feedforward of
        ``actor.time_basis``. Multi-step windows with ``actor.mirror``: on a step whose stance
        sole is not the first step's, the input is (Δx, −Δy) and the torques are swapped
        right_* ↔ left_* (roll and yaw torques with their sign changed: :meth:`mirror_sign`);
        otherwise (and always in a one-step window) it is ``actor_apply(θ, x)``.
        With ``actor.time_basis`` B > 0 the last B × n entries of θ are feedforward weights W
        (B, n) (:func:`enac_jax.run.trainer.build_actor` keeps them out of the ACTOR's part), and
        φ(k) W (:func:`enac_jax.learn.policy.time_basis`) is added to the ACTOR's torques before
        the mirror: the functions span each step of the window (a step runs from the lift-off
        where ``params.stance`` changes to the next), so one W is the feedforward of every step,
        mirrored like the ACTOR on the other stance leg. ``actor.double_support``: in double
        support (``params.phase`` 1) the ACTOR's second parameter set ("own"; θ = [single
        support's, double support's, feedforward]) or no ACTOR ("none")."""
        B = int(self.cfg.actor.time_basis)
        n, H = len(self.spec.comp_index), self.horizon
        ds_mode = self.cfg.actor.double_support
        if ds_mode != "shared":
            phase_apply = actor_apply

            def actor_apply(th, x, k, params):
                ds = params.phase[jnp.minimum(k, H - 1)] == 1
                if ds_mode == "none":
                    return jnp.where(ds, 0.0, phase_apply(th, x))
                half = (th.shape[0] - B * n) // 2
                return jnp.where(ds, phase_apply(th[half:2 * half], x), phase_apply(th[:half], x))
        else:
            shared_apply = actor_apply
            actor_apply = lambda th, x, k, params: shared_apply(th, x)
        if B == 0:
            u_of = lambda params, th, x, k: actor_apply(th, x, k, params)
        elif not self.dynamic_stance:
            u_of = lambda params, th, x, k: (actor_apply(th, x, k, params)
                                             + time_basis(k, H, B) @ th[-B * n:].reshape(B, n))
        else:
            idx = jnp.arange(H)

            def u_of(params, th, x, k):
                st = params.stance
                start = jnp.concatenate([jnp.ones(1, bool), st[1:] != st[:-1]])
                k0 = jnp.max(jnp.where(start & (idx <= k), idx, 0))
                k1 = jnp.min(jnp.where(start & (idx > k), idx, H))
                phi = time_basis(k - k0, k1 - k0, B)
                return actor_apply(th, x, k, params) + phi @ th[-B * n:].reshape(B, n)
        if not (self.dynamic_stance and self.cfg.actor.mirror):
            return u_of
        perm, flip = self.mirror_perm(), jnp.asarray([1.0, -1.0], jnp.float32)
        sign = self.mirror_sign()

        soles_in = self.cfg.actor.double_support_input == "soles"

        def act(params, th, x, k):
            kc = jnp.minimum(k, self.horizon - 1)
            mir = params.stance[kc] != self.stance
            f = jnp.where(params.phase[kc] == 1, 1.0, flip) if soles_in else flip
            u = u_of(params, th, jnp.where(mir, x * f, x), k)
            return jnp.where(mir, u[perm] * sign, u)
        return act

    # ------------------------------------------------------------------ reset
    def initial_deviation(self, params: EnvParams, key):
        """(Δq, Δq̇) of the leg joints: ``params.init_dev``, or drawn from ``key``."""
        k1, k2 = jax.random.split(key)
        n = self.leg_q.shape[0]
        draw = (jax.random.uniform(k1, (n,), minval=-1, maxval=1) * params.init_scale[0],
                jax.random.uniform(k2, (n,), minval=-1, maxval=1) * params.init_scale[1])
        return tuple(jnp.where(params.init_random, d, f) for d, f in zip(draw, params.init_dev))

    def draw_model(self, params: EnvParams, key) -> EnvParams:
        """``params`` with the estimated model drawn from ``key`` where ``params.hat_random``
        (per link and parameter uniform in ±``hat_scale``, the distribution
        :func:`enac_jax.dynamics.inertial_errors` draws a seed's errors from; the world body
        untouched), else unchanged. Called by :meth:`rollout` with ``model_error.per_rollout``."""
        m = self.mj_model
        u = jax.random.uniform(key, (3, m.nbody), minval=-1, maxval=1).at[:, 0].set(0.0)
        drawn = ctl.perturbed_inertia(m, *(u * params.hat_scale[:, None]))
        hat = jax.tree_util.tree_map(lambda a, b: jnp.where(params.hat_random, a, b), drawn,
                                     params.hat)
        return params.replace(hat=hat)

    def reset(self, params: EnvParams, key) -> EnvState:
        dq, dv = self.initial_deviation(params, key)
        qpos = params.q0[0].at[self.leg_q].add(dq)
        qvel = params.dq0[0].at[self.leg_v].add(dv)
        d0 = _in_program(self._d0) if self.warp else self._d0
        xpos, xmat = dynamics.body_frame(self._rb, qpos, self._sole_body)
        sole_z = xpos[2] + xmat[2] @ self._sole_local
        # the stance sole starts at the static penetration of the soft contact under the weight
        qpos = qpos.at[2].add(-(sole_z - params.sole_z0))
        d = d0.replace(qpos=qpos, qvel=qvel)
        z = jnp.zeros((), jnp.float32)
        return EnvState(d=d, k=jnp.zeros((), jnp.int32), F=params.F0[0].reshape(2, 4),
                        dzmp=jnp.zeros(2, jnp.float32), r=z, done=jnp.zeros((), bool),
                        fell=jnp.zeros((), bool), dcm_int=jnp.zeros(2, jnp.float32),
                        foot_off=jnp.zeros((2, 2), jnp.float32))

    def check_worlds(self, n: int, what: str) -> None:
        """ConfigError unless one program may step ``n`` episodes at once (``sim.warp_worlds``
        with Warp, whose contact buffer is sized for that many; anything with MJX's JAX)."""
        if self.warp and n > self.cfg.sim.warp_worlds:
            raise ConfigError(f"sim.warp_worlds: {self.cfg.sim.warp_worlds} is fewer than the {n} "
                              f"episodes {what} steps at once")

    # ------------------------------------------------------------------ step
    def _fallen(self, d):
        c = self.cfg.fall
        zb = d.qpos[2]
        up = d.xmat[self.spec.base_body][:, 2]
        tilt = jnp.arccos(jnp.clip(up[2], -1.0, 1.0))
        low = jnp.min(d.xpos[self._check_bodies, 2])
        return (zb < c.min_base_height) | (tilt > c.max_tilt) | (low < c.min_body_height)

    def step(self, params: EnvParams, s: EnvState, u, reward_fn: Callable):
        """One control step. u: (n,) compensation torques on the n compensation joints."""
        mx, sp, p, cc = self.mx, self.spec, params, self.cfg.controller
        k = jnp.minimum(s.k, self.horizon - 1)
        with jax.named_scope("position_velocity"):   # (names the stages in HLO and profiles)
            if self._dj0 is not None:   # the position stages in JAX, on the Warp state's fields
                dj = self._dj0.replace(**{f: getattr(s.d, f) for f in _STATE_FIELDS})
                dj = (mjx.kinematics(mx, dj) if self._tree is None
                      else kin.kinematics(self._tree, mx, dj))
                d = ctl.com_velocity(mx, mjx.com_pos(mx, dj))
            elif self._split:   # the physics' own stages: MuJoCo Warp's step1
                d = warp_split.step1(self.mx_sim, s.d)
            elif self.warp:   # Warp exposes the position stages; the velocity stage is ours
                d = ctl.com_velocity(mx, mjx.com_pos(self.mx_sim, mjx.kinematics(self.mx_sim, s.d)))
            else:
                d = kin.fwd_position(self._tree, mx, s.d)
                d = self._velocity(mx, d)
        loaded = jnp.sum(s.F, axis=1) > 0.02 * self._weight
        sk = p.stance[k] if self.dynamic_stance else self.stance   # this sample's stance sole
        if cc.contacts == "reference":
            # a sole the plan puts on the floor counts once it carries load; the stance sole of
            # the window always counts (a landing foot is not treated as rigid before it lands)
            stance = jnp.arange(2) == sk
            in_contact = ((p.contact[k] > 0) & (loaded | stance)).astype(jnp.float32)
        elif cc.contacts == "blend":
            # the landing sole fades in with its planned share of the load (F0)
            share = jnp.sum(p.F0[k].reshape(2, 4), axis=1) / self._weight
            stance = jnp.arange(2) == sk
            in_contact = jnp.where(stance, 1.0, jnp.clip(cc.blend_gain * share, 0, 1))
        elif cc.contacts == "stance":
            in_contact = (jnp.arange(2) == sk).astype(jnp.float32)
        else:
            in_contact = loaded.astype(jnp.float32)
        gains = ctl.Gains(kp=p.kp, kv=p.kv)
        mx_hat = p.hat.apply(mx)
        da, dcm_int, diag, foot_off = None, s.dcm_int, {}, s.foot_off
        q0k, dq0k = p.q0[k], p.dq0[k]
        with jax.named_scope("stabiliser"):
            if cc.stabiliser == "dcm":
                com = stab.estimated_com(mx_hat, d)
                c_ref, cd_ref = p.com_ref[k], p.com_vel_ref[k]
                if cc.dcm.step_gain > 0:
                    # step adjustment: the path (CoM / DCM reference) follows the soles' offsets by
                    # their planned share of the load; the swing sole's offset follows the DCM error
                    # from it; the legs' joint references follow each sole's offset from the path
                    dt = self.cfg.gait.control_dt
                    share = lambda j: zmp.load_shares(p.F0[j].reshape(2, 4))
                    shift = share(k) @ s.foot_off
                    shift_vel = (shift - share(jnp.maximum(k - 1, 0)) @ s.foot_off) / dt
                    z1 = jnp.zeros(1, c_ref.dtype)
                    c_ref = c_ref + jnp.concatenate([shift, z1])
                    cd_ref = cd_ref + jnp.concatenate([shift_vel, z1])
                    e_xi = stab.dcm_error(self._omega, com[0][:2], com[1][:2], c_ref[:2],
                                          cd_ref[:2])
                    foot_off = stab.step_offset(cc.dcm, s.foot_off, e_xi, 1 - sk, p.phase[k] == 0,
                                                p.ss_left[k])
                    dq_leg, dv_leg = stab.leg_offset(sp, mx, d, foot_off - shift,
                                                     (foot_off - s.foot_off) / dt - shift_vel)
                    legs = jnp.asarray(sp.leg_index.reshape(-1))
                    q0k = q0k.at[jnp.asarray(sp.joint_qpos)[legs]].add(dq_leg.reshape(-1))
                    dq0k = dq0k.at[jnp.asarray(sp.joint_dof)[legs]].add(dv_leg.reshape(-1))
                da, dcm_int, diag = stab.stabiliser_acceleration(
                    cc.dcm, self._dcm_idx, self._omega, self.cfg.gait.control_dt, mx_hat, d,
                    q0k, dq0k, p.kp, p.kv, ctl.position_error(sp, d.qpos, q0k),
                    c_ref, cd_ref, s.dcm_int, 1 - sk, p.phase[k] == 0, com=com)
                if cc.dcm.step_gain > 0:
                    diag = dict(diag, foot_off=foot_off)
        with jax.named_scope("computed_torque"):
            p1 = ctl.computed_torque(
                sp, gains, mx, mx_hat, d, q0k, dq0k, p.ddq0[k], in_contact, form=cc.form,
                contact_eps=cc.contact_eps, double_support=p.phase[k] == 1,
                stance=sk if cc.contacts == "stance" and cc.closed_form else None,
                da=da, cop_box=self._cop_box, yaw=self._yaw,
                ds_F0=p.F0[k].reshape(2, 4) if self._ds_planned else None)
        tau = p1.at[jnp.asarray(sp.comp_index)].add(u)
        tau = jnp.clip(tau, -p.torque_limit, p.torque_limit)
        on = (s.k >= p.push_window[0]) & (s.k < p.push_window[1])
        d = (s.d if self._dj0 is not None else d).replace(
            ctrl=tau, xfrc_applied=jnp.where(on, p.push_force, 0.0))
        with jax.named_scope("physics"):
            if self._split:   # the rest of the step (actuation to integration), then whole steps
                d = warp_split.step2(self.mx_sim, d)
                for _ in range(self.cfg.sim.substeps - 1):
                    d = mjx.step(self.mx_sim, d)
            elif self.warp:   # whole steps (the position stages again, then the rest, sensors too)
                for _ in range(self.cfg.sim.substeps):
                    d = mjx.step(self.mx_sim, d)
            else:
                d = mjx.fwd_actuation(mx, d)
                d = mjx.fwd_acceleration(mx, d)
                d = mjx.solve(mx, d)
                if self.cfg.sim.substeps == 1:   # the sole touch sensors (mjx.step has its own)
                    d = mjx.sensor_acc(mx, d)
                d = mjx.euler(mx, d)
                for _ in range(self.cfg.sim.substeps - 1):
                    d = mjx.step(mx, d)
        with jax.named_scope("readout"):
            F = zmp.sole_forces(sp, d)
            pts = zmp.sole_points_world(sp, d)[..., :2].reshape(8, 2)
            if self.cfg.reward.zmp == "sole":     # eq. (2) per sole, weighted by its share of F0
                dzs, w = zmp.sole_zmp_errors(F, p.F0[k].reshape(2, 4), sp.l1, sp.l2, sp.l3)
                dz = jnp.sum(w[:, None] * dzs, axis=0)
                r = jnp.sum(w * jax.vmap(reward_fn)(dzs[:, 0], dzs[:, 1]))
            else:
                dz = zmp.zmp_error(F.reshape(8), p.F0[k], pts)
                r = reward_fn(dz[0], dz[1])
            finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)) & jnp.all(jnp.isfinite(F))
            fell_now = ~finite | self._fallen(d)
            live = ~s.done & ~fell_now
            new_d = _freeze(live, d, s.d, self.warp)
            cop, Fr = zmp.center_of_pressure(F.reshape(8), pts)
            active = F.reshape(8) > 0.01 * self._weight
            margin = zmp.support_polygon_margin(cop, pts, active)
            q, v = new_d.qpos, new_d.qvel
            kk = jnp.minimum(k + 1, self.horizon - 1)
            x_in = dz                            # the ACTOR's input at the next control step
            if self.cfg.actor.double_support_input == "soles":
                # in double support: Δx of the trailing sole (the stance sole until lift-off) and of
                # the leading one, the second on the y input's scale
                ts = p.stance[kk] if self.dynamic_stance else self.stance
                ratio = self.cfg.actor.input_scale_x / self.cfg.actor.input_scale_y
                soles = jnp.stack([dzs[ts, 0], dzs[1 - ts, 0] * ratio])
                x_in = jnp.where(p.phase[kk] == 1, soles, dz)
            out = dict(
                dzmp=jnp.where(live, dz, 0.0), actor_in=x_in, r=jnp.where(live, r, 0.0),
                inside=live & (margin >= 0.002),
                qerr_pos=p.q0[kk][self._pos_q] - q[self._pos_q],
                qerr_comp=p.q0[kk][self._comp_q] - q[self._comp_q],
                verr_comp=p.dq0[kk][self._comp_v] - v[self._comp_v],
                qerr_leg=p.q0[kk][self.leg_q] - q[self.leg_q],
                verr_leg=p.dq0[kk][self.leg_v] - v[self.leg_v],
                tau_comp=tau[jnp.asarray(sp.comp_index)], live=live, phase=p.phase[k],
                F=F, base_err=ctl.position_error(sp, q, p.q0[kk])[:6],
                # for replay and the video's markers: the state after the step (frozen after a
                # fall), the sensing points the forces F were measured at (world, (2, 4, 3)) and
                # the reference ZMP dzmp is measured against (CoP of F0 on those points, world xy)
                qpos=q, sole_pts=zmp.sole_points_world(sp, d),
                zmp_ref=zmp.center_of_pressure(p.F0[k], pts)[0],
                cop=cop, **diag,
            )
            ns = EnvState(d=new_d, k=s.k + 1,
                          F=jnp.where(live, F, s.F), dzmp=jnp.where(live, x_in, s.dzmp),
                          r=jnp.where(live, r, s.r), done=s.done | fell_now,
                          fell=s.fell | (fell_now & ~s.done),
                          dcm_int=jnp.where(live, dcm_int, s.dcm_int),
                          foot_off=jnp.where(live, foot_off, s.foot_off))
        return ns, out

    # ------------------------------------------------------------------ rollout
    def rollout(self, params: EnvParams, key, reward_fn, actor_apply=None, theta=None,
                sigma_fn=None, score_fn=None, mode: str = "stochastic", gamma=1.0,
                record: bool = False, explore=None, zero_action=None):
        """One episode of the condition ``params``. mode: 'stochastic' (SAM sampling, ψ and R),
        'mean' (σ = 0), 'ctc' (u = 0).

        ``actor_apply(θ, x) -> μ`` is the ACTOR, ``sigma_fn(r̂) -> σ`` the SAM's eq. (4) and
        ``score_fn(apply, θ, x, σ, ε, noise) -> (u, ∇θ log π(u))`` the sampler with its score
        (:func:`enac_jax.learn.policy.sample_with_score`; needed in stochastic mode).

        Returns (psi, R, stats: EpisodeStats, fell, traj) where traj holds per-step records if
        ``record`` else None. Pure; vmap over ``key`` (and ``params``) for a batch. explore
        (stochastic mode): a scalar multiplying the exploration noise (0: the mean action; ψ is
        then meaningless). zero_action (mode 'mean'): a traced bool; where true the compensation
        is zero, as in mode 'ctc' (one compiled program serves both).
        """
        k_reset, k_run = jax.random.split(key)
        if self.cfg.model_error.per_rollout:
            params = self.draw_model(params, jax.random.fold_in(k_reset, 1))
        with jax.named_scope("reset"):
            s0 = self.reset(params, k_reset)
        penalty = self.cfg.reward.fall_penalty
        K = 0 if theta is None else theta.shape[0]
        psi0 = jnp.zeros((K,), jnp.float32)
        keys = jax.random.split(k_run, self.horizon)

        hold = max(1, int(self.cfg.policy.action_hold))
        n_comp = len(self.spec.comp_index)
        act = self.policy(actor_apply) if actor_apply is not None else None

        def body(carry, xs):
            s, psi, R, st, disc, u_prev = carry
            kk = xs
            sigma = jnp.zeros((), jnp.float32)
            decide = (s.k % hold) == 0          # the compensator acts every `hold` control steps
            if mode == "ctc":
                u = jnp.zeros(n_comp, jnp.float32)
                g = psi0
            else:
                x = s.dzmp
                if mode == "mean":
                    u = jnp.where(decide, act(params, theta, x, s.k), u_prev)
                    if zero_action is not None:
                        u = jnp.where(zero_action, 0.0, u)
                    g = psi0
                else:
                    sigma = sigma_fn(s.r)
                    eps = jax.random.normal(kk, (n_comp,), jnp.float32)
                    noise = eps if explore is None else explore * eps
                    u_new, g = score_fn(lambda th, x: act(params, th, x, s.k), theta, x, sigma,
                                        eps, noise)
                    u = jnp.where(decide, u_new, u_prev)
                    g = jnp.where(decide, g, 0.0)
            was_live = ~s.done
            s, out = self.step(params, s, u, reward_fn)
            live = out["live"]
            if penalty:         # every control step from the fall on counts as BAD
                out = dict(out, r=jnp.where(live, out["r"], jnp.where(s.fell, -1.0, 0.0)))
            w = jnp.where(was_live, disc, 0.0)
            psi = psi + w * g
            R = R + (disc * out["r"] if penalty else jnp.where(live, disc * out["r"], 0.0))
            st = accumulate(st, out, sigma)
            rec = out if record else None
            return (s, psi, R, st, disc * gamma, u), rec

        # the accumulators, the last action and the state batched from the start
        # (distributed.batched_like), except the step counter (the reference tables are then
        # read at one index for all) and MuJoCo Warp's Data (its fields are sized for all worlds
        # at once: no leaf-wise arithmetic, MJX says); the discount is the same for all
        keep = ("k", "d") if self.warp else ("k",)
        ref = jax.random.key_data(k_run)
        s0 = s0.replace(**distributed.batched_like(
            {f.name: getattr(s0, f.name) for f in dataclasses.fields(s0) if f.name not in keep},
            ref))
        psi0_, R0, st0, u0 = distributed.batched_like(
            (psi0, jnp.zeros((), jnp.float32), zero_stats(jnp.float32),
             jnp.zeros(n_comp, jnp.float32)), ref)
        init = (s0, psi0_, R0, st0, jnp.ones((), jnp.float32), u0)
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



