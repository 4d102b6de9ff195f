"""Branch and whole-turn choice over a whole log (a step of follow()): dynamic programming over 0.1 s
blocks of the tracked inverse branches, across the log's gaps, picks per block the branch and the
whole-turn offset of every joint. Costs are squared attitude error times duration [rad^2 s]: a block
whose joints leave their stops costs the miss (the attitude error of clamping it, an upper bound),
a change of state (an unwind or a branch switch) costs the error while it is made, except for the
part that fits inside a gap, and a joint that can turn a whole turn pays to stay at or near its
stop, so it unwinds early and where cheapest instead of resting on its stop. A joint whose range
spans many turns never unwinds: its whole turns are chosen once, and again only where the branch
changes, so that it goes on from where it was. Where the middle joint can reach the lock, each
fast pass close to it is a block boundary of its own: staying on a branch there asks the outer and
inner joints for a flip of half a turn each, going through the lock onto the other branch only for
what the joints really move across the pass, and each is priced by how long the joints would be
behind (the time at the velocity limit beyond the time the pass takes), and by the square of that
lag for as long as the reference runs on at the joint's velocity limit after the pass, when the
joint cannot win any of it back (a pass into a fast spin). A joint with less
than a turn of range (a camera gimbal's roll and tilt) has one value per attitude and branch: its
angle taken modulo a turn into its range, or nearest to it (its miss is that wrapped distance)."""
from __future__ import annotations

import numpy as np

__all__ = ["choose_states", "BLOCK_S", "MULTI_TURN_SPAN_RAD", "LEAD_IN_WEIGHT", "MOVE_ERROR_RAD2"]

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
PASS_MARGIN_RAD = np.radians(20.0)  # closer to the lock than this a pass is a block boundary of its own
PASS_END_RAD = np.radians(6.0)  # its zone ends no closer to the lock than this
PASS_REACH_S = 0.25  # [s] and no further than this from its closest approach
PERSIST_HORIZON_S = 2.0  # [s] how far after a pass a lag the joints cannot shrink is counted
RATE_FRACTION = 0.95  # a reference this close to a joint's velocity limit leaves its lag as it is


def _move_time(delta, limits):
    """Time [s] (...) to move every joint by |delta| (..., 3) rad: the slowest joint's trapezoid."""
    v, a = limits.velocity, limits.acceleration
    cruise = np.abs(delta) / v + v / a
    ramp = 2.0 * np.sqrt(np.abs(delta) / a)
    t = np.where(np.abs(delta) * a > v * v, cruise, ramp)
    return np.where(np.abs(delta) > 0, t, 0.0).max(axis=-1)


def _wrapped_value(a, lo, span):
    """The angle a (...) rad of a joint with less than a turn of range `span` from `lo`, taken modulo a
    turn into its range, or to the nearer end of it."""
    d = (a - lo) % TWO_PI
    return np.where(d <= span, lo + d, np.where(d - span < TWO_PI - d, lo + d, lo + d - TWO_PI))


def _joints(states, fam, rows, lo, span):
    """The joints (R, S, 3) of each state (branch, whole turns per joint) at the samples `rows` (R,)
    of the tracked paths fam: a joint with less than a turn of range as _wrapped_value puts it."""
    out = np.empty((len(rows), len(states), 3))
    for si, (b, *k) in enumerate(states):
        for j in range(3):
            a = fam[rows, b, j]
            out[:, si, j] = _wrapped_value(a, lo[j], span[j]) if span[j] < TWO_PI else a + TWO_PI * k[j]
    return out


def _lag(d, seconds, vel):
    """The travel [rad] (..., 3) each joint is still behind when it must move by d (..., 3) rad in
    `seconds` (...) at most at its velocity limit `vel` (3,)."""
    return np.maximum(np.abs(d) - vel * seconds[..., None], 0.0)


def _persisting_lag(lag, vel, fam, after, dt):
    """(P, S, S) the extra cost [rad^2 s] of the lag (P, S, S, 3) rad (_lag) each pass leaves, for
    each pair of states: where the reference runs on at a joint's velocity limit `vel` (3,) from the
    first sample after the pass (`after` (P,), in the tracked paths fam), the joint cannot win back
    its lag, which costs its square for as long as that lasts (PERSIST_HORIZON_S at most), for the
    joint where that costs most."""
    n = int(round(PERSIST_HORIZON_S / dt))
    persist = np.zeros((after.size, 3))
    for i, k0 in enumerate(after.tolist()):
        seg = fam[k0:k0 + n + 1, 0]
        ok = np.isfinite(seg).all(axis=1)
        seg = seg[:int(np.argmin(ok)) if not ok.all() else seg.shape[0]]
        if seg.shape[0] < 2:
            continue
        fast = np.abs(np.diff(seg, axis=0)) / dt >= RATE_FRACTION * vel  # (m, 3)
        lead = np.where(fast.all(axis=0), fast.shape[0], np.argmin(fast, axis=0))
        persist[i] = lead * dt
    return np.max(lag * lag * persist[:, None, None, :], axis=-1)


