"""Making an infeasible joint reference feasible (a step of follow()), one joint at a time, left to
right, on the log's own clock. Where the reference is feasible it is the output, bit for bit. Each
infeasible stretch (and each gap) is a window between two exact reference states: crossed by one
jerk-limited transition per joint where one fits close around it and costs less attitude error,
else followed along a zero-phase guide by a chain of segments (controller.planner.chain).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import numpy as np

from controller.planner.chain import (STOP_SLACK_RAD, JointWindows, SegmentPlanner, chain_joint, evaluate_segments,
                                      next_anchor, stoppable, stoppable_start)
from controller.planner.feasibility import OK, piece_codes, position_jumps
from controller.planner.limits import Limits
from controller.planner.lock_pass import repair_lock_passes
from controller.planner.smoothing import blend_weights, choose_guide, smooth_run, smoothed
from controller.planner.transitions import (ACC_PLANNING_FRACTION, JERK_PLANNING_FRACTION, arrival_rates, planning_limits,
                                           target_rates)
from controller.planner.zero_phase import smooth_reference

__all__ = ["repair_reference", "Repaired", "runs", "make_feasible", "batch_costs"]

DIRECT_REACH = 120  # [samples] a stretch is crossed by one transition when one fits this far around it
JUMP_REACH = 600  # [samples] how far around a discontinuity its transition may reach
DIRECT_MAX_RUN = 30  # [samples] longer stretches (other than a discontinuity) are followed along a guide
DIRECT_MAX_WINDOW = 100  # [samples] and so are those whose transition would be longer than this


# --- every joint: windows, guides, chains --------------------------------------------------------


def batch_costs(batch, sq_errors):
    """What a score returns for `batch` [(candidates, slice)] (candidate repairs, each (m, 3) joints,
    of the slice's m samples of the grid): per item, each candidate's sum of squared errors. The
    terms of the errors come from sq_errors(theta (M, 3), rows (M,)) -> tuple of (M,) arrays, run once
    over every candidate of the batch (the kinematics called once, not per item or candidate)."""
    thetas = [t for cands, _ in batch for t in cands]
    if not thetas:
        return [() for _ in batch]
    rows = np.concatenate([np.arange(sl.start, sl.stop) for cands, sl in batch for _ in cands])
    terms = sq_errors(np.concatenate(thetas), rows)
    ends = np.cumsum([t.shape[0] for t in thetas]).tolist()
    sums = iter([sum(float(np.sum(x[e - t.shape[0]:e])) for x in terms) for t, e in zip(thetas, ends)])
    return [tuple(next(sums) for _ in cands) for cands, _ in batch]


def runs(mask):
    """[(start, stop)) of the True runs of a (n,) bool array."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


@dataclass
class Repaired:
    """The output of repair_reference: p, v, a (K, 3); replaced (K, 3) bool (not the reference);
    slips [(sample, joint, turns)]; late [(window start, window end, caught sample or -1, joint)]."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    replaced: np.ndarray
    slips: list
    late: list


def _direct(limits, pl, th, thd, thdd, s, e, cols, lo, hi, holdable, dt, reach=None):
    """The window (a, b) around the jump at samples s..e-1 of the joints `cols`: the smallest one,
    grown symmetrically from the jump between anchorable samples inside lo..hi, that a single ruckig
    transition per joint from the reference state at a to the one at b fits in its time (inside the
    position limits), between states the limits can hold (`holdable` (K, 3)), at most `reach` samples
    beyond the jump each side (None: the piece). Returns (a, b, the transitions per joint of `cols`, or
    None with the widest tried when none fits). `pl`: planning_limits(limits)."""
    m = 2
    a, b = s, e - 1
    if reach is not None:
        lo, hi = max(lo, s - reach), min(hi, e - 1 + reach)
    ok_idx = np.flatnonzero(holdable[lo:hi + 1][:, cols].all(axis=1)) + lo
    planners = {j: SegmentPlanner(pl.velocity[j], pl.acceleration[j], pl.jerk[j]) for j in cols}
    for _ in range(60):
        a = next_anchor(ok_idx, max(lo, s - m), -1, lo, hi)
        b = next_anchor(ok_idx, min(hi, e - 1 + m), +1, lo, hi)
        T = (b - a) * dt
        miss = 0.0
        trajs = []
        for j in cols:
            vj, aj = float(pl.velocity[j]), float(pl.acceleration[j])
            traj = planners[j].plan(float(th[a, j]), min(max(float(thd[a, j]), -vj), vj), min(max(float(thdd[a, j]), -aj), aj),
                                    float(th[b, j]), float(thd[b, j]), float(thdd[b, j]), T) if T > 0 else None
            if traj is None or planners[j].arrival is not None:  # (not in the state at b: no fit)
                miss = max(miss, dt)
                if traj is None:
                    continue
            ext = traj.position_extrema[0]
            if ext.min < limits.low[j] or ext.max > limits.high[j]:
                miss = max(miss, dt)
            miss = max(miss, traj.duration - T)
            trajs.append(traj)
        if miss <= 1e-9:
            return a, b, trajs
        if a == lo and b == hi:
            break
        m = max(int(m * 1.5) + 1, m + int(math.ceil(0.5 * miss / dt)))
    return a, b, None


def _windows(limits, piece, gap_spans, th, thd, thdd, bad, jump, holdable, anchorable, lock, dt, score=None):
    """Per joint: (JointWindows, guide (K,)) for the infeasible samples `bad` (K, 3), the jumps
    `jump` (K, 3) among them and the gaps; near the lock (`lock` (K,) != 0) the outer and inner
    joints share their stretches and kernels. `score(batch)`, to choose between repairs: for each
    item (candidates, slice) of the list `batch`, the attitude error over that slice of the grid
    (a sum of squares) of each candidate joints theta (m, 3) of the tuple `candidates` (batch_costs);
    the stretches are scored all at once (each one's choice depends only on its own candidates).
    Returns the per-joint list with a stretch whose transition would cross the window of a jump of
    two or more joints guided instead (_assemble), and where that guards any, the list without it;
    without a score, the list without it alone."""
    K = th.shape[0]
    pl = planning_limits(limits)
    vmax = limits.velocity
    amax = limits.acceleration * ACC_PLANNING_FRACTION
    jmax = limits.jerk * JERK_PLANNING_FRACTION
    idx = np.flatnonzero(piece >= 0)
    bounds = {}
    for p in np.unique(piece[idx]):
        sel = idx[piece[idx] == p]
        bounds[int(p)] = (int(sel[0]), int(sel[-1]))
    direct = [[], [], []]  # per joint: (a, b)
    choices = []  # per stretch, in order: (cols, (a, b), (ga, gb, radius), whether direct, None: scored at `batch`[i], i)
    batch = []  # the candidates to score: (transitions, guide), slice
    to_sample = []  # (candidate, its first sample, joint, segment) of the transitions in `batch`
    swings = [[], [], []]  # per joint: the windows of its jumps where another joint jumps too
    coupled = (bad[:, 0] | bad[:, 2]) & (lock != 0)
    none = np.zeros(K, dtype=bool)
    units = [([0, 2], coupled)] + [([j], bad[:, j] & ~(coupled if j != 1 else none)) for j in range(3)]
    for cols, mask in units:
        # where all of `cols` may anchor, over the whole grid (found once; _next_anchor clamps to a piece)
        ok_all = np.flatnonzero(anchorable[:, cols].all(axis=1))
        for s, e in runs(mask & (piece >= 0)):
            lo, hi = bounds[int(piece[s])]
            e = min(e, hi + 1)
            # Either one transition per joint across the stretch, as short as fits, or a chain along
            # a guide: whichever costs less attitude error (score), a discontinuity always the former.
            is_jump = bool(jump[s:e][:, cols].any())
            a, b, trajs = _direct(limits, pl, th, thd, thdd, s, e, cols, lo, hi, holdable, dt,
                                  JUMP_REACH if is_jump else DIRECT_REACH)
            if is_jump:
                together = bool((jump[s:e].sum(axis=1) >= 2).any())
                for j in cols:
                    direct[j].append((a, b))
                    if together:
                        swings[j].append((a, b))
                continue
            ga, gb, radius = choose_guide(th[:, cols], s, e - 1, lo, hi, dt, vmax[cols], amax[cols], jmax[cols])
            ga, gb = next_anchor(ok_all, ga, -1, lo, hi), next_anchor(ok_all, gb, +1, lo, hi)
            if trajs is not None and score is not None:
                u0, u1 = min(a, ga), max(b, gb)
                cand = th[u0:u1 + 1].copy()
                if b - a > 1:  # sampled below, all candidates' transitions at once
                    for j, traj in zip(cols, trajs):
                        to_sample.append((cand, u0, j, (a, b - a - 1, traj)))
                with_guide = th[u0:u1 + 1].copy()
                with_guide[ga - u0:gb - u0 + 1][:, cols] = smooth_run(th[:, cols], ga, gb, radius, lo, hi)
                choices.append((cols, (a, b), (ga, gb, radius), None, len(batch)))
                batch.append(((cand, with_guide), slice(u0, u1 + 1)))
            else:
                choices.append((cols, (a, b), (ga, gb, radius), trajs is not None and b - a <= DIRECT_MAX_WINDOW, -1))
    if to_sample:  # each candidate transition's samples a+1 .. b-1 into its candidate
        idx, sp, _, _ = evaluate_segments([seg for *_, seg in to_sample], dt)
        start = 0
        for cand, u0, j, (_, n, _) in to_sample:
            cand[idx[start:start + n] - u0, j] = sp[start:start + n]
            start += n
    costs = score(batch) if batch else []
    decided = []  # per stretch: (cols, transition, guide, use_direct, whether a jump's window guards it)
    for cols, transition, guided_by, use_direct, i in choices:
        if use_direct is None:  # the transitions where they cost no more than the guide
            use_direct = costs[i][0] <= costs[i][1]
        a, b = transition
        decided.append((cols, transition, guided_by, use_direct,
                        use_direct and any(a <= sb and sa <= b for j in cols for sa, sb in swings[j])))
    assemble = partial(_assemble, th, piece, bounds, gap_spans, holdable, direct, decided)
    if score is None:  # nothing to choose between the two with: the stretches as decided
        return [assemble(False)]
    return [assemble(True)] + ([assemble(False)] if any(x[4] for x in decided) else [])


def _assemble(th, piece, bounds, gap_spans, holdable, direct, decided, guard):
    """_windows' per-joint list from the jumps' transitions `direct` (per joint) and the stretches
    `decided`, each crossed by its transition or followed along its guide; with `guard`, not by
    its transition across the window of a jump of two or more joints at once (a branch switch),
    where the two transitions would both give way to the chain following the reference, which
    swings the joints one after the other, as late as their limits make them (see
    repair_reference)."""
    direct = [list(d) for d in direct]
    guided = [[], [], []]
    for cols, transition, guided_by, use_direct, guarded in decided:
        for j in cols:
            if use_direct and not (guard and guarded):
                direct[j].append(transition)
            else:
                guided[j].append(guided_by)
    out = []
    for j in range(3):
        guide = th[:, j].copy()
        # each stretch blends its own kernel in over what is there (narrow kernels first), so
        # overlapping stretches keep their own smoothing and the guide stays smooth
        for a, b, radius in sorted(guided[j], key=lambda x: x[2]):
            lo, hi = bounds[int(piece[a])]
            beta = blend_weights(b - a + 1, radius)
            guide[a:b + 1] += beta * (smoothed(th[:, j], a, b, radius, lo, hi) - guide[a:b + 1])
        merged = [(a, b, 0) for a, b, _ in guided[j]]
        # a chain across a gap starts where the joint can still stop before its stops: the last
        # such reference state of the piece before the gap (a log that runs at a stop just as its
        # capture is lost leaves the joint moving toward it faster than it could stop there)
        for before, _ in gap_spans:
            if not holdable[before, j]:
                lo, _ = bounds[int(piece[before])]
                ok = np.flatnonzero(holdable[lo:before + 1, j]) + lo
                merged.append((int(ok[-1]) if ok.size else lo, before, 0))
        # overlapping transitions are not one long transition: where they overlap (or cross a gap)
        # the chain follows the reference through them instead
        spans = sorted([(a, b, False) for a, b in direct[j]] + [(a, b, True) for a, b in gap_spans])
        jumps = []
        reach = -1  # the furthest end of the spans before k (sorted by start: one sweep, not all pairs)
        for k, (a, b, is_gap) in enumerate(spans):
            clash = reach >= a or (k + 1 < len(spans) and spans[k + 1][0] <= b)
            if is_gap or not clash:
                jumps.append((a, b))
            reach = max(reach, b)
        windows = []
        for a, b in sorted([(a, b) for a, b, _ in merged] + [(a, b) for a, b, _ in spans]):
            if windows and a <= windows[-1][1]:
                windows[-1] = (windows[-1][0], max(windows[-1][1], b))
            else:
                windows.append((a, b))
        out.append((JointWindows(windows, jumps), guide))
    return out


def repair_reference(limits: Limits, piece, gap_spans, th, thd, thdd, bad, jump, holdable, anchorable, lock, dt,
                     multi_turn, start_state=None, score=None) -> Repaired:
    """The feasible output for the joint reference th, thd, thdd (K, 3) on the grid (spacing dt s):
    the reference where it is feasible, and, per joint, the chain through each window of `bad`
    (K, 3) samples (`jump` (K, 3): those where the reference jumps, crossed by one transition
    each) and each gap (`gap_spans` [(before, after)] samples; `piece` (K,) the gap-free
    piece of each sample, -1 in gaps). `holdable` (K, 3): reference states inside the rate limits;
    `anchorable` (K, 3): feasible ones, where a chain may end; `lock`
    (K,) as smoothing.lock_side; `multi_turn` (3,) bool: joints that may slip whole turns;
    `start_state` (p, v, a) (3,) each: the state at sample 0 where sample 0 is bad; `score` as in
    _windows. Where _windows' guard turned a stretch to its guide (for the sake of a jump of two or
    more joints crossed by one transition each) the repair is made without the guard too, and each
    stretch keeps the one that misses the log less: on generated camera logs the guard halves the
    error of some branch switches and adds a tenth to others'."""
    variants = _windows(limits, piece, gap_spans, th, thd, thdd, bad, jump, holdable, anchorable, lock, dt, score)
    reps = [Repaired(th.copy(), thd.copy(), thdd.copy(), np.zeros(th.shape, dtype=bool), [], []) for _ in variants]
    for j in range(3):
        st = None if start_state is None or not bad[0, j] else tuple(float(x[j]) for x in start_state)
        res = None
        for n, (rep, per_joint) in enumerate(zip(reps, variants)):
            windows, guide = per_joint[j]
            if n == 0 or windows != variants[0][j][0] or not np.array_equal(guide, variants[0][j][1]):
                res = chain_joint(limits, j, th[:, j], thd[:, j], thdd[:, j], guide, anchorable[:, j], windows, dt,
                                  bool(multi_turn[j]), st)  # (a joint the guard leaves as it is: chained once)
            rep.p[:, j], rep.v[:, j], rep.a[:, j], rep.replaced[:, j] = res.p, res.v, res.a, res.replaced
            rep.slips += [(k, j, n_) for k, n_ in res.slips]
            rep.late += [(a, b, c, j) for a, b, c in res.late]
    if len(reps) > 1:  # the guard is not always the better: made both ways, kept where it is
        return _better_per_stretch(reps[0], reps[1], score)
    return reps[0]


def _better_per_stretch(one: Repaired, other: Repaired, score) -> Repaired:
    """Two repairs of the same reference, spliced: in each stretch where either replaces the
    reference (both are the reference, state for state, on either side of it) the one whose attitude
    error is the smaller (`score` as in _windows), ties to `one`. Where the two slip whole turns
    differently (a slip shifts all that follows of a multi-turn joint, replaced or not) the one
    whose error is the smaller from their first difference to the end is kept whole."""
    if one.slips != other.slips:
        d = np.flatnonzero((one.p != other.p).any(axis=1))
        if not d.size:
            return one
        c_one, c_other = score([((one.p[d[0]:], other.p[d[0]:]), slice(int(d[0]), one.p.shape[0]))])[0]
        return other if c_other < c_one else one
    differ = [(a, b) for a, b in runs((one.replaced | other.replaced).any(axis=1))
              if not np.array_equal(one.p[a:b], other.p[a:b])]
    if not differ:
        return one
    costs = score([((one.p[a:b], other.p[a:b]), slice(a, b)) for a, b in differ])
    out = Repaired(one.p.copy(), one.v.copy(), one.a.copy(), one.replaced.copy(), [], [])
    taken = np.zeros(one.p.shape[0], dtype=bool)
    for (a, b), (c_one, c_other) in zip(differ, costs):
        if c_other < c_one:
            taken[a:b] = True
            for x in ("p", "v", "a", "replaced"):
                getattr(out, x)[a:b] = getattr(other, x)[a:b]
    out.slips = list(one.slips)  # (the same as other's: checked above)

    def inside(late):  # a late window's first sample after its start (an exact state both share)
        return taken[min(late[0] + 1, taken.shape[0] - 1)]
    out.late = [x for x in one.late if not inside(x)] + [x for x in other.late if inside(x)]
    return out


def _anchors(limits: Limits, code, sp, sv, sa, valid):
    """(holdable, anchorable, bad) (K, 3) bool of the reference sp, sv, sa with feasibility `code`:
    states inside the rate limits that can still stop before their stops; those of them that are
    feasible, where a window may start or end; the infeasible samples (`valid` (K, 1): in a piece)."""
    tv, ta = target_rates(planning_limits(limits), sv, sa)
    holdable = (tv == sv) & (ta == sa) & stoppable(limits, sp, sv, sa)
    return holdable, (code == OK) & holdable & valid, (code != OK) & valid


def _arrivable(limits: Limits, sp, sv, sa):
    """(3,) bool: the joints whose state at sample 0 (of sp, sv, sa (K, 3)) a move from rest can
    arrive in (transitions.arrival_rates), from a side that does not pass a stop (run backwards in
    time it stops before the stop behind it: chain.stoppable with the velocity reversed): a move
    from rest to the log's start ends in it, where the plan goes on from it."""
    tv, ta = arrival_rates(planning_limits(limits), sv[0], sa[0])
    return (tv == sv[0]) & (ta == sa[0]) & stoppable(limits, sp[:1], -sv[:1], sa[:1])[0]


def _first_ok(limits: Limits, holdable, sp, sv, sa):
    """(3,) bool: the joints whose state at sample 0 can be held (`holdable` (K, 3)) and arrived in
    (_arrivable)."""
    return holdable[0] & _arrivable(limits, sp, sv, sa)


def make_feasible(limits: Limits, piece, gap_spans, th, thd, thdd, code, lock, dt, multi_turn, score=None) -> Repaired:
    """The whole step: the reference th, thd, thdd (K, 3) with its feasibility `code` (K, 3) under
    `limits`, smoothed where a rate limit breaks (zero_phase.smooth_reference; near the lock,
    `lock` (K,) != 0, the outer and inner joints alike), repaired as a pair where a pass near the
    lock is still infeasible (lock_pass), then chained through what is left, each jump and each gap
    (repair_reference; `score` as there). `replaced` counts smoothed and pair-repaired samples too."""
    valid = (piece >= 0)[:, None]
    K = th.shape[0]
    if not gap_spans and not ((code != OK) & valid).any():
        if _arrivable(limits, th, thd, thdd).all():  # feasible: the reference itself
            return Repaired(th.copy(), thd.copy(), thdd.copy(), np.zeros((K, 3), dtype=bool), [], [])
    sp, sv, sa, smoothed = smooth_reference(limits, piece, th, thd, thdd, code, lock != 0, dt)
    # a joint on its stop (where the projection holds it) does not move on past it
    on_stop = valid & ((sp <= limits.low + STOP_SLACK_RAD) | (sp >= limits.high - STOP_SLACK_RAD))
    outward = on_stop & (np.where(sp <= limits.low + STOP_SLACK_RAD, -sv, sv) > 0.0)
    if outward.any():
        sv, sa = np.where(outward, 0.0, sv), np.where(outward, 0.0, sa)
        smoothed = smoothed | outward
    if smoothed.any():
        code = piece_codes(limits, piece, sp, sv, sa, dt)
    holdable, anchorable, bad = _anchors(limits, code, sp, sv, sa, valid)
    start_state = None
    first = _first_ok(limits, holdable, sp, sv, sa)
    if not first.all():  # the first sample moves faster than the limits hold or a move can arrive: start clipped
        bad[0] |= ~first
        anchorable[0] = False
        start_state = stoppable_start(limits, sp[0], sv[0], sa[0])
    fixed = np.zeros(th.shape, dtype=bool)
    if (bad[:, [0, 2]].any(axis=1) & (lock != 0)).any():
        sp, sv, sa, pair = repair_lock_passes(limits, sp, sv, sa, bad, anchorable, lock, dt)
        if pair.any():
            fixed[pair, 0] = fixed[pair, 2] = True
            code = piece_codes(limits, piece, sp, sv, sa, dt)
            holdable, anchorable, bad = _anchors(limits, code, sp, sv, sa, valid)
            if start_state is not None:
                bad[0] |= ~_first_ok(limits, holdable, sp, sv, sa)
                anchorable[0] = False
    # a step the velocities do not explain, away from the lock, is a discontinuity of the reference
    # (an unwind, a branch switch): crossed by one transition; near the lock it is a fast flip of t1, t3
    jump = bad & position_jumps(sp, sv, dt) & valid & (lock == 0)[:, None]
    rep = repair_reference(limits, piece, gap_spans, sp, sv, sa, bad, jump, holdable, anchorable, lock, dt, multi_turn,
                           start_state, score)
    rep.replaced |= smoothed | fixed
    return rep
