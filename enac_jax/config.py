"""Typed, frozen configuration schema.

One YAML file per experiment is parsed into :class:`Config` (a packaged one by name,
``load("quick")`` = ``enac_jax/configs/quick.yaml``, or any file by path); dotted
overrides from the command line (``--set gait.speed=0.5``) are applied on top. Every key is
checked: an unknown key, a wrong type or an out-of-range value raises :class:`ConfigError`
whose message is one line naming the key; the CLI prints it and exits with status 2.

Defaults here are the package's defaults; the ``paper`` config spells out the paper's setting.
The packaged files (MEXONE model, configs) are found through :func:`resource_path`.
Where the paper is silent the chosen value is explained in a comment.
"""
from __future__ import annotations

import dataclasses
import importlib.resources
import math
import typing
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Literal

import yaml


class ConfigError(ValueError):
    """A config problem; ``str(err)`` is one line naming the key or file."""


def _rng(lo=None, hi=None, lo_open=False, hi_open=False):
    return {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open}


def f(default, **rng):
    """A field with a default and an optional range (lo, hi, lo_open, hi_open)."""
    if isinstance(default, (list, tuple)):
        return field(default=tuple(default), metadata=rng)
    return field(default=default, metadata=rng)


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class ModelConfig:
    # MJCF scene (robot + floor). A relative path is looked up in the working folder, else in the
    # package folder: the default is the packaged model (enac_jax/models/mexone/scene.xml).
    path: str = "models/mexone/scene.xml"
    # The six compensation joints of §3.2 ("ankle, knee and hip joints"): the sagittal
    # joints of both legs, where a torque moves the ZMP along x most directly. Any number of
    # actuated joints with actor.layout full (one output each); the paper layout needs these six.
    compensation_joints: tuple[str, ...] = (
        "right_hip_pitch", "right_knee", "right_ankle_pitch",
        "left_hip_pitch", "left_knee", "left_ankle_pitch",
    )


@dataclass(frozen=True)
class SimConfig:
    timestep: float = f(0.002, lo=1e-4, hi=0.02)        # physics step [s]
    substeps: int = f(1, lo=1, hi=50)                   # physics steps per control step
    solver_iterations: int = f(2, lo=1, hi=100)
    ls_iterations: int = f(4, lo=1, hi=100)         # Newton / CG line-search iterations
    solver: Literal["newton", "cg"] = "newton"      # the constraint solver (MuJoCo opt.solver)
    warmstart: bool = True                          # start the solver from the last step's forces
    # MuJoCo's opt.jacobian: the constraint Jacobian and mass-matrix layout (auto: dense below
    # 60 dofs, as MEXONE's 42)
    jacobian: Literal["auto", "dense", "sparse"] = "auto"
    # MJX's implementation of the physics: jax (pure JAX, every device) or warp (MuJoCo Warp's
    # kernels through MJX; needs the warp-lang package, mujoco-mjx[warp]). The controller reads the
    # same public Data fields from either.
    impl: Literal["jax", "warp"] = "jax"
    # warp only: the most episodes one program steps at once (vmap batch per device); the
    # contact buffer is sized for that many
    warp_worlds: int = f(16384, lo=1, hi=1 << 22)
    # warp only: who computes the position and velocity stages the controller reads before
    # each step: step1, the physics' own (MuJoCo Warp's step in its two phases, step1 before the
    # controller and step2 after it, as mj_step1 / mj_step2: each stage once per step); warp,
    # MuJoCo Warp's kinematics and com_pos (two more FFI calls per step, then mjx.step computes
    # them again) and the velocity stage in JAX; jax, MJX's JAX implementation inside the XLA
    # program from the Warp state's qpos and qvel
    warp_kinematics: Literal["step1", "warp", "jax"] = "step1"
    # warp only: who captures MuJoCo Warp's kernels in a CUDA graph (warp.JaxCallableGraphMode):
    # auto, MJX's choice (warp on a GPU, jax on the CPU); warp, Warp replays its own graph per
    # call; jax, XLA's command buffer takes the call in as a subgraph (on an H100 with CUDA
    # driver 580 the full step's first call fails: CUDA_ERROR_NOT_SUPPORTED adding the child
    # graph, RESULTS §4); none, no graph
    warp_graph: Literal["auto", "warp", "jax", "none"] = "auto"
    # MJX's JAX implementation's kinematics stage (body frames from qpos): tree, one lax.scan
    # over the tree's depth (enac_jax.biped.kinematics; the same numbers to float rounding, a
    # third of MJX's fusions there, so a shorter compile), or mjx, MJX's own mjx.kinematics
    kinematics: Literal["tree", "mjx"] = "tree"
    # and its velocity stage: tree, controller.fwd_velocity (each tree sum one sum over the
    # (body, ancestor) pairs, where the model allows it: the update's HLO 44 % smaller on a
    # GPU, its XLA compile 29 % shorter, the cold run to the learning target 44.5 → 37.7 s on
    # one H200: RESULTS §5), or mjx, MJX's own mjx.fwd_velocity (each tree level traced apart)
    velocity: Literal["mjx", "tree"] = "tree"
    # Joint-range constraints cost 36 extra solver rows; the reference stays inside the ranges,
    # so by default only the 32 sole-contact rows go to the solver (MJX speed).
    joint_limits: bool = False


