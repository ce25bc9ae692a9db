"""Tests of enac_jax.dynamics against MuJoCo C (float64) and MJX (float32).

Every expected value comes from MuJoCo itself (``mujoco_reference`` below);
nothing is hard-coded.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from enac_jax.dynamics import (
    RigidBodyModel,
    bias_forces,
    body_frame,
    forward_kinematics,
    inverse_dynamics,
    mass_matrix,
    perturbed,
    point_jacobian,
)

ROOT = Path(__file__).resolve().parents[1]
MODELS_DIR = Path(__file__).resolve().parent / "models"
MEXONE = ROOT / "enac_jax" / "models" / "mexone" / "mexone.xml"

TEST_MODELS = sorted(p.name for p in MODELS_DIR.glob("*.xml"))
assert len(TEST_MODELS) >= 4, TEST_MODELS

MODEL_PARAMS = [pytest.param(str(MODELS_DIR / n), id=n[:-4]) for n in TEST_MODELS] + [
    pytest.param(str(MEXONE), id="mexone")]

RTOL64 = 1e-9  # relative (norm of difference / norm of reference), float64
RTOL32_MJX = 1e-5  # relative Frobenius, our float32 M vs MJX float32 M
SEEDS = (0, 1, 2)


# ------------------------------------------------------------------ helpers


@functools.lru_cache(maxsize=None)
def load(path: str):
    m = mujoco.MjModel.from_xml_path(path)
    return m, RigidBodyModel.from_mujoco(m)


def rel_err(x, ref) -> float:
    x, ref = np.asarray(x, np.float64), np.asarray(ref, np.float64)
    return float(np.linalg.norm(x - ref) / max(np.linalg.norm(ref), 1e-300))


def random_state(m, seed: int, quat_scale: float = 1.0):
    """Random qpos (normalised quaternions, times ``quat_scale``), non-zero
    qvel and qacc."""
    rng = np.random.default_rng(seed)
    qpos = np.zeros(m.nq)
    for j in range(m.njnt):
        a, t = m.jnt_qposadr[j], m.jnt_type[j]
        if t == mujoco.mjtJoint.mjJNT_FREE:
            qpos[a : a + 3] = rng.uniform(-1.0, 1.0, 3)
            q = rng.normal(size=4)
            qpos[a + 3 : a + 7] = quat_scale * q / np.linalg.norm(q)
        elif t == mujoco.mjtJoint.mjJNT_BALL:
            q = rng.normal(size=4)
            qpos[a : a + 4] = quat_scale * q / np.linalg.norm(q)
        elif t == mujoco.mjtJoint.mjJNT_SLIDE:
            qpos[a] = rng.uniform(-0.3, 0.3)
        else:
            qpos[a] = rng.uniform(-np.pi, np.pi)
    qvel = 2.0 * rng.normal(size=m.nv)
    qacc = 3.0 * rng.normal(size=m.nv)
    return qpos, qvel, qacc


def _full_m(m, d):
    M = np.zeros((m.nv, m.nv))
    try:  # MuJoCo >= 4: mj_fullM(m, d, dst)
        mujoco.mj_fullM(m, d, M)
    except TypeError:  # MuJoCo 3.x: mj_fullM(m, dst, M)
        mujoco.mj_fullM(m, M, d.qM)
    return M


def mujoco_reference(mj_model, qpos, qvel, qacc, point_local=(0.07, -0.04, 0.11)):
    """Independent reference from MuJoCo C (float64).

    Returns a dict with the dense mass matrix ``M`` (mj_fullM, armature
    included), ``bias`` (qfrc_bias), ``inverse`` (mj_rne with flg_acc=1 plus
    dof_armature * qacc), body frames ``xpos``/``xmat`` and ``jac``
    (nbody, 3, nv): mj_jac of the point ``point_local`` (body frame) of every
    body.
    """
    m = mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    mujoco.mj_forward(m, d)  # kinematics, com pos/vel, qM, qfrc_bias (overwrites qacc)
    d.qacc[:] = qacc
    rne = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 1, rne)
    jac = np.zeros((m.nbody, 3, m.nv))
    pl = np.asarray(point_local, np.float64)
    for b in range(m.nbody):
        pw = d.xpos[b] + d.xmat[b].reshape(3, 3) @ pl
        jp = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jp, None, pw, b)
        jac[b] = jp
    return dict(
        M=_full_m(m, d),
        bias=d.qfrc_bias.copy(),
        inverse=rne + m.dof_armature * np.asarray(qacc),
        xpos=d.xpos.copy(),
        xmat=d.xmat.reshape(-1, 3, 3).copy(),
        jac=jac,
        point_local=pl,
    )


def _everything(rb, q, v, a, point_local):
    """All quantities of one state; jitted once per model structure and dtype
    (perturbed models share the compiled code: only leaves differ)."""
    xpos, xmat = forward_kinematics(rb, q)
    jac = jax.vmap(point_jacobian, in_axes=(None, None, 0, None))(
        rb, q, jnp.arange(rb.nbody), point_local
    )
    return dict(
        M=mass_matrix(rb, q),
        bias=bias_forces(rb, q, v),
        inverse=inverse_dynamics(rb, q, v, a),
        xpos=xpos,
        xmat=xmat,
        jac=jac,
    )


# XLA's CPU compile time dominates this file; the LLVM optimisation level does
# not change the numerics, only how long compiling takes.
FAST_COMPILE = {"xla_backend_optimization_level": 0}
EVAL = jax.jit(_everything, compiler_options=FAST_COMPILE)
EVAL_BATCH = jax.jit(
    jax.vmap(_everything, in_axes=(None, 0, 0, 0, None)), compiler_options=FAST_COMPILE
)
MASS32 = jax.jit(mass_matrix, compiler_options=FAST_COMPILE)


def evaluate(rb, qpos, qvel, qacc, point_local=(0.07, -0.04, 0.11), dtype=jnp.float64):
    args = (jnp.asarray(x, dtype) for x in (qpos, qvel, qacc, point_local))
    return EVAL(rb, *args)


# --------------------------------------------------------- float64 vs MuJoCo


def test_models_cover_required_features():
    """The test trees between them have all joint types, multi-joint bodies,
    non-trivial inertial frames and armature."""
    types, multi, ipos, iquat, arm = set(), False, False, False, False
    for n in TEST_MODELS:
        m, _ = load(str(MODELS_DIR / n))
        types |= set(int(t) for t in m.jnt_type)
        multi |= bool(np.any(m.body_jntnum > 1))
        ipos |= bool(np.any(np.abs(m.body_ipos[1:]) > 1e-6))
        iquat |= bool(np.any(np.abs(m.body_iquat[1:, 0]) < 1 - 1e-6))
        arm |= bool(np.any(m.dof_armature > 0))
    assert types == {0, 1, 2, 3}
    assert multi and ipos and iquat and arm


@pytest.mark.parametrize("path", MODEL_PARAMS)
def test_against_mujoco_float64(path):
    m, rb = load(path)
    with jax.enable_x64(True):
        for seed in SEEDS:
            qpos, qvel, qacc = random_state(m, seed)
            ref = mujoco_reference(m, qpos, qvel, qacc)
            out = evaluate(rb, qpos, qvel, qacc, ref["point_local"])
            M = np.asarray(out["M"])
            assert out["M"].dtype == jnp.float64 and out["inverse"].dtype == jnp.float64
            assert rel_err(M, ref["M"]) < RTOL64
            np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-14 * np.abs(ref["M"]).max())
            assert rel_err(out["bias"], ref["bias"]) < RTOL64
            assert rel_err(out["inverse"], ref["inverse"]) < RTOL64
            assert rel_err(out["inverse"], ref["M"] @ qacc + ref["bias"]) < RTOL64
            assert rel_err(out["xpos"], ref["xpos"]) < RTOL64
            assert rel_err(out["xmat"], ref["xmat"]) < RTOL64
            jac = np.asarray(out["jac"])
            assert jac.shape == (m.nbody, 3, m.nv)
            assert rel_err(jac, ref["jac"]) < RTOL64
            # per-body check, so that no small body hides behind a large one
            for b in range(1, m.nbody):
                assert rel_err(jac[b], ref["jac"][b]) < RTOL64, b


@pytest.mark.parametrize("path", MODEL_PARAMS)
def test_body_frame_against_mujoco_float64(path):
    """``body_frame`` (the path from the world to one body) gives MuJoCo C's xpos / xmat of
    every body of every test tree (MEXONE: its leaves, the soles and hands among them)."""
    m, rb = load(path)
    leaves = [b for b in range(1, m.nbody) if b not in set(rb.body_parent)]
    bodies = leaves if m.nbody > 12 else range(1, m.nbody)
    with jax.enable_x64(True):
        qpos, qvel, qacc = random_state(m, 5, quat_scale=1.3)
        ref = mujoco_reference(m, qpos, qvel, qacc)
        q = jnp.asarray(qpos, jnp.float64)
        for b in bodies:
            pos, R = jax.jit(body_frame, static_argnums=2, compiler_options=FAST_COMPILE)(rb, q, b)
            assert rel_err(pos, ref["xpos"][b]) < RTOL64, b
            assert rel_err(R, ref["xmat"][b]) < RTOL64, b


def test_unnormalised_quaternions_like_mujoco():
    """MuJoCo normalises qpos quaternions in mj_kinematics; so do we."""
    m, rb = load(str(MODELS_DIR / "floating_ball.xml"))
    qpos, qvel, qacc = random_state(m, 7, quat_scale=1.7)
    ref = mujoco_reference(m, qpos, qvel, qacc)
    with jax.enable_x64(True):
        out = evaluate(rb, qpos, qvel, qacc)
        for k in ("M", "bias", "inverse", "xpos", "xmat"):
            assert rel_err(out[k], ref[k]) < RTOL64, k


def test_gravity_disabled_flag():
    m = mujoco.MjModel.from_xml_path(str(MODELS_DIR / "floating_ball.xml"))
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_GRAVITY)
    rb = RigidBodyModel.from_mujoco(m)
    qpos, qvel, qacc = random_state(m, 3)
    ref = mujoco_reference(m, qpos, qvel, qacc)
    with jax.enable_x64(True):
        assert rel_err(evaluate(rb, qpos, qvel, qacc)["bias"], ref["bias"]) < RTOL64
        # with zero velocity there is nothing left
        b0 = evaluate(rb, qpos, np.zeros(m.nv), qacc)["bias"]
        assert float(jnp.abs(b0).max()) < 1e-12


# ---------------------------------------------------------- float32 vs MJX


# MJX on the tree with free, ball, slide and hinge joints (~6 s of compile on CPU) and on the
# humanoid (~13 s). The float64 test above covers every model against MuJoCo C, and
# test_float32_vs_mujoco the humanoid in float32 against MuJoCo C.
MJX_PARAMS = [MODEL_PARAMS[TEST_MODELS.index("floating_ball.xml")],
              pytest.param(str(MEXONE), id="mexone")]


@pytest.mark.parametrize("path", MJX_PARAMS)
def test_float32_mass_matrix_vs_mjx(path):
    """Our float32 M against ``mjx.full_m(mjx.forward(...))`` in float32:
    relative Frobenius error below RTOL32_MJX = 1e-5."""
    from mujoco import mjx

    m, rb = load(path)
    mx = mjx.put_model(m, impl="jax")
    dx0 = mjx.make_data(mx)

    @functools.partial(jax.jit, compiler_options=FAST_COMPILE)
    def mjx_m(qpos):
        dx = mjx.forward(mx, dx0.replace(qpos=qpos))
        return mjx.full_m(mx, dx)

    for seed in SEEDS[:2]:
        qpos, qvel, qacc = random_state(m, seed)
        q32 = jnp.asarray(qpos, jnp.float32)
        M_mjx = mjx_m(q32)
        M_ours = MASS32(rb, q32)
        assert M_ours.dtype == jnp.float32 and M_mjx.dtype == jnp.float32
        assert rel_err(M_ours, M_mjx) < RTOL32_MJX
        # and both against MuJoCo C in float64
        ref = mujoco_reference(m, qpos, np.zeros(m.nv), np.zeros(m.nv))
        assert rel_err(M_ours, ref["M"]) < RTOL32_MJX


@pytest.mark.parametrize("path", MJX_PARAMS[:1] + MODEL_PARAMS[-1:])
def test_float32_vs_mujoco(path):
    """float32 in, float32 out, within 1e-5 (relative) of MuJoCo C float64."""
    m, rb = load(path)
    qpos, qvel, qacc = random_state(m, 4)
    ref = mujoco_reference(m, qpos, qvel, qacc)
    q, v, a = (jnp.asarray(x, jnp.float32) for x in (qpos, qvel, qacc))
    out = evaluate(rb, qpos, qvel, qacc, ref["point_local"], dtype=jnp.float32)
    tau, bias = out["inverse"], out["bias"]
    assert tau.dtype == jnp.float32 and bias.dtype == jnp.float32
    for k in ("M", "bias", "inverse", "jac", "xpos"):
        assert out[k].dtype == jnp.float32
        assert rel_err(out[k], ref[k]) < 1e-5, k
    # astype gives the same numbers with jnp leaves
    rb32 = rb.astype(jnp.float32)
    assert rb32.body_mass.dtype == jnp.float32
    out32 = EVAL(rb32, q, v, a, jnp.asarray((0.07, -0.04, 0.11), jnp.float32))
    np.testing.assert_allclose(out32["inverse"], tau, rtol=1e-6, atol=1e-6)


# ----------------------------------------------------------- jit and vmap


def test_jit_vmap_matches_loop():
    """jit(vmap(f)) over a batch of 8 states equals a Python loop of jit(f),
    and MuJoCo."""
    m, rb = load(str(MODELS_DIR / "floating_ball.xml"))
    states = [random_state(m, 100 + i) for i in range(8)]
    Q, V, A = (np.stack([s[k] for s in states]) for k in range(3))
    pt = np.array([0.02, 0.03, -0.05])
    with jax.enable_x64(True):
        batch = EVAL_BATCH(rb, jnp.asarray(Q), jnp.asarray(V), jnp.asarray(A), jnp.asarray(pt))
        assert batch["M"].shape == (8, m.nv, m.nv) and batch["bias"].shape == (8, m.nv)
        assert batch["inverse"].shape == (8, m.nv) and batch["jac"].shape == (8, m.nbody, 3, m.nv)
        for i in range(8):
            one = evaluate(rb, Q[i], V[i], A[i], pt)
            for k in one:
                np.testing.assert_allclose(batch[k][i], one[k], rtol=1e-12, atol=1e-12, err_msg=k)
            ref = mujoco_reference(m, Q[i], V[i], A[i], point_local=pt)
            assert rel_err(batch["inverse"][i], ref["inverse"]) < RTOL64
            assert rel_err(batch["jac"][i], ref["jac"]) < RTOL64


def test_model_is_a_pytree_argument():
    """The model passes through jit as an argument (array leaves traced) and
    can be vmapped over (a batch of perturbed models)."""
    m, rb = load(str(MODELS_DIR / "arm_slide.xml"))
    qpos, qvel, _ = random_state(m, 5)
    with jax.enable_x64(True):
        q = jnp.asarray(qpos)
        models = [perturbed(rb, 0.1, 0.1, 0.1, seed=s) for s in range(3)]
        stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models)
        Ms = jax.jit(jax.vmap(mass_matrix, in_axes=(0, None)), compiler_options=FAST_COMPILE)(
            stacked, q
        )
        for i, mod in enumerate(models):
            ref = mujoco_reference(_with_params(m, mod), qpos, qvel, qvel)
            assert rel_err(Ms[i], ref["M"]) < RTOL64


# -------------------------------------------------------------- perturbed


def test_perturbed_fixed():
    m, rb = load(str(MODELS_DIR / "random_tree.xml"))
    before = np.array(rb.body_mass, copy=True)
    pm = perturbed(rb, mass_rel=0.2, com_rel=-0.1, inertia_rel=0.3)
    np.testing.assert_array_equal(rb.body_mass, before)  # original untouched
    assert np.isclose(pm.body_mass[1:].sum(), 1.2 * rb.body_mass[1:].sum(), rtol=1e-12)
    assert np.isclose(pm.body_mass.sum(), 1.2 * m.body_mass.sum(), rtol=1e-12)  # world mass 0
    np.testing.assert_allclose(pm.body_ipos[1:], 0.9 * rb.body_ipos[1:], rtol=1e-12)
    np.testing.assert_allclose(pm.body_inertia[1:], 1.3 * rb.body_inertia[1:], rtol=1e-12)
    # world body untouched, structure and kinematics unchanged
    for k in ("body_mass", "body_ipos", "body_inertia"):
        np.testing.assert_array_equal(getattr(pm, k)[0], getattr(rb, k)[0])
    np.testing.assert_array_equal(pm.body_pos, rb.body_pos)
    assert pm.body_parent == rb.body_parent and pm.dof_body == rb.dof_body
    # zero error is the identity
    same = perturbed(rb)
    for k in ("body_mass", "body_ipos", "body_inertia"):
        np.testing.assert_array_equal(getattr(same, k), getattr(rb, k))


def test_perturbed_seeded():
    m, rb = load(str(MODELS_DIR / "random_tree.xml"))
    rel = dict(mass_rel=0.15, com_rel=0.25, inertia_rel=0.35)
    a = perturbed(rb, **rel, seed=42)
    b = perturbed(rb, **rel, seed=42)
    c = perturbed(rb, **rel, seed=43)
    for k in ("body_mass", "body_ipos", "body_inertia"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert not np.allclose(a.body_mass, c.body_mass)
    mask = rb.body_mass[1:] > 0
    dm = a.body_mass[1:][mask] / rb.body_mass[1:][mask] - 1
    assert np.all(np.abs(dm) <= rel["mass_rel"] + 1e-12)
    assert np.unique(np.round(dm, 12)).size > 1  # per-body draws
    nz = np.abs(rb.body_ipos[1:]) > 1e-9
    dc = a.body_ipos[1:][nz] / rb.body_ipos[1:][nz] - 1
    assert np.all(np.abs(dc) <= rel["com_rel"] + 1e-12)
    dI = a.body_inertia[1:] / rb.body_inertia[1:] - 1
    assert np.all(np.abs(dI) <= rel["inertia_rel"] + 1e-12)
    # same factor for the three principal moments of a body
    np.testing.assert_allclose(dI, np.repeat(dI[:, :1], 3, axis=1), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.body_mass[0], rb.body_mass[0])


@pytest.mark.parametrize("seed", [None, 0])
def test_perturbed_mass_matrix_differs(seed):
    m, rb = load(str(MODELS_DIR / "floating_ball.xml"))
    pm = perturbed(rb, mass_rel=0.1, com_rel=0.1, inertia_rel=0.1, seed=seed)
    qpos, qvel, qacc = random_state(m, 11)
    with jax.enable_x64(True):
        p_out, out = evaluate(pm, qpos, qvel, qacc), evaluate(rb, qpos, qvel, qacc)
        assert rel_err(p_out["M"], out["M"]) > 1e-3
        assert rel_err(p_out["bias"], out["bias"]) > 1e-3
        # the kinematics (and so the Jacobians) do not change
        assert rel_err(p_out["jac"], out["jac"]) < 1e-14


def _with_params(m, rb_est):
    """A copy of the MuJoCo model carrying the inertial parameters of rb_est."""
    m2 = m.__copy__()
    m2.body_mass[:] = rb_est.body_mass
    m2.body_ipos[:] = rb_est.body_ipos
    m2.body_inertia[:] = rb_est.body_inertia
    return m2


def test_perturbed_matches_mujoco_with_same_edit():
    """The perturbed model is what MuJoCo computes after the same parameter edit."""
    m, rb = load(str(MODELS_DIR / "multi_joint.xml"))
    pm = perturbed(rb, mass_rel=0.3, com_rel=-0.2, inertia_rel=0.1, seed=9)
    qpos, qvel, qacc = random_state(m, 12)
    ref = mujoco_reference(_with_params(m, pm), qpos, qvel, qacc)
    assert not np.allclose(ref["M"], mujoco_reference(m, qpos, qvel, qacc)["M"])
    with jax.enable_x64(True):
        out = evaluate(pm, qpos, qvel, qacc)
        assert rel_err(out["M"], ref["M"]) < RTOL64
        assert rel_err(out["inverse"], ref["inverse"]) < RTOL64
        assert rel_err(out["bias"], ref["bias"]) < RTOL64
