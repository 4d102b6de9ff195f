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

__all__ = ["TargetClamp", "qmul", "qconj", "qrotate", "qangle", "TIE_RAD"]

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


def _fit(theta, lo, hi, ref):
    """Each joint's value congruent to theta (mod 2 pi) inside [lo, hi] (+- round-off) nearest
    ref, or None when some joint has none."""
    out = []
    for j in (0, 1, 2):
        x = theta[j]
        k_lo = math.ceil((lo[j] - _TOL - x) / TWO_PI)
        k_hi = math.floor((hi[j] + _TOL - x) / TWO_PI)
        if k_lo > k_hi:
            return None
        k = round((ref[j] - x) / TWO_PI)
        x += TWO_PI * (k_lo if k < k_lo else (k_hi if k > k_hi else k))
        out.append(lo[j] if x < lo[j] else (hi[j] if x > hi[j] else x))
    return out


# --- the closed-form pieces -------------------------------------------------------------------------


def _turn_to(axis, v, w) -> float:
    """The angle x about `axis` that brings Rot(axis, x) v closest to w."""
    (a0, a1, a2), (v0, v1, v2), (w0, w1, w2) = axis, v, w
    det = a0 * (v1 * w2 - v2 * w1) + a1 * (v2 * w0 - v0 * w2) + a2 * (v0 * w1 - v1 * w0)  # axis . (v x w)
    return math.atan2(det, (v0 * w0 + v1 * w1 + v2 * w2) - (a0 * v0 + a1 * v1 + a2 * v2) * (a0 * w0 + a1 * w1 + a2 * w2))


class _TwoAxis:
    """Rot(A, x) Rot(B, y) u pointed at a direction w: the latitude of the point about A is
    A . Rot(B, y) u = P cos y + Q sin y + R (fixed by the axes), so y solves one cosine equation
    and x is the remaining turn about A. Built once per face of the limits."""

    def __init__(self, A, B, u):
        self.A, self.B, self.u = A, B, u
        ab, bu = dot(A, B), dot(B, u)
        P, Q = dot(A, u) - ab * bu, dot(A, cross(B, u))
        self.R = ab * bu
        self.rho = math.hypot(P, Q)
        self.phi = math.atan2(Q, P)

    def solve(self, w):
        """(up to two (x, y) pairs, exact): the angles putting the point on w, or, when no latitude
        reaches w's, the pair bringing it closest (exact False)."""
        exact = False
        if self.rho < 1e-12:
            ys = [0.0]  # the latitude does not depend on y
        else:
            c = (dot(self.A, w) - self.R) / self.rho
            if abs(c) <= 1.0:
                dy = math.acos(c)
                ys = [self.phi + dy, self.phi - dy] if dy > 1e-15 else [self.phi]
                exact = True
            else:
                ys = [self.phi if c > 0 else self.phi + math.pi]
        return [(_turn_to(self.A, rotate(self.B, y, self.u), w), y) for y in ys], exact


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


def _roll_error(q, q_t, p, d) -> float:
    """The turn about the target direction d left between q and q_t once the boresight p of q is
    swung onto d by the shortest arc."""
    axis = cross(p, d)
    s = math.sqrt(dot(axis, axis))
    if s > 1e-15:
        swing = qaxis(tuple(x / s for x in axis), math.atan2(s, dot(p, d)))
        q = qmul(swing, q)
    return qangle(q, q_t)


# --- the search -------------------------------------------------------------------------------------


