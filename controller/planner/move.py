"""Free moves (Planner.move): rest to rest from joint angles to an orientation, along the
orientation geodesic (the short arc) where that is clear of the lock and nearly as fast as the
straight joint move, else along the straight joint move itself (DESIGN.md "The singularity",
point 2).

Joint angles rad (outer joint first), quaternions (w, x, y, z) payload -> base, seconds.

The lock is a property of orientation paths: near it a small turn of the payload asks for joint
rates of about omega / sin(margin), so a geodesic that passes close is slow (and, at the lock,
impossible), while joint space has no such place. So every move is measured against the
time-optimal, jerk-limited, synchronised straight joint move to the best end solution (ruckig;
controller.planner.straight), and the geodesic is taken only when it keeps the singularity margin,
stays inside the position limits and lasts at most duration_bound(straight) = 1.25 x straight +
0.05 s. Starts, targets and moves at the lock are not special: the end solutions come exact to
round-off at any distance from it (controller.planner.solutions), and the straight move never asks
for more than the limits.
"""
from __future__ import annotations

import math

import numpy as np

from controller.planner.geodesic import closest_approach, geodesic_path, grid_size
from controller.planner.joint_trajectory import measure
from controller.planner.report import plan_report
from controller.planner.solutions import end_states, exact_solutions
from controller.planner.straight import duration_bound, straight_durations, straight_move
from controller.planner.timing import time_path
from controller.trajectory import SlerpSegment

__all__ = ["plan_move", "check_quat", "MOVE_RATE_HZ"]

MOVE_RATE_HZ = 1000.0  # moves are stored at 1 kHz so 1 kHz sampling sees the planned derivatives


