"""Chains of jerk-limited segments (a step of follow(), used by repair): one joint, left to right,
on the log's own clock. Inside a window between two exact reference states a chain of ruckig
segments, re-planned every CHAIN_STEP samples, runs from the state at the window's start to the
guide's state (smoothing.choose_guide) CHAIN_STEP samples later, and to the exact reference state at
the window's end. A segment that cannot arrive in its time is followed for its time (it heads for
its target as fast as the limits allow) and the next one starts from where it got. A window whose
chain has not caught the reference by its end goes on after it, aiming at the reference itself,
until it has (the catch-up after a gap whose bridge cannot fit, or after a stretch too fast to
follow). A joint that spans many turns slips whole turns while it is more than half a turn behind:
it aims at the nearest copy of its guide or reference, never unwinding what it lost; more than a
quarter turn behind, it takes another turn of its reference where a chase of that copy over the
next LOOKAHEAD samples clearly costs less error (sooner_turn: a swing about to come round to it).
Near a stop a chain leaves only states it can still stop from before the stop, and starts only
from such states.

Every segment keeps the velocity limit and the planning fractions of the acceleration and jerk
limits (transitions.planning_limits), so the quintic interpolation of the control-rate samples,
checked at 1 kHz, stays inside the full limits; position, velocity and acceleration are continuous.
"""
from __future__ import annotations

import bisect
import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import ruckig

from controller.planner.limits import Limits
from controller.planner.transitions import RATE_MARGIN, arrival_rates, planning_limits

__all__ = ["chain_joint", "JointWindows", "ChainResult", "CHAIN_STEP", "SegmentPlanner", "evaluate_segments", "holder",
           "next_anchor", "stoppable", "stoppable_start", "sooner_turn", "STOP_SLACK_RAD"]

CHAIN_STEP = 4  # [samples] between the waypoints of a chain
HORIZONS = (1, 2, 4)
STOP_BRAKE_FRACTION = 0.5  # chains aim only at states that can stop before a stop braking this hard
NEAR_STOP_RAD = 0.5  # [rad] within this of a stop a chain checks that it can still stop before it
STOP_SLACK_RAD = 1e-9  # [rad] rounding allowed at a stop (the planning limits sit inside the rig's)
TWO_PI = 2.0 * math.pi
LOOK_BEHIND_RAD = 0.5 * math.pi  # [rad] a multi-turn joint this far behind asks which turn to chase
LOOKAHEAD = 400  # [samples] over how many samples ahead it compares the chases
SIM_STRIDE = 2  # [samples] the step of the chases it compares
SOONER_FRACTION = 0.4  # another turn only where chasing it costs at most this fraction of the error


@dataclass
class JointWindows:
    """The windows of one joint, sorted and disjoint: (a, b) inclusive sample indices of the exact
    reference states they start and end on; `jumps` [(start, end)] spans a chain crosses in one
    segment, never aiming inside: the gaps (their last sample before and first after) and the
    stretches whose reference jumps (an unwind, a branch switch, the lock)."""

    windows: list
    jumps: list = field(default_factory=list)


