"""Branch and whole-turn choice over a whole log (a step of follow()): dynamic programming over 0.1 s
blocks of the tracked inverse branches, across the log's gaps, picks per block the branch and the
whole-turn offset of every joint. Costs are squared attitude error times duration [rad^2 s]: a block
whose joints leave their stops costs the miss (the attitude error of clamping it, an upper bound),
a change of state (an unwind or a branch switch) costs the error while it is made, except for the
part that fits inside a gap, and a joint that can turn a whole turn pays to stay at or near its
stop, so it unwinds early and where cheapest instead of resting on its stop. A joint whose range
spans many turns never unwinds: it has one whole-turn offset for the whole log. A joint with less
than a turn of range (a camera gimbal's roll and tilt) has one value per attitude and branch: its
angle taken modulo a turn into its range, or nearest to it (its miss is that wrapped distance)."""
from __future__ import annotations

import numpy as np

__all__ = ["choose_states", "BLOCK_S", "MULTI_TURN_SPAN_RAD"]

BLOCK_S = 0.1  # [s] DP block length
TWO_PI = 2.0 * np.pi
MULTI_TURN_SPAN_RAD = 4 * TWO_PI  # a joint with a wider range never unwinds
MOVE_ERROR_RAD2 = np.pi ** 2 / 3  # mean squared attitude error while a joint turns back a whole turn
SWITCH_COST = 0.5  # [rad^2 s] per change of state inside a piece (no chattering)
# A joint that can turn a whole turn (a cable-wrapped yaw) is not left at its stop where a turn back
# avoids it: its miss costs this many times the error, and its stop's zone costs PROXIMITY_COST per
# second at the stop (about what unwinding costs every few seconds), so it unwinds early.
STOP_WEIGHT = 1000.0
PROXIMITY_COST = 1.0  # [rad^2] per second at a stop, falling off quadratically over the zone
MAX_TURN_CANDIDATES = 16  # whole-turn offsets considered per branch and joint
LEAD_IN_WEIGHT = 0.1  # the lead-in adds time, not error: its duration counts this much


def _move_time(delta, limits):
    """Time [s] (...) to move every joint by |delta| (..., 3) rad: the slowest joint's trapezoid."""
    v, a = limits.velocity, limits.acceleration
    cruise = np.abs(delta) / v + v / a
    ramp = 2.0 * np.sqrt(np.abs(delta) / a)
    t = np.where(np.abs(delta) * a > v * v, cruise, ramp)
    return np.where(np.abs(delta) > 0, t, 0.0).max(axis=-1)