def check_quat(q, name: str) -> np.ndarray:
    """One finite non-zero quaternion (4,) normalised; ValueError naming `name` otherwise."""
    try:
        q = np.asarray(q, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a quaternion (w, x, y, z), got {q!r}") from None
    if q.shape != (4,):
        raise ValueError(f"{name}: expected one quaternion of shape (4,) (w, x, y, z), got shape {q.shape}")
    if not np.all(np.isfinite(q)) or not np.any(q):
        raise ValueError(f"{name}: expected a finite non-zero quaternion, got {q.tolist()}")
    with np.errstate(over="ignore", under="ignore"):
        n = float(np.linalg.norm(q))
    if not (1e-150 < n < np.inf):      # (the norm of 1e200 overflowed: it was refused as zero)
        q = q / np.max(np.abs(q))
        n = float(np.linalg.norm(q))
    return q / n


def _best_end(planner, start, target, solutions, jerk_limited):
    """The end solution with the fastest straight move (ties: the least total joint motion) and
    that move's duration [s]."""
    ends = end_states(planner.gimbal, planner.limits, start, target, jerk_limited, solutions=solutions)
    durations = straight_durations(start, ends, planner.limits, jerk_limited)
    motion = np.abs(ends - start).sum(axis=1)
    best = int(np.lexsort((motion, np.round(durations, 9)))[0])
    return ends[best], float(durations[best])


def _try_geodesic(planner, start, seg, solutions, bound_s, jerk_limited):
    """The geodesic move if it keeps the margin and the limits and lasts at most bound_s:
    (JointTrajectory, PathTiming, LimitUsage at 1 kHz, None), else (None, None, None, why not)."""
    deg = math.degrees
    ends = float(np.min(planner.gimbal.margin_of(np.stack((seg.q0, seg.q1)))))
    if ends < planner.singularity_margin:  # (no need to look along the arc)
        return None, None, None, (f"the geodesic starts or ends {deg(ends):.3f}° from the lock, inside the singularity "
                                  f"margin ({deg(planner.singularity_margin):.1f}°)")
    margin = closest_approach(planner.gimbal, seg)
    if margin < planner.singularity_margin:
        return None, None, None, (f"the geodesic passes {deg(margin):.3f}° from the lock, inside the singularity margin "
                            f"({deg(planner.singularity_margin):.1f}°)")
    points = grid_size(seg.angle, margin)
    if points is None:
        return None, None, None, f"the geodesic passes {deg(margin):.3g}° from the lock, closer than its joint path can be resolved"
    path, end = geodesic_path(planner.gimbal, planner.limits, start, seg, points, solutions)
    if path is None:
        return None, None, None, f"the geodesic takes joint '{planner.gimbal.names[end]}' outside its position limits"
    # No path to `end` is faster than the straight move to it: a cheap first refusal.
    if straight_durations(start, end[None], planner.limits, jerk_limited)[0] > bound_s:
        return None, None, None, f"the geodesic ends on a solution that alone needs more than the bound ({bound_s:.3f} s)"
    try:
        timed = time_path(path, planner.limits, MOVE_RATE_HZ, jerk_limited, give_up_after_s=bound_s)
    except ValueError as exc:
        return None, None, None, f"the geodesic cannot be timed ({exc})"
    if timed is None:
        return None, None, None, f"the geodesic would take longer than the bound ({bound_s:.3f} s)"
    traj, timing, usage = timed
    if np.any(~planner.limits.contains(traj.theta[1:])):
        return None, None, None, "the geodesic's timed joint path touches a position limit between grid points"
    traj.theta[0] = start
    traj.theta[-1] = end
    return traj, timing, usage, None


def plan_move(planner, start_theta, target_q, jerk_limited: bool = True):
    """Rest-to-rest move from joint angles start_theta (3,) rad to orientation target_q (4,).

    Returns (JointTrajectory at MOVE_RATE_HZ, PlanReport). PlanReport.path is "geodesic" (the
    short arc, followed exactly) or "joint-space" (the straight joint move); time_added_s is the
    duration beyond the straight joint move to the best end solution (the yardstick), and the
    notes say which path was taken and why. `jerk_limited=False` ignores the jerk limits
    (benchmarks). Raises UnreachableError naming the joint when no solution of target_q fits the
    position limits, ValueError on bad input (or, never for a move inside the limits, a plan longer
    than the memory guard allows).
    """
    start = planner.check_start(start_theta)
    target = check_quat(target_q, "target_q")
    solutions = exact_solutions(planner.gimbal, target)
    end, straight_s = _best_end(planner, start, target, solutions, jerk_limited)
    bound_s = float(duration_bound(straight_s))
    notes = [f"straight joint move to the best end solution: {straight_s:.3f} s (bound {bound_s:.3f} s)"]
    seg = SlerpSegment(planner.gimbal.forward(start), target)
    if seg.angle > 0.0:
        traj, timing, usage, why_not = _try_geodesic(planner, start, seg, solutions, bound_s, jerk_limited)
    else:
        traj, why_not = None, "the start already has the target orientation"
    # Every trajectory here is stored at MOVE_RATE_HZ = 1 kHz, on whole periods: its samples are
    # the 1 kHz instants, so measuring them is measuring at 1 kHz.
    if traj is not None:
        added = traj.duration - straight_s
        notes.append(f"geodesic (short arc): {traj.duration:.3f} s, within the bound")
        return traj, plan_report(planner, traj, (seg, timing), "geodesic", added,
                                 "following the short arc" if added > 1e-3 else "", notes,
                                 usage if jerk_limited else None)  # (else measured without the jerk)
    traj = straight_move(planner.limits, start, end, MOVE_RATE_HZ, jerk_limited)
    notes.append(f"joint-space: {why_not}")
    passes = float(np.min(planner.gimbal.singularity_margin(traj.theta)))
    if passes < planner.singularity_margin:
        notes.append(f"the joint-space move comes {math.degrees(passes):.3f}° from the lock: "
                     "no joint rate grows there (the lock is a property of orientation paths)")
    usage = measure(traj, planner.limits, rate_hz=None)
    added = traj.duration - straight_s  # whole milliseconds
    return traj, plan_report(planner, traj, None, "joint-space", added, "", notes, usage)
