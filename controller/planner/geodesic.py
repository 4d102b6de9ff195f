"""The orientation geodesic of a move (the shortest arc, what a camera user expects) as a joint
path: how close it comes to the lock, in closed form, and the joint path on a path-parameter grid
fine enough to resolve it, ready for timing (controller.planner.timing).

Joint angles rad (outer joint first), quaternions (w, x, y, z) payload -> base, s in [0, 1].

Along the slerp q(s) = exp(s phi n) q0 the inner joint axis, fixed in the payload at
b = R_mount^T a3, turns about n: v(s) = Rot(n, s phi) v0. The singularity margin is the angle
between v(s) and the outer axis a1 folded into [0, pi/2]; its smallest value is at an end or at a
stationary point of the squared part of v across a1, a trigonometric polynomial in s phi, so the
closest approach is exact, with no sampling. Joint rates along the path grow as
phi / sin(margin); the grid spacing follows that, and a geodesic closer than the grid can resolve
is not a path the planner offers.
"""
from __future__ import annotations

import math

import numpy as np

from controller.kinematics import Gimbal
from controller.planner.limits import Limits
from controller.planner.solutions import cross, exact_solutions, inner_axis
from controller.planner.timing import HermitePath
from controller.rotation import wrap_angle
from controller.trajectory import SlerpSegment

__all__ = ["closest_approach", "grid_size", "geodesic_path", "path_rates", "GRID_PER_RAD", "GRID_MIN", "GRID_MAX"]

GRID_PER_RAD = 12.0  # grid points per radian of joint-path turn (phi / sin(margin))
GRID_MIN = 48
GRID_MAX = 3000  # beyond this the geodesic passes too close to the lock to be resolved


def closest_approach(gimbal: Gimbal, seg: SlerpSegment) -> float:
    """The smallest singularity margin [rad] of any orientation on the geodesic `seg` (exact to
    round-off, also within 1e-10 rad of the lock and at margins near 90 deg)."""
    a1 = gimbal.axes[0]
    v0 = inner_axis(gimbal, seg.q0)
    phi = seg.angle
    n = seg.rotvec / phi if phi > 0.0 else np.array([1.0, 0.0, 0.0])
    along = n * (n @ v0)
    # v(u) = along + (v0 - along) cos u + (n x v0) sin u; its part across a1 is p(u) = P0 + P1 cos u
    # + P2 sin u, and the margin is atan2(|p|, |a1 . v|). Near the lock |p| is tiny while a1 . v
    # stays ~1, so the minimum is sought on |p|^2 (a trigonometric polynomial of degree 2: its
    # stationary points are the real roots of a quartic in tan(u/2)), not on a1 . v.
    basis = np.stack((along, v0 - along, cross(n, v0)))
    P = basis - np.outer(basis @ a1, a1)
    k0, k1, k3 = P[0] @ P[1], P[0] @ P[2], P[1] @ P[2]
    k2 = 0.5 * (P[1] @ P[1] - P[2] @ P[2])
    quartic = np.array([k3 - k1, 4.0 * k2 - 2.0 * k0, -6.0 * k3, -2.0 * k0 - 4.0 * k2, k1 + k3])
    u = [0.0, phi, math.pi]  # the ends, and tan(u/2) = inf
    for r in _real_roots(quartic):
        u.append(2.0 * math.atan(r) % (2.0 * math.pi))
    # Far from the lock |p| is ~1 and flat, so its stationary points are found only to ~1e-9 rad;
    # there a1 . v = c0 + c1 cos u + c2 sin u is the accurate one (|p|^2 + (a1 . v)^2 = 1): its
    # extremes are at u = atan2(c2, c1) and that plus pi.
    c = basis @ a1
    peak = math.atan2(c[2], c[1]) % (2.0 * math.pi)
    u.extend((peak, (peak + math.pi) % (2.0 * math.pi)))
    u = np.array([x for x in u if 0.0 <= x <= phi])
    trig = np.stack((np.ones_like(u), np.cos(u), np.sin(u)))  # (3, U)
    across = np.linalg.norm(trig.T @ P, axis=1)
    on = np.abs((basis @ a1) @ trig)
    return float(np.min(np.arctan2(across, on)))


