"""Targets outside the joint limits: the reachable orientation that comes closest, pointing first on
a rig with a boresight (the boresight on the target direction where the joints allow it, the roll
about it as close as the limits allow), otherwise the nearest orientation.

The best reachable pose has its limited joints either free or at a stop, so it is found exactly by
trying every set of joints at their stops: with one joint held at a stop, the other two put the
boresight on a direction (or an orientation) in closed form; with two held, the third turns to the
best angle about its axis; with three held, the corner itself. A joint whose range spans a whole
turn never needs holding. Candidates are compared pointing error first, then roll error, then the
joint distance (in time) from a reference.

Joint angles rad (outer first), quaternions (w, x, y, z) payload -> base, plain floats inside.
"""
from __future__ import annotations

import itertools
import math

import numpy as np

from controller.planner.limits import Limits
from controller.planner.pose import Pose, cross, dot, rotate

__all__ = ["clamp_target", "reachable_solution", "qmul", "qconj", "qrotate", "qangle", "TIE_RAD"]

TWO_PI = 2.0 * math.pi
TIE_RAD = 1e-9  # pointing or roll errors closer than this are equal
_TOL = 1e-9  # a joint this far outside a stop (round-off) counts as at it


# --- quaternions as plain tuples ------------------------------------------------------------------


def qmul(p, q) -> tuple:
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw)


def qconj(q) -> tuple:
    return (q[0], -q[1], -q[2], -q[3])


def qaxis(axis, angle: float) -> tuple:
    s = math.sin(0.5 * angle)
    return (math.cos(0.5 * angle), axis[0] * s, axis[1] * s, axis[2] * s)


def qrotate(q, v) -> tuple:
    """R(q) v for a unit quaternion q."""
    return qmul(qmul(q, (0.0, v[0], v[1], v[2])), qconj(q))[1:]


def qangle(p, q) -> float:
    """Rotation angle [rad] between two unit quaternions (sign irrelevant)."""
    c = abs(p[0] * q[0] + p[1] * q[1] + p[2] * q[2] + p[3] * q[3])
    return 2.0 * math.acos(min(1.0, c))


def _vangle(a, b) -> float:
    return math.atan2(math.sqrt(dot(cross(a, b), cross(a, b))), dot(a, b))


# --- is it reachable? -------------------------------------------------------------------------------


def _inside(x: float, lo: float, hi: float, ref: float):
    """The value congruent to x (mod 2 pi) inside [lo, hi] (+- round-off) nearest ref, or None."""
    k_lo = math.ceil((lo - _TOL - x) / TWO_PI)
    k_hi = math.floor((hi + _TOL - x) / TWO_PI)
    if k_lo > k_hi:
        return None
    k = min(max(round((ref - x) / TWO_PI), k_lo), k_hi)
    return min(max(x + TWO_PI * k, lo), hi)


def _fit(theta, lo, hi, ref):
    out = []
    for j in range(3):
        x = _inside(theta[j], lo[j], hi[j], ref[j])
        if x is None:
            return None
        out.append(x)
    return out


def reachable_solution(pose: Pose, limits: Limits, q, reference, solutions=None):
    """The joint solution of unit quaternion q (4 floats) inside the limits nearest `reference`
    (weighted by 1/velocity limit, i.e. in time), or None when neither branch fits.
    `solutions`: Pose.inverse(q) when the caller has it already."""
    b0, b1, _, _ = pose.inverse(q) if solutions is None else solutions
    lo, hi, vel = limits.low.tolist(), limits.high.tolist(), limits.velocity.tolist()
    best, best_d = None, math.inf
    for sol in (b0, b1):
        th = _fit(sol, lo, hi, reference)
        if th is not None:
            d = sum(((th[j] - reference[j]) / vel[j]) ** 2 for j in range(3))
            if d < best_d:
                best, best_d = th, d
    return best


# --- the closed-form pieces -------------------------------------------------------------------------


def _turn_to(axis, v, w) -> float:
    """The angle x about `axis` that brings Rot(axis, x) v closest to w."""
    return math.atan2(dot(axis, cross(v, w)), dot(v, w) - dot(axis, v) * dot(axis, w))


def _two_axis(A, B, u, w):
    """Angles (x, y) with Rot(A, x) Rot(B, y) u = w, or the closest such pointing when none
    exists (the latitude about A closest to w's): a list of up to two pairs."""
    # A . Rot(B, y) u = P cos y + Q sin y + R
    ab, bu = dot(A, B), dot(B, u)
    P = dot(A, u) - ab * bu
    Q = dot(A, cross(B, u))
    R = ab * bu
    rho = math.hypot(P, Q)
    if rho < 1e-12:
        ys = [0.0]  # the latitude does not depend on y
    else:
        phi = math.atan2(Q, P)
        c = (dot(A, w) - R) / rho
        if abs(c) <= 1.0:
            dy = math.acos(c)
            ys = [phi + dy, phi - dy] if dy > 1e-15 else [phi]
        else:
            ys = [phi if c > 0 else phi + math.pi]
    return [(_turn_to(A, rotate(B, y, u), w), y) for y in ys]


