"""Timing of a joint path theta(s): time-optimal parametrisation s(t) under per-joint velocity and
acceleration limits (forward/backward integration in s_dot^2), jerk limiting by a moving average of
the path acceleration, the trajectory realised from them at a given rate (never longer than the
memory guard allows: controller.planner.straight.check_plan_length), and time_path, which adjusts
them until every limit holds at the samples or gives up past a duration.

Units: radians, seconds. Joint arrays are (..., 3), outer joint first.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.planner.joint_trajectory import JointTrajectory, hermite_coefficients, measure
from controller.planner.limits import Limits
from controller.planner.straight import check_plan_length, sample_count

__all__ = ["JointPath", "HermitePath", "PathTiming", "parametrize", "realise", "scaled_timing",
           "time_path", "jerk_window", "MAX_ADJUSTMENTS", "FIRST_SLOWDOWN", "FIRST_WIDENING", "JERK_WIDENINGS"]

MAX_ADJUSTMENTS = 12  # realisations tried before time_path gives up
# The first realisation is slowed and its jerk window widened by these, the overshoot the grid
# usually leaves (velocity a few 1e-3, jerk a few %), so that one realisation is usually enough.
FIRST_SLOWDOWN = 1.003
FIRST_WIDENING = 1.05
JERK_WIDENINGS = 4  # of them, at most this many widen the jerk window
# time_path gives up on a timing longer than this [s] (about 3 years): no memory guard lets a plan
# that long through, and its sample count stays an exact integer (no float overflow on the way).
_LONGEST_S = 1e8


# --- joint paths theta(s), s in [0, 1] ---------------------------------------------------------


class JointPath:
    """theta(s) for s in [0, 1]: `eval(s)` -> (theta, dtheta/ds, d2theta/ds2), each (M, 3);
    `at_grid()` the same at the K grid points."""

    grid: np.ndarray  # (K,) s values where the path derivatives are checked by the timing

    def eval(self, s):  # pragma: no cover - interface
        raise NotImplementedError

    def at_grid(self):
        return self.eval(self.grid)


class HermitePath(JointPath):
    """A path through samples theta (K, 3) at grid (K,) with its derivatives d1, d2 (K, 3):
    piecewise quintic Hermite in s (controller.planner.joint_trajectory.hermite_coefficients), its
    coefficients computed once for all evaluations."""

    def __init__(self, grid, theta, d1, d2):
        self.grid, self.theta, self.d1, self.d2 = grid, theta, d1, d2
        h = np.diff(grid)[:, None]
        self._h = h
        self._coef = np.stack(hermite_coefficients(theta[:-1], d1[:-1], d2[:-1], theta[1:], d1[1:], d2[1:], h), axis=1)

    def at_grid(self):
        return self.theta, self.d1, self.d2

    def eval(self, s):
        s = np.clip(np.asarray(s, dtype=np.float64).reshape(-1), 0.0, 1.0)
        i = np.clip(np.searchsorted(self.grid, s, side="right") - 1, 0, self.grid.shape[0] - 2)
        h = self._h[i]
        u = (s - self.grid[i])[:, None] / h
        c0, c1, c2, c3, c4, c5 = np.moveaxis(self._coef[i], 1, 0)
        th = c0 + u * (c1 + u * (c2 + u * (c3 + u * (c4 + u * c5))))
        d1 = (c1 + u * (2.0 * c2 + u * (3.0 * c3 + u * (4.0 * c4 + u * 5.0 * c5)))) / h
        d2 = (2.0 * c2 + u * (6.0 * c3 + u * (12.0 * c4 + u * 20.0 * c5))) / (h * h)
        th[s >= 1.0] = self.theta[-1]
        th[s <= 0.0] = self.theta[0]
        return th, d1, d2


# --- time-optimal parametrisation ------------------------------------------------------------


@dataclass
class PathTiming:
    """s(t) from the forward/backward integration: piecewise-constant s_ddot between grid points,
    optionally box-averaged over `window` seconds (jerk limiting). Duration includes the window."""

    t_knots: np.ndarray  # (K,) time at each grid point [s]
    s: np.ndarray  # (K,)
    sd: np.ndarray  # (K,) ds/dt
    u: np.ndarray  # (K-1,) d2s/dt2 on each interval
    S1: np.ndarray  # (K,) integral of s from 0 to t_knots
    window: float = 0.0

    @property
    def duration(self) -> float:
        return float(self.t_knots[-1] + self.window)

    def _raw(self, t):
        """s, s_dot, s_ddot, integral of s, at t (M,) for the unsmoothed profile."""
        T = self.t_knots[-1]
        tc = np.clip(t, 0.0, T)
        i = np.clip(np.searchsorted(self.t_knots, tc, side="right") - 1, 0, self.t_knots.shape[0] - 2)
        tau = tc - self.t_knots[i]
        u = self.u[i]
        s = self.s[i] + self.sd[i] * tau + 0.5 * u * tau * tau
        sd = self.sd[i] + u * tau
        S1 = self.S1[i] + self.s[i] * tau + 0.5 * self.sd[i] * tau * tau + u * tau ** 3 / 6.0
        before = t < 0.0
        after = t > T
        s = np.where(before, 0.0, np.where(after, 1.0, s))
        sd = np.where(before | after, 0.0, sd)
        sdd = np.where(before | after, 0.0, u)
        S1 = np.where(before, 0.0, np.where(after, self.S1[-1] + (t - T), S1))
        return s, sd, sdd, S1

    def eval(self, t):
        """(s, s_dot, s_ddot) at t (M,) seconds, smoothed when window > 0."""
        t = np.asarray(t, dtype=np.float64)
        s, sd, sdd, S1 = self._raw(t)
        if self.window <= 0.0:
            return s, sd, sdd
        w = self.window
        s0, sd0, _, S10 = self._raw(t - w)
        return (S1 - S10) / w, (s - s0) / w, (sd - sd0) / w


def _bounds(d1, d2, vmax, amax):
    """Per grid point: intercepts c (K, 3), slopes d (K, 3), active mask, and the MVC x_max (K,)."""
    p = d1
    r = d2
    active = np.abs(p) > 1e-9
    ap = np.where(active, np.abs(p), 1.0)
    c = np.where(active, amax / ap, np.inf)
    d = np.where(active, -r / np.where(active, p, 1.0), 0.0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # (inf: no bound there)
        xv = np.where(active, (vmax / ap) ** 2, np.inf).min(axis=1)
        xr = np.where(~active & (np.abs(r) > 1e-12), amax / np.abs(r), np.inf).min(axis=1)
        # Pairwise: lower_i(x) = -c_i + d_i x <= upper_j(x) = c_j + d_j x.
        dd = d[:, :, None] - d[:, None, :]
        cc = c[:, :, None] + c[:, None, :]
        both = active[:, :, None] & active[:, None, :]
        xp = np.where(both & (dd > 1e-12), cc / np.where(dd > 1e-12, dd, 1.0), np.inf).min(axis=(1, 2))
    xmax = np.minimum(np.minimum(xv, xr), xp)
    return c, d, active, xmax


def parametrize(path: JointPath, limits: Limits, grid=None, jerk_limited: bool = True) -> PathTiming:
    """Time-optimal rest-to-rest timing of `path` under velocity/acceleration limits, then
    (jerk_limited and finite jerk limits) a moving average of s_ddot of width max(a/j).

    Forward/backward integration in x = s_dot^2 over `grid` (default path.grid) with constant
    s_ddot per interval; constraints are enforced at both ends of every interval. Each step's
    bounds are affine in the previous x: they are built for the whole grid at once, and the two
    sequential passes only take minima of them. Raises ValueError when the profile stalls (a
    grid point that allows no motion).
    """
    s = path.grid if grid is None else grid
    K = s.shape[0]
    _, d1, d2 = path.at_grid() if grid is None else path.eval(s)
    c, d, active, xmax = _bounds(d1, d2, limits.velocity, limits.acceleration)
    xmax = np.minimum(xmax, 1e12)
    two = 2.0 * np.diff(s)[:, None]  # (K-1, 1)
    c = np.where(active, c, 1e300)
    ck, dk, ck1, dk1 = c[:-1], d[:-1], c[1:], d[1:]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # Backward step k+1 -> k: braking at k, x (1 + two d) - two c <= x_{k+1}, and the same braking
        # allowed at k+1, x <= x_{k+1} (1 - two d') + two c'.
        den = 1.0 + two * dk
        back_slope = np.concatenate((np.where(den > 0, 1.0 / den, 0.0), 1.0 - two * dk1), axis=1)
        back_icpt = np.concatenate((np.where(den > 0, two * ck / den, np.inf), two * ck1), axis=1)
        # Forward step k -> k+1: accelerating at k, y <= x (1 + two d) + two c, and the acceleration
        # allowed at k+1, y (1 - two d') <= x + two c'.
        den = 1.0 - two * dk1
        fwd_slope = np.concatenate((1.0 + two * dk, np.where(den > 0, 1.0 / den, 0.0)), axis=1)
        fwd_icpt = np.concatenate((two * ck, np.where(den > 0, two * ck1 / den, np.inf)), axis=1)
    xm = xmax.tolist()
    ctrl = [0.0] * K
    n = 0.0
    for k, (a0, a1, a2, a3, a4, a5), (b0, b1, b2, b3, b4, b5) in zip(
            range(K - 2, -1, -1), back_slope[::-1].tolist(), back_icpt[::-1].tolist()):
        n = min(xm[k], a0 * n + b0, a1 * n + b1, a2 * n + b2, a3 * n + b3, a4 * n + b4, a5 * n + b5)
        if n < 0.0:
            n = 0.0
        ctrl[k] = n
    x = [0.0] * K
    n = 0.0
    for k, (a0, a1, a2, a3, a4, a5), (b0, b1, b2, b3, b4, b5) in zip(
            range(1, K), fwd_slope.tolist(), fwd_icpt.tolist()):
        n = min(ctrl[k], a0 * n + b0, a1 * n + b1, a2 * n + b2, a3 * n + b3, a4 * n + b4, a5 * n + b5)
        if n < 0.0:
            n = 0.0
        x[k] = n
    x = np.array(x)
    x[-1] = 0.0
    ds = np.diff(s)
    sd = np.sqrt(x)
    denom = sd[:-1] + sd[1:]
    if np.any(denom <= 0.0):
        raise ValueError("time-optimal parametrisation stalled: the path asks for a joint rate the limits cannot give")
    dt = 2.0 * ds / denom
    t_knots = np.concatenate(([0.0], np.cumsum(dt)))
    u = (x[1:] - x[:-1]) / (2.0 * ds)
    S1 = np.concatenate(([0.0], np.cumsum(s[:-1] * dt + 0.5 * sd[:-1] * dt * dt + u * dt ** 3 / 6.0)))
    window = 0.0
    if jerk_limited and np.all(np.isfinite(limits.jerk)):
        window = float(np.max(limits.acceleration / limits.jerk))
    return PathTiming(t_knots, s.copy(), sd, u, S1, window)


def realise(path: JointPath, timing: PathTiming, rate_hz: float, limits: Limits, jerk_limited: bool = True):
    """Sample theta(s(t)) and its chain-rule derivatives every 1/rate_hz s, after slowing `timing`
    uniformly to a whole number of periods (so every sample instant is a knot of the result).
    Returns (JointTrajectory, the timing used). Raises ValueError (the planner's memory guard,
    controller.planner.straight.check_plan_length) before sampling a plan longer than `limits` allow."""
    check_plan_length(timing.duration, rate_hz, limits, jerk_limited)
    n = sample_count(timing.duration, rate_hz)
    if timing.duration > 0.0:
        timing = scaled_timing(timing, ((n - 1) / rate_hz) / timing.duration)
    t = np.arange(n) / rate_hz
    s, sd, sdd = timing.eval(t)
    s[0], s[-1] = 0.0, 1.0
    th, d1, d2 = path.eval(s)
    thd = d1 * sd[:, None]
    thdd = d1 * sdd[:, None] + d2 * (sd * sd)[:, None]
    thd[0] = thd[-1] = 0.0
    thdd[0] = thdd[-1] = 0.0
    return JointTrajectory(t, th, thd, thdd), timing


def scaled_timing(timing: PathTiming, k: float) -> PathTiming:
    """The same timing slowed uniformly by k >= 1 (time x k)."""
    return PathTiming(timing.t_knots * k, timing.s, timing.sd / k, timing.u / (k * k), timing.S1 * k, timing.window * k)


def jerk_window(path: JointPath, timing: PathTiming, limits: Limits) -> float:
    """A box width [s] for `timing` that should keep the jerk limits: the box turns the path's
    joint acceleration A(t) into (A(t) - A(t - w)) / w of jerk, so w must cover the largest change
    of A over w at each joint's jerk limit (a switch from +a to -a needs 2 a/j). Starts from
    max(a/j) and widens to what the unsmoothed profile's accelerations ask for (a prediction; the
    realised trajectory is still checked)."""
    _, d1, d2 = path.at_grid() if timing.s is path.grid or np.array_equal(timing.s, path.grid) else path.eval(timing.s)
    x = timing.sd ** 2
    # Joint acceleration at both ends of every interval (s_ddot is constant on each), as a
    # piecewise-linear function of time with its jumps at the knots (zero outside the move).
    acc = np.stack((d1[:-1] * timing.u[:, None] + d2[:-1] * x[:-1, None],
                    d1[1:] * timing.u[:, None] + d2[1:] * x[1:, None]), axis=1).reshape(-1, 3)
    t = np.stack((timing.t_knots[:-1], timing.t_knots[1:]), axis=1).reshape(-1)
    t = np.concatenate(([t[0] - 1.0], t, [t[-1] + 1.0]))
    acc = np.concatenate((np.zeros((1, 3)), acc, np.zeros((1, 3))))

    def at(times):  # acc at times (M,), all joints at once
        i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, t.shape[0] - 2)
        f = np.clip((times - t[i]) / np.maximum(t[i + 1] - t[i], 1e-300), 0.0, 1.0)[:, None]
        return acc[i] + f * (acc[i + 1] - acc[i])

    jerk = limits.jerk
    w = float(np.max(limits.acceleration / jerk))
    for _ in range(3):
        probe = np.concatenate((t[1:-1], t[1:-1] + w))
        need = float(np.max(np.abs(at(probe) - at(probe - w)) / jerk))
        if need <= w:
            break
        w = need
    return w


def _peak_use(traj: JointTrajectory, limits: Limits):
    """Peak |velocity|, |acceleration| and |jerk| (differences of the samples) per joint, each (3,),
    as fractions of `limits`: measure() at the samples, without the bookkeeping."""
    v = np.abs(traj.theta_dot).max(axis=0) / limits.velocity
    a = np.abs(traj.theta_ddot).max(axis=0) / limits.acceleration
    j = (np.abs(np.diff(traj.theta_ddot, axis=0)).max(axis=0) / (traj.t[1] - traj.t[0])) / limits.jerk
    return v, a, j


def time_path(path: JointPath, limits: Limits, rate_hz: float, jerk_limited: bool = True,
              give_up_after_s: float = np.inf):
    """Time `path` (parametrize, the jerk window from jerk_window), realise it every 1/rate_hz s and
    adjust until every limit holds at the samples (jerk as differences): uniform slow-down for the
    velocity and acceleration (time x k divides velocity by k, acceleration by k^2, jerk by k^3)
    and a wider jerk window for what jerk remains (at most JERK_WIDENINGS times; then uniform
    slow-down for the jerk too). Returns (JointTrajectory, PathTiming, LimitUsage measured at the
    samples against the limits checked), or None when the timing would last longer than
    give_up_after_s or the limits still do not hold after MAX_ADJUSTMENTS."""
    timing = scaled_timing(parametrize(path, limits, jerk_limited=jerk_limited), FIRST_SLOWDOWN)
    check = limits if jerk_limited else limits.with_jerk(np.inf)
    if timing.window > 0.0:
        timing.window = jerk_window(path, timing, limits) * FIRST_WIDENING
    widenings, widened_by, jerk_before = 0, 1.0, np.inf
    for _ in range(MAX_ADJUSTMENTS):
        if not (np.isfinite(timing.duration) and timing.duration <= _LONGEST_S):
            return None  # (past any plan a float clock and the memory guard can hold)
        if not ((sample_count(timing.duration, rate_hz) - 1) / rate_hz <= give_up_after_s):
            return None  # (whole periods, as realised)
        traj, timing = realise(path, timing, rate_hz, limits, jerk_limited)
        v, a, j = _peak_use(traj, check)
        if max(v.max(), a.max(), j.max()) <= 1.0:
            return traj, timing, measure(traj, check, rate_hz=None)
        k = max(1.0, float(v.max()), float(np.sqrt(a.max())))
        if not np.isfinite(k) or not np.isfinite(j.max()):
            return None  # a limit no slow-down can meet
        # (k ** 3 overflows a float past k = 5.6e102: divided step by step there)
        jerk_left = float(j.max()) / k ** 3 if k < 1e100 else float(j.max()) / k / k / k
        # Widen while it works: jerk the box made falls as the box widens; jerk of the path's own
        # curvature does not, and then only slowing down helps.
        helps = jerk_left < jerk_before / np.sqrt(widened_by)
        if jerk_left > 1.0 and widenings < JERK_WIDENINGS and timing.window > 0.0 and helps:
            widened_by = min(jerk_left * jerk_left, 2.0)  # the box does not take all of it: overshoot
            timing.window *= widened_by
            widenings, jerk_before = widenings + 1, jerk_left
        else:
            k = max(k, float(np.cbrt(j.max())))
            widened_by, jerk_before = 1.0, np.inf
        if k > 1.0:
            timing = scaled_timing(timing, k * (1.0 + 1e-3))  # (the samples move: a little to spare)
    return None