@dataclass(frozen=True)
class GaitConfig:
    speed: float = f(0.60, lo=0.05, hi=2.0)             # m/s, paper §4
    step_length: float = f(0.40, lo=0.02, hi=0.6)       # m, paper §4
    clearance: float = f(0.075, lo=0.0, hi=0.2)         # m, swing-foot height, paper §4
    dsp_fraction: float = f(0.2, lo=0.0, hi=0.8, lo_open=True)  # share of a step in double support
    com_height: float = f(0.48, lo=0.1, hi=1.0)         # cart-table height [m] (bent-knee gait)
    zmp_iterations: int = f(3, lo=0, hi=10)             # two-stage preview corrections (Kajita 2003)
    foot_spread: float = f(0.10, lo=0.0, hi=0.4)        # lateral distance of the two sole centres [m]
    preview_time: float = f(1.6, lo=0.1, hi=5.0)        # preview horizon [s] (Kajita 2003)
    control_dt: float = f(0.002, lo=1e-4, hi=0.05)      # reference table rate [s]
    n_steps: int = f(6, lo=3, hi=64)                    # steps planned (the window is cut out mid-gait)
    window_step: int = f(3, lo=1, hi=62)                # which step of the plan is the episode
    window_steps: int = f(1, lo=1, hi=61)               # consecutive steps in the episode window
    arm_swing: float = f(0.0, lo=0.0, hi=1.0)           # shoulder pitch amplitude [rad]


@dataclass(frozen=True)
class GainsConfig:
    # Closed-loop natural frequency wn [rad/s] and damping ratio per joint group; the CTC
    # (eq. 3) decouples the joints, so Kp = wn^2, Kv = 2 zeta wn in acceleration units.
    legs_wn: float = f(30.0, lo=0.0)
    waist_wn: float = f(30.0, lo=0.0)
    arms_wn: float = f(20.0, lo=0.0)
    head_wn: float = f(20.0, lo=0.0)
    hands_wn: float = f(20.0, lo=0.0)
    base_wn: float = f(10.0, lo=0.0)
    zeta: float = f(1.0, lo=0.0, lo_open=True)


@dataclass(frozen=True)
class StabiliserConfig:
    """Balance feedback under the CTC (``controller.stabiliser: dcm``; enac_jax.biped.stabiliser).

    Divergent component of motion ξ = c + ċ/ω of the linear inverted pendulum, ω = √(g/z_c) with
    z_c = ``gait.com_height``, fed back into the desired ZMP z_d = z_ref + k (ξ − ξ_ref) + k_i ∫(ξ −
    ξ_ref) dt (Englsberger et al. 2015; Kajita et al. 2010), with k = 1 + ``dcm_kp``/ω as in
    Caron et al. 2019 (lipm_walking_controller: k_p ≈ 3–5, integral capped at 5 cm); the CoM
    acceleration ω²(c − z_d) replaces the CTC's base-position feedback in x and y.

    Gains measured on MEXONE (benchmarks/RESULTS.md §10): Caron's k_p = 3–5 (HRP-4, position
    controlled, with foot admittance) falls within 3 steps here; the CTC's own base PD that the
    DCM term replaces is as stiff as k_p ≈ 22 (ω k_p = gains.base_wn²), and k_p = 20 walks. The
    trunk roll/pitch feedback is what keeps the base roll from building up; without it every
    measured seed falls."""
    dcm_kp: float = f(20.0, lo=0.0)               # 1/s: k = 1 + dcm_kp / ω (k > 1: ξ converges)
    dcm_ki: float = f(1.0, lo=0.0)                # 1/s: integral gain on the DCM error
    integral_max: float = f(0.05, lo=0.0)         # m: |k_i ∫(ξ − ξ_ref)| per axis (Caron 2019: 5 cm)
    integral_leak: float = f(0.2, lo=0.0)         # 1/s: the integral decays at this rate (anti wind-up)
    # m: |z_d − z_ref| per axis. 0.2 m is in effect no cap: a sole-sized one (0.04 m) made one of
    # four measured seeds fall (the ZMP the cap withholds is what stops a diverging DCM)
    zmp_max: float = f(0.2, lo=0.0)
    # the base PD of the rows the DCM term leaves (height, roll, pitch, yaw) at this natural
    # frequency [rad/s] instead of the CTC's gains.base_wn (0: gains.base_wn). 14 walks 31 of 32
    # random starts, gains.base_wn = 10 29 of 32 (RESULTS §10)
    base_wn: float = f(14.0, lo=0.0)
    # trunk (base) roll/pitch feedback on top of that: extra natural frequency [rad/s] of the base
    # roll and pitch rows (0: none)
    base_rot_wn: float = f(15.0, lo=0.0)
    # swing-foot levelling: the swing leg's ankle roll/pitch accelerations get a PD [rad/s] on the
    # sole's tilt in the world (the reference soles are flat), so a base tilt does not tilt the
    # landing foot (0: off)
    swing_level_wn: float = f(30.0, lo=0.0)
    # stance-ankle CoP limit: in the closed-form stance rows the stance ankle's pitch and roll
    # torques are those of the contact wrench with its CoP inside the sole's support polygon shrunk
    # to this fraction about its centre (controller.clamp_cop; contacts "stance" with closed_form
    # only; 0: off). 0.7 measured best of 0.5 / 0.7 / 0.9 (RESULTS §10)
    cop_limit: float = f(0.7, lo=0.0, hi=1.0)
    # stance-foot yaw-moment limit: with the CoP limit, the stance hip yaw torque is that of the
    # contact wrench with its vertical moment inside this fraction of the bound that friction
    # gives a rectangular sole (controller.clamp_yaw: the contact wrench cone of Caron et al.
    # 2015, μ of the sole geoms over the sensing points' rectangle), so the stance foot is not
    # asked to twist harder than it can without spinning (0: off)
    yaw_limit: float = f(0.0, lo=0.0, hi=1.0)
    # step adjustment (stabiliser.step_offset): in single support the swing sole's landing point
    # moves to step_keep × the stance sole's offset + step_gain × the DCM error (ξ − ξ_ref),
    # reached at touch-down and held through that foot's stance, within ±step_max_x
    # forward/back and step_max_out outward of the plan, and at most step_max_in inward of the
    # stance sole's offset [m]; the CoM / DCM reference follows the soles' offsets by their
    # planned share of the load (step_gain 0: off, the plan's footsteps). Sideways only by
    # default: on the tuning seeds 0–31 (20 steps) gain 1 sideways walks 32 of 32 (without: 31),
    # forward too (step_max_x 0.08) 31 with 1.7 mm more per-sole x error (RESULTS §10)
    step_gain: float = f(1.0, lo=0.0, hi=10.0)
    step_keep: float = f(0.5, lo=0.0, hi=1.0)
    step_max_x: float = f(0.0, lo=0.0, hi=0.3)
    step_max_out: float = f(0.06, lo=0.0, hi=0.3)
    step_max_in: float = f(0.01, lo=0.0, hi=0.1)
    # double support (form hybrid, contacts stance, closed_form): "planned", the contact wrench
    # split between the soles as the plan's F0 has it, the nearest split the base rows allow, each
    # ankle within cop_limit (controller.double_support_torque); "measured", eq. (3) with the sole
    # forces the feet push (the hybrid form without the stabiliser). Planned: 20-step walks on
    # the 32 held-out seeds 0 falls instead of 1, per-sole ZMP RMS 13.5 / 6.9 mm instead of
    # 21.8 / 7.9 (RESULTS §10)
    ds_split: Literal["measured", "planned"] = "planned"


