"""Zero-Moment Point from the sole force sensors (paper §2.2, eq. (2)).

Sensor layout implied by the signs of eq. (2), with x forward, y left, z up and the sole centre
0_zmp at the origin:

    F1 = front-right (+l1, -l3/2)    F2 = front-left (+l1, +l3/2)
    F3 = rear-right  (-l2, -l3/2)    F4 = rear-left  (-l2, +l3/2)

ΔMx = (l3/2)[(F2+F4) − (F2⁰+F4⁰)] − (l3/2)[(F1+F3) − (F1⁰+F3⁰)] is the moment about x of the
vertical force changes (Mx = y·Fz: F2, F4 sit on +y); ΔMy = l2[(F3+F4) − ...] − l1[(F1+F2) − ...]
with Δx = −ΔMy/Fr (My = −x·Fz: F1, F2 sit in front at +l1, F3, F4 behind at −l2).
"""
from __future__ import annotations

import jax.numpy as jnp

_EPS_FORCE = 1e-6  # N: below this total vertical force the ZMP is undefined; we return 0


def zmp_deviation(F, F0, l1, l2, l3):
    """Eq. (2): displacement (Δx, Δy) of the ZMP from its nominal 0_zmp at the sole centre.

    F, F0: (..., 4) measured and nominal vertical forces ordered F1..F4 as in the paper.
    With zero total vertical force (foot in the air) the result is defined as (0, 0).
    """
    F = jnp.asarray(F)
    F0 = jnp.asarray(F0, dtype=F.dtype)
    d = F - F0
    dMx = 0.5 * l3 * (d[..., 1] + d[..., 3]) - 0.5 * l3 * (d[..., 0] + d[..., 2])
    dMy = l2 * (d[..., 2] + d[..., 3]) - l1 * (d[..., 0] + d[..., 1])
    Fr = jnp.sum(F, axis=-1)
    ok = Fr > _EPS_FORCE
    safe = jnp.where(ok, Fr, 1.0)
    dx = jnp.where(ok, -dMy / safe, 0.0)
    dy = jnp.where(ok, dMx / safe, 0.0)
    return dx, dy


def sole_zmp_errors(F, F0, l1, l2, l3, floor=0.25):
    """The paper's eq. (2) on each sole, against that sole's own share of the nominal forces.

    F, F0: (..., 2, 4) measured and nominal vertical forces per foot (F1..F4 as in eq. (2)).
    Returns (dz (..., 2, 2): (Δx, Δy) of each sole in its own frame, w (..., 2): each sole's
    planned share of the load, ΣF0_f / ΣF0). In single support the swing sole's share is 0 and
    the stance sole's Δ is eq. (2) literally. The denominator is the sole's measured load Fr,
    floored at ``floor`` × its planned load (a landing sole that does not carry its share yet
    reads as the moment of the missing share, not as a division by a vanishing force); where a
    sole has no planned load, its Δ is 0.
    """
    F = jnp.asarray(F)
    F0 = jnp.asarray(F0, dtype=F.dtype)
    d = F - F0
    dMx = 0.5 * l3 * (d[..., 1] + d[..., 3]) - 0.5 * l3 * (d[..., 0] + d[..., 2])
    dMy = l2 * (d[..., 2] + d[..., 3]) - l1 * (d[..., 0] + d[..., 1])
    Fr, Fr0 = jnp.sum(F, axis=-1), jnp.sum(F0, axis=-1)
    planned = Fr0 > _EPS_FORCE
    den = jnp.where(planned, jnp.maximum(Fr, floor * Fr0), 1.0)
    dz = jnp.where(planned[..., None], jnp.stack([-dMy / den, dMx / den], axis=-1), 0.0)
    return dz, load_shares(F0)


def load_shares(F0):
    """Each sole's share of the load in the nominal forces F0 (..., 2, 4): (..., 2), ΣF0_f /
    ΣF0 (0 where F0 carries no load)."""
    Fr0 = jnp.sum(F0, axis=-1)
    tot = jnp.sum(Fr0, axis=-1, keepdims=True)
    return jnp.where(tot > _EPS_FORCE, Fr0 / jnp.where(tot > _EPS_FORCE, tot, 1.0), 0.0)


def center_of_pressure(F, points_xy):
    """Centre of pressure of vertical forces F (..., n) at points (..., n, 2); both feet in DSP.

    Returns (cop (..., 2), total force (...)); cop is 0 where the total force vanishes.
    """
    F = jnp.asarray(F)
    Fr = jnp.sum(F, axis=-1)
    ok = Fr > _EPS_FORCE
    safe = jnp.where(ok, Fr, 1.0)
    cop = jnp.einsum("...n,...nk->...k", F, points_xy) / safe[..., None]
    return jnp.where(ok[..., None], cop, 0.0), Fr


