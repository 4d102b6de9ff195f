"""ruckig for the online planner: jerk-limited time-optimal joint profiles from a moving state,
cheap enough to evaluate dozens per control tick. One-joint problems are packed into the degrees
of freedom of one ruckig call (unsynchronised, so each is its own time-optimal profile, with its
duration and position extrema), the stopping points of a state, the final plan, and the plan's
segments for sampling many times at once.

The community ruckig has no position limits (InputParameter.min/max_position are Pro features and
are ignored), so callers check every profile's position extrema against the stops themselves. Its
Trajectory.position_extrema (0.19) misses the turning point inside a constant-acceleration phase
(a reversal at full deceleration, the common case next to a stop), takes a velocity-interface
profile's end from the input's target position, and ignores a degree of freedom's constant-rate
run after it finishes before the others: `extrema` and Profiles.evaluate correct all three where
the answer matters (near a stop).
Joint angles rad, rates rad/s, rad/s^2, rad/s^3, times s; lists of floats in and out.
"""
from __future__ import annotations

import math

import numpy as np
import ruckig

from controller.planner.limits import Limits

__all__ = ["Profiles", "Segments", "brake_distance", "extrema", "PLAN_FRACTION"]

# Plans use this fraction of the velocity, acceleration and jerk limits: ruckig's profiles are
# exact, the fraction keeps its round-off and a caller's re-sampling strictly inside the limits.
PLAN_FRACTION = 0.999
BATCH = 12  # one-joint problems per ruckig call
_SIZES = (3, 6, BATCH)
_NO = ruckig.Synchronization.No
_TIME = ruckig.Synchronization.Time
_POS = ruckig.ControlInterface.Position
_VEL = ruckig.ControlInterface.Velocity


def brake_distance(v: float, amax: float, jmax: float) -> float:
    """Distance [rad] a joint moving at v [rad/s] with zero acceleration needs to stop under
    amax, jmax (time-optimal, symmetric jerk ramps)."""
    v = abs(v)
    if v == 0.0:
        return 0.0
    if math.isinf(jmax):
        return v * v / (2.0 * amax)
    if v >= amax * amax / jmax:
        return 0.5 * v * (v / amax + amax / jmax)
    return v * math.sqrt(v / jmax)