@dataclass(frozen=True)
class ControllerConfig:
    form: Literal["projected", "paper", "hybrid"] = "hybrid"
    gains: GainsConfig = field(default_factory=GainsConfig)
    torque_limit_scale: float = f(1.0, lo=0.0, lo_open=True)
    # which soles the projected form treats as rigid contacts: "stance" (the window's stance sole
    # only; measured best on MEXONE: RESULTS §1), "reference" (the plan's schedule, a
    # landing sole once loaded) or "measured" (sole forces > 2 % of the weight)
    contacts: Literal["reference", "measured", "stance", "blend"] = "stance"
    blend_gain: float = f(3.0, lo=0.0)          # "blend": weight = gain × planned load share
    contact_eps: float = f(1e-9, lo=0.0)        # regularisation of the contact projector
    # contacts "stance": the projected rows in closed form (one 6×6 solve, controller.stance_torque)
    # instead of the general projector (42×42 projector, 36×36 solve); same τ, kept for benchmarks
    closed_form: bool = True
    # balance feedback under the CTC: "none" (the paper's CTC: the reference played open loop
    # through joint and base PD) or "dcm" (capture-point feedback, StabiliserConfig)
    stabiliser: Literal["none", "dcm"] = "none"
    dcm: StabiliserConfig = field(default_factory=StabiliserConfig)


@dataclass(frozen=True)
class ModelErrorConfig:
    # Relative errors of the estimated model Ĥ, ĥ, Ĵ (paper §3.1 "estimated values").
    mass_rel: float = f(0.10, lo=0.0, hi=0.9)
    com_rel: float = f(0.10, lo=0.0, hi=0.9)
    inertia_rel: float = f(0.10, lo=0.0, hi=0.9)
    seed: int = f(0, lo=0)                     # per-link errors drawn from this seed; -1: fixed sign
    random: bool = True
    # walking episodes: every rollout draws its own estimated model from its key (per link,
    # uniform in ±*_rel), so the compensator is learned over model errors, not for one of them
    per_rollout: bool = False


@dataclass(frozen=True)
class InitConfig:
    # Initial deviations of joint angles and velocities (§4: the same in all experiments).
    joint_dev: float = f(0.03, lo=0.0, hi=0.5)     # rad, on the leg joints
    vel_dev: float = f(0.10, lo=0.0, hi=5.0)       # rad/s
    mode: Literal["fixed", "random"] = "fixed"     # fixed: one draw for all episodes (paper)
    seed: int = f(1, lo=0)
    sole_penetration: float = f(0.0006, lo=0.0, hi=0.01)  # m, static sink of the soft contact


@dataclass(frozen=True)
class FallConfig:
    min_base_height: float = f(0.25, lo=0.0)       # m
    max_tilt: float = f(0.6, lo=0.0, hi=math.pi)   # rad
    min_body_height: float = f(0.015, lo=-1.0)     # m, any non-foot body below this: a non-sole contact


