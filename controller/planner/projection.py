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
"""
from __future__ import annotations

import itertools

import numpy as np

from controller.rotation import quat_from_axis_angle, quat_product

__all__ = ["project_into_limits", "limited_joints"]

TWO_PI = 2.0 * np.pi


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


def _nearest(gimbal, p, theta0, lo, hi, limited):
    """The search of project_into_limits for the targets p (m, 4) with the joint ranges lo, hi (3,)
    and `limited` (3,) bool (the joints whose ranges the search keeps; a joint held at a stop has
    lo = hi there): joint angles (m, 3), a joint that is not limited on whatever turn the search
    gives it."""
    m = p.shape[0]
    axes = [_axis_quat(a) for a in gimbal.axes]
    one = np.array([1.0, 0.0, 0.0, 0.0])
    best_f = np.full(m, -1.0)
    best = np.zeros((m, 3))
    # exact solutions first (both branches): inside when every limited joint fits its range
    sols = gimbal.inverse(p)
    best_d = np.full(m, np.inf)
    for b in range(2):
        ok = np.ones(m, dtype=bool)
        th = sols[:, b].copy()
        for j in np.flatnonzero(limited):
            th[:, j], fits = _turn_inside(th[:, j], lo[j], hi[j])
            ok &= fits
        d = np.abs(np.where(limited, th - theta0, (th - theta0 + np.pi) % TWO_PI - np.pi)).sum(axis=1)
        take = ok & (d < best_d)
        best[take], best_f[take], best_d[take] = th[take], 1.0, d[take]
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
                take = ok & (f > best_f + 1e-15)
                best[take], best_f[take] = th[take], f[take]
    return best


def project_into_limits(gimbal, target_q, theta0, limits, theta0_other=None):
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
    (the nearer of the two branches to theta0 by the rule above, ties to the exact one)."""
    p = np.asarray(target_q, dtype=np.float64)
    theta0 = np.asarray(theta0, dtype=np.float64)
    m = p.shape[0]
    if m == 0:
        return np.zeros((0, 3))
    lo, hi = limits.low, limits.high
    limited = limited_joints(limits)
    turning = ~limited
    best = _nearest(gimbal, p, theta0, lo, hi, limited)
    if theta0_other is not None:  # the turns from the reference on the branch the attitude is on
        other = np.asarray(theta0_other, dtype=np.float64)
        wrapped = lambda d: np.abs((d + np.pi) % TWO_PI - np.pi).sum(axis=1)  # noqa: E731
        theta0 = np.where((wrapped(best - other) < wrapped(best - theta0))[:, None], other, theta0)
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