class Profiles:
    """The ruckig calculators for one rig's `limits` (controller.planner.limits.Limits), planning
    with `fraction` of the rate limits. Not thread-safe (one per controller thread)."""

    def __init__(self, limits: Limits, fraction: float = PLAN_FRACTION):
        self.lo = [float(x) for x in limits.low]
        self.hi = [float(x) for x in limits.high]
        self.vmax = [float(x) * fraction for x in limits.velocity]
        self.amax = [float(x) * fraction for x in limits.acceleration]
        self.jmax = [float(x) * fraction for x in limits.jerk]
        self._ruckig = {n: ruckig.Ruckig(n) for n in _SIZES}
        self._scratch = {n: ruckig.Trajectory(n) for n in _SIZES}
        self._batch = {}
        for n in _SIZES:
            inp = ruckig.InputParameter(n)
            inp.synchronization = _NO
            inp.target_acceleration = [0.0] * n
            self._batch[n] = inp
        # What each batch input holds already: (state, joints) -> its current state and limits are
        # set. The state object is kept, so its id cannot be reused by another.
        self._loaded = {n: (None, None, None) for n in _SIZES}
        self._brake_input = self._input(([0.0] * 3, [0.0] * 3, [0.0] * 3))
        self._brake_input.control_interface = _VEL
        self._brake_input.synchronization = _NO
        self._brake_input.target_velocity = [0.0, 0.0, 0.0]
        self._plan_input = self._input(([0.0] * 3, [0.0] * 3, [0.0] * 3))

    # --- many one-joint problems at once -----------------------------------------------------

    def evaluate(self, state, slots, bounds):
        """Time-optimal profile of each one-joint problem in `slots`, a list of (joint, target
        position, target velocity), from that joint's state in `state` = (theta, theta_dot,
        theta_ddot) (lists). Returns a list of (duration, position min, position max), with
        duration inf where ruckig cannot plan it; the extrema are exact where they come near
        bounds (low, high lists per joint). bounds=None: durations only (extrema reported as
        -inf, inf), for searches that check the extrema of their answer alone."""
        out = []
        for k in range(0, len(slots), BATCH):
            out += self._evaluate(state, slots[k:k + BATCH], bounds)
        return out

    def reach(self, state):
        """Per joint, how far [rad] a constant-acceleration phase can carry it past a turning
        point ruckig's extrema miss: V^2 / (2 amax), V the larger of its speed and its limit."""
        v = state[1]
        return [1.01 * max(abs(v[j]), self.vmax[j]) ** 2 / (2.0 * self.amax[j]) + 1e-9 for j in range(3)]

    def _evaluate(self, state, slots, bounds):
        m = len(slots)
        n = 3 if m <= 3 else (6 if m <= 6 else BATCH)
        padded = slots + [slots[-1]] * (n - m) if m < n else slots
        p, v, a = state
        js = [s[0] for s in padded]
        inp = self._batch[n]
        held, held_js, p0v0 = self._loaded[n]
        if held is not state or held_js != js:
            inp.current_position = p0 = [p[j] for j in js]
            inp.current_velocity = v0 = [v[j] for j in js]
            inp.current_acceleration = [a[j] for j in js]
            if held_js != js:
                vmax, amax, jmax = self.vmax, self.amax, self.jmax
                inp.max_velocity = [vmax[j] for j in js]
                inp.max_acceleration = [amax[j] for j in js]
                inp.max_jerk = [jmax[j] for j in js]
            self._loaded[n] = (state, js, (p0, v0))
        else:
            p0, v0 = p0v0
        inp.target_position = [s[1] for s in padded]
        inp.target_velocity = [s[2] for s in padded]
        traj = self._scratch[n]
        if not _calculate(self._ruckig[n], inp, traj):
            if len(slots) == 1:
                return [(math.inf, -math.inf, math.inf)]
            # One bad problem fails the call: evaluate them one by one.
            return [self._evaluate(state, [s], bounds)[0] for s in slots]
        durations = traj.independent_min_durations
        if bounds is None:
            return [(durations[i], -math.inf, math.inf) for i in range(m)]
        reach = self.reach(state)
        turns = self.turning_points(state)
        lo_b, hi_b = bounds
        # Each problem is judged by its own profile: the rate it keeps after it finishes does not count.
        out = []
        profiles = None
        for i, e in enumerate(traj.position_extrema[:m]):
            j, lo, hi = js[i], e.min, e.max
            if lo - reach[j] < lo_b[j] or hi + reach[j] > hi_b[j]:
                turn = turns[j]
                if turn is not None and padded[i][2] == 0.0:
                    # To rest, the profile turns round (if it does) where full braking turns it.
                    direction, x = turn
                    if direction > 0.0 and padded[i][1] < x:
                        hi = max(hi, x)
                    elif direction < 0.0 and padded[i][1] > x:
                        lo = min(lo, x)
                else:
                    if profiles is None:
                        profiles = traj.profiles[0]
                    lo, hi = _profile_range(profiles[i], p0[i], v0[i], lo, hi)
            out.append((durations[i], lo, hi))
        return out

    def turning_points(self, state):
        """Per joint, (direction of motion, where full braking turns it round) from `state`, or
        None when it starts outside the rate limits (ruckig then adds brake pre-phases). Full
        braking: jerk towards the deceleration limit, then that deceleration until the velocity
        is 0. A time-optimal profile to rest behind that point turns round exactly there, so its
        extremum in the direction of motion is this, whatever ruckig's extrema say; one to rest
        beyond it does not turn round (checked against the profiles' own phases in the tests)."""
        p, v, a = state
        out = []
        for j in range(3):
            vj, aj, amax, jmax = v[j], a[j], self.amax[j], self.jmax[j]
            s = 1.0 if vj > 0.0 or (vj == 0.0 and aj > 0.0) else (-1.0 if vj != 0.0 or aj != 0.0 else 0.0)
            vj, aj = s * vj, s * aj
            level = vj + (aj * aj / (2.0 * jmax) if aj > 0.0 else 0.0)
            if s == 0.0:
                out.append((0.0, p[j]))
            elif abs(aj) > amax or level > self.vmax[j] or math.isinf(jmax):
                out.append(None)
            else:
                t1 = (aj + amax) / jmax  # jerk -jmax until the acceleration is -amax
                tz = (aj + math.sqrt(aj * aj + 2.0 * jmax * vj)) / jmax  # v = 0 on that ramp
                if tz <= t1:
                    d = tz * (vj + tz * (0.5 * aj - tz * jmax / 6.0))
                else:
                    v1 = vj + t1 * (aj - 0.5 * jmax * t1)
                    t2 = v1 / amax
                    d = t1 * (vj + t1 * (0.5 * aj - t1 * jmax / 6.0)) + t2 * (v1 - 0.5 * amax * t2)
                out.append((s, p[j] + s * d))
        return out

    # --- where a state comes to rest ---------------------------------------------------------

    def brake(self, state):
        """Where every joint comes to rest braking as hard as it can from `state`: a list of three."""
        p, v, a = state
        inp = self._brake_input
        inp.current_position, inp.current_velocity, inp.current_acceleration = p, v, a
        inp.target_position = p
        traj = self._scratch[3]
        if not _calculate(self._ruckig[3], inp, traj):  # pragma: no cover - a valid state always brakes
            raise ValueError(f"ruckig cannot brake from the state {state}")
        return list(traj.at_time(traj.duration)[0])

    # --- the plan itself ---------------------------------------------------------------------

    def plan(self, state, target_p, target_v, velocity_joints=(), unsynchronised=(), max_velocity=None):
        """The jerk-limited time-optimal trajectory (a new ruckig.Trajectory) from `state` to the
        joint state (target_p, target_v, zero acceleration). Joints in `velocity_joints` only
        reach their target velocity (ruckig's velocity interface); the others arrive at the same
        time as the slowest (time-synchronised), except those in `unsynchronised`, each
        time-optimal on its own. All three velocity joints are time-synchronised too (they reach
        their rates together); mixed with position joints they are not (ruckig would stretch them
        to the position joints' duration). `max_velocity` (list of three) overrides the velocity
        limits. None if ruckig fails."""
        plain = not (velocity_joints or unsynchronised or max_velocity is not None)
        if plain:  # the common case: reuse one input (ruckig copies it into the trajectory)
            inp = self._plan_input
            inp.current_position, inp.current_velocity, inp.current_acceleration = state
        else:
            inp = self._input(state)
        # A velocity-interface joint's target position is unused; the start keeps ruckig's extrema sane.
        inp.target_position = [state[0][j] if j in velocity_joints else target_p[j] for j in range(3)]
        inp.target_velocity = list(target_v)
        if max_velocity is not None:
            inp.max_velocity = list(max_velocity)
        if len(velocity_joints) == 3:
            inp.control_interface = _VEL
            if unsynchronised:
                inp.synchronization = _NO
        elif velocity_joints or unsynchronised:
            inp.per_dof_control_interface = [_VEL if j in velocity_joints else _POS for j in range(3)]
            inp.per_dof_synchronization = [_NO if (j in unsynchronised or j in velocity_joints) else _TIME for j in range(3)]
        traj = ruckig.Trajectory(3)
        return traj if _calculate(self._ruckig[3], inp, traj) else None

    def _input(self, state):
        p, v, a = state
        inp = ruckig.InputParameter(3)
        inp.current_position = list(p)
        inp.current_velocity = list(v)
        inp.current_acceleration = list(a)
        inp.target_acceleration = [0.0, 0.0, 0.0]
        inp.max_velocity = self.vmax
        inp.max_acceleration = self.amax
        inp.max_jerk = self.jmax
        return inp