def _two_axis_quat(P, A, mid, B, S, g):
    """Angles (x, y) maximising |<P q_A(x) mid q_B(y) S, g>| (the nearest orientation with two
    joints free): the top singular pair of the 2x2 bilinear form in the half-angle (cos, sin)."""
    e = ((1.0, 0.0, 0.0, 0.0), (0.0,) + tuple(A))
    f = ((1.0, 0.0, 0.0, 0.0), (0.0,) + tuple(B))
    K = [[_qdot(qmul(qmul(qmul(qmul(P, e[i]), mid), f[k]), S), g) for k in range(2)] for i in range(2)]
    # v: the top eigenvector of K^T K
    a = K[0][0] ** 2 + K[1][0] ** 2
    b = K[0][0] * K[0][1] + K[1][0] * K[1][1]
    c = K[0][1] ** 2 + K[1][1] ** 2
    half = 0.5 * math.atan2(2.0 * b, a - c)
    v = (math.cos(half), math.sin(half))
    u = (K[0][0] * v[0] + K[0][1] * v[1], K[1][0] * v[0] + K[1][1] * v[1])
    return 2.0 * math.atan2(u[1], u[0]), 2.0 * math.atan2(v[1], v[0])


def _qdot(p, q) -> float:
    return p[0] * q[0] + p[1] * q[1] + p[2] * q[2] + p[3] * q[3]


# --- the search -------------------------------------------------------------------------------------


def _held(limits: Limits):
    """The joints that can be held at a stop (range under a whole turn), with their stops."""
    lo, hi = limits.low.tolist(), limits.high.tolist()
    return {j: (lo[j], hi[j]) for j in range(3) if hi[j] - lo[j] < TWO_PI - 1e-9}


def _faces(pose: Pose, stops, q_t, d):
    """Joint angles (lists of three, not yet wrapped into the limits) with one joint at a stop and
    the other two pointing the boresight closest to d (or the orientation closest to q_t)."""
    a1, a2, a3 = pose.axes
    m = pose.mount
    one = (1.0, 0.0, 0.0, 0.0)
    out = []
    for j in stops:
        for L in stops[j]:
            if d is not None:
                u0 = pose.boresight_inner
                if j == 0:
                    pairs = _two_axis(a2, a3, u0, rotate(a1, -L, d))
                    out += [[L, x, y] for x, y in pairs]
                elif j == 1:
                    pairs = _two_axis(a1, rotate(a2, L, a3), rotate(a2, L, u0), d)
                    out += [[x, L, y] for x, y in pairs]
                else:
                    pairs = _two_axis(a1, a2, rotate(a3, L, u0), d)
                    out += [[x, y, L] for x, y in pairs]
            else:
                if j == 0:
                    x, y = _two_axis_quat(qaxis(a1, L), a2, one, a3, m, q_t)
                    out.append([L, x, y])
                elif j == 1:
                    x, y = _two_axis_quat(one, a1, qaxis(a2, L), a3, m, q_t)
                    out.append([x, L, y])
                else:
                    x, y = _two_axis_quat(one, a1, one, a2, qmul(qaxis(a3, L), m), q_t)
                    out.append([x, y, L])
    return out


def _edges_and_corners(pose: Pose, limits: Limits, stops, q_t, d):
    """Joint angles with two joints at stops and the third at its best angle (or a stop), and the
    corners with all three at stops."""
    lo, hi = limits.low.tolist(), limits.high.tolist()
    out = []
    for j, k in itertools.combinations(sorted(stops), 2):
        i = 3 - j - k
        for Lj, Lk in itertools.product(stops[j], stops[k]):
            th = [0.0, 0.0, 0.0]
            th[j], th[k] = Lj, Lk
            best = _one_axis(pose, th, i, q_t, d)
            for x in [best] + ([lo[i], hi[i]] if i in stops else []):
                c = list(th)
                c[i] = x
                out.append(c)
    if len(stops) == 3:
        out += [list(c) for c in itertools.product(*(stops[j] for j in range(3)))]
    return out