@dataclass(frozen=True)
class ActorConfig:
    # policy representation: "fuzzy" (the paper's five-layer fuzzy ACTOR, enac_jax.learn.fuzzy) or "rbf"
    # (normalised Gaussian RBF network, enac_jax.learn.baselines.rbf: same inputs, same input scaling,
    # comparable parameter count -- 170 for layout "full", 70 (2 synergies) for layout "paper")
    kind: Literal["fuzzy", "rbf"] = "fuzzy"
    layout: Literal["full", "paper"] = "full"
    input_scale_x: float = f(50.0, lo=0.0, lo_open=True)   # 1/m: ±0.02 m maps onto the sets' ±1
    input_scale_y: float = f(50.0, lo=0.0, lo_open=True)
    torque_scale: float = f(1.0, lo=0.0, lo_open=True)     # N·m per unit consequent
    # layout paper: the synergy matrix (one row per compensation joint, one column per synergy
    # amplitude; 12 + 25 × columns parameters). Empty: the paper's 6 × 2 (fuzzy.DEFAULT_SYNERGY,
    # the pitch joints' rigid-leg synergy of both legs and its stance-vs-swing difference)
    synergy: tuple[tuple[float, ...], ...] = ()
    # multi-step windows (gait.window_steps > 1): on a step whose stance sole is not the first
    # step's, the ACTOR sees (Δx, −Δy) and its torques go to the mirrored joints (right_* ↔ left_*;
    # a roll or yaw torque with its sign changed),
    # so a compensator trained on one stance leg acts the same way on the other
    mirror: bool = True
    # a learned feedforward on top of the ACTOR (0: none, the paper's ACTOR alone): B triangular
    # functions of the control step, evenly spaced over each step of the window (one step in the
    # paper's episode), each with one torque per compensation joint (B × n more parameters);
    # u = ACTOR(Δx, Δy) + Σ_j φ_j(k) W_j, mirrored with the ACTOR on the other stance leg.
    # With the same initial deviation in every episode, this is what the error left by the
    # ZMP-fed ACTOR needs (benchmarks/RESULTS.md §2)
    time_basis: int = f(0, lo=0, hi=256)
    # the compensator in double support (gait phase 1): "shared", the one ACTOR of both phases
    # (the paper's); "own", a second set of ACTOR parameters for double support (θ = [single
    # support's, double support's, feedforward], both starting at zero output); "none", no
    # compensation in double support. In a walk the soles swap roles at lift-off, so in double
    # support the landed foot takes the torques learned for the swing leg
    double_support: Literal["shared", "own", "none"] = "shared"
    # the ACTOR's input in double support: "mean", the per-sole errors weighted by their planned
    # share of the load (as the reward weighs them); "soles", (Δx of the trailing sole, Δx of the
    # leading sole × input_scale_x / input_scale_y), not mirrored (needs reward.zmp sole)
    double_support_input: Literal["mean", "soles"] = "mean"


@dataclass(frozen=True)
class RewardConfig:
    # Fig. 4 breakpoints [m] (SMALL ends, MEDIUM peaks, HUGE starts; fuzzy.RewardParams describes
    # the sets) and the GOOD level. These are the package's only reward defaults:
    # fuzzy.RewardParams() takes them from here. The paper gives Fig. 4 without numbers. Sized
    # first from MEXONE's sole (half-length 0.075 m, half-width 0.040 m: HUGE at about half of
    # it, 0.040 / 0.020 m), then scaled to the errors CTC alone leaves on MEXONE (RMS ≈ 55 mm x,
    # 24 mm y with the default mismatch): with HUGE at the sole's half-length most steps would
    # score BAD and the return would carry no gradient.
    x_small: float = f(0.015, lo=0.0, lo_open=True)
    x_medium: float = f(0.040, lo=0.0, lo_open=True)
    x_huge: float = f(0.100, lo=0.0, lo_open=True)
    y_small: float = f(0.010, lo=0.0, lo_open=True)
    y_medium: float = f(0.025, lo=0.0, lo_open=True)
    y_huge: float = f(0.060, lo=0.0, lo_open=True)
    good: float = f(-0.5, lo=-1.0, hi=0.0)
    # the ZMP error the reward and the ACTOR's input come from: "combined", the CoP of both feet
    # against the CoP of F0 (one error, the default); "sole", the paper's eq. (2) on each sole
    # against its own share of F0 (zmp.sole_zmp_errors): the reward is the load-share weighted
    # reward of the soles, the ACTOR's input their load-share weighted error
    zmp: Literal["combined", "sole"] = "combined"
    # after a fall every control step left in the window counts as BAD (r = −1), and fallen
    # rollouts are learned from instead of masked out, so falling never scores better than
    # walking on (the default masks them: a fall is a shorter sum of r ∈ [−1, 0])
    fall_penalty: bool = False


