"""Where an online re-plan ends: the joint solution of an orientation target (branch, whole turns of
each joint, and at the lock the free split between the outer and inner joint) that a moving state
reaches soonest without passing a stop, judged by each joint's own time-optimal ruckig profile
(its duration and position extrema, never a sampled trajectory).

Joint angles rad (outer first), rates rad/s, times s; lists of floats.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from controller.planner.pose import Pose
from controller.planner.profiles import Profiles

__all__ = ["End", "choose_end", "turns_near", "overshoot", "LOCK_SPLIT_BUDGET", "POSITION_TOL"]

TWO_PI = 2.0 * math.pi
POSITION_TOL = 1e-9  # [rad] a profile this close outside a stop (round-off) keeps to it
# At margin d from the lock, moving the t1/t3 split by x from an exact solution turns the payload
# by 4 asin(sin(d/2) |sin(x/2)|) <= d |x|: within |x| <= LOCK_SPLIT_BUDGET / d the orientation stays
# within LOCK_SPLIT_BUDGET rad (the arrival budget controller.planner.solutions uses for moves too),
# and that much freedom is used for time. Exact solutions lie pi apart along the split (the two
# branches), so from LOCK_SPLIT_BUDGET / d >= pi/2 on the split is free.
LOCK_SPLIT_BUDGET = 1e-10
LOCK_SPLIT_MIN = 1e-6  # [rad] split freedom below this is not worth a search
_ROOT_ITERATIONS = 40
SPLIT_TIME_TOL = 1e-6  # [s] the lock's split is optimal to this


class End(NamedTuple):
    """The chosen end: joint angles, their durations on their own (time-optimal), how far each
    joint's profile passes a stop (0 when it keeps to them), and whether the lock's split was used."""

    theta: list
    durations: list
    overshoot: list
    lock_split: bool


def turns_near(x0: float, stop: float, lo: float, hi: float) -> list:
    """The values x0 + 2 pi k inside [lo, hi] just below and just above `stop` (where the joint
    comes to rest braking at once): the only whole turns that can be reached soonest."""
    k_lo = math.ceil((lo - POSITION_TOL - x0) / TWO_PI)
    k_hi = math.floor((hi + POSITION_TOL - x0) / TWO_PI)
    if k_lo > k_hi:
        return []
    k0 = math.floor((stop - x0) / TWO_PI)
    ka, kb = min(max(k0, k_lo), k_hi), min(max(k0 + 1, k_lo), k_hi)
    a = min(max(x0 + TWO_PI * ka, lo), hi)
    return [a] if ka == kb else [a, min(max(x0 + TWO_PI * kb, lo), hi)]


def overshoot(lo_ok: float, hi_ok: float, ext_min: float, ext_max: float) -> float:
    """How far [rad] a profile with these position extrema passes the allowed range."""
    return max(lo_ok - ext_min, ext_max - hi_ok, 0.0)


def choose_end(profiles: Profiles, pose: Pose, state, solutions, stops, allowed, v_end=None) -> End:
    """The end solution reached soonest from `state` (theta, theta_dot, theta_ddot lists) among
    `solutions` = Pose.inverse(q) of the target. stops: where each joint comes to rest braking at
    once; allowed: (low, high) lists the profiles must keep to; v_end: function joint angles ->
    arrival joint rates, or None to arrive at rest. Prefers profiles that keep to the stops, then
    the shortest duration, then the least joint motion (in time)."""
    b0, b1, beta, sign = solutions
    delta = pose.margin_of_beta(beta)
    split = LOCK_SPLIT_BUDGET / delta if delta > 0.0 else math.inf
    if split >= LOCK_SPLIT_MIN:
        end = _lock_end(profiles, state, (b0, b1), sign, split, stops, allowed)
        if end is not None:
            return end
    return _discrete_end(profiles, state, (b0, b1), stops, allowed, v_end)


def _discrete_end(profiles, state, branches, stops, allowed, v_end) -> End:
    lo_ok, hi_ok = allowed
    lo, hi = profiles.lo, profiles.hi
    slots, owner = [], []
    for b in (0, 1):
        sol = branches[b]
        rates = v_end(sol) if v_end is not None else (0.0, 0.0, 0.0)
        for j in (0, 1, 2):
            for x in turns_near(sol[j], stops[j], lo[j], hi[j]):
                slots.append((j, x, rates[j]))
                owner.append(3 * b + j)
    best = [None] * 6  # per (branch, joint): (overshoot, duration, end angle)
    for i, (dur, emin, emax) in enumerate(profiles.evaluate(state, slots, allowed) if slots else ()):
        o = owner[i]
        j = o % 3
        miss = max(lo_ok[j] - emin, emax - hi_ok[j], 0.0)
        key = (miss, dur, slots[i][1])
        if best[o] is None or key < best[o]:
            best[o] = key
    choice = None
    p, vmax = state[0], profiles.vmax
    for b in (0, 1):
        picks = best[3 * b:3 * b + 3]
        if None in picks:
            continue  # some joint of this branch has no turn inside its limits
        miss = max(picks[0][0], picks[1][0], picks[2][0])
        key = (miss, max(picks[0][1], picks[1][1], picks[2][1]),
               abs(picks[0][2] - p[0]) / vmax[0] + abs(picks[1][2] - p[1]) / vmax[1] + abs(picks[2][2] - p[2]) / vmax[2])
        if choice is None or key < choice[0]:
            choice = (key, picks)
    if choice is None:
        raise ValueError("no joint solution of the target lies inside the position limits")
    picks = choice[1]
    return End([x[2] for x in picks], [x[1] for x in picks], [x[0] for x in picks], False)


def _lock_end(profiles, state, branches, sign, split, stops, allowed):
    """At the lock only t1 + sign * t3 is fixed (mod 2 pi): on each of the two lines
    t1 + sign t3 = c + 2 pi k nearest where the outer and inner joints would stop, the split is
    the point where the slower of the two is fastest (T1 = T3, found by regula falsi between each
    joint's own best point), moved within `split` rad of an exact solution if need be. None when
    no point on the lines keeps to the stops."""
    lo, hi = profiles.lo, profiles.hi
    lo_ok, hi_ok = allowed
    t1, _, t3 = branches[0]
    c = t1 + sign * t3
    # The middle joint as usual, per branch (the two differ by twice the distance to the lock).
    mids = [(x, b) for b, sol in enumerate(branches) for x in turns_near(sol[1], stops[1], lo[1], hi[1])]
    if not mids:
        return None
    mid = {}
    for (x, b), r in zip(mids, profiles.evaluate(state, [(1, x, 0.0) for x, _ in mids], allowed)):
        key = (overshoot(lo_ok[1], hi_ok[1], r[1], r[2]), r[0], x)
        if b not in mid or key < mid[b]:
            mid[b] = key
    if split >= 0.5 * math.pi:  # either branch's middle angle is within the budget
        mid[0] = mid[1] = min(mid.values())
    base = (stops[0] - c + sign * stops[2]) / TWO_PI
    lines = [c + TWO_PI * k for k in sorted({math.floor(base), math.ceil(base)})]

    def times(points, bounds=None):
        """Joints 1 and 3 at the (line, x) points, all in one ruckig call (durations only unless
        bounds are given)."""
        slots = []
        for cl, x in points:
            slots += [(0, x, 0.0), (2, sign * (cl - x), 0.0)]
        res = profiles.evaluate(state, slots, bounds)
        return [(res[2 * i], res[2 * i + 1]) for i in range(len(points))]

    xs = _minimax(times, [(cl, stops[0], cl - sign * stops[2]) for cl in lines])
    points = []
    for cl, x in zip(lines, xs):
        if split < 0.5 * math.pi:
            near = t1 + round((x - t1) / math.pi) * math.pi
            if abs(x - near) > split:  # outside the budget: the budget's edges on either side
                side = math.copysign(1.0, x - near)
                points += [(cl, near + side * split), (cl, near + side * (math.pi - split))]
                continue
        points.append((cl, x))
    best = None
    for (cl, x), (r1, r3) in zip(points, times(points, allowed)):
        y = sign * (cl - x)
        if not (lo[0] - POSITION_TOL <= x <= hi[0] + POSITION_TOL and lo[2] - POSITION_TOL <= y <= hi[2] + POSITION_TOL):
            continue
        if max(overshoot(lo_ok[0], hi_ok[0], r1[1], r1[2]), overshoot(lo_ok[2], hi_ok[2], r3[1], r3[2])) > 0.0:
            continue
        m = mid.get(round((x - t1) / math.pi) % 2)  # the branch of the nearest exact solution
        if m is None or m[0] > 0.0:
            continue
        key = (max(r1[0], r3[0], m[1]), abs(x - state[0][0]))
        if best is None or key < best[0]:
            best = (key, x, y, r1[0], r3[0], m)
    if best is None:
        return None
    _, x, y, d1, d3, m = best
    return End([min(max(x, lo[0]), hi[0]), m[2], min(max(y, lo[2]), hi[2])], [d1, m[1], d3], [0.0, 0.0, 0.0], True)


def _minimax(times, lines):
    """Per line (c, xa, xb): the x between xa (where joint 1 is fastest) and xb (joint 3 fastest)
    where the slower of the two is fastest, by Illinois regula falsi on T1 - T3 (which rises from
    xa to xb), all lines advanced together so that each step is one ruckig call."""
    state = []
    ends = times([(c, xa) for c, xa, _ in lines] + [(c, xb) for c, _, xb in lines])
    n = len(lines)
    xs = []
    for i, (c, xa, xb) in enumerate(lines):
        fa = ends[i][0][0] - ends[i][1][0]
        fb = ends[n + i][0][0] - ends[n + i][1][0]
        if xa == xb or not (math.isfinite(fa) and math.isfinite(fb)) or fa >= 0.0 or fb <= 0.0:
            # one joint is the slower at its own best point already (or no sign change): that point
            xs.append(xa if (fa >= 0.0 or not math.isfinite(fb)) else xb)
            state.append(None)
        else:
            xs.append(xa)
            state.append([xa, fa, xb, fb, 0])
    for _ in range(_ROOT_ITERATIONS):
        live = [i for i in range(n) if state[i] is not None]
        if not live:
            break
        for i in live:
            xa, fa, xb, fb, _ = state[i]
            xs[i] = (xa * fb - xb * fa) / (fb - fa)
        res = times([(lines[i][0], xs[i]) for i in live])
        for i, (r1, r3) in zip(live, res):
            f = r1[0] - r3[0]
            s = state[i]
            if abs(f) <= SPLIT_TIME_TOL or abs(s[2] - s[0]) <= 1e-12 or not math.isfinite(f):
                state[i] = None
            elif f > 0.0:
                s[2], s[3] = xs[i], f
                if s[4] == 1:
                    s[1] *= 0.5
                s[4] = 1
            else:
                s[0], s[1] = xs[i], f
                if s[4] == -1:
                    s[3] *= 0.5
                s[4] = -1
    return xs