@dataclass
class ChainResult:
    """One joint's output: p, v, a (K,) and `replaced` (K,) bool (not the reference); `slips`
    [(sample, turns)] where a multi-turn joint took another copy of its reference; `late`
    [(window start, window end, sample caught)] for windows caught only after their end."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    replaced: np.ndarray
    slips: list = field(default_factory=list)
    late: list = field(default_factory=list)


class SegmentPlanner:
    """One reusable single-joint ruckig set-up with the planning limits of a joint."""

    def __init__(self, vmax, amax, jmax):
        self.inp = ruckig.InputParameter(1)
        self.inp.max_velocity = [float(vmax)]
        self.inp.max_acceleration = [float(amax)]
        self.inp.max_jerk = [float(jmax)]
        self.otg = ruckig.Ruckig(1)
        self.traj = ruckig.Trajectory(1)

    def brake(self, p0, v0, a0):
        """The fastest stop (velocity and acceleration to 0) from (p0, v0, a0): a ruckig.Trajectory."""
        if not hasattr(self, "stop_inp"):
            self.stop_inp = ruckig.InputParameter(1)
            self.stop_inp.control_interface = ruckig.ControlInterface.Velocity
            for name in ("max_velocity", "max_acceleration", "max_jerk"):
                setattr(self.stop_inp, name, getattr(self.inp, name))
            self.stop_inp.target_velocity = [0.0]
            self.stop_inp.target_acceleration = [0.0]
        inp = self.stop_inp
        inp.current_position, inp.current_velocity, inp.current_acceleration = [p0], [v0], [a0]
        traj = ruckig.Trajectory(1)
        self.otg.calculate(inp, traj)
        return traj

    def plan(self, p0, v0, a0, p1, v1, a1, T):
        """A trajectory (a new ruckig.Trajectory) from (p0, v0, a0) to (p1, v1, a1) taking at least T s.
        Where ruckig cannot arrive in that state in one profile it arrives at p1 with acceleration 0,
        else at rest: then `arrival` is the (velocity, acceleration) it arrives with, else None."""
        self.arrival = None
        inp = self.inp
        inp.current_position = [p0]
        inp.current_velocity = [v0]
        inp.current_acceleration = [a0]
        inp.target_position = [p1]
        inp.target_velocity = [v1]
        inp.target_acceleration = [a1]
        inp.minimum_duration = T
        traj = ruckig.Trajectory(1)
        for fallback in range(3):
            try:
                result = self.otg.calculate(inp, traj)
            except ruckig.RuckigError:
                result = None
            if result in (ruckig.Result.Working, ruckig.Result.Finished):
                return traj
            # a target state ruckig cannot reach in one profile: aim at rest there, then just there
            inp.target_acceleration = [0.0]
            if fallback == 1:
                inp.target_velocity = [0.0]
            self.arrival = (0.0 if fallback == 1 else float(v1), 0.0)
        raise ValueError(f"follow: ruckig could not plan a segment from ({p0:.6g}, {v0:.6g}, {a0:.6g}) to "
                         f"({p1:.6g}, {v1:.6g}, {a1:.6g}) in {T:.4g} s")


def evaluate_segments(segs, dt):
    """Sample the ruckig segments `segs` [(first sample k0, count n, trajectory)] at k0 + 1 .. k0 + n
    (times dt, 2 dt, ... after each segment's start): (sample indices (M,), p, v, a (M,)), segment
    by segment in the order of `segs`. Piecewise cubic from each profile's phases, all segments in
    one vectorised pass: a brake and an acceleration pre-phase (two phases each, of zero length
    where the profile has none) before the seven jerk phases, then (past the end) the end state at
    constant acceleration, the order in which ruckig's own at_time integrates them."""
    if not segs:
        return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0), np.zeros(0)
    none = [0.0, 0.0, 0.0, 0.0]
    k0s, ns, durs, P, V, A, Jk = [], [], [], [], [], [], []
    for k0, n, traj in segs:
        prof = traj.profiles[0][0]
        k0s.append(k0)
        ns.append(n)
        if prof.brake.duration > 0.0 or prof.accel.duration > 0.0:
            pre = (prof.brake, prof.accel)
            durs.append([t for b in pre for t in b.t] + prof.t)
            P.append([x for b in pre for x in b.p] + prof.p)
            V.append([x for b in pre for x in b.v] + prof.v)
            A.append([x for b in pre for x in b.a] + prof.a)
            Jk.append([x for b in pre for x in b.j] + prof.j + [0.0])
        else:
            durs.append(none + prof.t)
            P.append(none + prof.p)
            V.append(none + prof.v)
            A.append(none + prof.a)
            Jk.append(none + prof.j + [0.0])
    counts = np.array(ns, dtype=np.int64)
    S = np.concatenate((np.zeros((counts.size, 1)), np.cumsum(np.array(durs), axis=1)), axis=1)
    P, V, A, Jk = (np.array(x) for x in (P, V, A, Jk))
    seg = np.repeat(np.arange(counts.size), counts)
    first = np.cumsum(counts) - counts
    step = np.arange(seg.size) - first[seg] + 1  # 1 .. n within each segment
    tt = step * dt
    # the phase of each sample: the last that starts at or before it (phases of zero length skipped)
    ph = np.clip((tt[:, None] >= S[seg]).sum(axis=1) - 1, 0, S.shape[1] - 1)
    d = tt - S[seg, ph]
    jk, a0, v0, p0 = Jk[seg, ph], A[seg, ph], V[seg, ph], P[seg, ph]
    idx = np.array(k0s, dtype=np.int64)[seg] + step
    return (idx, p0 + d * (v0 + d * (0.5 * a0 + d * jk / 6.0)), v0 + d * (a0 + 0.5 * d * jk),
            a0 + d * jk)