def _pass_zones(margin, s0, s1, D, reach):
    """The passes by the lock in the samples s0..s1-1 of one piece: [(centre, half width)]. A centre
    is a local minimum of `margin` (K,) rad below PASS_MARGIN_RAD; within `reach` samples each side
    the margin must climb back to twice the centre's plus a degree, and at least PASS_END_RAD (the
    half width: where it does, the zones disjoint and inside the piece, D samples from its ends).
    There the outer and inner joints flip fast on one branch and pass on through the lock on the
    other, and their split (t1 - t3 at pitch 90 deg) is well defined at both ends of the zone. A log
    that hovers at the lock has no such passes: its split there is noise, and no change of branch
    is priced by it."""
    m = margin[s0:s1]
    if m.size < 3 * D:
        return []
    k = np.flatnonzero((m[1:-1] <= m[:-2]) & (m[1:-1] < m[2:]) & (m[1:-1] < PASS_MARGIN_RAD)) + 1
    out = []
    for c in k.tolist():
        level = min(max(2.0 * m[c] + np.radians(1.0), PASS_END_RAD), PASS_MARGIN_RAD)
        left = np.flatnonzero(m[max(c - reach, 0):c][::-1] >= level)
        right = np.flatnonzero(m[c + 1:c + 1 + reach] >= level)
        if not (left.size and right.size):
            continue
        h = int(max(left[0], right[0])) + 1
        if c - h < D or c + h > m.size - D or (out and c - h <= out[-1][0] + out[-1][1] + 1):
            continue
        out.append((c, h))
    return [(s0 + c, h) for c, h in out]


