"""Orientation trajectories: shortest-arc slerp segments and a C2 quaternion spline.

Both give `sample(t)` -> (q, omega, omega_dot):
  q          (..., 4)  unit quaternions (w, x, y, z), payload -> base, sign-continuous in t;
  omega      (..., 3)  angular velocity in the base frame [rad/s];
  omega_dot  (..., 3)  angular acceleration in the base frame [rad/s^2].

The spline is a natural C2 cubic spline of the sign-continuous quaternion components in R^4
followed by normalisation. Normalisation is a smooth map away from the origin, so q, its first
two time derivatives, omega = 2 q_dot ⊗ q* and omega_dot = 2 q_ddot ⊗ q* (vector part; the
scalar part of q_dot ⊗ q_dot* is real) are continuous across keyframes, and every keyframe is
hit exactly. The tridiagonal system is solved by vectorised cyclic reduction (no scipy), so
hundreds of thousands of keyframes take a fraction of a second.
"""
from __future__ import annotations

import numpy as np

from controller.rotation import quat_product, quat_conjugate, quat_continuous, quat_normalize

__all__ = ["SlerpSegment", "QuaternionSpline", "solve_tridiagonal", "omega_from_quat_derivatives"]


def _vec(q: np.ndarray) -> np.ndarray:
    return q[..., 1:]


def omega_from_quat_derivatives(q, q_dot, q_ddot) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame angular velocity and acceleration (..., 3) from q (unit) and its derivatives (..., 4)."""
    qc = quat_conjugate(q)
    omega = 2.0 * _vec(quat_product(q_dot, qc))
    omega_dot = 2.0 * _vec(quat_product(q_ddot, qc))
    return omega, omega_dot


class SlerpSegment:
    """Shortest-arc geodesic from q0 to q1 (each (4,)), traversed uniformly over `duration` s.

    `sample(t)` for t (...) seconds, clamped to [0, duration]: q (..., 4), omega (..., 3) constant
    base-frame angular velocity [rad/s] (zero outside the segment), omega_dot zeros.
    `rotvec` (3,) is the base-frame rotation vector of the whole segment (q1 = exp(rotvec) ⊗ q0).
    """

    def __init__(self, q0, q1, duration: float = 1.0):
        q0 = quat_normalize(q0)
        q1 = quat_normalize(q1)
        if q0.shape != (4,) or q1.shape != (4,):
            raise ValueError(f"SlerpSegment: expected two quaternions of shape (4,), got {q0.shape} and {q1.shape}")
        if not (np.isfinite(duration) and duration > 0):
            raise ValueError(f"SlerpSegment: duration must be a positive finite number of seconds, got {duration!r}")
        if np.dot(q0, q1) < 0.0:
            q1 = -q1  # shortest arc
        self.q0, self.q1, self.duration = q0, q1, float(duration)
        d = quat_product(q1, quat_conjugate(q0))  # base-frame relative rotation
        half = np.arctan2(np.linalg.norm(d[1:]), d[0])
        n = np.linalg.norm(d[1:])
        axis = d[1:] / n if n > 1e-300 else np.array([1.0, 0.0, 0.0])
        self.angle = 2.0 * float(half)  # [rad], in [0, pi]
        self.rotvec = axis * self.angle
        self._axis = axis

    def at(self, s) -> np.ndarray:
        """Orientation (..., 4) at path parameter s (...) in [0, 1]."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
        half = 0.5 * self.angle * s
        r = np.concatenate((np.cos(half)[..., None], np.sin(half)[..., None] * self._axis), axis=-1)
        return quat_product(r, self.q0)

    def sample(self, t):
        t = np.asarray(t, dtype=np.float64)
        q = self.at(t / self.duration)
        inside = (t >= 0.0) & (t <= self.duration)
        omega = np.where(inside[..., None], self.rotvec / self.duration, 0.0)
        return q, omega, np.zeros(t.shape + (3,))


def solve_tridiagonal(a, b, c, d) -> np.ndarray:
    """Solve a_i x_{i-1} + b_i x_i + c_i x_{i+1} = d_i (a_0 and c_{n-1} ignored).

    a, b, c: (n,); d: (n, ...) right-hand sides. Vectorised cyclic reduction, O(n) work in
    O(log n) numpy passes. The system must be non-singular without pivoting (e.g. diagonally
    dominant, as spline systems are).
    """
    a = np.array(a, dtype=np.float64)
    b = np.array(b, dtype=np.float64)
    c = np.array(c, dtype=np.float64)
    d = np.array(d, dtype=np.float64)
    n = b.shape[0]
    if n == 0:
        return d.copy()
    a[0] = 0.0
    c[-1] = 0.0
    return _cyclic_reduction(a, b, c, d)


def _cyclic_reduction(a, b, c, d):
    n = b.shape[0]
    extra = (slice(None),) + (None,) * (d.ndim - 1)
    if n == 1:
        return d / b[extra]
    if n == 2:
        det = b[0] * b[1] - c[0] * a[1]
        x0 = (d[0] * b[1] - c[0] * d[1]) / det
        x1 = (b[0] * d[1] - a[1] * d[0]) / det
        return np.stack((x0, x1))
    # Keep the odd rows; eliminate their even neighbours.
    odd = np.arange(1, n, 2)
    lo = odd - 1
    hi = odd + 1
    has_hi = hi < n
    hi_c = np.minimum(hi, n - 1)
    alpha = -a[odd] / b[lo]
    gamma = np.where(has_hi, -c[odd] / b[hi_c], 0.0)
    a2 = alpha * a[lo]
    c2 = np.where(has_hi, gamma * c[hi_c], 0.0)
    b2 = b[odd] + alpha * c[lo] + gamma * np.where(has_hi, a[hi_c], 0.0)
    d2 = d[odd] + alpha[extra] * d[lo] + gamma[extra] * np.where(has_hi[extra], d[hi_c], 0.0)
    x_odd = _cyclic_reduction(a2, b2, c2, d2)
    x = np.empty_like(d)
    x[odd] = x_odd
    even = np.arange(0, n, 2)
    left = np.zeros_like(d[even])
    right = np.zeros_like(d[even])
    has_left = even >= 1
    left[has_left] = x[even[has_left] - 1]
    has_right = even + 1 < n
    right[has_right] = x[even[has_right] + 1]
    x[even] = (d[even] - a[even][extra] * left - c[even][extra] * right) / b[even][extra]
    return x