def extrema(traj, p0, v0, bounds, reach, dofs=None):
    """(minima, maxima) lists of each degree of freedom's position over the whole trajectory
    `traj` (a ruckig.Trajectory from positions p0, velocities v0). ruckig's own extrema miss the
    turning point inside a constant-acceleration phase (at most reach[k] rad beyond them), use the
    input's target position instead of where a velocity-interface profile ends (callers set it to
    the start), and ignore a degree of freedom's constant-rate run after it finishes before the
    others: the ends are added for all, and the profile's phases are read for those whose range
    comes within reach[k] of bounds (low, high lists), where the answer matters."""
    ext = traj.position_extrema
    n = len(ext) if dofs is None else dofs
    end = traj.at_time(traj.duration)[0]
    lo = [min(ext[k].min, end[k]) for k in range(n)]
    hi = [max(ext[k].max, end[k]) for k in range(n)]
    lo_b, hi_b = bounds
    near = [k for k in range(n) if lo[k] - reach[k] < lo_b[k] or hi[k] + reach[k] > hi_b[k]]
    if near:
        profiles = traj.profiles[0]
        for k in near:
            lo[k], hi[k] = _profile_range(profiles[k], p0[k], v0[k], lo[k], hi[k])
    return lo, hi


def _profile_range(pr, p0, v0, lo, hi):
    """lo, hi widened by one profile's phase ends and the turning points of its constant-
    acceleration phases (and of its brake pre-phases, when it has them)."""
    t, j, a, v, p = pr.t, pr.j, pr.a, pr.v, pr.p
    phases = [(t, j, a, v, p)]
    if p[0] != p0 or v[0] != v0:  # a brake pre-phase ran first
        b = pr.brake
        phases.append((b.t, b.j, b.a, b.v, b.p))
    for tt, jj, aa, vv, pp in phases:
        for i in range(len(tt)):
            lo, hi = min(lo, pp[i]), max(hi, pp[i])
            if jj[i] == 0.0 and aa[i] != 0.0 and tt[i] > 0.0:
                tau = -vv[i] / aa[i]
                if 0.0 < tau < tt[i]:
                    x = pp[i] + tau * (vv[i] + 0.5 * aa[i] * tau)
                    lo, hi = min(lo, x), max(hi, x)
    return min(lo, p[-1]), max(hi, p[-1])


