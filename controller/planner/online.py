"""The online planner (live targets and Planner.retarget): from the current commanded joint state
(position, velocity, acceleration) to an orientation to hold, optionally arriving with an angular
velocity, or to an angular rate of the payload; jerk-limited and time-optimal per joint (ruckig),
synchronised where that costs nothing, inside every limit, and cheap enough to re-plan every tick.

    online = planner.online()                          # once per rig
    plan = online.to_orientation(state, target_q)      # each tick the target changes
    plan = online.to_rate(state, omega)                # a payload rate; online.to_joints(state, theta): home
    theta, theta_dot, theta_ddot = plan.sample(t)      # t s after the re-plan

How it decides (DESIGN.md, "The singularity"):
- End solution: both branches and, per joint, the whole turns inside the limits either side of
  where the joint comes to rest braking at once; each judged by its own time-optimal profile's
  duration and position extrema, never by sampling; the soonest that keeps to the stops wins.
  At the lock the split between the outer and inner joint is free and chosen for time.
- Stops: a profile that would pass a stop is never chosen while another keeps to them; a state
  that cannot stop in time gets the plan passing its stop least, with `overshoot` and a note.
- Targets outside the limits are clamped (controller.planner.clamp), pointing first.
- Rates: J^-1 omega inside the joint rate limits (controller.planner.rates); a joint running
  towards a stop brakes to rest at it in time; the plan's steady rate after `duration` too.

Joint angles rad (outer joint first), quaternions (w, x, y, z) payload -> base, rates rad/s in the
base frame, seconds.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from controller.kinematics import UnreachableError
from controller.planner.clamp import TargetClamp
from controller.planner.endpoints import POSITION_TOL, End, choose_end, overshoot
from controller.planner.joint_trajectory import JointTrajectory
from controller.planner.move import check_quat
from controller.planner.pose import Pose
from controller.planner.profiles import PLAN_FRACTION, Profiles, Segments, brake_distance, extrema
from controller.planner.rates import EXACT, MAX_PAYLOAD_RATE, ROLL_LIMITED, joint_rates
from controller.planner.report import plan_report

__all__ = ["JointState", "OnlinePlan", "OnlinePlanner", "retarget", "sampled", "RATE_EPS", "RETARGET_RATE_HZ"]

RETARGET_RATE_HZ = 1000.0  # Planner.retarget's JointTrajectory, as the 1 kHz checks sample it
TWO_PI = 2.0 * math.pi
RATE_EPS = 1e-9  # [rad/s] joint rates below this count as zero (ruckig needs a positive speed)
# A state's joint velocity or acceleration may be past its limit (a measurement, a stop in progress)
# by at most this factor: past it no joint of the rig can be in that state
STATE_RATE_FACTOR = 10.0
_ZERO = (0.0, 0.0, 0.0)


class JointState(NamedTuple):
    """The current commanded joint state, outer joint first."""

    theta: np.ndarray  # (3,) rad
    theta_dot: np.ndarray  # (3,) rad/s
    theta_ddot: np.ndarray  # (3,) rad/s^2


class OnlinePlan:
    """What one re-plan returns; cheap to sample every tick.

    duration: s until the plan reaches its end state; after it the joints hold (end at rest) or
    keep their end rates, each braking to rest at its stop in time (never past it).
    end_theta: (3,) joint solution it ends at (orientation targets; None for rate targets).
    end_theta_dot: (3,) joint rates at `duration`.
    target_theta_dot: (3,) the joint rates the plan runs at (rate target: J^-1 omega inside the
    limits, even where a joint brakes at a stop before reaching it) or arrives with.
    clamped: the target was outside the limits and was clamped.
    notes: one-line human reasons (clamped, rates limited, a stop that cannot be kept, lock).
    target_q: (4,) the orientation planned to (after clamping); for a rate plan, the orientation
    at `duration`. omega: (3,) rad/s base frame, the payload rate planned (rate target, or the
    arrival rate of an orientation target; zeros otherwise). overshoot: (3,) rad the plan passes
    each joint's stops by because the start state cannot stop in time (zeros normally).
    kind: "orientation", "rate" or "joints" (to_joints). start: the JointState it starts from.
    """

    def __init__(self, profiles: Profiles, pose: Pose, start, trajectory, end_rate, *, kind, end_theta=None,
                 clamped=False, notes=(), target_q=None, omega=None, overshoot=None, target_theta_dot=None):
        self._profiles = profiles
        self._trajectory = trajectory
        self._start = start  # (p, v, a) lists
        self._tail = self._tail_end = None
        self._segments = self._tail_segments = None  # built when sampled at many times at once
        self.kind = kind
        self.start = JointState(*(np.array(x) for x in start))
        self.duration = float(trajectory.duration) if trajectory is not None else 0.0
        end_p = list(end_theta) if end_theta is not None else (list(trajectory.at_time(self.duration)[0]) if trajectory is not None
                                                               else list(start[0]))
        if self.duration == 0.0 and end_theta is not None:
            end_theta = end_p = list(start[0])   # already there (to round-off): it ends exactly where it was
        self._end = (end_p, list(end_rate))
        self.end_theta = np.array(end_theta) if end_theta is not None else None
        self.end_theta_dot = np.array(end_rate)
        self.clamped = bool(clamped)
        self.notes = list(notes)
        self.target_q = np.array(target_q) if target_q is not None else np.array(pose.forward(end_p))
        self.omega = np.zeros(3) if omega is None else np.array(omega, dtype=np.float64)
        self.overshoot = np.zeros(3) if overshoot is None else np.array(overshoot, dtype=np.float64)
        self.target_theta_dot = np.array(end_rate if target_theta_dot is None else target_theta_dot, dtype=np.float64)

    def __repr__(self) -> str:
        return (f"OnlinePlan({self.kind}, duration={self.duration:.4f} s, end_theta={self.end_theta}, "
                f"clamped={self.clamped}, notes={self.notes})")

    def sample(self, t):
        """(theta, theta_dot, theta_ddot) at t s from the plan's start: each (3,) for a scalar t,
        (n, 3) for t of shape (n,). Before 0 the start state; after `duration` the end state held
        (or its rates kept, braking at the stops)."""
        ts = np.asarray(t, dtype=np.float64)
        if ts.ndim == 0:
            p, v, a = self._at(float(ts))
            return np.array(p), np.array(v), np.array(a)
        if ts.ndim != 1:
            raise ValueError(f"OnlinePlan.sample: expected a time or a (n,) array of times, got shape {ts.shape}")
        if not np.all(np.isfinite(ts)):
            raise ValueError("OnlinePlan.sample: t must be finite")
        out = np.empty((3, ts.shape[0], 3))
        out[:, ts <= 0.0] = np.array(self._start)[:, None, :]
        inside = (ts > 0.0) & (ts < self.duration)
        if inside.any():
            if self._segments is None:
                self._segments = Segments(self._trajectory)
            out[:, inside] = self._segments.at(ts[inside])
        after = ts >= self.duration
        if after.any():
            end_p, end_v = self._end
            if not any(end_v):
                out[0, after], out[1:, after] = end_p, 0.0
            else:
                tail, tail_end = self._governed_tail()
                if self._tail_segments is None:
                    self._tail_segments = Segments(tail)
                tt = ts[after] - self.duration
                run = tt < tail.duration
                part = out[:, after]
                part[:, run] = self._tail_segments.at(tt[run])
                part[0, ~run], part[1:, ~run] = tail_end, 0.0
                out[:, after] = part
        return out[0], out[1], out[2]

    def _at(self, t: float):
        if not math.isfinite(t):
            raise ValueError(f"OnlinePlan.sample: t must be finite, got {t}")
        if t <= 0.0:
            return self._start
        if t < self.duration:
            return self._trajectory.at_time(t)
        end_p, end_v = self._end
        if not any(end_v):
            return end_p, _ZERO, _ZERO
        tail, tail_end = self._governed_tail()
        if t - self.duration >= tail.duration:
            return tail_end, _ZERO, _ZERO
        return tail.at_time(t - self.duration)

    def _governed_tail(self):
        """After the end at its rates: each joint runs on until it must brake to rest at the stop
        it runs towards (built when first sampled there). (ruckig.Trajectory, final positions)."""
        if self._tail is None:
            end_p, end_v = self._end
            self._tail = _governed(self._profiles, (end_p, end_v, _ZERO), end_v)
            self._tail_end = list(self._tail.at_time(self._tail.duration)[0])
        return self._tail, self._tail_end


def _governed(profiles: Profiles, state, rates):
    """Each joint at `rates` (list of three) until it must brake to rest at the stop it runs
    towards, then at rest there (ruckig, unsynchronised). Joints with no rate hold."""
    p = state[0]
    target = [(profiles.hi[j] if rates[j] > 0.0 else profiles.lo[j]) if abs(rates[j]) > RATE_EPS else p[j] for j in range(3)]
    speed = [max(abs(rates[j]), RATE_EPS) if abs(rates[j]) > RATE_EPS else profiles.vmax[j] for j in range(3)]
    zero = [j for j in range(3) if abs(rates[j]) <= RATE_EPS]
    traj = profiles.plan(state, target, _ZERO, velocity_joints=zero, unsynchronised=(0, 1, 2), max_velocity=speed)
    if traj is None:  # pragma: no cover - fall back to braking at once
        traj = profiles.plan(state, p, _ZERO, velocity_joints=(0, 1, 2), unsynchronised=(0, 1, 2))
    return traj


class OnlinePlanner:
    """Re-plans from the current commanded joint state, every tick if need be, for a
    controller.planner.Planner (its gimbal, limits and boresight as they are now; `fraction` of the
    rate limits is planned with). to_orientation and to_rate keep ruckig's inputs between calls:
    one thread plans (the control loop); clamp() may be called from any thread."""

    def __init__(self, planner, fraction: float = PLAN_FRACTION):
        self.planner = planner
        self.gimbal = planner.gimbal
        self.limits = planner.limits
        self.pose = Pose(planner.gimbal, planner.boresight)
        self.profiles = Profiles(planner.limits, fraction)
        self._lo, self._hi = self.profiles.lo, self.profiles.hi
        self._clamp = TargetClamp(self.pose, self.limits, self.gimbal.names)

    # --- orientation targets -----------------------------------------------------------------

    def to_orientation(self, state, target_q, omega=None) -> OnlinePlan:
        """Plan from `state` (JointState or (theta, theta_dot, theta_ddot), each (3,)) to hold
        target_q (4,), arriving with payload angular velocity omega (3,) rad/s base frame if
        given. Never raises for a valid input: a target outside the limits is clamped, a state
        that cannot stop before a stop gets the plan passing it least (see OnlinePlan.notes).
        ValueError naming the argument for malformed input."""
        st = _check_state(state, self.limits, self.gimbal.names)
        q = _check_quat(target_q, "target_q")
        w = _check_rate(omega) if omega is not None else None
        sols = self.pose.inverse(q)
        notes, clamped, theta_c = [], False, None
        if not _any_fits(sols, self._lo, self._hi):
            q_c, theta_c, notes = self._clamp(q, st[0], sols)
            q, clamped = tuple(q_c.tolist()), True
            sols = self.pose.inverse(q)
        allowed = self._allowed(st)
        def rates_at(theta):  # the joint rates that hold the target's angular velocity at theta
            return joint_rates(self.pose, theta, w, self.profiles.vmax)[0]
        v_end = rates_at if w is not None and any(w) else None
        try:
            end = choose_end(self.profiles, self.pose, st, sols, self.profiles.brake(st), allowed, v_end)
        except ValueError:  # round-off put the (clamped) pose's solutions past a stop: the nearest one
            near = theta_c if theta_c is not None else min(sols, key=lambda th: float(np.sum((th - np.array(st[0])) ** 2)))
            end = End(np.clip(near, self._lo, self._hi).tolist(), [math.inf] * 3, [0.0] * 3, False)
        rates = _ZERO
        arrival = None
        if v_end is not None:
            rates = v_end(end.theta)
            k = self._arrival_scale(end.theta, rates)
            if k < 1.0:
                rates = tuple(r * k for r in rates)
                notes.append(f"arrival rate reduced to {100 * k:.0f}% so every joint can still stop before its stop")
            cols = self.pose.jacobian_columns(end.theta)
            arrival = [cols[0][i] * rates[0] + cols[1][i] * rates[1] + cols[2][i] * rates[2] for i in range(3)]
        traj, miss = self._final(st, end.theta, rates, end.durations, allowed)
        end_theta = end.theta
        if traj is None:  # pragma: no cover - ruckig refused every form of the problem: brake
            traj = self.profiles.plan(st, st[0], _ZERO, velocity_joints=(0, 1, 2), unsynchronised=(0, 1, 2))
            miss, rates, arrival = self._overshoot(traj, allowed, st), _ZERO, None
            end_theta = list(traj.at_time(traj.duration)[0])
            notes.append("ruckig could not plan to the target: braking to rest")
        if end.lock_split:
            notes.append("target at the lock: outer/inner joint split chosen for time")
        return OnlinePlan(self.profiles, self.pose, st, traj, rates, kind="orientation", end_theta=end_theta,
                          clamped=clamped, notes=notes + self._stop_notes(miss), target_q=q, omega=arrival,
                          overshoot=miss)

    def to_joints(self, state, theta) -> OnlinePlan:
        """Plan from `state` to rest at the joint angles theta (3,) rad, each clipped into its
        limits (a joint-space target: home, a park pose); synchronised where that costs nothing,
        kept to the stops as to_orientation. ValueError naming the argument for malformed input."""
        st = _check_state(state, self.limits, self.gimbal.names)
        end = [min(max(x, self._lo[j]), self._hi[j]) for j, x in enumerate(_check_vector(theta, "theta"))]
        allowed = self._allowed(st)
        synced = self.profiles.plan(st, end, _ZERO)  # each joint's own time-optimal duration, to judge synchronising by
        own = list(synced.independent_min_durations) if synced is not None else [math.inf] * 3
        traj, miss = self._final(st, end, _ZERO, own, allowed)
        notes = []
        if traj is None:  # pragma: no cover - ruckig refused every form of the problem: brake
            traj = self.profiles.plan(st, st[0], _ZERO, velocity_joints=(0, 1, 2), unsynchronised=(0, 1, 2))
            miss, end = self._overshoot(traj, allowed, st), list(traj.at_time(traj.duration)[0])
            notes.append("ruckig could not plan to the joint target: braking to rest")
        return OnlinePlan(self.profiles, self.pose, st, traj, _ZERO, kind="joints", end_theta=end,
                          notes=notes + self._stop_notes(miss), overshoot=miss)

    def clamp(self, target_q, reference_theta):
        """The reachable orientation closest to target_q (4,), pointing first on a rig with a
        boresight: (q (4,), its joint solution (3,) inside the limits nearest reference_theta (3,)
        in time, notes (empty when target_q was reachable))."""
        q = _check_quat(target_q, "target_q")
        ref = _check_vector(reference_theta, "reference_theta")
        return self._clamp(q, list(ref))

    # --- rate targets ------------------------------------------------------------------------

    def to_rate(self, state, omega) -> OnlinePlan:
        """Plan from `state` to follow payload angular velocity omega (3,) rad/s base frame: the
        joint rates J^-1 omega at the current pose, inside the rate limits (pointing first on a
        rig with a boresight), reached jerk-limited; each joint brakes to rest at a stop it runs
        towards. J changes as the joints move: re-plan every tick to keep following omega."""
        st = _check_state(state, self.limits, self.gimbal.names)
        w = _check_rate(omega)
        rates, how = joint_rates(self.pose, st[0], w, self.profiles.vmax)
        rates = [r if abs(r) > RATE_EPS else 0.0 for r in rates]
        notes = []
        if how == ROLL_LIMITED:
            notes.append("rate limited by the joint rates: pointing rate kept, roll about the boresight reduced")
        elif how != EXACT:
            notes.append(f"rate limited by the joint rates (margin to the lock {math.degrees(self.pose.margin(st[0])):.2f}°)")
        allowed = self._allowed(st)
        traj = self.profiles.plan(st, st[0], rates, velocity_joints=(0, 1, 2))
        end_rate = rates
        if traj is None or not self._rate_plan_safe(traj, rates, allowed, st):
            traj = _governed(self.profiles, st, rates)
            end_rate = [0.0, 0.0, 0.0]
        miss = self._overshoot(traj, allowed, st)
        notes += self._stop_notes(miss)
        cols = self.pose.jacobian_columns(st[0])
        planned = [sum(cols[j][i] * rates[j] for j in range(3)) for i in range(3)]
        return OnlinePlan(self.profiles, self.pose, st, traj, end_rate, kind="rate", notes=notes, omega=planned,
                          overshoot=miss, target_theta_dot=rates)

    # --- pieces ------------------------------------------------------------------------------

    def _allowed(self, st):
        """The range each joint's motion must keep to: its limits, widened to where it starts
        when a state starts outside them (the plan moves back in, never further out)."""
        p = st[0]
        return ([min(self._lo[j], p[j]) - POSITION_TOL for j in range(3)],
                [max(self._hi[j], p[j]) + POSITION_TOL for j in range(3)])

    def _final(self, st, end_theta, rates, durations, allowed):
        """(trajectory, overshoot per joint): the time-synchronised plan to the end, unless
        synchronising costs time or takes a joint past a stop its own profile keeps to; then those
        joints each time-optimal on their own. A joint arriving with a rate stays synchronised (on
        its own it would arrive early and run on past its end)."""
        resting = tuple(j for j in range(3) if rates[j] == 0.0)
        traj = self.profiles.plan(st, end_theta, rates)
        if traj is None and resting:
            traj = self.profiles.plan(st, end_theta, rates, unsynchronised=resting)
        if traj is None:  # pragma: no cover
            return None, None
        miss = self._overshoot(traj, allowed, st)
        slow = traj.duration > max(durations) + 1e-9
        free = tuple(j for j in resting if slow or miss[j] > 0.0)
        if free:
            other = self.profiles.plan(st, end_theta, rates, unsynchronised=free)
            if other is not None:
                other_miss = self._overshoot(other, allowed, st)
                if max(other_miss) <= max(miss):
                    return other, other_miss
        return traj, miss

    def _overshoot(self, traj, allowed, start):
        lo_ok, hi_ok = allowed
        lo, hi = extrema(traj, start[0], start[1], allowed, self.profiles.reach(start))
        return [overshoot(lo_ok[j], hi_ok[j], lo[j], hi[j]) for j in range(3)]

    def _arrival_scale(self, theta, rates) -> float:
        """Largest k <= 1 such that every joint arriving at theta with k x rates can still brake
        to rest before its stop."""
        k = 1.0
        pf = self.profiles
        for j in range(3):
            v = rates[j]
            if abs(v) <= RATE_EPS:
                continue
            room = (pf.hi[j] - theta[j]) if v > 0.0 else (theta[j] - pf.lo[j])
            if brake_distance(v, pf.amax[j], pf.jmax[j]) > room:
                lo_k, hi_k = 0.0, k
                for _ in range(40):  # brake_distance grows with |v|: bisect the scale
                    mid = 0.5 * (lo_k + hi_k)
                    if brake_distance(v * mid, pf.amax[j], pf.jmax[j]) <= room:
                        lo_k = mid
                    else:
                        hi_k = mid
                k = min(k, lo_k)
        return k

    def _rate_plan_safe(self, traj, rates, allowed, st) -> bool:
        """The ramp to `rates` keeps to the stops and ends where every joint can still brake."""
        if max(self._overshoot(traj, allowed, st)) > 0.0:
            return False
        end = traj.at_time(traj.duration)[0]
        pf = self.profiles
        for j in range(3):
            v = rates[j]
            if v == 0.0:
                continue
            room = (pf.hi[j] - end[j]) if v > 0.0 else (end[j] - pf.lo[j])
            if brake_distance(v, pf.amax[j], pf.jmax[j]) > room:
                return False
        return True

    def _stop_notes(self, miss):
        names = self.gimbal.names
        return [f"joint '{names[j]}' cannot stop before its stop: the plan passes it by {math.degrees(m):.3f}°"
                for j, m in enumerate(miss) if m > POSITION_TOL]


def _any_fits(solutions, lo, hi) -> bool:
    """Whether either branch of Pose.inverse's `solutions` has every joint inside [lo, hi] at
    some whole turn (round-off aside)."""
    for sol in solutions[:2]:
        for j in (0, 1, 2):
            x = sol[j]
            if math.ceil((lo[j] - POSITION_TOL - x) / TWO_PI) > math.floor((hi[j] + POSITION_TOL - x) / TWO_PI):
                break
        else:
            return True
    return False


# --- input checks (ValueError naming the argument) ---------------------------------------------------


def _check_rate(omega) -> list:
    w = _check_vector(omega, "omega")
    if max(abs(w[0]), abs(w[1]), abs(w[2])) > MAX_PAYLOAD_RATE:
        raise ValueError(f"omega: at most {MAX_PAYLOAD_RATE:g} rad/s about each axis, got {w}")
    return w


def _check_vector(x, name: str) -> list:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected three finite numbers, got {x!r}") from None
    if a.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got shape {a.shape}")
    v = a.tolist()
    if not (math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])):
        raise ValueError(f"{name}: expected three finite numbers, got {v}")
    return v


def _check_state(state, limits=None, names=("joint 1", "joint 2", "joint 3")):
    """(theta, theta_dot, theta_ddot) as three lists; ValueError naming the part that is malformed,
    or (given `limits`) a rate past STATE_RATE_FACTOR times its joint's limit: not a state any
    joint of the rig can be in (1e8 rad/s once ended in an internal error, and 100 rad/s in a
    plan of half an hour)."""
    try:
        theta, theta_dot, theta_ddot = state
    except (TypeError, ValueError):
        raise ValueError("state: expected (theta, theta_dot, theta_ddot), each of shape (3,)") from None
    st = (_check_vector(theta, "state.theta"), _check_vector(theta_dot, "state.theta_dot"),
          _check_vector(theta_ddot, "state.theta_ddot"))
    if limits is not None:
        for part, values, bound, unit in (("theta_dot", st[1], limits.velocity, "rad/s"),
                                          ("theta_ddot", st[2], limits.acceleration, "rad/s^2")):
            for j in range(3):
                if abs(values[j]) > STATE_RATE_FACTOR * float(bound[j]):
                    raise ValueError(f"state.{part}: {values[j]:.6g} {unit} on joint '{names[j]}' is past "
                                     f"{STATE_RATE_FACTOR:g} times its limit ({float(bound[j]):.6g} {unit}): "
                                     f"not a state the rig can be in")
    return st


def _check_quat(q, name: str) -> tuple:
    """planner.move.check_quat's unit quaternion as a tuple (one check for every plan: this copy
    refused 1e200, whose norm overflowed, where Planner.move took it)."""
    return tuple(check_quat(q, name).tolist())


# --- Planner.retarget ----------------------------------------------------------------------------------


def retarget(planner, state, target_q, online: OnlinePlanner | None = None):
    """Planner.retarget: the online plan from a moving state (theta, theta_dot, theta_ddot) to rest
    at target_q (4,), sampled at 1 kHz (`online`: the planner's OnlinePlanner, built if None).
    Unlike a live re-plan it refuses what it cannot do: UnreachableError naming the joint for a
    target outside the limits (as Planner.move) or for a state that cannot stop before a stop.
    Returns (JointTrajectory, PlanReport)."""
    st = _check_state(state, planner.limits, planner.gimbal.names)
    planner.check_start(st[0], "state.theta")
    q = _check_quat(target_q, "target_q")
    planner.gimbal.nearest(np.array(q), np.array(st[0]), planner.limits.position)  # UnreachableError naming the joint
    plan = (online if online is not None else OnlinePlanner(planner)).to_orientation(st, q)
    if plan.overshoot.max() > POSITION_TOL:
        j = int(np.argmax(plan.overshoot))
        raise UnreachableError(
            f"retarget: joint '{planner.gimbal.names[j]}' cannot reach the target from its moving state without "
            f"passing its limits by {math.degrees(plan.overshoot[j]):.3f}° (it cannot stop in time)",
            joint=j, miss=float(plan.overshoot[j]))
    traj = sampled(plan, RETARGET_RATE_HZ)
    return traj, plan_report(planner, traj, None, "joint-space", 0.0, "", ["retarget by ruckig (online planner)"] + plan.notes)


def sampled(plan: OnlinePlan, rate_hz: float) -> JointTrajectory:
    """The plan as a JointTrajectory at `rate_hz` (samples at k / rate_hz, and the end itself),
    starting and ending exactly on the plan's start and end states."""
    T = plan.duration
    n = int(math.floor(T * rate_hz + 1e-9)) + 1
    t = np.arange(n) / rate_hz
    if T - t[-1] > 1e-9:
        t = np.append(t, T)
    if t.shape[0] == 1:
        t = np.array([0.0, 1.0 / rate_hz])
    th, thd, thdd = plan.sample(t)
    th[0], thd[0], thdd[0] = plan.start
    return JointTrajectory(t, th, thd, thdd)