def _one_axis(pose: Pose, th, i: int, q_t, d) -> float:
    """The best angle of joint i with the other two at th (pointing to d, or nearest to q_t)."""
    a1, a2, a3 = pose.axes
    if d is not None:
        u0 = pose.boresight_inner
        if i == 0:
            return _turn_to(a1, rotate(a2, th[1], rotate(a3, th[2], u0)), d)
        if i == 1:
            return _turn_to(a2, rotate(a3, th[2], u0), rotate(a1, -th[0], d))
        return _turn_to(a3, u0, rotate(a2, -th[1], rotate(a1, -th[0], d)))
    m = pose.mount
    if i == 0:
        P, A, S = (1.0, 0.0, 0.0, 0.0), a1, qmul(qmul(qaxis(a2, th[1]), qaxis(a3, th[2])), m)
    elif i == 1:
        P, A, S = qaxis(a1, th[0]), a2, qmul(qaxis(a3, th[2]), m)
    else:
        P, A, S = qmul(qaxis(a1, th[0]), qaxis(a2, th[1])), a3, m
    k0 = _qdot(qmul(P, S), q_t)
    k1 = _qdot(qmul(qmul(P, (0.0,) + tuple(A)), S), q_t)
    return 2.0 * math.atan2(k1, k0)


def _roll_error(q, q_t, p, d) -> float:
    """The turn about the target direction d left between q and q_t once the boresight p of q is
    swung onto d by the shortest arc."""
    axis = cross(p, d)
    s = math.sqrt(dot(axis, axis))
    if s > 1e-15:
        swing = qaxis(tuple(x / s for x in axis), math.atan2(s, dot(p, d)))
        q = qmul(swing, q)
    return qangle(q, q_t)


def _score(pose: Pose, candidates, q_t, d, lo, hi, reference):
    """[pointing or orientation error, None (roll, filled for ties), theta, q, boresight] for each
    candidate that fits the limits."""
    out = []
    for c in candidates:
        th = _fit(c, lo, hi, reference)
        if th is None:
            continue
        q = pose.forward(th)
        if d is not None:
            p = pose.boresight_at(th)
            out.append([_vangle(p, d), None, th, q, p])
        else:
            out.append([qangle(q, q_t), None, th, q, None])
    return out


def clamp_target(pose: Pose, limits: Limits, q_t, reference, names=("joint 1", "joint 2", "joint 3")):
    """The reachable orientation closest to unit quaternion q_t (4 floats): pointing first when
    pose has a boresight, the nearest orientation otherwise. reference (3 floats) picks among equal
    poses (the one nearest in time). Returns (q (4,), theta (3,) inside the limits, notes)."""
    lo, hi, vel = limits.low.tolist(), limits.high.tolist(), limits.velocity.tolist()
    th = reachable_solution(pose, limits, q_t, reference)
    if th is not None:
        return np.array(pose.forward(th)), np.array(th), []
    d = qrotate(q_t, pose.boresight) if pose.boresight is not None else None
    stops = _held(limits)
    scored = _score(pose, _faces(pose, stops, q_t, d), q_t, d, lo, hi, reference)
    best_first = min((s[0] for s in scored), default=math.inf)
    if d is None or best_first > TIE_RAD:
        # The pointing (orientation) is not exact on any face: the best may sit on an edge or corner.
        scored += _score(pose, _edges_and_corners(pose, limits, stops, q_t, d), q_t, d, lo, hi, reference)
        best_first = min(s[0] for s in scored)
    ties = [s for s in scored if s[0] <= best_first + TIE_RAD]
    for s in ties:
        s[1] = _roll_error(s[3], q_t, s[4], d) if d is not None else 0.0
    best_roll = min(s[1] for s in ties)
    ties = [s for s in ties if s[1] <= best_roll + TIE_RAD]
    first, roll, th, q, _ = min(ties, key=lambda s: sum(((s[2][j] - reference[j]) / vel[j]) ** 2 for j in range(3)))
    at = [j for j in range(3) if min(th[j] - lo[j], hi[j] - th[j]) <= 1e-7 and hi[j] - lo[j] < TWO_PI - 1e-9]
    stops = ", ".join(f"'{names[j]}' at its {math.degrees(lo[j] if th[j] - lo[j] < hi[j] - th[j] else hi[j]):+.1f}° stop"
                      for j in at) or "the joint limits"
    if d is None:
        note = f"target outside the limits: nearest reachable orientation, {math.degrees(first):.2f}° away ({stops})"
    elif first <= TIE_RAD:
        note = f"target outside the limits: pointing kept, roll about the boresight {math.degrees(roll):.2f}° off ({stops})"
    else:
        note = (f"target outside the limits: pointing {math.degrees(first):.2f}° short and roll {math.degrees(roll):.2f}° off "
                f"({stops})")
    return np.array(q), np.array(th), [note]