def choose_states(limits, rate_hz: float, fam, valid, piece, start_theta=None):
    """The branch and whole-turn offsets of every joint, sample by sample, for the tracked branch
    paths fam (K, 2, 3) rad of a log on the control grid (NaN where `valid` (K,) is False, i.e. in
    gaps; `piece` (K,) the gap-free piece of each sample). `start_theta` (3,) rad or None.
    Returns (branch (K,) int, offset (K, 3) rad whole turns, changes: list of (sample, branch changed,
    turns per joint) where the state changes inside a piece or across a gap)."""
    lo, hi = limits.low, limits.high
    span = hi - lo
    zone = np.minimum(np.pi / 4, 0.25 * span)
    D = max(1, int(round(BLOCK_S * rate_hz)))
    dt = 1.0 / rate_hz
    K = fam.shape[0]
    # Blocks: runs of at most D samples inside one piece.
    blocks = []  # (start, stop, piece)
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return np.zeros(K, dtype=np.int64), np.zeros((K, 3)), []
    starts = idx[np.concatenate(([True], (np.diff(idx) > 1) | (np.diff(piece[idx]) != 0)))]
    stops = idx[np.concatenate(((np.diff(idx) > 1) | (np.diff(piece[idx]) != 0), [True]))] + 1
    for s0, s1 in zip(starts, stops):
        for b0 in range(s0, s1, D):
            blocks.append((b0, min(s1, b0 + D)))
    B = len(blocks)
    starts_b = np.array([b[0] for b in blocks])
    stops_b = np.array([b[1] for b in blocks])
    # per block min and max of both paths: reduceat over the samples of the blocks, packed
    packed = fam[idx].reshape(-1, 6)  # the blocks tile the valid samples idx in order
    offsets = np.searchsorted(idx, starts_b)
    bmin = np.minimum.reduceat(packed, offsets, axis=0).reshape(B, 2, 3)
    bmax = np.maximum.reduceat(packed, offsets, axis=0).reshape(B, 2, 3)
    dur = (stops_b - starts_b) * dt
    first = fam[idx[0]]  # (2, 3)
    anchor = np.asarray(start_theta, dtype=float) if start_theta is not None else 0.5 * (lo + hi)
    ks = {}
    for b in range(2):
        for j in range(3):
            k0 = int(round((anchor[j] - first[b, j]) / TWO_PI))
            if span[j] > MULTI_TURN_SPAN_RAD or span[j] < TWO_PI:
                # a multi-turn joint never unwinds; a joint with less than a turn of range has one
                # value per attitude inside it whatever the tracked path's turn (see `wrapped`)
                ks[b, j] = [k0]
                continue
            k_lo = int(np.ceil((lo[j] - bmax[:, b, j].max()) / TWO_PI))
            k_hi = int(np.floor((hi[j] - bmin[:, b, j].min()) / TWO_PI))
            cand = [k for k in range(k_lo, k_hi + 1)
                    if np.any((bmin[:, b, j] + TWO_PI * k >= lo[j]) & (bmax[:, b, j] + TWO_PI * k <= hi[j]))]
            cand = sorted(set(cand) | {k0}, key=lambda k: abs(k - k0))[:MAX_TURN_CANDIDATES]
            ks[b, j] = sorted(cand)
    states = [(b, k1, k2, k3) for b in range(2) for k1 in ks[b, 0] for k2 in ks[b, 1] for k3 in ks[b, 2]]
    st = np.array(states)
    S = len(states)
    # Block penalties (B, S) [rad^2 s]. A joint with less than a turn of range misses by the
    # distance of its angle, taken modulo a turn, to its range (per sample, the block's worst).
    wrapped = {}
    for j in np.flatnonzero(span < TWO_PI):
        for b in range(2):
            d = (fam[idx, b, j] - lo[j]) % TWO_PI
            per = np.where(d <= span[j], 0.0, np.minimum(d - span[j], TWO_PI - d))
            wrapped[b, j] = np.maximum.reduceat(per, np.searchsorted(idx, np.array([x[0] for x in blocks])))
    pen = np.zeros((B, S))
    for si, (b, *k) in enumerate(states):
        for j in range(3):
            mn = bmin[:, b, j] + TWO_PI * k[j]
            mx = bmax[:, b, j] + TWO_PI * k[j]
            miss = wrapped[b, j] if (b, j) in wrapped else np.maximum(np.maximum(lo[j] - mn, mx - hi[j]), 0.0)
            turns = span[j] >= TWO_PI
            pen[:, si] += (STOP_WEIGHT if turns else 1.0) * miss * miss * dur
            if turns and span[j] <= MULTI_TURN_SPAN_RAD:
                d = np.maximum(np.minimum(hi[j] - mx, mn - lo[j]), 0.0)
                pen[:, si] += PROXIMITY_COST * np.where(d < zone[j], ((zone[j] - d) / zone[j]) ** 2, 0.0) * dur
    # Only states that are the cheapest in some block (or the start's) can be on the best path
    # worth taking: keep those (a camera gimbal's many turn offsets reduce to a few).
    lead = np.zeros(S)
    if start_theta is not None:
        vals = np.array([[first[b, j] + TWO_PI * k[j] for j in range(3)] for b, *k in states])
        lead = LEAD_IN_WEIGHT * _move_time(vals - anchor, limits)
    keep = np.zeros(S, dtype=bool)
    keep[np.argmin(pen, axis=1)] = True
    keep[int(np.argmin(lead + pen[0]))] = True
    if not keep.all():
        states = [x for x, k_ in zip(states, keep) if k_]
        st, pen, lead, S = st[keep], pen[:, keep], lead[keep], int(keep.sum())
    # Transition costs (S, S): the error while moving from one state to the other.
    turns = TWO_PI * (st[None, :, 1:] - st[:, None, 1:]) * (span >= TWO_PI)  # limited joints: no turns
    branch_change = (st[:, None, 0] != st[None, :, 0])[..., None] * np.pi
    move = _move_time(turns + branch_change, limits)
    trans = np.where(move > 0, SWITCH_COST + MOVE_ERROR_RAD2 * move, 0.0)
    cost = lead + pen[0]
    back = np.zeros((B, S), dtype=np.int32)
    if S > 1 and (np.ptp(pen, axis=1).any() or start_theta is not None):
        cols = np.arange(S)
        for i in range(1, B):
            if piece[blocks[i][0]] != piece[blocks[i - 1][0]]:
                gap = (blocks[i][0] - blocks[i - 1][1] + 1) * dt
                tr = np.where(move > 0, MOVE_ERROR_RAD2 * np.maximum(move - gap, 0.0), 0.0)
            else:
                tr = trans
            tot = cost[:, None] + tr
            arg = np.argmin(tot, axis=0)
            back[i] = arg
            cost = tot[arg, cols] + pen[i]
        path = np.zeros(B, dtype=np.int64)
        path[-1] = int(np.argmin(cost))
        for i in range(B - 1, 0, -1):
            path[i - 1] = back[i, path[i]]
    else:
        path = np.full(B, int(np.argmin(cost)), dtype=np.int64)
    branch = np.zeros(K, dtype=np.int64)
    offset = np.zeros((K, 3))
    changes = []
    for i, (s0, s1) in enumerate(blocks):
        b, *k = states[path[i]]
        branch[s0:s1] = b
        offset[s0:s1] = TWO_PI * np.array(k)
        if i > 0 and path[i] != path[i - 1]:
            pb, *pk = states[path[i - 1]]
            # a joint with less than a turn of range never turns a whole turn (its turn is per sample, below)
            dk = [k[j] - pk[j] if span[j] >= TWO_PI else 0 for j in range(3)]
            if b != pb or any(dk):
                changes.append((s0, b != pb, dk))
    # A joint with less than a turn of range takes, sample by sample, the turn that puts the chosen
    # branch's angle inside its range, or nearest to it modulo a turn (what `wrapped` charged).
    for j in np.flatnonzero(span < TWO_PI):
        a = fam[idx, branch[idx], j]
        d = (a - lo[j]) % TWO_PI
        value = np.where(d <= span[j], lo[j] + d, np.where(d - span[j] < TWO_PI - d, lo[j] + d, lo[j] + d - TWO_PI))
        offset[idx, j] = value - a
    # gap samples carry the state after the gap (their reference is a bridge)
    return branch, offset, changes