def holder(vmax: float, amax: float, jmax: float, lo: float = -math.inf, hi: float = math.inf):
    """hold(v, a, p) -> (v, a): transitions.target_rates for one joint in plain floats (the chain
    calls it per segment), and a target state at p [rad] that can still stop before the stops lo,
    hi: no faster toward a stop than braking at STOP_BRAKE_FRACTION of the acceleration limit allows
    (no acceleration toward it then). The joint's constants are worked out once, here."""
    vl, al = RATE_MARGIN * vmax, RATE_MARGIN * amax
    brake2 = 2.0 * (STOP_BRAKE_FRACTION * amax)
    jerk2 = 2.0 * jmax
    finite_hi, finite_lo = math.isfinite(hi), math.isfinite(lo)
    sqrt, isfinite, inf = math.sqrt, math.isfinite, math.inf

    def hold(v: float, a: float, p: float = 0.0):
        if not isfinite(v):
            v = 0.0
        if not isfinite(a):
            a = 0.0
        v = min(max(v, -vl), vl)
        a = min(max(a, -al), al)
        room_hi = sqrt(brake2 * max(hi - p, 0.0)) if finite_hi else inf
        room_lo = sqrt(brake2 * max(p - lo, 0.0)) if finite_lo else inf
        if v > room_hi or (v > 0.5 * room_hi and a > 0.0):
            v, a = min(v, room_hi), 0.0
        if -v > room_lo or (-v > 0.5 * room_lo and a < 0.0):
            v, a = max(v, -room_lo), 0.0
        if (a > 0.0) == (v > 0.0) and a != 0.0 and v != 0.0:
            room = sqrt(max(jerk2 * (vl - abs(v)), 0.0)) * RATE_MARGIN
            a = min(max(a, -room), room)
        return v, a
    return hold


def next_anchor(ok_idx, k: int, side: int, lo: int, hi: int) -> int:
    """The nearest index of the sorted `ok_idx` at or before k (side -1, not below lo) or at or after
    k (side +1, not above hi); lo or hi when there is none."""
    if side < 0:
        i = np.searchsorted(ok_idx, k, side="right") - 1
        return max(lo, int(ok_idx[i])) if i >= 0 else lo
    i = np.searchsorted(ok_idx, k, side="left")
    return min(hi, int(ok_idx[i])) if i < ok_idx.size else hi


class _Jumps:
    """A joint's jumps [(start, end)] (sorted by start, as _windows makes them) indexed for
    _waypoint: the first one, in order, that a segment from w to nxt would cut, by bisection
    instead of a pass over all of them per segment."""

    def __init__(self, jumps):
        self.jumps = list(jumps)
        self.starts = [s for s, _ in self.jumps]
        self.in_order = all(x <= y for x, y in zip(self.starts, self.starts[1:]))
        self.reach = list(itertools.accumulate((e for _, e in self.jumps), max))  # furthest end so far

    def first_cut(self, w: int, nxt: int):
        """The first (s, e) with w < s < nxt or s < nxt < e, or None."""
        if not self.in_order:
            return next(((s, e) for s, e in self.jumps if w < s < nxt or s < nxt < e), None)
        i = min(bisect.bisect_right(self.starts, w), bisect.bisect_right(self.reach, nxt))
        return self.jumps[i] if i < bisect.bisect_left(self.starts, nxt) else None


def _waypoint(w: int, h: int, stop: int, jump_after: dict, jumps: _Jumps) -> int:
    """The sample h waypoints after w: CHAIN_STEP samples each, never past `stop` (the window's end,
    or after it the next window's start) and never inside a jump (the first waypoint from a jump's
    start is its end)."""
    if w in jump_after:
        return min(jump_after[w] + (h - 1) * CHAIN_STEP, max(stop, jump_after[w]))
    nxt = min(w + h * CHAIN_STEP, stop)
    cut = jumps.first_cut(w, nxt)
    if cut is not None:
        s, e = cut
        if w < s < nxt:
            return s
        return e if s <= w else s
    return nxt