def validate_timed_quats(times, quats, who: str, min_samples: int = 1):
    """Check a timed quaternion sequence; returns (times (N,), unit quats (N, 4)).

    Raises ValueError naming `who` and the first bad sample: wrong shapes, fewer than
    `min_samples`, non-finite times or quaternions, zero quaternions, times not strictly increasing.
    """
    try:
        times = np.asarray(times, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{who}: `times` must be numbers (seconds): {exc}") from None
    try:
        quats = np.asarray(quats, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{who}: `quats` must be numbers (w, x, y, z): {exc}") from None
    if times.ndim != 1 or times.shape[0] < min_samples:
        raise ValueError(f"{who}: expected `times` of shape (N,) with N >= {min_samples} seconds, got shape {times.shape}")
    if quats.shape != (times.shape[0], 4):
        raise ValueError(f"{who}: expected `quats` of shape ({times.shape[0]}, 4) (w, x, y, z), got shape {quats.shape}")
    bad = ~np.isfinite(times)
    if bad.any():
        raise ValueError(f"{who}: times[{int(np.argmax(bad))}] is not finite ({times[np.argmax(bad)]!r})")
    bad = ~np.all(np.isfinite(quats), axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{who}: quats[{i}] is not finite ({quats[i].tolist()})")
    with np.errstate(over="ignore"):
        norms = np.linalg.norm(quats, axis=1)
    big = ~np.isfinite(norms)
    if big.any():  # a row past 1e154, whose norm overflowed (it then read as a zero quaternion): scaled first
        quats = quats.copy()
        quats[big] /= np.max(np.abs(quats[big]), axis=1, keepdims=True)
        norms[big] = np.linalg.norm(quats[big], axis=1)
    bad = norms < 1e-9
    if bad.any():
        raise ValueError(f"{who}: quats[{int(np.argmax(bad))}] is zero, not a rotation")
    step = np.diff(times)
    if np.any(step <= 0):
        i = int(np.argmax(step <= 0))
        raise ValueError(f"{who}: times must increase strictly; times[{i + 1}] = {times[i + 1]!r} <= times[{i}] = {times[i]!r}")
    return times, quats / norms[:, None]


class QuaternionSpline:
    """C2 spline through timed keyframes: `times` (N,) strictly increasing seconds, `quats` (N, 4).

    The sign of each input quaternion is irrelevant (they are made sign-continuous first).
    Natural end conditions (zero second derivative of the R^4 curve at both ends). Sampling
    outside [times[0], times[-1]] clamps to the end keyframes (omega and omega_dot then zero).
    """

    def __init__(self, times, quats):
        times, quats = validate_timed_quats(times, quats, "QuaternionSpline", min_samples=2)
        y = quat_continuous(quats)
        self.times, self.knots = times, y
        n = times.shape[0]
        h = np.diff(times)
        m = np.zeros_like(y)  # second derivatives at the knots
        if n > 2:
            slope = np.diff(y, axis=0) / h[:, None]
            rhs = 6.0 * (slope[1:] - slope[:-1])
            sub = h[:-1].copy()
            diag = 2.0 * (h[:-1] + h[1:])
            sup = h[1:].copy()
            m[1:-1] = solve_tridiagonal(sub, diag, sup, rhs)
        self._m = m
        self._h = h

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    def _eval(self, t):
        t = np.asarray(t, dtype=np.float64)
        tt = np.clip(t, self.times[0], self.times[-1])
        i = np.clip(np.searchsorted(self.times, tt, side="right") - 1, 0, self.times.shape[0] - 2)
        h = self._h[i][..., None]
        u = (tt - self.times[i])[..., None]
        y0, y1 = self.knots[i], self.knots[i + 1]
        m0, m1 = self._m[i], self._m[i + 1]
        b = (y1 - y0) / h - h * (2.0 * m0 + m1) / 6.0
        k3 = (m1 - m0) / (6.0 * h)
        p = y0 + u * (b + u * (0.5 * m0 + u * k3))
        p1 = b + u * (m0 + 3.0 * u * k3)
        p2 = m0 + 6.0 * u * k3
        outside = ((t < self.times[0]) | (t > self.times[-1]))[..., None]
        p1 = np.where(outside, 0.0, p1)
        p2 = np.where(outside, 0.0, p2)
        return p, p1, p2

    def sample(self, t):
        """(q (..., 4), omega (..., 3) base frame rad/s, omega_dot (..., 3) rad/s^2) at t (...) seconds."""
        p, p1, p2 = self._eval(t)
        n = np.linalg.norm(p, axis=-1, keepdims=True)
        q = p / n
        n1 = np.sum(q * p1, axis=-1, keepdims=True)  # d|p|/dt
        q1 = (p1 - q * n1) / n
        n2 = (np.sum(p1 * p1, axis=-1, keepdims=True) + np.sum(p * p2, axis=-1, keepdims=True) - n1 * n1) / n
        q2 = (p2 - 2.0 * q1 * n1 - q * n2) / n
        omega, omega_dot = omega_from_quat_derivatives(q, q1, q2)
        return q, omega, omega_dot
