"""How fast a log can be played exactly (a step of follow()): the largest playback speed s (at most a
cap, 1 = the log's own pace) at which the plan follows every sample within EXACT_TOLERANCE_DEG,
gaps aside.

Playing a fixed path at speed s multiplies its joint velocities by s, accelerations by s^2 and jerks
by s^3; the attitudes, the stops and the lock do not change. So playing at speed s under the limits
(V, A, J) is the same problem as playing at the log's pace under (V / s, A / s^2, J / s^3), on the
same reference: each sample has a speed at which it stops being feasible (its velocity, acceleration
and interpolated jerk against the limits), and above it the plan departs from the log by whatever
the repair of that stretch costs. The search takes the most binding stretch first, finds by
bisection the speed at which repairing it (repair.repair_reference on that stretch alone, under the
scaled limits) first costs more than the tolerance, and goes on with the next stretch that binds
below the best speed found, until none does. Unreachable attitudes, unwinds and the lock do not
scale: where they cost more than the tolerance no speed is exact (0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.planner.feasibility import (BIG_JUMP_RAD, JUMP, JUMP_TOLERANCE_RAD, OK, POSITION, VELOCITY,
                                            inner_limits)
from controller.planner.feasibility import piece_codes
from controller.planner.joint_trajectory import hermite_eval, peak_interval_jerk
from controller.planner.limits import Limits
from controller.planner.repair import batch_costs, make_feasible, runs
from controller.planner.smoothing import COUPLE_MARGIN_DEG, RADII, lock_side
from controller.planner.transitions import RATE_MARGIN
from controller.rotation import angle_between, slerp

__all__ = ["max_exact_speed", "confirmed", "ExactSpeed", "binding_speeds", "EXACT_TOLERANCE_DEG", "MIN_SPEED"]

EXACT_TOLERANCE_DEG = 0.05  # [deg] "followed exactly": every sample within this of the log
SEARCH_FRACTION = 0.8  # the search counts a stretch as within tolerance at this fraction of it
MIN_SPEED = 0.01  # slower than this counts as no speed at all
BISECTION_STEPS = 9  # geometric bisection steps per stretch
PAD = 2 * RADII[-1] + 8  # [samples] of reference each side of a stretch its repair may use
VERIFY_STEPS = 8  # times the found speed may be backed off when a binding stretch misses as played
VERIFY_BACKOFF = 0.97
PLANNABLE_STEP = 1.5  # factor by which the slowest speed tried rises while ruckig cannot plan it
VERIFY_STRETCHES = 6  # the most binding stretches near the found speed are checked as played
# The found speed is then confirmed by the whole plan of the log played at it, where that plan has
# at most this many samples on the control grid (a log played far slower than its pace is long)
CONFIRM_MAX_SAMPLES = 200_000
CONFIRM_BACKOFFS = (0.97, 0.97, 0.97, 0.97, 0.9, 0.9, 0.8, 0.8)  # factors by which it backs off while it misses


@dataclass
class ExactSpeed:
    """The largest exact playback speed and what bounds it (a phrase for people)."""

    speed: float
    reason: str


def binding_speeds(limits, th, thd, thdd, code, piece, dt) -> np.ndarray:
    """(K, 3): per sample and joint, the playback speed above which the reference (th, thd, thdd
    (K, 3) on the grid of spacing dt) breaks a rate limit there (inf: never); 0 where no speed
    helps (a jump, a non-finite rate or a stop: `code` JUMP or POSITION). Per gap-free piece
    (`piece` (K,), -1 in gaps, where the speed is inf)."""
    K = th.shape[0]
    fin_v = np.where(np.isfinite(thd), np.abs(thd), 0.0)
    fin_a = np.where(np.isfinite(thdd), np.abs(thdd), 0.0)
    with np.errstate(divide="ignore", over="ignore"):
        s = np.minimum(RATE_MARGIN * limits.velocity / fin_v, np.sqrt(RATE_MARGIN * limits.acceleration / fin_a))
    jerk = np.zeros((K, 3))
    for s0, e0 in runs(piece >= 0):
        for p in np.unique(piece[s0:e0]):
            sel = np.flatnonzero(piece[s0:e0] == p) + s0
            a, b = sel[0], sel[-1] + 1
            if b - a > 1:
                jk = peak_interval_jerk(th[a:b], np.where(np.isfinite(thd[a:b]), thd[a:b], 0.0),
                                        np.where(np.isfinite(thdd[a:b]), thdd[a:b], 0.0), dt)
                jerk[a:b - 1] = np.maximum(jerk[a:b - 1], jk)
                jerk[a + 1:b] = np.maximum(jerk[a + 1:b], jk)
    with np.errstate(divide="ignore", over="ignore"):
        s = np.minimum(s, np.cbrt(RATE_MARGIN * limits.jerk / jerk))
    # a small unexplained step is the grid's own trapezoid error on fast motion (it falls as speed^3);
    # a big one (a whole turn, a branch switch), a non-finite rate or a stop does not scale
    v = np.where(np.isfinite(thd), thd, 0.0)
    step = np.zeros((K, 3))
    step[1:] = np.abs(np.diff(th, axis=0) - 0.5 * dt * (v[1:] + v[:-1]))
    small = (code == JUMP) & (step < BIG_JUMP_RAD) & np.isfinite(thd) & np.isfinite(thdd)
    with np.errstate(divide="ignore", over="ignore"):
        s = np.where(small, np.minimum(s, np.cbrt(JUMP_TOLERANCE_RAD / np.maximum(step, 1e-300))), s)
    s[((code == JUMP) & ~small) | (code == POSITION)] = 0.0
    s[piece < 0] = np.inf
    return s


def _scaled(limits: Limits, speed: float) -> Limits:
    return Limits(limits.position, limits.velocity / speed, limits.acceleration / speed ** 2, limits.jerk / speed ** 3)


def _attitude_score(gimbal, q_ref):
    """A repair's score (repair.batch_costs): each candidate's sum of squared attitude errors
    [rad^2] against q_ref (K, 4) (a function returning it: the rows of the grid it is asked for)."""
    def sq_errors(theta, rows):
        return (angle_between(gimbal.forward(theta), q_ref()[rows]) ** 2,)
    return lambda batch: batch_costs(batch, sq_errors)


class _Stretch:
    """The plan's error over a slice of the log at a playback speed (the repair of that slice under
    the scaled limits)."""

    def __init__(self, planner, ref, th, thd, thdd, sk, code, lock, multi_turn):
        self.planner, self.ref, self.th, self.thd, self.thdd, self.sk = planner, ref, th, thd, thdd, sk
        self.code, self.lock = code, lock
        gimbal, q_ref = planner.gimbal, ref.q

        # the slice's own attitude error of each candidate repair
        self.score = _attitude_score(gimbal, lambda: q_ref[self.offset:])
        self.offset = 0
        self.multi_turn = multi_turn
        self.gaps = [(g.before, g.after) for g in ref.gaps]
        self.dt = 1.0 / planner.rate_hz

    def region(self, k: int, speed: float):
        """[a, b) slice around sample k: the run of samples binding below `speed`, padded."""
        K = self.th.shape[0]
        mask = (self.sk < speed).any(axis=1)
        for s, e in runs(mask):
            if s <= k < e:
                return max(0, s - PAD), min(K, e + PAD)
        return max(0, k - PAD), min(K, k + PAD + 1)

    def gap_region(self, before: int, after: int, speed: float):
        """[a, b) slice holding the gap between samples `before` and `after` whole (its bridge and
        what it joins), padded, with the stretches binding below `speed` on either side."""
        K = self.th.shape[0]
        a0, _ = self.region(before, speed)
        _, b0 = self.region(after, speed)
        return max(0, min(a0, before - PAD)), min(K, max(b0, after + PAD + 1))

    def error(self, k: int, speed: float, span=None) -> float:
        """Max attitude error [deg] outside gaps of the plan over the region of k at `speed` (or
        over the slice `span` (a, b))."""
        a, b = self.region(k, speed) if span is None else span
        lim = _scaled(inner_limits(self.planner.limits), speed)
        sl = slice(a, b)
        piece = self.ref.piece[sl]
        code = np.where(self.sk[sl] < speed, self.code[sl], OK).astype(np.int8)
        code[(self.sk[sl] < speed) & (code == OK)] = VELOCITY  # a rate limit of the scaled limits
        gaps = [(s - a, e - a) for s, e in self.gaps if s >= a and e < b]  # a gap cut by the slice stays as it is
        self.offset = a
        try:
            out = make_feasible(lim, piece, gaps, self.th[sl], self.thd[sl], self.thdd[sl], code, self.lock[sl],
                                self.dt, self.multi_turn, self.score)
        except ValueError:  # limits so wide (a very slow speed) that ruckig cannot plan with them
            return float("inf")
        q = self.planner.gimbal.forward(out.p)
        err = np.degrees(angle_between(q, self.ref.q[sl]))
        err[piece < 0] = 0.0
        return float(err.max()) if err.size else 0.0


    def played_error(self, k: int, speed: float) -> float:
        """The same as `error`, but the region resampled as it plays at `speed` (the reference's
        quintic interpolation at path times s k dt, its rates scaled by s and s^2) and planned under
        the rig's own limits: what the plan at that speed does there (a region with a gap: `error`)."""
        a, b = self.region(k, speed)
        if np.any(self.ref.piece[a:b] < 0) or b - a < 4:
            return self.error(k, speed)
        t0, t1 = self.ref.t[a], self.ref.t[b - 1]
        n = int(np.floor((t1 - t0) / (speed * self.dt) + 1e-9)) + 1
        tau = t0 + speed * self.dt * np.arange(n)
        sl = slice(a, b)
        p, d1, d2 = hermite_eval(self.ref.t[sl], self.th[sl], self.thd[sl], self.thdd[sl], tau, derivatives=2)
        v, acc = speed * d1, speed * speed * d2
        lim = inner_limits(self.planner.limits)
        piece = np.zeros(n, dtype=np.int64)
        code = piece_codes(lim, piece, p, v, acc, self.dt)
        lock = lock_side(self.planner.gimbal, p, COUPLE_MARGIN_DEG)
        i = np.clip(np.searchsorted(self.ref.t[sl], tau, side="right") - 1, 0, b - a - 2)
        q_ref = slerp(self.ref.q[a + i], self.ref.q[a + i + 1], (tau - self.ref.t[a + i]) / self.dt)
        gimbal = self.planner.gimbal

        try:
            out = make_feasible(lim, piece, [], p, v, acc, code, lock, self.dt, self.multi_turn,
                                _attitude_score(gimbal, lambda: q_ref))
        except ValueError:
            return float("inf")
        return float(np.degrees(angle_between(gimbal.forward(out.p), q_ref)).max())