def sooner_turn(p: float, v: float, a: float, target, dt: float, vmax: float, amax: float, jmax: float):
    """(k, samples to keep to it): the whole turns k in (-1, 0, 1) for a multi-turn joint in state
    (p, v, a) [rad, rad/s, rad/s^2] behind the positions it aims at over the next samples (target
    (H,), sample i at (i + 1) dt): the copy target + 2 pi k that a chase at the velocity,
    acceleration and jerk limits (vmax, amax, jmax; braking to arrive) follows with at most
    SOONER_FRACTION of the squared error (wrapped to half a turn) of a chase of the copy it is
    behind (a joint behind a swing about to come round to it waits for it on another turn instead
    of chasing it); (0, 0) when none does."""
    H = target.shape[0]
    if H < 2:
        return 0, 0
    step = SIM_STRIDE
    h = step * dt
    dj = jmax * h
    pts = target[step - 1::step].tolist()
    best_k, best_cost = 0, None
    for k in (0, -1, 1):
        shift = TWO_PI * k
        x, xv, xa, cost = p, v, a, 0.0
        for c in pts:
            e = c + shift - x
            want = min(vmax, math.sqrt(2.0 * amax * abs(e)))
            want = want if e > 0.0 else -want
            ask = min(max((want - xv) / h, -amax), amax)
            xa += min(max(ask - xa, -dj), dj)
            xv += xa * h
            x += xv * h
            d = (c - x) % TWO_PI
            d = min(d, TWO_PI - d)
            cost += d * d
        if best_cost is None:
            cost0 = best_cost = cost
        elif cost < best_cost:
            best_k, best_cost = k, cost
    if best_k and best_cost <= SOONER_FRACTION * cost0:
        return best_k, H
    return 0, 0