@dataclass(frozen=True)
class PolicyConfig:
    sigma_scale: float = f(1.0, lo=0.0)            # N·m, eq. (4) scale
    sigma_min: float = f(0.1, lo=0.0, lo_open=True)
    # The compensator P2 acts every `action_hold` control steps (zero-order hold; 10 × 2 ms =
    # 50 Hz) while the CTC runs at the control rate: 33 decisions per step instead of 333, which
    # cuts the variance of ψ = Σ ∇θ log π tenfold. The paper gives no rate for P2.
    action_hold: int = f(10, lo=1, hi=1000)


@dataclass(frozen=True)
class EnacConfig:
    mode: Literal["batched", "sequential"] = "batched"
    batch_size: int = f(32, lo=1, hi=1 << 20)
    gamma: float = f(1.0, lo=0.0, hi=1.0)
    ridge: float = f(1e-6, lo=0.0)
    forgetting: float = f(1.0, lo=0.0, hi=1.0)     # weight of the previous statistics per update
    post_step_decay: float = f(0.0, lo=0.0, hi=1.0)  # statistics kept (scaled) after an actor step
    gate_eps: float = f(math.pi, lo=0.0, hi=math.pi)  # angle gate [rad]; π: always step
    step: Literal["fixed", "schedule", "trust_region"] = "trust_region"
    alpha: float = f(0.1, lo=0.0, lo_open=True)
    eps_kl: float = f(0.05, lo=0.0, lo_open=True)
    max_norm: float = f(0.0, lo=0.0)               # 0: no clipping
    max_fall_fraction: float = f(0.5, lo=0.0, hi=1.0)  # more falls than this: skip the update
    # where the search noise enters. "action" (the default, the paper's SAM): u = μ_θ(x) + σ ε
    # at every decision, ψ = Σ ∇θ log π. "parameter": one perturbation δ ~ N(0, param_sigma² I)
    # of θ per episode (state-dependent exploration, Rückstieß et al. 2008: the noise is the
    # ACTOR's own output for perturbed consequents and sets), the episode run with the mean
    # action of θ + δ, ψ = δ / param_sigma² (the score of the parameter Gaussian). On this
    # deterministic episode the critic's R ≈ ψᵀw + J is then a noise-free local linear fit,
    # whereas per-decision noise spreads R over 198 action dimensions the 62 of ψ cannot explain
    exploration: Literal["action", "parameter"] = "action"
    param_sigma: float = f(0.05, lo=0.0, lo_open=True)  # std of δ per θ entry (exploration parameter)
    # exploration "parameter" with per-rollout conditions (model_error.per_rollout, init.mode
    # random): the rollouts of one update share one drawn condition (common random numbers), so
    # their returns differ by δ alone; a new condition every update
    common_condition: bool = False
    # exploration "parameter": the δ come in mirrored pairs (δ, −δ) on one condition (symmetric
    # sampling, Sehnke et al. 2010): the pair's mean return carries the baseline and its
    # difference the gradient, R(θ+δ) − R(θ−δ) = 2 δᵀ∇R + O(|δ|³), so the even-order terms of the
    # return, the largest part of its variance about ψᵀw, drop out of the critic's fit. Pairs
    # within a batch (an even enac.batch_size; with train.probe, rollout 0 runs θ and its partner
    # stays −δ_0) or, with enac.batch_size 1, two consecutive episodes (the gate is consulted
    # after the second of a pair only)
    antithetic: bool = False
    # exploration "parameter": after an actor step the kept statistics are re-centred at the new θ
    # (ψ_i → ψ_i − Δθ / param_sigma², exact: the critic is a linear model of R in θ + δ, so
    # episodes of earlier θ stay valid samples of it without importance weights)
    recenter: bool = False
    # the angle gate stays shut while the statistics hold fewer (forgetting-weighted) episodes
    # than this. With N < K + 1 the critic's least squares has more unknowns than equations, its
    # minimum-norm w interpolates the returns, and consecutive such estimates share most of their
    # data, so the angle test passes long before w means anything; K + 1 poses the critic before
    # the first step (0: off)
    min_episodes: float = f(0.0, lo=0.0)
    # the critic's ridge rule: ridge + ridge_rel · tr(A_ψψ) / K, relative to the mean diagonal of
    # the statistics (0: the absolute enac.ridge alone). The minimum-norm fit of N ≈ K + 1
    # episodes is the worst conditioned (OLS variance grows like 1 / (N − K − 1)); a ridge of
    # 0.1-1 of the mean diagonal keeps its direction useful from N ≈ K / 2 on
    ridge_rel: float = f(0.0, lo=0.0)
    # trust region ε_KL · eps_kl_decay^e at episode (update) e: large steps while far from a
    # good θ, smaller ones near it, where a fixed step overshoots and oscillates (1: constant)
    eps_kl_decay: float = f(1.0, lo=0.0, hi=1.0, lo_open=True)


@dataclass(frozen=True)
class TrainConfig:
    updates: int = f(60, lo=1)
    seed: int = f(0, lo=0)
    checkpoint_every: int = f(10, lo=1)
    learner: Literal["enac", "reinforce", "pi2", "pi2cma", "cmaes"] = "enac"
    # ENAC: rollout 0 of every batch runs the ACTOR mean (σ = 0) and is left out of the
    # statistics; its RMS ZMP error is the metric probe_rms_mm (the deterministic error of θ before
    # the update, from the batch's initial deviation) without a second compiled program
    probe: bool = False
    # False: the Trainer's programs compile with XLA's Triton GEMM fusions off (cuBLAS for the
    # small batched matrix products instead). On a GPU this shortens the update's cold compile
    # by about a third and makes each update a few % slower (RESULTS §5); elsewhere it changes
    # nothing
    xla_triton_gemm: bool = True


