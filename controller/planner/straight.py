"""Straight joint moves, the yardstick of every free move: the time-optimal, jerk-limited,
synchronised rest-to-rest joint motion (ruckig), its duration in closed form for many candidate
ends at once, the bound a move must keep, and the memory guard that refuses longer plans.

    T = straight_durations(start, ends, limits)          # (M,) s, one per candidate end
    bound = duration_bound(T.min())                      # MOVE_BOUND_FACTOR * T + MOVE_BOUND_SLACK_S
    traj = straight_move(limits, start, ends[T.argmin()], 1000.0)

Joint arrays (..., 3) rad, outer joint first; seconds. A joint alone, from rest to rest over a
distance D under velocity v, acceleration a and jerk j, takes (a/j = 0 when the jerk is unlimited)

    T = 4 (D / 2j)^(1/3)                 D <= 2 a^3 / j^2 and the peak velocity stays under v,
    T = 2 (vp / a + a / j)               with vp = (a/2)(sqrt((a/j)^2 + 4 D / a) - a/j), else
    T = T_ramp(v) + D / v                when it reaches v (T_ramp = v/a + a/j, or 2 sqrt(v/j)
                                         when v < a^2/j);

three joints synchronised take the slowest joint's time (rest to rest, every longer duration is
reachable, so ruckig's synchronised move has exactly that duration).
"""
from __future__ import annotations

import math

import numpy as np
import ruckig

from controller.planner.joint_trajectory import JointTrajectory
from controller.planner.limits import Limits

__all__ = ["rest_to_rest_time", "rest_to_rest_reach", "straight_durations", "duration_bound", "longest_move_s", "check_plan_length",
           "straight_move", "sample_count", "MOVE_BOUND_FACTOR", "MOVE_BOUND_SLACK_S"]

# Every move lasts at most MOVE_BOUND_FACTOR x the straight joint move to the best end solution,
# plus MOVE_BOUND_SLACK_S (issue 11; DESIGN.md "The singularity", point 2).
MOVE_BOUND_FACTOR = 1.25
MOVE_BOUND_SLACK_S = 0.05


def rest_to_rest_time(distance, velocity, acceleration, jerk) -> np.ndarray:
    """Time-optimal rest-to-rest duration [s] of one joint over |distance| rad under the velocity,
    acceleration and jerk limits (rad/s, rad/s^2, rad/s^3; jerk may be inf). Broadcasts."""
    d = np.abs(np.asarray(distance, dtype=np.float64))
    v, a, j = (np.asarray(x, dtype=np.float64) for x in (velocity, acceleration, jerk))
    r = a / j  # time to ramp the acceleration up [s]; 0 with unlimited jerk
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # Peak velocity if the joint never cruises: D = vp^2 / a + vp r (acceleration reached) or
        # D = 2 vp^1.5 / sqrt(j) (a triangle in acceleration, vp < a r).
        vp_trap = 0.5 * a * (np.sqrt(r * r + 4.0 * d / a) - r)
        t_trap = 2.0 * (vp_trap / a + r)
        t_tri = 4.0 * np.cbrt(d / (2.0 * j))
        vp_tri = j * (0.5 * t_tri / 2.0) ** 2  # peak velocity of the acceleration triangle
        triangle = (d * j * j <= 2.0 * a ** 3) & np.isfinite(j)
        t_free = np.where(triangle, t_tri, t_trap)
        vp = np.where(triangle, vp_tri, vp_trap)
        # Reaching v: the ramp to v has the acceleration trapezoid (or triangle when v < a r).
        t_ramp = np.where(v >= a * r, v / a + r, 2.0 * np.sqrt(v / j))
        t_cruise = t_ramp + d / v
    return np.where(d <= 0.0, 0.0, np.where(vp > v, t_cruise, t_free))