def _plannable(error, lo: float, hi: float) -> float:
    """The lowest speed from `lo` up (by factors of PLANNABLE_STEP, below `hi`) at which `error(speed)`
    is finite: at very slow speeds the scaled limits grow so wide that ruckig cannot plan with them
    (error inf), which says nothing about whether the stretch fits."""
    s = lo
    while not np.isfinite(error(s)) and s * PLANNABLE_STEP < hi:
        s *= PLANNABLE_STEP
    return s


def max_exact_speed(planner, ref, th, thd, thdd, code, lock, projected, multi_turn, cap: float = 1.0,
                    plan_error_deg: float | None = None, plan_errors_deg=None) -> ExactSpeed:
    """The largest playback speed in [0, cap] (relative to the log's times) at which the plan of the
    reference (GridReference `ref`; th, thd, thdd (K, 3); its feasibility `code`; `projected` (K,)
    samples moved to the nearest reachable attitude) follows the log within EXACT_TOLERANCE_DEG, gaps
    aside (see the module docstring). `plan_error_deg`: the plan's own max error at the log's pace
    (speed 1), when known, and `plan_errors_deg` (K,) its error per sample of the grid: where the
    plan misses by more than the tolerance around a gap, its bridge is taken to miss at the log's pace
    without re-planning that (often long) slice. `lock` (K,) and `multi_turn` (3,) bool as in
    repair.make_feasible."""
    tol = SEARCH_FRACTION * EXACT_TOLERANCE_DEG
    names = planner.gimbal.names
    if projected.any():
        miss = np.degrees(angle_between(planner.gimbal.forward(th[projected]), ref.q[projected]))
        if miss.max() > tol:
            k = int(np.flatnonzero(projected)[int(np.argmax(miss))])
            return ExactSpeed(0.0, f"attitudes outside the rig's reach, up to {miss.max():.2f}° at log time {ref.t[k]:.3f} s")
    if cap <= 1.0 and plan_error_deg is not None and plan_error_deg <= EXACT_TOLERANCE_DEG and not ref.gaps:
        return ExactSpeed(cap, "the plan follows the whole log within the tolerance")
    dt = 1.0 / planner.rate_hz
    sk = binding_speeds(inner_limits(planner.limits), th, thd, thdd, code, ref.piece, dt)
    stretch = _Stretch(planner, ref, th, thd, thdd, sk, code, lock, multi_turn)
    gap_speed = []
    for g in ref.gaps:  # a gap's bridge binds where it no longer fits the gap's time
        k = g.before

        def gap_error(speed):  # the whole gap in the slice, however long it is
            return stretch.error(k, speed, stretch.gap_region(g.before, g.after, speed))
        lo_s, hi_s = MIN_SPEED, cap
        known_miss = False
        if cap == 1.0 and plan_errors_deg is not None:  # the plan itself misses here at the log's pace
            a, b = stretch.gap_region(g.before, g.after, cap)
            seen = np.where(ref.piece[a:b] >= 0, plan_errors_deg[a:b], 0.0)
            known_miss = seen.size > 0 and float(seen.max()) > EXACT_TOLERANCE_DEG
        if not known_miss and gap_error(hi_s) <= tol:
            continue
        lo_s = _plannable(gap_error, lo_s, hi_s)
        if gap_error(lo_s) > tol:
            return ExactSpeed(0.0, f"the gap at log time {g.t_start:.3f} s cannot be bridged within the tolerance")
        for _ in range(BISECTION_STEPS):
            mid = np.sqrt(lo_s * hi_s)
            lo_s, hi_s = (mid, hi_s) if gap_error(mid) <= tol else (lo_s, mid)
        gap_speed.append((lo_s, k, f"the bridge over the gap at log time {g.t_start:.3f} s"))
    best, reason = cap, "nothing binds up to the cap"
    if cap <= 1.0 and plan_error_deg is not None and plan_error_deg <= tol and not gap_speed:
        return ExactSpeed(cap, "the plan follows the whole log within the tolerance")
    for s_gap, _, why in gap_speed:
        if s_gap < best:
            best, reason = s_gap, why
    flat = sk.min(axis=1)
    done = np.zeros(flat.shape[0], dtype=bool)
    binding = []
    while True:
        cand = np.where(done, np.inf, flat)
        k = int(np.argmin(cand))
        if not cand[k] < best:
            break
        lo_s = max(float(cand[k]), MIN_SPEED)
        a, b = stretch.region(k, best)
        # the plan itself (speed 1) is known to miss: the most binding stretch is taken to miss at
        # the cap without re-planning a stretch that long
        known_miss = best == cap == 1.0 and plan_error_deg is not None and plan_error_deg > tol and b - a > 4 * PAD
        if known_miss or stretch.error(k, best) > tol:
            lo_s = _plannable(lambda sp: stretch.error(k, sp), lo_s, best)
            if stretch.error(k, lo_s) > tol:
                j = int(np.argmin(sk[k]))
                kind = "a jump it cannot make (an unwind or the lock)" if sk[k, j] == 0 else "its rate limits"
                return ExactSpeed(0.0, f"joint '{names[j]}' at log time {ref.t[k]:.3f} s: {kind}")
            hi_s = best
            for _ in range(BISECTION_STEPS):
                mid = np.sqrt(lo_s * hi_s)
                lo_s, hi_s = (mid, hi_s) if stretch.error(k, mid) <= tol else (lo_s, mid)
            j = int(np.argmin(sk[k]))
            best = lo_s
            reason = f"joint '{names[j]}' near log time {ref.t[k]:.3f} s"
            a, b = stretch.region(k, best)
        done[a:b] = True
        done[k] = True
        binding.append(k)
    # The search ran on the log's own grid; check the stretches it found binding as they play at
    # that speed, and back off a little while one of them misses (the grids differ by round-off)
    for _ in range(VERIFY_STEPS):
        if best < MIN_SPEED:
            break
        reps = sorted(((float(flat[s0:e0].min()), s0 + int(np.argmin(flat[s0:e0])))
                       for s0, e0 in runs(flat < best / VERIFY_BACKOFF)))[:VERIFY_STRETCHES]
        if not any(stretch.played_error(k, best) > tol for _, k in reps):
            break
        best *= VERIFY_BACKOFF
    return ExactSpeed(float(best) if best >= MIN_SPEED else 0.0, reason)


