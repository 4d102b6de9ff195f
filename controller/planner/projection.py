"""The nearest reachable attitude (a step of follow()): where a log's attitude has no joint solution
inside the position limits (a camera gimbal's roll past its stop), the joint angles inside the limits
whose attitude is closest to it (the smallest rotation angle), found exactly.

With half angles h_i = t_i / 2, the attitude's quaternion q1(h1) q2(h2) q3(h3) m is linear in
(cos h_i, sin h_i) of each joint, so |<q(theta), p>| (= cos of half the error angle) is:
- with one joint free: A cos h + B sin h, largest at h = atan2(B, A);
- with two joints free: u^T M w for unit u = (cos h_a, sin h_a), w = (cos h_b, sin h_b), largest at
  M's top singular vectors.
A limited joint is one whose range is less than a turn. When no exact solution lies inside the limits,
the nearest attitude has at least one limited joint at a stop: every choice of stops is tried (each
stop of one joint with the others free, then two joints at stops, then three), a choice counts when
its free limited joints land inside their ranges, and the best one wins. Joints that can turn a whole
turn are free; their turn is taken nearest the caller's reference, and where that turn is beyond a
stop, the joint is held at the stop and the others are solved again with it there (a reference that
runs past a stop never jumps a whole turn between neighbouring samples). The coefficients (A, B, M)
are fixed quaternions dotted with the target, so the search costs a few matrix products per sample.

Along a followed log (Runs) the choice is made for each run of projected samples as a whole: where
the nearest attitude jumps from one choice of stops to another far away in the joints (a camera's
tilt from one stop to the other, its pan half a turn round), the joints would swing through
attitudes far from the log, and keeping to a candidate a little worse (another choice of stops, or
the reference clamped into the limits) until the jump costs least, or never, is the better path.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import partial

import numpy as np

from controller.rotation import quat_from_axis_angle, quat_product

__all__ = ["project_into_limits", "limited_joints", "Runs", "crossing_cost", "cheapest_path", "CHUNK_ROWS"]

TWO_PI = 2.0 * np.pi
VITERBI_BLOCK = 16  # [samples] per block of a run's Viterbi pass (cheapest_path)
CHUNK_ROWS = 1 << 15  # rows projected at once (about 100 MB at most); runs longer than this keep the nearest attitudes
PRUNE_RAD = 0.25 * np.pi  # [rad] a run's Viterbi pass leaves out candidates always this much worse than the nearest


def limited_joints(limits) -> np.ndarray:
    """(3,) bool: joints whose range is less than a whole turn (they cannot take every angle)."""
    return (limits.high - limits.low) < TWO_PI - 1e-12


def _axis_quat(axis) -> np.ndarray:
    return np.concatenate(([0.0], np.asarray(axis, dtype=np.float64)))


def _chain(parts) -> np.ndarray:
    out = np.array([1.0, 0.0, 0.0, 0.0])
    for p in parts:
        out = quat_product(out, p)
    return out


def _turn_inside(t, lo, hi):
    """(angle inside [lo, hi] equal to t mod 2 pi (lowest such), whether one exists)."""
    cand = t + TWO_PI * np.ceil((lo - t) / TWO_PI - 1e-15)
    return cand, cand <= hi + 1e-12


def _candidates(gimbal, p, lo, hi, limited):
    """Every candidate of the search of project_into_limits for the targets p (m, 4) with the joint
    ranges lo, hi (3,) and `limited` (3,) bool (the joints whose ranges the search keeps; a joint
    held at a stop has lo = hi there): (theta (m, C, 3), f (m, C), ok (m, C) bool, exact (C,) bool).
    The first two are the exact solutions (both branches, f = 1), then one per choice of stops, with
    f = |<q(theta), p>| (the cosine of half its error angle) and `ok` where its free limited joints
    land inside their ranges. A joint that is not limited is on whatever turn the search gives it."""
    m = p.shape[0]
    axes = [_axis_quat(a) for a in gimbal.axes]
    one = np.array([1.0, 0.0, 0.0, 0.0])
    thetas, fs, oks = [], [], []
    sols = gimbal.inverse(p)
    for b in range(2):
        ok = np.ones(m, dtype=bool)
        th = sols[:, b].copy()
        for j in np.flatnonzero(limited):
            th[:, j], fits = _turn_inside(th[:, j], lo[j], hi[j])
            ok &= fits
        thetas.append(th), fs.append(np.ones(m)), oks.append(ok)
    joints = np.flatnonzero(limited)
    for count in range(1, joints.size + 1):
        for fixed in itertools.combinations(joints.tolist(), count):
            for ends in itertools.product(*[sorted({lo[j], hi[j]}) for j in fixed]):  # a held joint: one stop
                stop = dict(zip(fixed, ends))
                free = [j for j in range(3) if j not in stop]
                # the product q1 q2 q3 m with the fixed joints' quaternions in place
                fixed_q = {j: quat_from_axis_angle(gimbal.axes[j], stop[j]) for j in stop}
                th = np.zeros((m, 3))
                for j, v in stop.items():
                    th[:, j] = v
                if len(free) == 0:
                    f = np.abs(p @ _chain([fixed_q[0], fixed_q[1], fixed_q[2], gimbal.mount]))
                elif len(free) == 1:
                    j = free[0]
                    parts = lambda e: [fixed_q.get(0, e) if j != 0 else e, fixed_q.get(1, e) if j != 1 else e,  # noqa: E731
                                       fixed_q.get(2, e) if j != 2 else e, gimbal.mount]
                    A = p @ _chain(parts(one))
                    B = p @ _chain(parts(axes[j]))
                    th[:, j] = 2.0 * np.arctan2(B, A)
                    f = np.hypot(A, B)
                else:
                    a, b2 = free
                    C = np.empty((4, 2, 2))
                    for i, ea in enumerate((one, axes[a])):
                        for k, eb in enumerate((one, axes[b2])):
                            parts = [fixed_q.get(x) if x in stop else (ea if x == a else eb) for x in range(3)]
                            C[:, i, k] = _chain(parts + [gimbal.mount])
                    M = np.tensordot(p, C, axes=(1, 0))  # (m, 2, 2)
                    S11 = M[:, 0, 0] ** 2 + M[:, 0, 1] ** 2
                    S22 = M[:, 1, 0] ** 2 + M[:, 1, 1] ** 2
                    S12 = M[:, 0, 0] * M[:, 1, 0] + M[:, 0, 1] * M[:, 1, 1]
                    phi = 0.5 * np.arctan2(2.0 * S12, S11 - S22)
                    u = np.stack((np.cos(phi), np.sin(phi)), axis=1)
                    w = np.einsum("ni,nik->nk", u, M)
                    f = np.linalg.norm(w, axis=1)
                    th[:, a] = 2.0 * phi
                    th[:, b2] = 2.0 * np.arctan2(w[:, 1], w[:, 0])
                ok = np.ones(m, dtype=bool)
                for j in free:
                    if limited[j]:
                        th[:, j], fits = _turn_inside(th[:, j], lo[j], hi[j])
                        ok &= fits
                thetas.append(th), fs.append(f), oks.append(ok)
    exact = np.zeros(len(thetas), dtype=bool)
    exact[:2] = True
    return np.stack(thetas, axis=1), np.stack(fs, axis=1), np.stack(oks, axis=1), exact


def _best(theta, f, ok, exact, theta0, limited):
    """(m,) index of the candidate project_into_limits takes on its own (_candidates' arrays): the
    exact solution inside the limits nearest theta0 (m, 3) (joints that are not limited taken
    modulo a turn), else the inside choice of stops with the largest f (the first of near ties)."""
    m = theta.shape[0]
    pick = np.zeros(m, dtype=np.int64)
    best_d = np.full(m, np.inf)
    best_f = np.full(m, -1.0)
    for c in np.flatnonzero(exact):
        th = theta[:, c]
        d = np.abs(np.where(limited, th - theta0, (th - theta0 + np.pi) % TWO_PI - np.pi)).sum(axis=1)
        take = ok[:, c] & (d < best_d)
        pick[take], best_f[take], best_d[take] = c, 1.0, d[take]
    for c in np.flatnonzero(~exact):
        take = ok[:, c] & (f[:, c] > best_f + 1e-15)
        pick[take], best_f[take] = c, f[take, c]
    return pick


def _nearest(gimbal, p, theta0, lo, hi, limited):
    """The search of project_into_limits for the targets p (m, 4) (see _candidates for lo, hi and
    `limited`): joint angles (m, 3), a joint that is not limited on whatever turn the search gives it."""
    theta, f, ok, exact = _candidates(gimbal, p, lo, hi, limited)
    return theta[np.arange(p.shape[0]), _best(theta, f, ok, exact, theta0, limited)]


@dataclass(frozen=True)
class Runs:
    """The rows of a projection as runs of consecutive samples of a path on a grid (spacing dt s,
    joint velocity limits `velocity` (3,) rad/s): `bounds` [(i0, i1)) the rows of each run, `enter`
    and `leave` per run the joints (3,) of the path's samples just before and just after it (None
    at an end of a piece). Each run's candidates (every choice of stops, and the reference clamped
    into the limits on either branch) are chosen for the run as a whole by the cheapest path
    (cheapest_path): each sample costs its squared error angle times dt, each step between
    candidates its crossing_cost; where the nearest attitudes never cost a crossing they are kept."""

    dt: float
    velocity: np.ndarray
    bounds: list
    enter: list
    leave: list


def crossing_cost(a, b, err_a, err_b, velocity, dt):
    """The price [rad^2 s] of a step from joints a to joints b (..., 3) whose attitudes are err_a,
    err_b (...) rad from their targets (all broadcast together): 0 where every joint covers it in dt
    at its velocity limit (`velocity` (3,)); beyond, the excess time of the slowest joint times the
    mean squared error of a crossing whose error rises linearly from the worse end's to M and back,
    M = min(pi, that error + half the sum of the joints' changes) (a straight joint move turns the
    attitude by at most the sum of its joint angles)."""
    excess, moved = 0.0, 0.0
    for j in range(3):
        d = np.abs(b[..., j] - a[..., j])
        excess = np.maximum(excess, d * (1.0 / velocity[j]))
        moved = moved + d
    excess = np.maximum(excess - dt, 0.0)
    e = np.maximum(err_a, err_b)
    top = np.minimum(np.pi, e + 0.5 * moved)
    return excess * (e * e + e * top + top * top) * (1.0 / 3.0)


def _wrapped(d):
    """|d| summed over the joints, each taken modulo a turn: (...) of d (..., 3)."""
    return np.abs((d + np.pi) % TWO_PI - np.pi).sum(axis=-1)


def _as_placed(theta, f, ref, lo, hi, turning):
    """Candidates theta (..., 3) (attitudes f (...) as _candidates gives them) as they would come
    out: their turning joints on the turn nearest ref (..., 3), held at a stop where that is beyond
    one; (those joints, their error angles [rad], the error grown by no more than the overshoot)."""
    t = np.where(turning, theta + TWO_PI * np.round((ref - theta) / TWO_PI), theta)
    inside = np.clip(t, lo, hi)
    return inside, 2.0 * np.arccos(np.clip(f, -1.0, 1.0)) + np.abs(t - inside).sum(axis=-1)


def _keep_to_runs(runs, gimbal, p, cands, pick, pick_ref, refs, limits, turning):
    """(rows changed, their candidates theta (k, 3), their references (k, 3) for the turns) of the
    Viterbi pass Runs describes, in the runs where the nearest candidates `pick` (m,) cost a
    crossing. `cands` (theta, f, ok) of _candidates for the targets p (m, 4); `pick_ref` (m, 3) the
    references for the turns of the nearest ones; `refs` (theta0, theta0_other or None) as
    project_into_limits is given them."""
    theta, f, ok = cands
    theta0, other = refs
    lo, hi = limits.low, limits.high
    cost = partial(crossing_cost, velocity=runs.velocity, dt=runs.dt)
    changed, out_theta, out_ref = [], [], []
    for (i0, i1), enter, leave in zip(runs.bounds, runs.enter, runs.leave):
        n = i1 - i0
        if n < 1:
            continue
        rows = np.arange(n)
        th_r, f_r, ok_r, t0 = theta[i0:i1], f[i0:i1], ok[i0:i1], theta0[i0:i1]
        sel = pick[i0:i1]
        path_th, path_e = _as_placed(th_r[rows, sel], f_r[rows, sel], pick_ref[i0:i1], lo, hi, turning)
        jumps = cost(path_th[:-1], path_th[1:], path_e[:-1], path_e[1:]).sum()
        if enter is not None:
            jumps += cost(np.asarray(enter), path_th[0], 0.0, path_e[0])
        if leave is not None:
            jumps += cost(path_th[-1], np.asarray(leave), path_e[-1], 0.0)
        if not jumps > 0.0:
            continue  # the nearest attitudes never jump: they are the cheapest path
        # each candidate's reference for its turns: the other branch's where it is nearer that
        if other is not None:
            o = other[i0:i1]
            ref_c = np.where((_wrapped(th_r - o[:, None]) < _wrapped(th_r - t0[:, None]))[..., None], o[:, None],
                             t0[:, None])
        else:
            ref_c = np.broadcast_to(t0[:, None], th_r.shape)
        # and the reference itself clamped into the limits (on either branch): what
        # branches.choose_states priced, continuous with the samples around the run
        own_refs = [t0] + ([other[i0:i1]] if other is not None else [])
        clamped = np.stack([np.clip(r, lo, hi) for r in own_refs], axis=1)
        f_clamped = np.abs(np.einsum("nci,ni->nc", gimbal.forward(clamped.reshape(-1, 3)).reshape(n, -1, 4), p[i0:i1]))
        th_r, f_r = np.concatenate((th_r, clamped), axis=1), np.concatenate((f_r, f_clamped), axis=1)
        ok_r = np.concatenate((ok_r, np.ones(clamped.shape[:2], dtype=bool)), axis=1)
        ref_c = np.concatenate((ref_c, np.stack(own_refs, axis=1)), axis=1)
        placed, err = _as_placed(th_r, f_r, ref_c, lo, hi, turning)
        # the candidates that come within PRUNE_RAD of the nearest somewhere in the run: keeping to
        # one that never does costs more than the crossings it could spare (on 80 generated camera
        # logs leaving those out changes no plan, and the pass's work goes with the cube of C)
        cols = np.flatnonzero((ok_r & (err <= path_e[:, None] + PRUNE_RAD)).any(axis=0))
        th, e = placed[:, cols], err[:, cols]
        st = np.where(ok_r[:, cols], e * e * runs.dt, np.inf)
        step = cost(th[:-1, :, None], th[1:, None, :], e[:-1, :, None], e[1:, None, :])  # (n - 1, C, C)
        first = st[0] + (cost(np.asarray(enter), th[0], 0.0, e[0]) if enter is not None else 0.0)
        last = cost(th[-1], np.asarray(leave), e[-1], 0.0) if leave is not None else 0.0
        total, chosen = cheapest_path(first, step, st, last)
        if not total < jumps + np.sum(np.where(ok_r[rows, sel], path_e * path_e * runs.dt, np.inf)) - 1e-12:
            continue
        chosen = cols[chosen]
        changed.append(np.arange(i0, i1))
        out_theta.append(th_r[rows, chosen])
        out_ref.append(ref_c[rows, chosen])
    if not changed:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    return np.concatenate(changed), np.concatenate(out_theta), np.concatenate(out_ref)


def cheapest_path(first, step, stay, last, block: int = VITERBI_BLOCK):
    """The cheapest path through candidates over n samples: first (C,) the cost of each at the first
    sample, step (n - 1, C, C) from each at sample k - 1 to each at sample k, stay (n, C) of each at
    each sample (the first's is in `first`), last (C,) or 0 after the last. Returns (its cost, (n,)
    its candidates; of paths that cost the same, which one depends on `block`). The samples go in
    blocks: each block's best costs from every candidate at its start to every one at its end are
    found for all blocks at once, then the blocks are chained, and the path is read back through
    every block at once."""
    n, C = stay.shape
    nb = -(-n // block)
    pad = nb * block - n
    inf = np.inf
    ident = np.where(np.eye(C, dtype=bool), 0.0, inf)
    # padded past the end: samples that stay where they are and cost nothing
    stp = np.concatenate((step, np.broadcast_to(ident, (pad + 1, C, C))))  # (nb * block, C, C): into sample k + 1
    sty = np.concatenate((stay, np.zeros((pad, C))))
    blk_step = stp.reshape(nb, block, C, C)
    blk_stay = sty.reshape(nb, block, C)
    into = np.ascontiguousarray(blk_step.transpose(0, 1, 3, 2))  # [b, l, to, via]: reduced over the last axis
    R = np.broadcast_to(ident, (nb, C, C)).copy()  # from each candidate at the block's start
    args = np.zeros((nb, block, C, C), dtype=np.int8 if C < 128 else np.int64)
    for l in range(1, block):
        via = R[:, :, None, :] + into[:, l - 1][:, None, :, :]  # (nb, from, to, via)
        args[:, l] = via.argmin(axis=3)
        R = np.take_along_axis(via, args[:, l, :, :, None], axis=3)[..., 0] + blk_stay[:, l][:, None, :]
    starts = np.zeros((nb, C), dtype=np.int64)  # per block and end candidate: the start it came from
    links = np.zeros((nb, C), dtype=np.int64)  # per block and start candidate: the previous block's end
    total = first
    for b in range(nb):
        if b:
            via = total[:, None] + blk_step[b - 1, block - 1]
            links[b] = via.argmin(axis=0)
            total = via.min(axis=0) + blk_stay[b, 0]
        via = total[:, None] + R[b]
        starts[b] = via.argmin(axis=0)
        total = via.min(axis=0)
    total = total + last
    # back through the blocks (each one's start and end), then through every block at once
    ends, begins = np.empty(nb, dtype=np.int64), np.empty(nb, dtype=np.int64)
    cur = int(np.argmin(total))
    for b in range(nb - 1, -1, -1):
        ends[b] = cur
        begins[b] = starts[b, cur]
        cur = int(links[b, begins[b]])
    out = np.empty((nb, block), dtype=np.int64)
    blocks = np.arange(nb)
    cur = ends
    for l in range(block - 1, 0, -1):
        out[:, l] = cur
        cur = args[blocks, l, begins, cur].astype(np.int64)
    out[:, 0] = cur
    return float(total.min()), out.reshape(-1)[:n]


def _chunks(m: int, runs):
    """[(r0, r1, the Runs of rows r0..r1 - 1 or None)]: the rows 0..m - 1 in parts of at most
    CHUNK_ROWS, each made of whole runs, or a run longer than that on its own (whose pass would take
    memory in proportion: it keeps the nearest attitudes)."""
    if runs is None:
        return [(r0, min(m, r0 + CHUNK_ROWS), None) for r0 in range(0, m, CHUNK_ROWS)]
    out, start, members = [], 0, []
    for k, (i0, i1) in enumerate(runs.bounds):
        if members and i1 - start > CHUNK_ROWS:
            out.append((start, i0, members))
            start, members = i0, []
        members.append(k)
    out.append((start, m, members))
    # (a part longer than CHUNK_ROWS is one run: it keeps the nearest attitudes, projected in parts)
    return [(r0, r1, Runs(runs.dt, runs.velocity, [(runs.bounds[k][0] - r0, runs.bounds[k][1] - r0) for k in ks],
                          [runs.enter[k] for k in ks], [runs.leave[k] for k in ks]) if r1 - r0 <= CHUNK_ROWS else None)
            for r0, r1, ks in out]


def project_into_limits(gimbal, target_q, theta0, limits, theta0_other=None, runs=None):
    """Joint angles (m, 3) inside `limits` (controller.planner.Limits) whose attitude is nearest to
    target_q (m, 4), exactly (see the module docstring); joints that can turn a whole turn take the
    turn nearest theta0 (m, 3), and where that turn is beyond a stop they are held at it (the other
    joints then take the nearest attitude with it there): a reference that runs a little past a
    stop stays on its turn instead of jumping a whole turn round (branches.choose_states prices
    such a stretch as held at the stop). `theta0_other` (m, 3), when given, is the same reference on
    the other inverse branch (the tracked path of the other branch with the same whole turns): where
    the nearest attitude lies on that branch (nearer to it, every joint taken modulo a turn), its
    turn is taken nearest that, not half a turn from theta0 (where either way round is as near, and
    neighbouring samples would go different ways). Where an exact solution fits, it is returned
    (the nearer of the two branches to theta0 by the rule above, ties to the exact one).

    `runs` (Runs), when given: the rows are runs of consecutive samples of a path, and along each
    run the nearest attitude may give way to another candidate (see Runs) where its jumps would
    cost more error than keeping to a worse one."""
    p = np.asarray(target_q, dtype=np.float64)
    theta0 = np.asarray(theta0, dtype=np.float64)
    m = p.shape[0]
    if m == 0:
        return np.zeros((0, 3))
    if m > CHUNK_ROWS:  # in parts (whole runs each): the candidates of every row at once take memory
        other = None if theta0_other is None else np.asarray(theta0_other, dtype=np.float64)
        parts = []
        for r0, r1, sub in _chunks(m, runs):
            parts.append(project_into_limits(gimbal, p[r0:r1], theta0[r0:r1], limits,
                                             None if other is None else other[r0:r1], sub))
        return np.concatenate(parts)
    lo, hi = limits.low, limits.high
    limited = limited_joints(limits)
    turning = ~limited
    theta, f, ok, exact = _candidates(gimbal, p, lo, hi, limited)
    pick = _best(theta, f, ok, exact, theta0, limited)
    rows = np.arange(m)
    best = theta[rows, pick]
    refs = (theta0, None if theta0_other is None else np.asarray(theta0_other, dtype=np.float64))
    if refs[1] is not None:  # the turns from the reference on the branch the attitude is on
        theta0 = np.where((_wrapped(best - refs[1]) < _wrapped(best - theta0))[:, None], refs[1], theta0)
    if runs is not None:
        changed, run_theta, run_ref = _keep_to_runs(runs, gimbal, p, (theta, f, ok), pick, theta0, refs, limits,
                                                    turning)
        best[changed] = run_theta
        theta0 = theta0.copy()
        theta0[changed] = run_ref
    held = np.zeros((m, 3), dtype=np.int8)  # per sample and joint: 0 free, 1 held at low, 2 at high
    rows = np.arange(m)
    while True:
        # the whole turn of each free turning joint nearest theta0; beyond a stop, held there
        free = turning & (held[rows] == 0)
        t = best[rows] + TWO_PI * np.round((theta0[rows] - best[rows]) / TWO_PI)
        best[rows] = np.where(free, t, best[rows])
        beyond = free & ((t < lo) | (t > hi))
        if not beyond.any():
            return best
        held[rows] = np.where(beyond, np.where(t < lo, 1, 2), held[rows])
        rows = rows[beyond.any(axis=1)]
        for pattern in np.unique(held[rows], axis=0):
            mine = rows[np.all(held[rows] == pattern, axis=1)]
            keep = pattern > 0
            at = np.where(pattern == 1, lo, hi)
            best[mine] = _nearest(gimbal, p[mine], theta0[mine], np.where(keep, at, lo), np.where(keep, at, hi),
                                  limited | keep)