def rest_to_rest_reach(duration, velocity, acceleration, jerk):
    """The inverse of rest_to_rest_time: the longest distance [rad] (...) one joint covers from rest
    to rest in `duration` s, and its derivative d distance / d duration [rad/s]. Broadcasts; jerk
    may be inf."""
    T = np.asarray(duration, dtype=np.float64)
    v, a, j = (np.asarray(x, dtype=np.float64) for x in (velocity, acceleration, jerk))
    r = a / j
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t_ramp = np.where(v >= a * r, v / a + r, 2.0 * np.sqrt(v / j))
        tri_end = np.where(np.isfinite(j), np.minimum(4.0 * r, 4.0 * np.sqrt(v / j)), 0.0)  # last T of the triangle
        trap_end = np.where(v >= a * r, 2.0 * (v / a + r), tri_end)  # last T below the velocity limit
        q = 0.25 * T
        d_tri, s_tri = 2.0 * j * q ** 3, 1.5 * j * q * q
        d_trap, s_trap = 0.25 * a * (T * T - 2.0 * r * T), 0.5 * a * (T - r)
        d_cruise, s_cruise = v * (T - t_ramp), v + 0.0 * T
    tri, trap = T <= tri_end, T <= trap_end
    dist = np.where(tri, d_tri, np.where(trap, d_trap, d_cruise))
    slope = np.where(tri, s_tri, np.where(trap, s_trap, s_cruise))
    return np.maximum(np.where(T > 0.0, dist, 0.0), 0.0), slope


def straight_durations(start, ends, limits: Limits, jerk_limited: bool = True) -> np.ndarray:
    """Duration (M,) [s] of the synchronised straight move from start (3,) to each of ends (M, 3):
    the slowest joint's rest_to_rest_time. jerk_limited=False ignores the jerk limits."""
    jerk = limits.jerk if jerk_limited else np.full(3, np.inf)
    delta = np.asarray(ends, dtype=np.float64) - np.asarray(start, dtype=np.float64)
    return rest_to_rest_time(delta, limits.velocity, limits.acceleration, jerk).max(axis=-1)


def duration_bound(straight_s):
    """The longest a move may last [s] when the straight joint move to its best end takes straight_s."""
    return MOVE_BOUND_FACTOR * straight_s + MOVE_BOUND_SLACK_S


def longest_move_s(limits: Limits, jerk_limited: bool = True) -> float:
    """The longest straight joint move the limits allow [s]: every joint across its whole range."""
    span = limits.high - limits.low
    return float(straight_durations(limits.low, limits.low + span, limits, jerk_limited))


def sample_count(duration_s: float, rate_hz: float) -> int:
    """Samples of a plan of duration_s [s] at rate_hz: whole periods, both ends included."""
    return max(2, int(math.ceil(duration_s * rate_hz - 1e-9)) + 1)


def check_plan_length(duration_s: float, rate_hz: float, limits: Limits, jerk_limited: bool = True) -> None:
    """The memory guard: ValueError unless a plan of duration_s [s] sampled at rate_hz fits in the
    samples that the longest move the limits allow needs (duration_bound(longest_move_s(limits)))."""
    longest = duration_bound(longest_move_s(limits, jerk_limited))
    if not (duration_s <= longest):  # also catches NaN
        raise ValueError(
            f"move plan refused: it would last {duration_s:.6g} s ({duration_s * rate_hz:.3g} samples at "
            f"{rate_hz:g} Hz), longer than the {longest:.6g} s ({sample_count(longest, rate_hz)} samples) "
            f"that the longest move inside these limits may take "
            f"({MOVE_BOUND_FACTOR:g} x {longest_move_s(limits, jerk_limited):.6g} s + {MOVE_BOUND_SLACK_S:g} s)")


