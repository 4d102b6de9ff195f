"""Kinematics of one pose in plain floats, for planning every control tick: forward, both inverse
branches (exact up to the lock, where only t1 +- t3 is fixed), the lock's sign, the Jacobian and
the boresight's direction. The same conventions and numbers as controller.kinematics.Gimbal, without
numpy's per-call cost on (3,)-sized arrays (a tick's re-plan needs a few of each).

Joint angles rad (outer first), quaternions (w, x, y, z) payload -> base, vectors in the base frame.
Everything takes and returns tuples/lists of floats.
"""
from __future__ import annotations

import math

import numpy as np

from controller.kinematics import Gimbal
from controller.rotation import quat_conjugate, quat_from_matrix, quat_product

__all__ = ["Pose", "cross", "dot", "rotate", "unit"]

TWO_PI = 2.0 * math.pi


def dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b) -> tuple:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def unit(a) -> tuple:
    n = math.sqrt(dot(a, a))
    return (a[0] / n, a[1] / n, a[2] / n)


def rotate(axis, angle: float, v) -> tuple:
    """Rot(axis, angle) v by Rodrigues' formula (axis a unit vector)."""
    c, s = math.cos(angle), math.sin(angle)
    k = dot(axis, v) * (1.0 - c)
    x = cross(axis, v)
    return (v[0] * c + x[0] * s + axis[0] * k, v[1] * c + x[1] * s + axis[1] * k, v[2] * c + x[2] * s + axis[2] * k)


def _wrap(x: float) -> float:
    """x wrapped into [-pi, pi)."""
    return (x + math.pi) % TWO_PI - math.pi


