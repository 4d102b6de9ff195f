"""Jerk-limited, time-optimal transitions between two joint states with ruckig (the lead-in, gap
bridges and moves to rest of the planner): the limits handed to ruckig and the target states it
can hold and arrive in."""
from __future__ import annotations

import math

import numpy as np
import ruckig

from controller.planner.limits import Limits
from controller.planner.joint_trajectory import JointTrajectory

__all__ = ["ruckig_between", "ruckig_to_rest", "joint_move", "planning_limits", "target_rates", "arrival_rates", "RATE_MARGIN",
           "JERK_PLANNING_FRACTION", "ACC_PLANNING_FRACTION"]

# ruckig plans with these fractions of the jerk and acceleration limits, so that the quintic
# interpolation of its control-rate samples, measured at 1 kHz, stays inside the full limits.
JERK_PLANNING_FRACTION = 0.7
ACC_PLANNING_FRACTION = 0.99
RATE_MARGIN = 0.999  # targets handed to ruckig stay this fraction inside the limits


def _jerk_room(limits: Limits, v):
    """The most acceleration [rad/s^2] (3,) a joint at velocity v can have that a ramp at the jerk
    limit takes to or from zero before |v| reaches RATE_MARGIN of its limit (with RATE_MARGIN to spare)."""
    return np.sqrt(np.maximum(2.0 * limits.jerk * (RATE_MARGIN * limits.velocity - np.abs(v)), 0.0)) * RATE_MARGIN


def target_rates(limits: Limits, v, a):
    """Target velocity v and acceleration a (3,) [rad/s, rad/s^2] clipped so that the state is
    inside RATE_MARGIN of `limits` and can be held: an acceleration that increases |v| must leave
    room to ramp to zero under the jerk limit before v reaches its limit. Non-finite values -> 0.
    Returns (v, a)."""
    vmax, amax = limits.velocity, limits.acceleration
    v = np.clip(np.where(np.isfinite(v), v, 0.0), -RATE_MARGIN * vmax, RATE_MARGIN * vmax)
    a = np.clip(np.where(np.isfinite(a), a, 0.0), -RATE_MARGIN * amax, RATE_MARGIN * amax)
    room = _jerk_room(limits, v)
    outward = np.sign(a) == np.sign(v)
    a = np.where(outward, np.clip(a, -room, room), a)
    return v, a


def arrival_rates(limits: Limits, v, a):
    """target_rates, and where the acceleration a decreases |v|, no more of it than a ramp at the
    jerk limit could have built before v: (v, a) clipped to a state a move can arrive in (ruckig
    refuses a target whose velocity must have been past its limit just before it, and a lead-in
    from rest must arrive in the state the motion after it starts from)."""
    v, a = target_rates(limits, v, a)
    room = _jerk_room(limits, v)
    inward = (np.sign(a) == -np.sign(v)) & (v != 0.0)
    return v, np.where(inward, np.clip(a, -room, room), a)


def _ruckig_input(limits: Limits, p0, v0, a0, p1, v1, a1):
    inp = ruckig.InputParameter(3)
    vmax, amax = limits.velocity, limits.acceleration
    inp.current_position = list(map(float, p0))
    inp.current_velocity = list(map(float, np.clip(v0, -vmax, vmax)))
    inp.current_acceleration = list(map(float, np.clip(a0, -amax, amax)))
    inp.target_position = list(map(float, p1))
    tv, ta = arrival_rates(limits, np.asarray(v1, dtype=float), np.asarray(a1, dtype=float))
    inp.target_velocity = list(map(float, tv))
    inp.target_acceleration = list(map(float, ta))
    inp.max_velocity = list(map(float, vmax))
    inp.max_acceleration = list(map(float, amax))
    inp.max_jerk = [float(j) for j in limits.jerk]
    return inp


def ruckig_between(limits: Limits, p0, v0, a0, p1, v1, a1, rate_hz: float, min_duration: float = 0.0):
    """Jerk-limited time-optimal joint motion from state 0 to state 1 (each (3,) rad, rad/s,
    rad/s^2), at least `min_duration` s; sampled every 1/rate_hz s (last sample exactly at the
    end). Returns (t (M,), theta, theta_dot, theta_ddot (M, 3))."""
    inp = _ruckig_input(planning_limits(limits), p0, v0, a0, p1, v1, a1)
    if min_duration > 0.0:
        inp.minimum_duration = float(min_duration)
    traj = ruckig.Trajectory(3)
    try:
        result = ruckig.Ruckig(3).calculate(inp, traj)
    except ruckig.RuckigError:
        inp.target_acceleration = [0.0, 0.0, 0.0]
        result = ruckig.Ruckig(3).calculate(inp, traj)
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise ValueError(f"ruckig could not plan the motion ({result}) from {np.round(p0, 6).tolist()} to {np.round(p1, 6).tolist()} rad")
    # Whole control periods, so the samples after it keep the control-rate spacing.
    steps = max(1, int(math.ceil(traj.duration * rate_hz - 1e-9)))
    if abs(steps / rate_hz - traj.duration) > 1e-12:
        inp.minimum_duration = steps / rate_hz
        ruckig.Ruckig(3).calculate(inp, traj)
    T = traj.duration
    n = steps + 1
    t = np.linspace(0.0, T, n)
    out = np.array([np.concatenate(traj.at_time(float(x))) for x in t]).reshape(n, 3, 3)
    return t, out[:, 0], out[:, 1], out[:, 2]


def ruckig_to_rest(limits: Limits, p0, v0, a0, p1, rate_hz: float) -> JointTrajectory:
    """A JointTrajectory from a moving state to rest at p1 (3,) rad (ruckig)."""
    z = np.zeros(3)
    t, th, thd, thdd = ruckig_between(limits, p0, v0, a0, p1, z, z, rate_hz)
    th[0] = p0
    th[-1] = p1
    return JointTrajectory(t, th, thd, thdd)


def planning_limits(limits: Limits) -> Limits:
    """The limits handed to ruckig: acceleration and jerk at ACC_/JERK_PLANNING_FRACTION of
    `limits`, so that quintic interpolation of the control-rate samples, measured at 1 kHz, stays
    inside the full limits. Position and velocity limits unchanged."""
    return Limits(limits.position, limits.velocity, limits.acceleration * ACC_PLANNING_FRACTION, limits.jerk * JERK_PLANNING_FRACTION)


def joint_move(limits: Limits, start_theta, end_theta, rate_hz: float, end_theta_dot=None,
               end_theta_ddot=None) -> JointTrajectory:
    """From rest at start_theta (3,) rad to the joint state (end_theta, end_theta_dot,
    end_theta_ddot) (3,) each [rad, rad/s, rad/s^2; rates default 0], jerk-limited and
    time-optimal (ruckig), sampled every 1/rate_hz s; exactly on both ends. Two samples 1/rate_hz
    apart when the ends coincide and the end is at rest."""
    start = np.asarray(start_theta, dtype=float)
    end = np.asarray(end_theta, dtype=float)
    z = np.zeros(3)
    v1 = z if end_theta_dot is None else np.asarray(end_theta_dot, dtype=float)
    a1 = z if end_theta_ddot is None else np.asarray(end_theta_ddot, dtype=float)
    if np.allclose(start, end, atol=1e-9) and not v1.any() and not a1.any():
        return JointTrajectory(np.array([0.0, 1.0 / rate_hz]), np.stack((start, end)), np.zeros((2, 3)), np.zeros((2, 3)))
    t, p, v, a = ruckig_between(limits, start, z, z, end, v1, a1, rate_hz)
    p[0], p[-1] = start, end
    return JointTrajectory(t, p, v, a)