def _evaluate(profiles, t: np.ndarray):
    """Position, velocity, acceleration (M, 3) of ruckig's per-joint profiles (piecewise-constant
    jerk: seven phases per joint, each phase's start state in the profile) at times t (M,)."""
    dur = np.array([prof.t for prof in profiles])  # (3, 7)
    jerk = np.array([prof.j for prof in profiles])
    acc, vel, pos = (np.array([getattr(prof, name)[:7] for prof in profiles]) for name in ("a", "v", "p"))
    start = np.concatenate((np.zeros((3, 1)), np.cumsum(dur, axis=1)), axis=1)  # (3, 8) phase starts
    i = np.stack([np.searchsorted(start[k, 1:7], t, side="right") for k in range(3)], axis=1)  # (M, 3) phases
    col = np.arange(3)
    tau = np.minimum(t[:, None] - start[col, i], dur[col, i])  # hold the end state after the last phase
    jj, a0, v0, p0 = jerk[col, i], acc[col, i], vel[col, i], pos[col, i]
    p = p0 + tau * (v0 + tau * (0.5 * a0 + tau * jj / 6.0))
    v = v0 + tau * (a0 + 0.5 * jj * tau)
    a = a0 + jj * tau
    return p, v, a


def straight_move(limits: Limits, start, end, rate_hz: float, jerk_limited: bool = True) -> JointTrajectory:
    """The synchronised straight joint move from rest at start (3,) rad to rest at end (3,) rad:
    ruckig, time-optimal under the full velocity, acceleration and jerk limits (jerk_limited=False:
    unlimited jerk), phase-synchronised (a straight line in joint space where ruckig can; else
    time-synchronised), slowed uniformly to whole periods of 1/rate_hz so that every sample is
    exact and, sampled at rate_hz, every limit holds (jerk as differences of the exact
    accelerations). Exactly on both ends.
    Raises ValueError (check_plan_length) before sampling a plan longer than the limits allow."""
    start = np.asarray(start, dtype=np.float64)
    end = np.asarray(end, dtype=np.float64)
    at_rest = JointTrajectory(np.array([0.0, 1.0 / rate_hz]), np.stack((start, end)), np.zeros((2, 3)), np.zeros((2, 3)))
    if np.array_equal(start, end):
        return at_rest
    inp = ruckig.InputParameter(3)
    inp.current_position = start.tolist()
    inp.current_velocity = [0.0] * 3
    inp.current_acceleration = [0.0] * 3
    inp.target_position = end.tolist()
    inp.target_velocity = [0.0] * 3
    inp.target_acceleration = [0.0] * 3
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist() if jerk_limited else [math.inf] * 3
    inp.synchronization = ruckig.Synchronization.Phase
    traj = ruckig.Trajectory(3)
    otg = ruckig.Ruckig(3)
    try:
        result = otg.calculate(inp, traj)
    except ruckig.RuckigError:
        # ruckig's step 1 can fail exactly on a profile boundary (e.g. a distance where the
        # velocity, acceleration and jerk limits are all reached at one instant): a hair inside the
        # limits the boundary is gone and the move is the same to round-off.
        inp.max_acceleration = (limits.acceleration * (1.0 - 1e-9)).tolist()
        inp.max_jerk = (limits.jerk * (1.0 - 1e-9)).tolist() if jerk_limited else [math.inf] * 3
        result = otg.calculate(inp, traj)
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise ValueError(f"ruckig could not plan the straight move ({result}) from {np.round(start, 6).tolist()} "
                         f"to {np.round(end, 6).tolist()} rad")
    if traj.duration <= 0.0:
        return at_rest  # the ends differ by round-off
    check_plan_length(traj.duration, rate_hz, limits, jerk_limited)
    n = sample_count(traj.duration, rate_hz)
    # Whole periods, so every 1/rate_hz sample is a knot: the move slowed uniformly by k >= 1
    # (a tiny amount; it stays straight and inside the limits, unlike ruckig's own re-timing to a
    # minimum duration, which gives up phase synchronisation).
    t = np.arange(n) / rate_hz
    k = t[-1] / traj.duration
    p, v, a = _evaluate(traj.profiles[0], np.minimum(t / k, traj.duration))
    v /= k
    a /= k * k
    p[0], p[-1] = start, end
    v[0] = v[-1] = 0.0
    a[0] = a[-1] = 0.0
    return JointTrajectory(t, p, v, a)