@dataclass(frozen=True)
class BaselinesConfig:
    """Hyper-parameters of the other learners (enac_jax.learn.baselines), same rollouts as ENAC."""
    alpha: float = f(0.05, lo=0.0, lo_open=True)    # REINFORCE normalised step
    sigma0: float = f(0.3, lo=0.0, lo_open=True)    # PI² / CMA-ES parameter-space exploration
    h: float = f(10.0, lo=0.0, lo_open=True)        # PI² eliteness
    decay: float = f(0.98, lo=0.0, hi=1.0)          # PI^BB exploration decay per update
    # PI²-CMA: eigenvalues of Σ ≤ cov_max × sigma0². Unbounded, the rank-≈3 elite update of
    # N = 32 < K = 170 samples grows one eigenvalue to ≈ K·σ0² in one step and the relative
    # floor (0.1 λ_max) lifts all others: Σ grew ~17× per update and every rollout fell
    cov_max: float = f(1.0, lo=0.0, lo_open=True)


@dataclass(frozen=True)
class CompareConfig:
    """`enac-jax compare`: which learners and policy representations, how many seeds, and how
    often the policy mean is evaluated deterministically (σ = 0) during training."""
    learners: tuple[str, ...] = ("enac", "reinforce", "pi2", "cmaes")
    policies: tuple[str, ...] = ("fuzzy", "rbf")
    seeds: int = f(5, lo=1, hi=1000)
    eval_every: int = f(5, lo=1)                    # updates between σ = 0 evaluations
    # config variants, items "KEY=v1,v2,…" as for `compare --grid` (a YAML list; the product of
    # the items; keys from enac_jax.run.trainer.HYPER_KEYS); empty: the config alone
    grid: tuple[str, ...] = ()


@dataclass(frozen=True)
class PushConfig:
    """An optional external push on the trunk (generalisation tests): a constant force in the world
    x, y plane on the base body's centre of mass, applied through ``xfrc_applied`` while the episode
    time t = k·control_dt lies in [start, start + duration).  duration 0 (default): off, and the
    compiled program is the unchanged one."""
    force: tuple[float, ...] = (0.0, 0.0)           # N, world (x, y)
    start: float = f(0.15, lo=0.0)                  # s after the window start (in single support)
    duration: float = f(0.0, lo=0.0)                # s; 0: no push