class Segments:
    """A ruckig.Trajectory as its constant-jerk segments, to sample many times at once in numpy:
    the same integration as Trajectory.at_time (brake pre-phases, the seven phases of each degree
    of freedom, then constant acceleration after its own end)."""

    def __init__(self, traj):
        self.starts, self.coef = [], []
        for pr in traj.profiles[0]:
            starts, rows = [], []
            b = pr.brake
            t_pre = b.duration
            if t_pre > 0.0:
                starts += [0.0, b.t[0]]
                rows += list(zip(b.p, b.v, b.a, b.j))
            t, p, v, a, j = pr.t, pr.p, pr.v, pr.a, pr.j
            cum = t_pre
            for i in range(7):
                starts.append(cum)
                rows.append((p[i], v[i], a[i], j[i]))
                cum += t[i]
            starts.append(cum)
            rows.append((p[7], v[7], a[7], 0.0))
            self.starts.append(np.array(starts))
            self.coef.append(np.array(rows))

    def at(self, t):
        """(position, velocity, acceleration), each (n, dofs), at times t (n,) >= 0."""
        n = t.shape[0]
        out = np.empty((3, n, len(self.starts)))
        for k, (starts, coef) in enumerate(zip(self.starts, self.coef)):
            i = np.maximum(np.searchsorted(starts, t, side="right") - 1, 0)
            tau = t - starts[i]
            p, v, a, j = coef[i].T
            out[0, :, k] = p + tau * (v + tau * (0.5 * a + tau * j / 6.0))
            out[1, :, k] = v + tau * (a + 0.5 * j * tau)
            out[2, :, k] = a + j * tau
        return out


def _calculate(calculator, inp, traj) -> bool:
    """ruckig's calculate, True on success (its input errors and unknown result codes are a False,
    which the caller answers with a simpler problem)."""
    try:
        result = calculator.calculate(inp, traj)
    except (ruckig.RuckigError, ValueError, RuntimeError):
        return False
    return result in (ruckig.Result.Working, ruckig.Result.Finished)