def chain_joint(limits: Limits, j: int, p_ref, v_ref, a_ref, guide, anchorable, windows: JointWindows, dt,
                multi_turn: bool, start=None) -> ChainResult:
    """Joint j's output over the log (see the module docstring). p_ref, v_ref, a_ref (K,) its
    reference [rad, rad/s, rad/s^2]; guide (K,) the positions to aim at inside windows (the reference
    elsewhere); anchorable (K,) bool: feasible reference states a chain may end on; `windows`;
    `multi_turn`: the joint may slip whole turns; `start` (p, v, a) the state at sample 0 when a
    window starts there (default the reference's, clipped to what ruckig can hold)."""
    K = p_ref.shape[0]
    pl = planning_limits(limits)
    vmax, amax, jmax = float(pl.velocity[j]), float(pl.acceleration[j]), float(pl.jerk[j])
    lo, hi = float(limits.low[j]), float(limits.high[j])
    p_ref, guide = np.array(p_ref, dtype=float), np.array(guide, dtype=float)
    out_p, out_v, out_a = p_ref.copy(), np.array(v_ref, dtype=float), np.array(a_ref, dtype=float)
    replaced = np.zeros(K, dtype=bool)
    result = ChainResult(out_p, out_v, out_a, replaced)
    W = windows.windows
    if not W:
        return result
    gd_v = np.gradient(guide, dt) if K > 1 else np.zeros(K)
    gd_a = np.gradient(gd_v, dt) if K > 1 else np.zeros(K)
    jump_after = dict(windows.jumps)
    jumps = _Jumps(windows.jumps)
    planner = SegmentPlanner(vmax, amax, jmax)
    hold = holder(vmax, amax, jmax, lo, hi)
    limited = math.isfinite(lo) and hi - lo < 1e6
    # the loop reads single samples: from lists (a numpy scalar read costs several list reads);
    # p_ref and guide change only where a multi-turn joint slips, and their lists with them
    ref_l, guide_l = p_ref.tolist(), guide.tolist()
    ref_src = (ref_l, np.asarray(v_ref, dtype=float).tolist(), np.asarray(a_ref, dtype=float).tolist())
    guide_src = (guide_l, gd_v.tolist(), gd_a.tolist())
    anchor_l = np.asarray(anchorable, dtype=bool).tolist()
    # every window's segments are sampled at once at the end (one vectorised pass, not one per
    # window), then the states each chain ended on are set: a later window starts from its own
    # first sample, never from a sample of a segment, and a slip shifts only samples not yet chained
    segs, ends = [], []
    wi = 0
    while wi < len(W):
        a, end = W[wi]
        first_end = end
        # after a turn taken by sooner_turn in this chain: no other turn, and the reference aimed
        # at, not the guide, before these samples
        turned = chase = 0
        if a == 0 and start is not None:
            p, v, acc = (float(x) for x in start)
        else:
            p, v, acc = float(out_p[a]), float(out_v[a]), float(out_a[a])
        v = min(max(v, -vmax), vmax)
        acc = min(max(acc, -amax), amax)
        w = a
        caught = False
        while w < K - 1:
            while w >= end and wi + 1 < len(W) and W[wi + 1][0] <= w:
                wi += 1  # the chain runs into the next window: one window
                end = max(end, W[wi][1])
            plan = None
            p0, v0, a0 = p, v, acc
            stop = end if w < end else (W[wi + 1][0] if wi + 1 < len(W) else K - 1)
            first = None  # the nearest waypoint's plan (the one a segment that is behind follows)
            for h in HORIZONS:  # the nearest waypoint it can reach exactly, else the farthest tried
                nxt = _waypoint(w, h, stop, jump_after, jumps)
                on_ref = nxt >= end
                src_p, src_v, src_a = ref_src if on_ref or w < chase else guide_src
                tp = min(max(src_p[nxt], lo), hi)
                tv, ta = hold(src_v[nxt], src_a[nxt], tp)
                T = (nxt - w) * dt
                traj = planner.plan(p, v, acc, tp, tv, ta, T)
                if planner.arrival is not None:  # it arrives in another state than the one aimed at
                    tv, ta = planner.arrival
                reached = traj.duration <= T + 1e-9
                plan = (nxt, on_ref, tp, tv, ta, traj, reached)
                if first is None:
                    first = (nxt, on_ref, traj)
                if reached or nxt >= stop:
                    break
            nxt, on_ref, tp, tv, ta, traj, reached = plan
            if reached:
                p, v, acc = tp, tv, ta
            else:  # behind: head for the next waypoint's target as fast as the limits allow, re-plan there
                # (its plan took no less than the segment's time: a profile that arrived early would
                # go on past its end at the target's acceleration, beyond the velocity limit)
                nxt, on_ref, traj = first
                pp, vv, aa = traj.at_time((nxt - w) * dt)
                p, v, acc = pp[0], vv[0], aa[0]
            near = NEAR_STOP_RAD + vmax * (nxt - w) * dt  # (a long segment may pass closer on its way)
            if limited and (min(p, p0) - lo < near or hi - max(p, p0) < near):
                # near a stop every state a chain leaves must be able to stop before it (position,
                # velocity and acceleration: ruckig's fastest stop from it stays inside); else it
                # brakes now, from the state it started from (which could)
                # (a state resting on a stop, a rounding error beyond it, may still leave it)
                lo_ok, hi_ok = min(lo, p0) - STOP_SLACK_RAD, max(hi, p0) + STOP_SLACK_RAD
                ext = traj.position_extrema[0]
                safe = ext.min >= lo_ok and ext.max <= hi_ok
                if safe:
                    stop_ext = planner.brake(p, v, acc).position_extrema[0]
                    safe = stop_ext.min >= lo_ok and stop_ext.max <= hi_ok
                if not safe:
                    traj = planner.brake(p0, v0, a0)
                    reached = False
                    tp, tv, ta = p0, 0.0, 0.0
                    pp, vv, aa = traj.at_time((nxt - w) * dt)
                    p, v, acc = pp[0], vv[0], aa[0]
            segs.append((w, nxt - w, traj))
            w = nxt
            exact = on_ref and anchor_l[w] and tv == ref_src[1][w] and ta == ref_src[2][w] and tp == ref_l[w]
            if reached and exact:
                caught = True
                break
            aim = ref_l if w >= end or w < chase else guide_l
            k = keep = 0
            if multi_turn and w >= turned:
                if not reached and abs(p - aim[w]) > math.pi:
                    k = round((p - aim[w]) / TWO_PI)
                elif abs(p - ref_l[w]) > LOOK_BEHIND_RAD:
                    # a reference spinning faster than the joint may come round to it sooner on
                    # another turn: then the joint takes that turn and heads for the reference itself,
                    # keeping to it over the samples compared (it may catch the reference only after
                    # the window, where the reference is feasible)
                    k, keep = sooner_turn(p, v, acc, p_ref[w + 1:w + 1 + LOOKAHEAD], dt, vmax, amax, jmax)
            if k:
                shifted = p_ref[w:] + TWO_PI * k
                if shifted.min() >= lo and shifted.max() <= hi:
                    if keep:
                        turned = chase = w + keep
                    p_ref[w:] = shifted
                    guide[w:] += TWO_PI * k
                    out_p[w:] += TWO_PI * k
                    ref_l[w:], guide_l[w:] = p_ref[w:].tolist(), guide[w:].tolist()
                    result.slips.append((w, int(k)))
        ends.append((w, (p_ref[w], v_ref[w], a_ref[w]) if caught else (p, v, acc)))
        replaced[a + 1:w + (0 if caught else 1)] = True
        if a == 0 and start is not None:
            replaced[0] = True
            ends.append((0, start))
        if w > end or not caught:
            result.late.append((a, first_end, w if caught else -1))
        wi += 1
        while wi < len(W) and W[wi][0] < w:
            wi += 1  # overrun by the chain
    idx, sp, sv, sa = evaluate_segments(segs, dt)
    if idx.size:
        out_p[idx], out_v[idx], out_a[idx] = sp, sv, sa
    for k, (pk, vk, ak) in ends:
        out_p[k], out_v[k], out_a[k] = pk, vk, ak
    return result