class Pose:
    """Per-pose kinematics of `gimbal` (a controller.kinematics.Gimbal) with an optional payload
    boresight (3,) (payload frame, unit).

    The canonical form of controller.kinematics: with C taking a1 to x and a2 to y and alpha the
    angle of C a3 from x about y, the orientation maps linearly to p = M q, the quaternion of
    Rx(t1) Ry(t2 + alpha) Rx(t3) = (cb cos s, cb sin s, sb cos d, sb sin d), s = (t1 + t3)/2,
    d = (t1 - t3)/2, beta = t2 + alpha, cb, sb = cos, sin(beta/2). M is built here from the
    Gimbal's public axes, mount and alpha.
    """

    def __init__(self, gimbal: Gimbal, boresight=None):
        self.gimbal = gimbal
        a1, a2, a3 = (tuple(float(x) for x in row) for row in gimbal.axes)
        self.axes = (a1, a2, a3)
        self.a12 = cross(a1, a2)
        self.a23 = cross(a2, a3)
        self.alpha = float(gimbal.alpha)
        c = quat_from_matrix(np.array((a1, a2, self.a12)))
        q_alpha = np.array([math.cos(0.5 * self.alpha), 0.0, math.sin(0.5 * self.alpha), 0.0])
        k = quat_product(quat_product(quat_conjugate(gimbal.mount), quat_conjugate(c)), q_alpha)
        # Column i of M is c (x) e_i (x) k: the map q -> p, orthogonal, so q = M^T p.
        cols = [quat_product(quat_product(c, e), k) for e in np.eye(4)]
        self.M = tuple(tuple(float(cols[j][i]) for j in range(4)) for i in range(4))
        m = gimbal.mount
        self.mount = tuple(float(x) for x in m)
        self.boresight = None
        self.boresight_inner = None
        if boresight is not None:
            b = unit(tuple(float(x) for x in boresight))
            self.boresight = b
            # the boresight on the inner link (before the mount rotation): R_mount b
            self.boresight_inner = _quat_rotate(self.mount, b)

    # --- forward ---------------------------------------------------------------------------

    def canonical(self, q) -> tuple:
        M = self.M
        return tuple(M[i][0] * q[0] + M[i][1] * q[1] + M[i][2] * q[2] + M[i][3] * q[3] for i in range(4))

    def forward(self, theta) -> tuple:
        """Orientation (w, x, y, z), w >= 0, of joint angles theta."""
        t1, t2, t3 = theta
        hs, hd, hb = 0.5 * (t1 + t3), 0.5 * (t1 - t3), 0.5 * (t2 + self.alpha)
        cb, sb = math.cos(hb), math.sin(hb)
        p = (cb * math.cos(hs), cb * math.sin(hs), sb * math.cos(hd), sb * math.sin(hd))
        M = self.M
        q = tuple(M[0][j] * p[0] + M[1][j] * p[1] + M[2][j] * p[2] + M[3][j] * p[3] for j in range(4))
        return q if q[0] >= 0.0 else tuple(-x for x in q)

    # --- inverse ---------------------------------------------------------------------------

    def inverse(self, q):
        """(branch 0, branch 1, beta, lock_sign) for a unit quaternion q.

        Branch 0 has beta = t2 + alpha in [0, pi], branch 1 = (t1 + pi, -t2 - 2 alpha, t3 + pi),
        each joint wrapped into [-pi, pi). Exact wherever beta is not exactly 0 or pi (t1 and t3
        are then ill-conditioned near the lock, but their orientation is not); at exactly the lock
        t3 = 0 and t1 carries the whole turn. lock_sign is +1 near beta = 0, where t1 + t3 is what
        the orientation fixes, and -1 near beta = pi (t1 - t3).
        """
        w, x, y, z = self.canonical(q)
        cb2 = w * w + x * x
        sb2 = y * y + z * z
        beta = math.atan2(2.0 * math.sqrt(cb2 * sb2), cb2 - sb2)
        if sb2 == 0.0:
            t1, t3 = math.atan2(2.0 * w * x, w * w - x * x), 0.0
        elif cb2 == 0.0:
            t1, t3 = math.atan2(2.0 * y * z, y * y - z * z), 0.0
        else:
            t1 = math.atan2(w * z + x * y, w * y - x * z)
            t3 = math.atan2(x * y - w * z, w * y + x * z)
        a = self.alpha
        t2 = _wrap(beta - a)
        b0 = (t1, t2, t3)
        b1 = (_wrap(t1 + math.pi), _wrap(-beta - a), _wrap(t3 + math.pi))
        return b0, b1, beta, (1.0 if beta < 0.5 * math.pi else -1.0)

    @staticmethod
    def margin_of_beta(beta: float) -> float:
        """Distance [rad] of beta from the nearest lock (a multiple of pi), in [0, pi/2]."""
        r = abs(_wrap(beta))
        return min(r, math.pi - r)

    def margin(self, theta) -> float:
        """Singularity margin [rad] of joint angles theta (0 at the lock)."""
        return self.margin_of_beta(theta[1] + self.alpha)

    # --- rates -------------------------------------------------------------------------------

    def jacobian_columns(self, theta) -> tuple:
        """The current joint axes (c1, c2, c3) in the base frame: omega = sum_i c_i theta_dot_i."""
        a1, a2, a3 = self.axes
        t1, t2 = theta[0], theta[1]
        c1, s1 = math.cos(t1), math.sin(t1)
        c2, s2 = math.cos(t2), math.sin(t2)
        a12, a23 = self.a12, self.a23
        col2 = (a2[0] * c1 + a12[0] * s1, a2[1] * c1 + a12[1] * s1, a2[2] * c1 + a12[2] * s1)
        u = (a3[0] * c2 + a23[0] * s2, a3[1] * c2 + a23[1] * s2, a3[2] * c2 + a23[2] * s2)  # Rot(a2, t2) a3
        return a1, col2, rotate(a1, t1, u)

    def boresight_at(self, theta):
        """The boresight's direction in the base frame at joint angles theta, or None."""
        if self.boresight_inner is None:
            return None
        a1, a2, a3 = self.axes
        v = rotate(a3, theta[2], self.boresight_inner)
        return rotate(a1, theta[0], rotate(a2, theta[1], v))


def _quat_rotate(q, v) -> tuple:
    """R(q) v for a unit quaternion q (w, x, y, z) and a vector v."""
    w, u = q[0], (q[1], q[2], q[3])
    t = cross(u, v)
    t = (2.0 * t[0], 2.0 * t[1], 2.0 * t[2])
    ut = cross(u, t)
    return (v[0] + w * t[0] + ut[0], v[1] + w * t[1] + ut[1], v[2] + w * t[2] + ut[2])
