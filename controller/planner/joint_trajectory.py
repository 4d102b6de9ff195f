"""The planner's output type: JointTrajectory (joint samples with their own derivatives, sampled by
quintic Hermite interpolation), the quintic Hermite pieces themselves, and the measure of how much
of each joint limit a trajectory uses, checked at 1 kHz.

Units: radians, seconds. Joint arrays are (..., 3), outer joint first.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.planner.limits import Limits

__all__ = ["JointTrajectory", "LimitUsage", "measure", "hermite_coefficients", "hermite_eval",
           "peak_interval_jerk", "VERIFY_RATE_HZ"]

VERIFY_RATE_HZ = 1000.0


def hermite_coefficients(p0, v0, a0, p1, v1, a1, h):
    """Quintic Hermite coefficients c0..c5 in u = (t - t0) / h of the piece from (p0, v0, a0) to
    (p1, v1, a1) over an interval of length h [s] (position, velocity, acceleration at each end;
    arrays broadcast). The piece is p(u) = c0 + c1 u + ... + c5 u^5."""
    c0 = p0
    c1 = v0 * h
    c2 = 0.5 * a0 * h * h
    dp = p1 - c0 - c1 - c2
    dv = v1 * h - c1 - 2.0 * c2
    da = a1 * h * h - 2.0 * c2
    c3 = 10.0 * dp - 4.0 * dv + 0.5 * da
    c4 = -15.0 * dp + 7.0 * dv - da
    c5 = 6.0 * dp - 3.0 * dv + 0.5 * da
    return c0, c1, c2, c3, c4, c5


def hermite_eval(grid, p, v, a, x, derivatives=3):
    """Evaluate the quintic Hermite interpolant of (p, v, a) (K, 3) on `grid` (K,) at x (M,).

    Returns [value, d/dx, d2/dx2, (d3/dx3)] each (M, 3); x is clamped to the grid.
    """
    x = np.clip(np.asarray(x, dtype=np.float64), grid[0], grid[-1])
    i = np.clip(np.searchsorted(grid, x, side="right") - 1, 0, grid.shape[0] - 2)
    h = (grid[i + 1] - grid[i])[:, None]
    u = ((x - grid[i])[:, None]) / h
    c0, c1, c2, c3, c4, c5 = hermite_coefficients(p[i], v[i], a[i], p[i + 1], v[i + 1], a[i + 1], h)
    val = c0 + u * (c1 + u * (c2 + u * (c3 + u * (c4 + u * c5))))
    d1 = (c1 + u * (2 * c2 + u * (3 * c3 + u * (4 * c4 + u * 5 * c5)))) / h
    d2 = (2 * c2 + u * (6 * c3 + u * (12 * c4 + u * 20 * c5))) / (h * h)
    out = [val, d1, d2]
    if derivatives >= 3:
        out.append((6 * c3 + u * (24 * c4 + u * 60 * c5)) / (h * h * h))
    return out


@dataclass
class JointTrajectory:
    """A timed joint trajectory. t (N,) s strictly increasing from 0; theta (N, 3) rad;
    theta_dot (N, 3) rad/s; theta_ddot (N, 3) rad/s^2 — the trajectory's own derivatives.

    `sample(t)` interpolates piecewise-quintic Hermite, matching position, velocity and
    acceleration at every stored sample; outside [t[0], t[-1]] it holds the end positions.
    """

    t: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    theta_ddot: np.ndarray

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=np.float64)
        n = self.t.shape[0]
        for name in ("theta", "theta_dot", "theta_ddot"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (n, 3):
                raise ValueError(f"JointTrajectory.{name}: expected shape ({n}, 3), got {value.shape}")
            setattr(self, name, value)
        if n < 1 or self.t.ndim != 1:
            raise ValueError(f"JointTrajectory.t: expected shape (N,) with N >= 1, got {self.t.shape}")
        if n > 1 and np.any(np.diff(self.t) <= 0):
            i = int(np.argmax(np.diff(self.t) <= 0))
            raise ValueError(f"JointTrajectory.t: must increase strictly; t[{i + 1}] <= t[{i}]")

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def sample(self, t):
        """(theta, theta_dot, theta_ddot), each (..., 3), at times t (...) seconds; ValueError for a
        time that is not a finite number (NaN and None gave NaN joint angles)."""
        try:
            if t is None:
                raise TypeError
            t = np.asarray(t, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"sample: t must be times in seconds, got {t!r}") from None
        flat = t.reshape(-1)
        if not np.all(np.isfinite(flat)):
            raise ValueError(f"sample: t must be finite times in seconds, got {float(flat[~np.isfinite(flat)][0])}")
        if self.t.shape[0] == 1:
            out = [np.broadcast_to(self.theta[0], flat.shape + (3,)).copy(), np.zeros(flat.shape + (3,)), np.zeros(flat.shape + (3,))]
        else:
            out = hermite_eval(self.t, self.theta, self.theta_dot, self.theta_ddot, flat, derivatives=2)
            outside = ((flat < self.t[0]) | (flat > self.t[-1]))[:, None]
            out[1] = np.where(outside, 0.0, out[1])
            out[2] = np.where(outside, 0.0, out[2])
        return tuple(o.reshape(t.shape + (3,)) for o in out)

    def to_csv(self, path, names=("joint1", "joint2", "joint3")) -> None:
        """Write t [s], theta [rad], theta_dot [rad/s], theta_ddot [rad/s^2] per sample, with a header."""
        cols = ["t_s"] + [f"{n}_rad" for n in names] + [f"{n}_dot_rad_s" for n in names] + [f"{n}_ddot_rad_s2" for n in names]
        data = np.column_stack((self.t, self.theta, self.theta_dot, self.theta_ddot))
        np.savetxt(path, data, delimiter=",", header=",".join(cols), comments="", fmt="%.9g")

    def scaled(self, k: float) -> "JointTrajectory":
        """The same path slowed uniformly by k >= 1 (time x k, velocity / k, acceleration / k^2)."""
        return JointTrajectory(self.t * k, self.theta, self.theta_dot / k, self.theta_ddot / (k * k))


@dataclass
class LimitUsage:
    """Peak use of each limit when a trajectory is sampled at `rate_hz` (jerk by differences).

    velocity/acceleration/jerk: (3,) peak |value| / limit per joint; position_miss: (3,) rad
    outside the position limits (0 = inside); where: {"velocity"|...: (joint, t_s)} of the peak.
    """

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    position_miss: np.ndarray
    where: dict

    def worst(self) -> float:
        """Largest fraction of any rate limit (1.0 = exactly at a limit)."""
        return float(max(self.velocity.max(), self.acceleration.max(), self.jerk.max()))

    def slowdown(self, tolerance: float = 0.0) -> float:
        """Uniform time scaling k >= 1 that brings every rate limit to <= 1 + tolerance."""
        k = max(1.0, self.velocity.max() / (1 + tolerance), np.sqrt(self.acceleration.max() / (1 + tolerance)),
                np.cbrt(self.jerk.max() / (1 + tolerance)))
        return float(k)


def measure(traj: JointTrajectory, limits: Limits, rate_hz: float | None = VERIFY_RATE_HZ) -> LimitUsage:
    """Sample `traj` at `rate_hz` (plus its last instant) and measure peak use of every limit; the
    jerk is the change of acceleration over each step of 1 / rate_hz, the last one ending at the
    last instant (a last instant a fraction of a step after the grid, or a rounding error after it,
    would otherwise measure the interpolant's jerk at a single instant there).
    rate_hz=None measures the stored samples themselves (fast; jerk by differences)."""
    if rate_hz is None:
        ts, th, thd, thdd = traj.t, traj.theta, traj.theta_dot, traj.theta_ddot
        starts = ts[:-1]
        jerk_from = thdd[:-1]
    else:
        h = 1.0 / rate_hz
        t0, t1 = traj.t[0], traj.t[-1]
        grid = t0 + np.arange(int(np.ceil((t1 - t0) * rate_hz)) + 1) / rate_hz
        ts = np.append(grid[grid < t1 - 1e-9 * h], t1)  # the grid before the end (not a rounding error short of it)
        th, thd, thdd = traj.sample(ts)
        starts, jerk_from = ts[:-1].copy(), thdd[:-1].copy()
        if ts.shape[0] > 2 and ts[-1] - ts[-2] < h * (1.0 - 1e-9):  # the last step: a whole step back from the end
            starts[-1] = t1 - h
            jerk_from[-1] = traj.sample(starts[-1:])[2][0]
    if ts.shape[0] > 1:
        jerk = (thdd[1:] - jerk_from) / (ts[1:] - starts)[:, None]
    else:
        jerk = np.zeros((1, 3))
    vel = np.abs(thd) / limits.velocity
    acc = np.abs(thdd) / limits.acceleration
    jer = np.abs(jerk) / limits.jerk
    pos_miss = np.maximum(np.maximum(limits.low - th, th - limits.high), 0.0).max(axis=0)
    where = {}
    for name, arr, tt in (("velocity", vel, ts), ("acceleration", acc, ts), ("jerk", jer, starts if ts.shape[0] > 1 else ts)):
        k = int(np.argmax(arr.max(axis=1)))
        where[name] = (int(np.argmax(arr[k])), float(tt[k]))
    return LimitUsage(vel.max(axis=0), acc.max(axis=0), jer.max(axis=0), pos_miss, where)




def peak_interval_jerk(p, v, a, h):
    """Peak |jerk| (n-1, 3) of the quintic Hermite interpolant (what JointTrajectory.sample and the
    1 kHz check see) on each interval of samples (p, v, a) (n, 3) at spacing h [s]."""
    c0, c1, c2, c3, c4, c5 = hermite_coefficients(p[:-1], v[:-1], a[:-1], p[1:], v[1:], a[1:], h)
    # jerk(u) h^3 = 6 c3 + 24 c4 u + 60 c5 u^2 on u in [0, 1]: ends and the vertex.
    j0 = np.abs(6 * c3)
    j1 = np.abs(6 * c3 + 24 * c4 + 60 * c5)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.where(c5 != 0, -24 * c4 / (120 * c5), 0.0)
    uv = np.clip(np.where(np.isfinite(uv), uv, 0.0), 0.0, 1.0)
    jv = np.abs(6 * c3 + 24 * c4 * uv + 60 * c5 * uv * uv)
    return np.maximum(np.maximum(j0, j1), jv) / (h * h * h)