def confirmed(found: ExactSpeed, played_error, played_samples) -> ExactSpeed:
    """`found` (max_exact_speed's answer) confirmed as the log plays: played_error(speed) is the max
    error [deg] outside gaps of the whole plan of the log played at that speed, and
    played_samples(speed) the number of control samples of that plan. While the plan at the speed
    misses the tolerance the speed backs off (CONFIRM_BACKOFFS): near where a limit starts to bind the
    error may step up at once (a stretch smoothed or chained as soon as it breaks a limit by a
    hair), so a search whose grid differs from the played one by round-off can land just past the
    step. A plan longer than CONFIRM_MAX_SAMPLES is not run (the search's own check of its binding
    stretches as played stands); a speed no back-off confirms is given with that said."""
    speed = found.speed
    for backoff in CONFIRM_BACKOFFS + (None,):
        if speed < MIN_SPEED:
            return ExactSpeed(0.0, f"{found.reason}; no slower speed down to {MIN_SPEED} is followed within "
                                   f"{EXACT_TOLERANCE_DEG}° as played")
        if played_samples(speed) > CONFIRM_MAX_SAMPLES or played_error(speed) <= EXACT_TOLERANCE_DEG:
            return ExactSpeed(speed, found.reason if speed == found.speed else f"{found.reason}, backed off as played")
        if backoff is None:
            return ExactSpeed(speed, f"{found.reason}; not confirmed as played")
        speed *= backoff