def _real_roots(coef) -> list:
    """Real roots of the polynomial with coefficients coef (highest first; leading terms below
    1e-13 of the largest count as zero), by the eigenvalues of its companion matrix."""
    coef = np.asarray(coef, dtype=np.float64)
    scale = np.abs(coef).max()
    if not scale > 0.0:
        return []
    lead = np.flatnonzero(np.abs(coef) > 1e-13 * scale)
    coef = coef[lead[0]:] / coef[lead[0]]
    degree = coef.shape[0] - 1
    if degree == 0:
        return []
    companion = np.zeros((degree, degree))
    companion[0] = -coef[1:]
    companion[np.arange(1, degree), np.arange(degree - 1)] = 1.0
    roots = np.linalg.eigvals(companion)
    return [float(r.real) for r in roots if abs(r.imag) <= 1e-9 * (1.0 + abs(r))]


def grid_size(angle_rad: float, margin_rad: float) -> int | None:
    """Path-parameter grid points for a geodesic of angle_rad that comes margin_rad from the lock,
    or None when it would take more than GRID_MAX (the geodesic is too close to resolve)."""
    if margin_rad <= 0.0:
        return None
    need = GRID_PER_RAD * angle_rad / math.sin(min(margin_rad, 0.5 * math.pi))
    if not need < GRID_MAX:
        return None
    return max(GRID_MIN, int(math.ceil(need)) + 1)


def geodesic_path(gimbal: Gimbal, limits: Limits, start, seg: SlerpSegment, points: int, solutions=None):
    """The joint path of the geodesic `seg` from joint angles start (3,) rad, continuous in branch
    and turns, on `points` uniform s values, ending exactly on a solution of seg.q1. The geodesic
    must keep some margin from the lock (grid_size said so): then the middle angle t2 + alpha never
    crosses a multiple of pi, so the branch is the start's all along (the sign of sin(t2 + alpha)),
    and the grid is fine enough that each joint moves less than pi between samples.
    `solutions`: exact_solutions(gimbal, seg.q1) when the caller has them. Returns (HermitePath,
    end (3,) rad), or (None, joint index) when it leaves the position limits."""
    start = np.asarray(start, dtype=np.float64)
    grid = np.linspace(0.0, 1.0, points)
    qs = seg.at(grid)
    branch = 0 if math.sin(start[1] + gimbal.alpha) >= 0.0 else 1
    sols = gimbal.inverse(qs)[:, branch]
    sols[-1] = (exact_solutions(gimbal, seg.q1) if solutions is None else solutions)[branch]
    th = np.unwrap(sols, axis=0)
    th += start - th[0] - wrap_angle(start - th[0])  # whole turns: start where the joints are
    th[0] = start
    outside = ~((th[1:] >= limits.low - 1e-12) & (th[1:] <= limits.high + 1e-12))
    if outside.any():
        return None, int(np.argmax(outside.any(axis=0)))
    th[1:] = np.clip(th[1:], limits.low, limits.high)  # round-off at a stop
    d1, d2 = path_rates(gimbal, th, qs, seg.rotvec)
    return HermitePath(grid, th, d1, d2), th[-1].copy()


def path_rates(gimbal: Gimbal, theta, q, omega):
    """dtheta/ds and d2theta/ds2 (N, 3) along a path of joint angles theta (N, 3) at orientations
    q (N, 4) turning at the constant base-frame rate omega (3,) per unit s: theta' = J^-1 omega and
    theta'' = -J^-1 (J' theta'), J's columns being the outer axis a1, the middle axis
    Rot(a1, t1) a2 and the inner axis (paths.joint_rates for this constant-rate case)."""
    a1, a2 = gimbal.axes[0], gimbal.axes[1]
    c1 = np.broadcast_to(a1, theta.shape)
    c2 = np.outer(np.cos(theta[:, 0]), a2) + np.outer(np.sin(theta[:, 0]), cross(a1, a2))
    c3 = inner_axis(gimbal, q)
    r1, r2, r3 = cross(c2, c3), cross(c3, c1), cross(c1, c2)  # J^-1 x = (r_i . x) / det (Cramer)
    inv_det = 1.0 / np.sum(c1 * r1, axis=1, keepdims=True)
    d1 = np.stack((r1 @ omega, r2 @ omega, r3 @ omega), axis=1) * inv_det
    w1 = c1 * d1[:, :1]  # outer link's rate; the middle link's adds c2 t2'
    rhs = -(cross(w1, c2) * d1[:, 1:2] + cross(w1 + c2 * d1[:, 1:2], c3) * d1[:, 2:3])
    d2 = np.stack((np.sum(r1 * rhs, axis=1), np.sum(r2 * rhs, axis=1), np.sum(r3 * rhs, axis=1)), axis=1) * inv_det
    return d1, d2