def zmp_error(F, F0, points_xy):
    """Combined-feet ZMP deviation: CoP(F) − CoP(F0) over all sole sensors (..., n).

    With the reference point placed at the nominal CoP this is eq. (2) generalised to both feet:
    ΔM = Σ (r_i − o) × (F_i − F_i⁰), Δ = ΔM / Fr; in single support with the nominal CoP at the
    stance-sole centre it reduces to eq. (2) literally.
    """
    cop, Fr = center_of_pressure(F, points_xy)
    cop0, Fr0 = center_of_pressure(F0, points_xy)
    ok = (Fr > _EPS_FORCE) & (Fr0 > _EPS_FORCE)
    return jnp.where(ok[..., None], cop - cop0, 0.0)


def support_polygon_margin(p, points_xy, active):
    """Signed distance of p (..., 2) to the support polygon: the convex hull of the active points.

    points_xy: (..., n, 2); active: (..., n) bool (points in contact). Positive inside, negative
    outside; with fewer than three non-collinear active points the polygon is empty and the result
    is −inf. Jittable: hull edges are found as the ordered pairs (i, j) with every active point on
    the left of i→j.
    """
    P = jnp.asarray(points_xy)
    n = P.shape[-2]
    a = jnp.asarray(active)
    Pi = P[..., :, None, :]
    Pj = P[..., None, :, :]
    e = Pj - Pi                                                  # (..., n, n, 2)
    rel = P[..., None, None, :, :] - Pi[..., None, :]            # (..., n, n, n, 2)
    cross = e[..., None, 0] * rel[..., 1] - e[..., None, 1] * rel[..., 0]
    length = jnp.linalg.norm(e, axis=-1)
    tol = 1e-9
    left_ok = jnp.where(a[..., None, None, :], cross >= -tol * (1.0 + length[..., None]), True)
    eye = jnp.eye(n, dtype=bool)
    is_edge = (jnp.all(left_ok, axis=-1) & a[..., :, None] & a[..., None, :] & ~eye
               & (length > 1e-9))
    q = jnp.asarray(p)[..., None, None, :] - Pi
    safe_len = jnp.where(length > 1e-9, length, 1.0)
    dist = (e[..., 0] * q[..., 1] - e[..., 1] * q[..., 0]) / safe_len
    dist = jnp.where(is_edge, dist, jnp.inf)
    m = jnp.min(dist, axis=(-2, -1))
    n_edges = jnp.sum(is_edge, axis=(-2, -1))
    return jnp.where(n_edges >= 3, m, -jnp.inf)


def inside_support_polygon(p, points_xy, active, margin=0.0):
    """True where p lies inside the support polygon (by at least ``margin``)."""
    return support_polygon_margin(p, points_xy, active) >= margin


def multibody_zmp(force, torque, point):
    """ZMP on the floor z = 0 of a ground wrench (force, torque about ``point``), all world frame.

    The horizontal moment about p = (px, py, 0) vanishes: τ + (b − p) × f = 0 in x and y.
    """
    fx, fy, fz = force[..., 0], force[..., 1], force[..., 2]
    bx, by, bz = point[..., 0], point[..., 1], point[..., 2]
    safe = jnp.where(jnp.abs(fz) > _EPS_FORCE, fz, 1.0)
    px = bx - (torque[..., 1] + bz * fx) / safe
    py = by + (torque[..., 0] - bz * fy) / safe
    return jnp.stack([px, py], axis=-1)


def sole_forces(spec, d):
    """Normal contact force at each of the eight sole points from an MJX ``Data``: (2, 4).

    Feet ordered as ``spec.feet`` (right, left), points F1..F4. Works under vmap over ``d``.
    The model's touch sensors (``spec.sole_sensors``; a sphere site holding each sole sphere)
    read the normal force of the contacts in their zone: with a pyramidal cone the sum of the
    contact's pyramid-edge forces. ``d.sensordata`` must hold the acceleration-stage sensors of
    the state whose forces are wanted (``mjx.step`` / ``mjx.forward``, or ``mjx.sensor_acc``
    after ``mjx.solve``).
    """
    f = d.sensordata[jnp.asarray(spec.sole_sensors.reshape(-1))]
    return jnp.maximum(f, 0.0).reshape(2, 4)


def sole_points_world(spec, d):
    """World positions (2, 4, 3) of the sole sensing points (bottom of each sphere)."""
    pos = d.geom_xpos[jnp.asarray(spec.sole_geoms).reshape(-1)]
    pos = pos - jnp.array([0.0, 0.0, 1.0]) * jnp.asarray(spec.sole_radius)
    return pos.reshape(2, 4, 3)