@dataclass(frozen=True)
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    gait: GaitConfig = field(default_factory=GaitConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    model_error: ModelErrorConfig = field(default_factory=ModelErrorConfig)
    init: InitConfig = field(default_factory=InitConfig)
    fall: FallConfig = field(default_factory=FallConfig)
    actor: ActorConfig = field(default_factory=ActorConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    enac: EnacConfig = field(default_factory=EnacConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    baselines: BaselinesConfig = field(default_factory=BaselinesConfig)
    push: PushConfig = field(default_factory=PushConfig)
    compare: CompareConfig = field(default_factory=CompareConfig)


# --------------------------------------------------------------------------- parsing
def _check_range(key: str, value, meta) -> None:
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        op = ">" if meta.get("lo_open") else ">="
        raise ConfigError(f"{key}: {value!r} is out of range (must be {op} {lo})")
    if hi is not None and (value > hi or (meta.get("hi_open") and value == hi)):
        op = "<" if meta.get("hi_open") else "<="
        raise ConfigError(f"{key}: {value!r} is out of range (must be {op} {hi})")


def _coerce(key: str, tp, value):
    origin = typing.get_origin(tp)
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            raise ConfigError(f"{key}: {value!r} is not one of {', '.join(map(str, choices))}")
        return value
    if origin is tuple:
        (inner, _ellipsis) = typing.get_args(tp)
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {type(value).__name__}")
        return tuple(_coerce(f"{key}[{i}]", inner, v) for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported type {tp}")  # pragma: no cover


def _build(cls, data: dict, prefix: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or 'config'}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {fl.name: fl for fl in fields(cls)}
    for k in data:
        if k not in names:
            raise ConfigError(f"{prefix}{k}: unknown key")
    kwargs = {}
    for name, fl in names.items():
        key = f"{prefix}{name}"
        tp = hints[name]
        if is_dataclass(tp):
            kwargs[name] = _build(tp, data.get(name, {}) or {}, key + ".")
        elif name in data:
            v = _coerce(key, tp, data[name])
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                _check_range(key, v, fl.metadata)
            kwargs[name] = v
    return cls(**kwargs)


def _parse_scalar(text: str):
    try:
        v = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if isinstance(v, str):  # YAML 1.1 reads "1e-3" as a string; a number is meant
        try:
            return float(v)
        except ValueError:
            pass
    return v


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``key.sub=value`` strings to a nested dict (values parsed as YAML scalars)."""
    data = _deepcopy(data)
    for ov in overrides or []:
        if "=" not in ov:
            raise ConfigError(f"--set {ov}: expected key=value")
        key, text = ov.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        node = data
        for p in parts[:-1]:
            nxt = node.get(p)
            if nxt is None:
                nxt = node[p] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(f"{key}: {p} is not a section")
            node = nxt
        node[parts[-1]] = _parse_scalar(text)
    return data


def _deepcopy(d):
    if isinstance(d, dict):
        return {k: _deepcopy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deepcopy(v) for v in d]
    return d


def from_dict(data: dict, overrides: list[str] | None = None) -> Config:
    cfg = _build(Config, apply_overrides(data or {}, overrides or []), "")
    _cross_checks(cfg)
    return cfg


def _cross_checks(cfg: Config) -> None:
    if cfg.actor.time_basis == 1:
        raise ConfigError("actor.time_basis: 1 is not a basis (0 for none, or at least 2)")
    r = cfg.reward
    if not (r.x_small <= r.x_medium <= r.x_huge):
        raise ConfigError("reward.x_small: breakpoints must satisfy x_small <= x_medium <= x_huge")
    if not (r.y_small <= r.y_medium <= r.y_huge):
        raise ConfigError("reward.y_small: breakpoints must satisfy y_small <= y_medium <= y_huge")
    comp = cfg.model.compensation_joints
    if not comp:
        raise ConfigError("model.compensation_joints: expected at least one joint name")
    if len(set(comp)) != len(comp):
        raise ConfigError("model.compensation_joints: names must be distinct")
    syn = cfg.actor.synergy
    if syn:
        if len(syn) != len(comp):
            raise ConfigError(f"actor.synergy: expected one row per compensation joint "
                              f"({len(comp)}), got {len(syn)}")
        if len({len(r) for r in syn}) != 1 or not syn[0]:
            raise ConfigError("actor.synergy: rows must have the same number (≥ 1) of columns")
    elif cfg.actor.layout == "paper" and len(comp) != 6:
        raise ConfigError(f"model.compensation_joints: actor.layout paper maps its two synergies "
                          f"onto exactly 6 joints, got {len(comp)} (or give actor.synergy)")
    learners = typing.get_args(typing.get_type_hints(TrainConfig)["learner"])
    for i, name in enumerate(cfg.compare.learners):
        if name not in learners:
            raise ConfigError(f"compare.learners[{i}]: {name!r} is not one of {', '.join(learners)}")
    kinds = typing.get_args(typing.get_type_hints(ActorConfig)["kind"])
    for i, name in enumerate(cfg.compare.policies):
        if name not in kinds:
            raise ConfigError(f"compare.policies[{i}]: {name!r} is not one of {', '.join(kinds)}")
    if len(cfg.push.force) != 2:
        raise ConfigError("push.force: expected 2 numbers (world x, y) [N]")
    if cfg.train.probe and (cfg.train.learner != "enac" or cfg.enac.mode != "batched"
                            or cfg.enac.batch_size < 2):
        raise ConfigError("train.probe: needs train.learner enac, enac.mode batched and "
                          "enac.batch_size >= 2")
    if cfg.enac.exploration == "parameter" and cfg.train.learner != "enac":
        raise ConfigError("enac.exploration: 'parameter' needs train.learner enac")
    if cfg.sim.impl == "warp" and cfg.enac.batch_size > cfg.sim.warp_worlds:
        raise ConfigError(f"sim.warp_worlds: {cfg.sim.warp_worlds} is fewer than the "
                          f"enac.batch_size {cfg.enac.batch_size} episodes of one update")
    if cfg.enac.common_condition and cfg.enac.exploration != "parameter":
        raise ConfigError("enac.common_condition: needs enac.exploration parameter (with the "
                          "SAM's noise the rollouts of one key would be the same episode)")
    if cfg.enac.antithetic and (cfg.enac.exploration != "parameter"
                                or (cfg.enac.batch_size % 2 and cfg.enac.batch_size > 1)):
        raise ConfigError("enac.antithetic: needs enac.exploration parameter and an even "
                          "enac.batch_size (or 1: pairs of consecutive episodes)")
    if cfg.enac.recenter and cfg.enac.exploration != "parameter":
        raise ConfigError("enac.recenter: needs enac.exploration parameter (episodes of action "
                          "noise are not samples of a linear model in θ)")
    if cfg.gait.window_step >= cfg.gait.n_steps - 1:
        raise ConfigError("gait.window_step: must be < gait.n_steps - 1")
    # the IK's ZMP-correction span runs gait.preview_time (2.4 steps at the defaults) past the
    # window, and the plan's last step (a full step into the stop) is out of the legs' reach:
    # the window's last step must be at least 3 steps before the plan's end
    if cfg.gait.window_step + cfg.gait.window_steps > cfg.gait.n_steps - 2:
        raise ConfigError(
            f"gait.window_steps: window_step + window_steps = "
            f"{cfg.gait.window_step + cfg.gait.window_steps} must be <= gait.n_steps - 2 = "
            f"{cfg.gait.n_steps - 2} (the gait IK fails in the plan's last steps)")
    cc = cfg.controller
    if cc.stabiliser == "dcm" and cc.dcm.cop_limit > 0 and not (cc.contacts == "stance"
                                                                 and cc.closed_form):
        raise ConfigError("controller.dcm.cop_limit: needs controller.contacts stance and "
                          "controller.closed_form true (or cop_limit 0)")
    if (cc.stabiliser == "dcm" and cc.dcm.ds_split == "planned"
            and not (cc.form == "hybrid" and cc.contacts == "stance" and cc.closed_form)):
        raise ConfigError("controller.dcm.ds_split: planned needs controller.form hybrid, "
                          "contacts stance and closed_form true (or ds_split measured)")
    if cfg.actor.double_support_input == "soles" and cfg.reward.zmp != "sole":
        raise ConfigError("actor.double_support_input: soles needs reward.zmp sole (or mean)")
    if cc.stabiliser == "dcm" and cc.dcm.yaw_limit > 0 and cc.dcm.cop_limit <= 0:
        raise ConfigError("controller.dcm.yaw_limit: acts with the CoP limit; needs "
                          "controller.dcm.cop_limit > 0 (or yaw_limit 0)")
    ctrl = cfg.sim.timestep * cfg.sim.substeps
    if abs(cfg.gait.control_dt - ctrl) > 1e-9:
        raise ConfigError(
            f"gait.control_dt: {cfg.gait.control_dt} must equal sim.timestep * sim.substeps = {ctrl:g}")


# Keys that configs and run folders written by earlier versions may hold but nothing reads any
# more: dropped when a file is loaded (an old run folder's config.yaml still loads); `--set` of
# one is an unknown key.
_RETIRED = ("train.eval_episodes",)


def _drop_retired(data: dict) -> dict:
    for key in _RETIRED:
        section, name = key.split(".")
        if isinstance(data.get(section), dict):
            data[section].pop(name, None)
    return data


def load(path: str | Path, overrides: list[str] | None = None) -> Config:
    """Load a config by name (``"quick"``: a packaged config) or YAML path, apply dotted
    overrides, validate."""
    p = config_path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read config file ({e.strerror})") from None
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as e:
        line = getattr(getattr(e, "problem_mark", None), "line", None)
        where = f" line {line + 1}" if line is not None else ""
        raise ConfigError(f"{path}:{where} is not valid YAML") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping")
    return from_dict(_drop_retired(data), overrides)


def to_dict(cfg) -> dict:
    """Plain nested dict (tuples as lists), for saving beside a run."""
    def conv(v):
        if is_dataclass(v):
            return {fl.name: conv(getattr(v, fl.name)) for fl in fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v
    return conv(cfg)


def diff(a: Config, b: Config) -> list[str]:
    """Dotted keys whose values differ between two configs."""
    out = []

    def walk(x, y, prefix):
        for fl in fields(x):
            vx, vy = getattr(x, fl.name), getattr(y, fl.name)
            if is_dataclass(vx):
                walk(vx, vy, prefix + fl.name + ".")
            elif vx != vy:
                out.append(prefix + fl.name)
    walk(a, b, "")
    return out


def dump(cfg: Config, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))


# --------------------------------------------------------------------------- packaged files
def _package_dir() -> Path:
    """The installed ``enac_jax`` folder (holds ``models/`` and ``configs/``)."""
    return Path(str(importlib.resources.files("enac_jax")))


def resource_path(rel: str | Path) -> Path:
    """Path of a file shipped inside the package, e.g. ``resource_path("models/mexone/scene.xml")``.

    The path is returned whether or not the file exists (callers check ``.exists()``)."""
    return _package_dir() / rel


def checkout_path(rel: str | Path) -> Path | None:
    """Path of a file of the source checkout the package runs from (``benchmarks/...``), or
    ``None`` when there is none (a non-editable install has no ``benchmarks/``) or the file is
    missing."""
    root = _package_dir().parent
    q = root / rel
    return q if (root / "pyproject.toml").is_file() and q.exists() else None


def config_names() -> list[str]:
    """Names of the packaged configs (``configs/<name>.yaml``), sorted."""
    d = resource_path("configs")
    return sorted(q.stem for q in d.glob("*.yaml")) if d.is_dir() else []


def config_path(name: str | Path) -> Path:
    """The YAML file of a config given by name or path; raises :class:`ConfigError` (one line
    naming the known configs) for an unknown name.

    * ``"quick"`` (no ``/``, no ``.yaml``/``.yml``): the packaged ``configs/quick.yaml``;
    * a path: absolute, relative to the working folder, or else relative to the package folder
      (so ``configs/quick.yaml``, the pre-packaging spelling, still finds the packaged file).
    """
    s = str(name)
    if isinstance(name, Path) or "/" in s or "\\" in s or s.endswith((".yaml", ".yml")):
        q = Path(name)
        if q.is_absolute() or q.exists() or not resource_path(q).exists():
            return q
        return resource_path(q)
    q = resource_path("configs") / f"{s}.yaml"
    if q.is_file():
        return q
    known = ", ".join(config_names()) or "none packaged"
    raise ConfigError(f"unknown config {s!r}: known configs are {known} (or a path to a .yaml file)")


def resolve_path(p: str | Path) -> Path:
    """Resolve a model path: absolute, relative to the working folder, or relative to the package
    folder (``models/mexone/scene.xml``, the default and what older run folders recorded, is the
    packaged model)."""
    q = Path(p)
    if q.is_absolute() or q.exists():
        return q
    return resource_path(q)


replace = dataclasses.replace