def choose_states(limits, rate_hz: float, fam, valid, piece, start_theta=None, margin=None):
    """The branch and whole-turn offsets of every joint, sample by sample, for the tracked branch
    paths fam (K, 2, 3) rad of a log on the control grid (NaN where `valid` (K,) is False, i.e. in
    gaps; `piece` (K,) the gap-free piece of each sample). `start_theta` (3,) rad or None; `margin`
    (K,) rad the paths' distance from the lock (the same on both), or None (no passes priced).
    Returns (branch (K,) int, offset (K, 3) rad whole turns, changes: list of (sample, branch changed,
    turns per joint) where the state changes inside a piece or across a gap)."""
    lo, hi = limits.low, limits.high
    span = hi - lo
    zone = np.minimum(np.pi / 4, 0.25 * span)
    D = max(1, int(round(BLOCK_S * rate_hz)))
    dt = 1.0 / rate_hz
    K = fam.shape[0]
    # Blocks: runs of at most D samples inside one piece; a pass close to the lock starts one,
    # and the flip zone around it (`half` samples each side) belongs to the transition between them.
    blocks = []  # (start, stop)
    half_at = {}  # block start -> half width of the pass zone centred there
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return np.zeros(K, dtype=np.int64), np.zeros((K, 3)), []
    starts = idx[np.concatenate(([True], (np.diff(idx) > 1) | (np.diff(piece[idx]) != 0)))]
    stops = idx[np.concatenate(((np.diff(idx) > 1) | (np.diff(piece[idx]) != 0), [True]))] + 1
    reach = max(1, int(round(PASS_REACH_S * rate_hz)))
    for s0, s1 in zip(starts.tolist(), stops.tolist()):
        passes = _pass_zones(margin, s0, s1, D, reach) if margin is not None else []
        cuts = np.arange(s0, s1, D)
        if passes:  # the regular cuts inside a pass's zone give way to its centre
            centre, half = np.array(passes).T
            i = np.searchsorted(centre - half, cuts, side="right") - 1
            cuts = np.union1d(cuts[(i < 0) | (cuts > (centre + half)[np.maximum(i, 0)])], centre)
            half_at.update(passes)
        cuts = cuts.tolist()
        blocks += [(b0, b1) for b0, b1 in zip(cuts, cuts[1:] + [s1])]
    B = len(blocks)
    starts_b = np.array([b[0] for b in blocks])
    stops_b = np.array([b[1] for b in blocks])
    # each block's own stretch, without the flip zones at its ends: entered at `ent`, left at `ext`
    ent = starts_b + np.array([half_at.get(b0, 0) for b0, _ in blocks], dtype=np.int64)
    ext = stops_b - 1 - np.array([half_at.get(b1, 0) if i + 1 < B and blocks[i + 1][0] == b1 else 0
                                  for i, (_, b1) in enumerate(blocks)], dtype=np.int64)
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
    multi = span > MULTI_TURN_SPAN_RAD
    # Only states that are the cheapest in some block (or the start's) can be on the best path
    # worth taking: keep those (a camera gimbal's many turn offsets reduce to a few); where passes
    # by the lock are priced, the cheapest of each branch (a pass may go on the other).
    lead = np.zeros(S)
    if start_theta is not None:
        vals = np.array([[first[b, j] + TWO_PI * k[j] for j in range(3)] for b, *k in states])
        lead = LEAD_IN_WEIGHT * _move_time(vals - anchor, limits)
    keep = np.zeros(S, dtype=bool)
    for b in (range(2) if half_at else [None]):
        mine = np.flatnonzero(st[:, 0] == b) if b is not None else np.arange(S)
        keep[mine[np.argmin(pen[:, mine], axis=1)]] = True
    keep[int(np.argmin(lead + pen[0]))] = True
    if not keep.all():
        states = [x for x, k_ in zip(states, keep) if k_]
        st, pen, lead, S = st[keep], pen[:, keep], lead[keep], int(keep.sum())
    # Between blocks inside a piece: the error while moving from one state to the other (a whole
    # turn, or pi per joint for a change of branch), plus SWITCH_COST; staying costs nothing. Across
    # a pass by the lock (P, S, S), from one state where block i - 1 is left to the other where block i
    # is entered, as long as that takes beyond the time between at the velocity limit, staying
    # priced too; a multi-turn joint changing branch goes on from where it was (its distance taken
    # modulo a turn). So passing through the lock, from one branch to the other, costs what the joints
    # really move there, against the flip of the outer and inner joints that staying asks for.
    other = st[:, None, 0] != st[None, :, 0]
    turns = TWO_PI * (st[None, :, 1:] - st[:, None, 1:]) * (span >= TWO_PI)  # limited joints: no turns
    move = _move_time(turns + other[..., None] * np.pi, limits)
    trans = np.where(move > 0, SWITCH_COST + MOVE_ERROR_RAD2 * move, 0.0)
    at_pass = {i: n for n, i in enumerate(i for i in range(1, B) if blocks[i][0] in half_at)}
    if at_pass and S > 1:
        ip = np.array(sorted(at_pass))
        d = _joints(states, fam, ent[ip], lo, span)[:, None] - _joints(states, fam, ext[ip - 1], lo, span)[:, :, None]
        d = np.where(other[None, :, :, None] & multi, d - TWO_PI * np.round(d / TWO_PI), d)
        seconds = np.broadcast_to(((ent[ip] - ext[ip - 1]) * dt)[:, None, None], d.shape[:3])
        vel = np.where(np.isfinite(limits.velocity), limits.velocity, 1e12)
        lag = _lag(d, seconds, vel)  # priced by the time behind, and by its square where it persists
        across = (MOVE_ERROR_RAD2 * np.max(lag / vel, axis=-1) + SWITCH_COST * ~np.eye(S, dtype=bool)
                  + _persisting_lag(lag, vel, fam, ent[ip], dt))
    cost = lead + pen[0]
    back = np.zeros((B, S), dtype=np.int32)
    if S > 1 and (np.ptp(pen, axis=1).any() or start_theta is not None
                  or (at_pass and np.diagonal(across, axis1=1, axis2=2).any())):
        cols = np.arange(S)
        for i in range(1, B):
            if piece[blocks[i][0]] != piece[blocks[i - 1][0]]:
                gap = (blocks[i][0] - blocks[i - 1][1] + 1) * dt
                tr = np.where(move > 0, MOVE_ERROR_RAD2 * np.maximum(move - gap, 0.0), 0.0)
            else:
                tr = across[at_pass[i]] if i in at_pass else trans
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
    # a multi-turn joint never unwinds: where the branch changes, its whole turns are re-chosen so
    # that it goes on from where it was (the turns the transition was priced with)
    extra = np.zeros(3)
    for i, (s0, s1) in enumerate(blocks):
        b, *k = states[path[i]]
        if i > 0 and path[i] != path[i - 1]:
            pb, *pk = states[path[i - 1]]
            if b != pb and multi.any():
                was = fam[ext[i - 1], pb] + TWO_PI * np.array(pk) + extra
                now = fam[ent[i], b] + TWO_PI * np.array(k)
                extra = np.where(multi, TWO_PI * np.round((was - now) / TWO_PI), 0.0)
            # a joint with less than a turn of range never turns a whole turn (its turn is per sample, below)
            dk = [k[j] - pk[j] if span[j] >= TWO_PI and not multi[j] else 0 for j in range(3)]
            if b != pb or any(dk):
                changes.append((s0, b != pb, dk))
        branch[s0:s1] = b
        offset[s0:s1] = TWO_PI * np.array(k) + extra
    # A joint with less than a turn of range takes, sample by sample, the turn that puts the chosen
    # branch's angle inside its range, or nearest to it modulo a turn (what `wrapped` charged).
    for j in np.flatnonzero(span < TWO_PI):
        a = fam[idx, branch[idx], j]
        offset[idx, j] = _wrapped_value(a, lo[j], span[j]) - a
    # gap samples carry the state after the gap (their reference is a bridge)
    return branch, offset, changes