class TargetClamp:
    """Clamps targets for one rig: `pose` (controller.planner.pose.Pose, with its boresight or
    None), `limits` (controller.planner.limits.Limits), joint `names` for the notes."""

    def __init__(self, pose: Pose, limits: Limits, names=("joint 1", "joint 2", "joint 3")):
        self.pose, self.names = pose, tuple(names)
        self.lo, self.hi, self.vel = limits.low.tolist(), limits.high.tolist(), limits.velocity.tolist()
        # The joints that can be held at a stop: those whose range is under a whole turn.
        self.stops = {j: (self.lo[j], self.hi[j]) for j in range(3) if self.hi[j] - self.lo[j] < TWO_PI - 1e-9}
        self._faces = []  # (joint held, its stop, the two-axis problem of the other two)
        if pose.boresight is not None:
            a1, a2, a3 = pose.axes
            u0 = pose.boresight_inner
            for j, pair in self.stops.items():
                for L in pair:
                    if j == 0:  # Rot(a2, y) Rot(a3, z) u0 = Rot(a1, -L) d
                        face = _TwoAxis(a2, a3, u0)
                    elif j == 1:  # Rot(a1, x) [Rot(a2, L) a3 turned by z] Rot(a2, L) u0 = d
                        face = _TwoAxis(a1, rotate(a2, L, a3), rotate(a2, L, u0))
                    else:  # Rot(a1, x) Rot(a2, y) [Rot(a3, L) u0] = d
                        face = _TwoAxis(a1, a2, rotate(a3, L, u0))
                    self._faces.append((j, L, face))

    def reachable(self, q, reference, solutions=None):
        """The joint solution (list) of unit quaternion q (4 floats) inside the limits nearest
        `reference` in time (distance weighted by 1/velocity limit), or None when neither branch
        fits. `solutions`: Pose.inverse(q) when the caller has it already."""
        b0, b1, _, _ = self.pose.inverse(q) if solutions is None else solutions
        best, best_d = None, math.inf
        for sol in (b0, b1):
            th = _fit(sol, self.lo, self.hi, reference)
            if th is not None:
                d = sum(((th[j] - reference[j]) / self.vel[j]) ** 2 for j in range(3))
                if d < best_d:
                    best, best_d = th, d
        return best

    def __call__(self, q_t, reference, solutions=None):
        """The reachable orientation closest to unit quaternion q_t (4 floats): pointing first
        with a boresight, else the nearest orientation. reference (3 floats) picks among equal
        poses (the nearest in time). Returns (q (4,), theta (3,) inside the limits, notes: empty
        when q_t was reachable, else one line saying how it was clamped)."""
        th = self.reachable(q_t, reference, solutions)
        if th is not None:
            return np.array(self.pose.forward(th)), np.array(th), []
        pose = self.pose
        d = qrotate(q_t, pose.boresight) if pose.boresight is not None else None
        scored = self._score(self._face_candidates(q_t, d), q_t, d, reference)
        best_first = min((s[0] for s in scored), default=math.inf)
        if d is None or best_first > TIE_RAD:
            # Not exact on any face: the best may sit on an edge or a corner.
            scored += self._score(self._edge_candidates(q_t, d), q_t, d, reference)
            best_first = min(s[0] for s in scored)
        ties = [s for s in scored if s[0] <= best_first + TIE_RAD]
        for s in ties:
            if s[1] is None:
                s[3] = pose.forward(s[2])
                s[1] = _roll_error(s[3], q_t, pose.boresight_at(s[2]), d)
        best_roll = min(s[1] for s in ties)
        ties = [s for s in ties if s[1] <= best_roll + TIE_RAD]
        vel = self.vel
        first, roll, th, q = min(ties, key=lambda s: sum(((s[2][j] - reference[j]) / vel[j]) ** 2 for j in range(3)))
        return np.array(q), np.array(th), [self._note(th, first, roll, d is not None)]

    def _note(self, th, first, roll, pointing) -> str:
        lo, hi = self.lo, self.hi
        at = [j for j in self.stops if min(th[j] - lo[j], hi[j] - th[j]) <= 1e-7]
        stops = ", ".join(f"'{self.names[j]}' at its {math.degrees(lo[j] if th[j] - lo[j] < hi[j] - th[j] else hi[j]):+.1f}° stop"
                          for j in at) or "the joint limits"
        if not pointing:
            return f"target outside the limits: nearest reachable orientation, {math.degrees(first):.2f}° away ({stops})"
        if first <= TIE_RAD:
            return f"target outside the limits: pointing kept, roll about the boresight {math.degrees(roll):.2f}° off ({stops})"
        return f"target outside the limits: pointing {math.degrees(first):.2f}° short and roll {math.degrees(roll):.2f}° off ({stops})"

    def _face_candidates(self, q_t, d):
        """(joint angles, exact pointing) with one joint at a stop and the other two pointing the
        boresight closest to d (or the orientation closest to q_t); not yet wrapped into the limits."""
        out = []
        if d is not None:
            a1 = self.pose.axes[0]
            for j, L, face in self._faces:
                pairs, exact = face.solve(rotate(a1, -L, d) if j == 0 else d)
                out += [(([L, x, y] if j == 0 else [x, L, y] if j == 1 else [x, y, L]), exact) for x, y in pairs]
            return out
        a1, a2, a3 = self.pose.axes
        m, one = self.pose.mount, (1.0, 0.0, 0.0, 0.0)
        for j, pair in self.stops.items():
            for L in pair:
                if j == 0:
                    x, y = _two_axis_quat(qaxis(a1, L), a2, one, a3, m, q_t)
                    out.append(([L, x, y], False))
                elif j == 1:
                    x, y = _two_axis_quat(one, a1, qaxis(a2, L), a3, m, q_t)
                    out.append(([x, L, y], False))
                else:
                    x, y = _two_axis_quat(one, a1, one, a2, qmul(qaxis(a3, L), m), q_t)
                    out.append(([x, y, L], False))
        return out

    def _edge_candidates(self, q_t, d):
        """Joint angles with two joints at stops and the third at its best angle (or a stop), and
        the corners with all three at stops."""
        lo, hi, stops = self.lo, self.hi, self.stops
        out = []
        for j, k in itertools.combinations(sorted(stops), 2):
            i = 3 - j - k
            for Lj, Lk in itertools.product(stops[j], stops[k]):
                th = [0.0, 0.0, 0.0]
                th[j], th[k] = Lj, Lk
                for x in [self._one_axis(th, i, q_t, d)] + ([lo[i], hi[i]] if i in stops else []):
                    c = list(th)
                    c[i] = x
                    out.append((c, False))
        if len(stops) == 3:
            out += [(list(c), False) for c in itertools.product(*(stops[j] for j in range(3)))]
        return out

    def _one_axis(self, th, i: int, q_t, d) -> float:
        """The best angle of joint i with the other two at th (pointing to d, or nearest to q_t)."""
        pose = self.pose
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

    def _score(self, candidates, q_t, d, reference):
        """[pointing (or orientation) error, roll error or None, theta, q or None] for each
        candidate that fits the limits; an exact pointing costs no evaluation (0 by construction)."""
        pose, lo, hi = self.pose, self.lo, self.hi
        out = []
        for c, exact in candidates:
            th = _fit(c, lo, hi, reference)
            if th is None:
                continue
            if d is None:
                q = pose.forward(th)
                out.append([qangle(q, q_t), 0.0, th, q])
            elif exact:
                out.append([0.0, None, th, None])
            else:
                out.append([_vangle(pose.boresight_at(th), d), None, th, None])
        return out
