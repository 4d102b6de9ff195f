"""Joint rates for a payload angular velocity, inside the joint rate limits and finite at the lock:
theta_dot = J^-1 omega where that fits; else, on a rig with a boresight, the boresight's rate kept
and the roll about it given up as far as needed; else the rate scaled down until every joint
fits (a damped inverse, so the direction the lock forbids is dropped rather than bought with a
joint rate spike).

omega rad/s in the base frame, joint rates rad/s, outer joint first; plain floats.
"""
from __future__ import annotations

import math

from controller.planner.pose import Pose, cross, dot, unit

__all__ = ["joint_rates", "EXACT", "ROLL_LIMITED", "RATE_LIMITED", "DAMPING", "MAX_PAYLOAD_RATE"]

EXACT, ROLL_LIMITED, RATE_LIMITED = "exact", "roll limited", "rate limited"
# Relative damping of the scaled inverse (a fraction of the task's rms singular value): it only
# acts when the rate cannot be followed exactly, and bounds the joint rates near the lock.
DAMPING = 0.05
_TINY = 1e-300
# [rad/s] the largest payload rate per axis a target may ask for: far past every servo (a few
# rad/s), and small enough that rounding (1e-16 of it) stays far below a joint's rate; a larger
# one is refused, as a rate of 1e18 rad/s made a roll of rounding size a full-rate turn
MAX_PAYLOAD_RATE = 1000.0


def joint_rates(pose: Pose, theta, omega, vmax):
    """Joint rates (3-tuple, rad/s) at joint angles theta that follow payload rate omega (3,)
    rad/s, base frame) as far as |theta_dot_j| <= vmax_j allows, and how: EXACT, ROLL_LIMITED
    (the boresight's rate exact, the roll about it as close as the limits allow) or
    RATE_LIMITED (scaled down). Never NaN, also exactly at the lock."""
    c = pose.jacobian_columns(theta)
    # Scaled coordinates u_j = theta_dot_j / vmax_j: the limits are the unit cube.
    cols = [tuple(x * vmax[j] for x in c[j]) for j in range(3)]
    b = pose.boresight_at(theta)
    if b is None:
        u, how = _exact(cols, omega)
        if u is None:
            u, how = _damped([_row(cols, e) for e in _basis()], [omega[0], omega[1], omega[2]]), RATE_LIMITED
        return tuple(u[j] * vmax[j] for j in range(3)), how
    e1 = unit(cross(b, (1.0, 0.0, 0.0) if abs(b[0]) < 0.9 else (0.0, 1.0, 0.0)))
    e2 = cross(b, e1)
    r0, r1, r2 = _row(cols, e1), _row(cols, e2), _row(cols, b)
    w0, w1, w2 = dot(e1, omega), dot(e2, omega), dot(b, omega)
    n = cross(r0, r1)  # the joint motion that only rolls the payload about the boresight
    nn = dot(n, n)
    if nn > 1e-24 * dot(r0, r0) * dot(r1, r1):
        # Boresight rate exact: u = u_p + lam n, lam free; the roll about it as close as fits.
        a, bb = cross(r1, n), cross(n, r0)
        u_p = tuple((w0 * a[j] + w1 * bb[j]) / nn for j in range(3))
        span = _room(u_p, n)
        if span is not None:
            lam = _closest_roll(u_p, n, r2, w2, span)
            u = tuple(u_p[j] + lam * n[j] for j in range(3))
            exact = abs(dot(r2, u) - w2) <= 1e-12 * (abs(w2) + math.sqrt(dot(omega, omega)) + 1e-300)
            return tuple(u[j] * vmax[j] for j in range(3)), (EXACT if exact else ROLL_LIMITED)
    # The boresight's rate itself does not fit: scale it (damped near the lock), then roll with
    # what room is left.
    u = _damped([r0, r1], [w0, w1])
    if nn > _TINY:
        nh = tuple(x / math.sqrt(nn) for x in n)
        span = _room(u, nh)
        if span is not None:
            lam = _closest_roll(u, nh, r2, w2, span)
            u = tuple(u[j] + lam * nh[j] for j in range(3))
    return tuple(max(-1.0, min(1.0, u[j])) * vmax[j] for j in range(3)), RATE_LIMITED


def _basis():
    return ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _row(cols, e):
    """The task row e . (A u): its coefficient per scaled joint rate."""
    return (dot(e, cols[0]), dot(e, cols[1]), dot(e, cols[2]))


def _exact(cols, omega):
    """u with A u = omega inside the unit cube (Cramer's rule), or (None, None)."""
    c1, c2, c3 = cols
    r1, r2, r3 = cross(c2, c3), cross(c3, c1), cross(c1, c2)
    det = dot(c1, r1)
    scale = math.sqrt(dot(c1, c1) * dot(c2, c2) * dot(c3, c3))
    if abs(det) <= 1e-12 * scale:
        return None, None
    u = (dot(r1, omega) / det, dot(r2, omega) / det, dot(r3, omega) / det)
    if max(abs(x) for x in u) > 1.0:
        return None, None
    return u, EXACT


def _room(u, n):
    """The interval [lo, hi] of lam with |u_j + lam n_j| <= 1 for every j, or None if empty."""
    lo, hi = -math.inf, math.inf
    for j in range(3):
        if abs(n[j]) > 1e-15:
            a, b = (-1.0 - u[j]) / n[j], (1.0 - u[j]) / n[j]
            if a > b:
                a, b = b, a
            lo, hi = max(lo, a), min(hi, b)
        elif abs(u[j]) > 1.0 + 1e-12:
            return None
    return (lo, hi) if lo <= hi else None


def _closest_roll(u, n, r2, w2, span):
    """lam in span bringing the roll rate r2 . (u + lam n) closest to w2."""
    rate = dot(r2, n)
    lam = (w2 - dot(r2, u)) / rate if abs(rate) > 1e-15 else 0.0
    return min(max(lam, span[0]), span[1])


def _damped(rows, w):
    """u = T^T (T T^T + mu^2 I)^-1 w for the task rows T (2 or 3 of them), mu = DAMPING x their
    rms singular value, then scaled into the unit cube: the well-conditioned part of the task
    kept in direction, the part that would need unbounded rates (the lock) dropped."""
    m = len(rows)
    g = [[dot(rows[i], rows[k]) for k in range(m)] for i in range(m)]
    mu2 = DAMPING * DAMPING * sum(g[i][i] for i in range(m)) / m + _TINY
    for i in range(m):
        g[i][i] += mu2
    y = _solve(g, w)
    u = tuple(sum(rows[i][j] * y[i] for i in range(m)) for j in range(3))
    peak = max(abs(x) for x in u)
    return tuple(x / peak for x in u) if peak > 1.0 else u


def _solve(g, w):
    """Solve the symmetric positive-definite system g y = w (2x2 or 3x3)."""
    if len(g) == 2:
        det = g[0][0] * g[1][1] - g[0][1] * g[1][0]
        return ((g[1][1] * w[0] - g[0][1] * w[1]) / det, (g[0][0] * w[1] - g[1][0] * w[0]) / det)
    c0 = cross(g[1], g[2])
    det = dot(g[0], c0)
    return tuple(dot(r, w) / det for r in (c0, cross(g[2], g[0]), cross(g[0], g[1])))