def stoppable(limits: Limits, p, v, a):
    """(K, 3) bool: joint states (positions p, velocities v, accelerations a (K, 3)) from which the
    fastest stop under the planning limits ends before the stop they move toward, with room to spare
    (a chain starts and ends only on such states, so a chain that must brake from one stays inside).
    The stopping distance: the acceleration toward the motion ramped to 0 at the jerk limit, then a
    jerk-limited brake at the acceleration limit (an upper bound of ruckig's)."""
    pl = planning_limits(limits)
    amax, jmax = pl.acceleration, np.where(np.isfinite(pl.jerk), pl.jerk, 1e12)
    direction = np.where(v != 0.0, np.sign(v), np.sign(a))
    speed = np.abs(v)
    push = np.maximum(a * direction, 0.0)  # acceleration toward the motion
    t1 = push / jmax
    v1 = speed + 0.5 * push * t1
    d = speed * t1 + push * t1 * t1 / 3.0 + v1 * v1 / (2.0 * amax) + v1 * amax / jmax
    room = np.where(direction > 0.0, limits.high - p, np.where(direction < 0.0, p - limits.low, np.inf))
    return d <= STOP_BRAKE_FRACTION * np.maximum(room, 0.0) + (d == 0.0)


def stoppable_start(limits: Limits, p, v, a):
    """The state (p, v, a) (3,) each a chain starts from at sample 0 when the log's first state
    (p, v, a) moves faster than the limits hold, than a move from rest could arrive in, or than the
    joints could stop before a stop or have come from rest without passing one: its rates clipped
    as a chain's targets are (holder) and as an arrival's (transitions.arrival_rates), and slowed
    until it can stop either way (stoppable, forwards and backwards in time)."""
    pl = planning_limits(limits)
    out_v, out_a = np.empty(3), np.empty(3)
    for j in range(3):
        hold = holder(float(pl.velocity[j]), float(pl.acceleration[j]), float(pl.jerk[j]), float(limits.low[j]),
                       float(limits.high[j]))
        out_v[j], out_a[j] = hold(float(v[j]), float(a[j]), float(p[j]))
    out_v, out_a = (np.array(x, dtype=float) for x in arrival_rates(pl, out_v, out_a))
    p = np.array(p, dtype=float)
    for _ in range(100):  # close to a stop the jerk limit, not the acceleration, sets how soon it stops
        # (and run backwards, the state must stop before the stop behind it: a move from rest that
        # ends in it comes from that side without passing the stop)
        slow = ~(stoppable(limits, p[None], out_v[None], out_a[None])[0] &
                 stoppable(limits, p[None], -out_v[None], out_a[None])[0])
        if not slow.any():
            break
        out_v[slow] *= 0.8
        out_a[slow] = 0.0
    return p, out_v, out_a
