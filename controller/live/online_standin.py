"""A temporary stand-in for controller.planner.online's OnlinePlanner (same interface), built on
Planner.retarget and ruckig's velocity interface, until the real online planner lands.

    op = OnlinePlanner(planner)
    plan = op.to_orientation(JointState(theta, theta_dot, theta_ddot), target_q)
    plan = op.to_rate(state, omega)
    q_ok, theta_ok, notes = op.clamp(target_q, reference_theta)

Joint angles rad (outer first), quaternions (w, x, y, z) payload -> base, omega rad/s base frame.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import ruckig

from controller.kinematics import UnreachableError
from controller.planner.transitions import planning_limits

__all__ = ["OnlinePlanner", "JointState", "OnlinePlan"]


class JointState(NamedTuple):
    """Commanded joint state: theta (3,) rad, theta_dot (3,) rad/s, theta_ddot (3,) rad/s^2."""

    theta: np.ndarray
    theta_dot: np.ndarray
    theta_ddot: np.ndarray


class OnlinePlan:
    """A plan from a joint state: sample(t) -> (theta, theta_dot, theta_ddot) at t s from its start."""

    def __init__(self, sampler, duration, end_theta, target_q, clamped=False, notes=()):
        self._sampler = sampler
        self.duration = float(duration)
        self.end_theta = np.asarray(end_theta, dtype=float)
        self.target_q = None if target_q is None else np.asarray(target_q, dtype=float)
        self.clamped = bool(clamped)
        self.notes = list(notes)

    def sample(self, t):
        return self._sampler(float(t))


def _velocity_plan(limits, state, v_target):
    """ruckig velocity interface from `state` to joint velocity v_target, then cruise."""
    lim = planning_limits(limits)
    inp = ruckig.InputParameter(3)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.current_position = [float(x) for x in state.theta]
    inp.current_velocity = [float(x) for x in np.clip(state.theta_dot, -lim.velocity, lim.velocity)]
    inp.current_acceleration = [float(x) for x in np.clip(state.theta_ddot, -lim.acceleration, lim.acceleration)]
    inp.target_velocity = [float(x) for x in v_target]
    inp.target_acceleration = [0.0, 0.0, 0.0]
    inp.max_velocity = [float(x) for x in lim.velocity]
    inp.max_acceleration = [float(x) for x in lim.acceleration]
    inp.max_jerk = [float(x) for x in lim.jerk]
    traj = ruckig.Trajectory(3)
    ruckig.Ruckig(3).calculate(inp, traj)
    T = traj.duration
    p_end = np.array(traj.at_time(T)[0])
    v_end = np.asarray(v_target, dtype=float)

    def sample(t):
        if t <= T:
            p, v, a = traj.at_time(max(t, 0.0))
            return np.array(p), np.array(v), np.array(a)
        return p_end + v_end * (t - T), v_end.copy(), np.zeros(3)

    return sample, T


class OnlinePlanner:
    """Stand-in online planner for `planner` (controller.planner.Planner)."""

    def __init__(self, planner):
        self.planner = planner
        self.gimbal = planner.gimbal
        self.limits = planner.limits

    def clamp(self, target_q, reference_theta):
        """(q_ok (4,), theta_ok (3,), notes): the target itself when a joint solution fits the
        limits, else the nearest unconstrained solution clipped into them."""
        q = np.asarray(target_q, dtype=float)
        ref = np.asarray(reference_theta, dtype=float)
        try:
            theta = self.gimbal.nearest(q, ref, self.limits.position)
            return q, theta, []
        except UnreachableError:
            pass
        free = self.gimbal.nearest(q, ref)
        theta = np.clip(free, self.limits.low, self.limits.high)
        q_ok = self.gimbal.forward(theta)
        err = math.degrees(float(np.arccos(np.clip(abs(np.dot(q_ok, q / np.linalg.norm(q))), -1, 1)) * 2))
        hit = [self.gimbal.names[j] for j in range(3) if free[j] != theta[j]]
        return q_ok, theta, [f"target outside the limits: {', '.join(hit)} clamped ({err:.1f} deg from the target)"]

    def to_orientation(self, state, target_q, omega=None):
        """Plan to rest at target_q (clamped into the limits); `omega` is ignored here."""
        q_ok, theta_ok, notes = self.clamp(target_q, state.theta)
        try:
            traj, _ = self.planner.retarget(tuple(state), q_ok)
        except UnreachableError:
            return self.to_rate(state, np.zeros(3))
        return OnlinePlan(lambda t: traj.sample(t), traj.duration, traj.theta[-1], q_ok, bool(notes), notes)

    def to_rate(self, state, omega):
        """Follow payload angular velocity omega (3,) rad/s: joint rates from the Jacobian, scaled
        into the velocity limits; a joint that could not brake before its stop is braked."""
        omega = np.asarray(omega, dtype=float)
        theta = np.asarray(state.theta, dtype=float)
        vmax, amax, jmax = self.limits.velocity, self.limits.acceleration, self.limits.jerk
        v = np.linalg.lstsq(self.gimbal.jacobian(theta), omega, rcond=1e-6)[0] if omega.any() else np.zeros(3)
        scale = float(np.max(np.abs(v) / (0.98 * vmax)))
        notes = []
        if scale > 1.0:
            v = v / scale
            notes.append("rate beyond the joint velocity limits: slowed")
        vd = np.asarray(state.theta_dot, dtype=float)
        speed = np.maximum(np.abs(vd), np.abs(v))
        brake = speed ** 2 / (2 * 0.9 * amax) + speed * amax / np.where(np.isfinite(jmax), jmax, np.inf) + speed * 0.02
        room_hi = self.limits.high - theta
        room_lo = theta - self.limits.low
        stop = ((v > 0) & (room_hi <= brake + 1e-4)) | ((v < 0) & (room_lo <= brake + 1e-4))
        clamped = bool(stop.any())
        if clamped:
            v = np.where(stop, 0.0, v)
            notes.append("rate held at the limit of " + ", ".join(self.gimbal.names[j] for j in range(3) if stop[j]))
        sampler, T = _velocity_plan(self.limits, state, v)
        if not v.any():
            end = sampler(T)[0]
            return OnlinePlan(lambda t: sampler(min(t, T)) if t <= T else (end, np.zeros(3), np.zeros(3)), T,
                              end, self.gimbal.forward(end), clamped, notes)
        return OnlinePlan(sampler, math.inf, sampler(T)[0], None, clamped, notes)
