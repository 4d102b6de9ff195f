"""The reference of a followed log on the control grid (a step of follow()): the log's own clock
(grid sample k is log time k / rate_hz from the first sample, always), the gap-free pieces sampled
with the C2 quaternion spline, and both inverse branches tracked continuously over the whole log,
across its gaps too (so the whole-turn choice is global).

Joint arrays (..., 3) rad, outer joint first; quaternions (..., 4) w-first payload -> base; angular
rates in the base frame; times in seconds from the log's first sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.planner.paths import joint_rates, track_branches
from controller.rotation import quat_continuous, slerp
from controller.trajectory import QuaternionSpline

__all__ = ["GridReference", "grid_reference", "reference_rates", "Gap"]


@dataclass(frozen=True)
class Gap:
    """A capture gap: grid samples `before` (the last one with the log's attitude) and `after` (the
    first one again), and the log times [s from the first sample] of the samples around it."""

    before: int
    after: int
    t_start: float
    t_end: float


@dataclass
class GridReference:
    """The log on the control grid. t (K,) s = k / rate_hz; valid (K,) bool: inside a gap-free piece
    (elsewhere the log has no attitude); q (K, 4) the spline's attitude (in gaps: slerp across the gap,
    what a replay's target shows there); omega, omega_dot (K, 3) [rad/s, rad/s^2] (0 in gaps);
    fam (K, 2, 3) both tracked branch paths (NaN in gaps); gaps: list of Gap; piece (K,) int: index of
    the gap-free piece a sample belongs to (-1 in gaps)."""

    t: np.ndarray
    valid: np.ndarray
    q: np.ndarray
    omega: np.ndarray
    omega_dot: np.ndarray
    fam: np.ndarray
    gaps: list
    piece: np.ndarray

    @property
    def n(self) -> int:
        return int(self.t.shape[0])


END_PAD = 8  # extrapolated keyframes past each end of a piece (see _padded_spline)
# [rad] closer to the lock than this, J^-1 omega is round-off (its error grows as 1 / margin^2 in the
# acceleration): the rates there are interpolated from the samples around (reference_rates)
RATES_LOCK_MARGIN = 1e-4


def _padded_spline(t, q) -> QuaternionSpline:
    """The C2 spline of one piece (t (n,) s, q (n, 4)), built with END_PAD keyframes extrapolated
    past each end (the cubic through the last four keyframes, at the end's own spacing): the
    spline's natural end condition (zero second derivative) then falls outside the log, where its
    effect has died away, instead of bending the path (and its jerk) at the log's first and last
    samples. Pieces of fewer than four samples are splined as they are."""
    n = t.shape[0]
    if n < 4:
        return QuaternionSpline(t, q)
    y = quat_continuous(q)
    parts_t, parts_q = [t], [y]
    for side in (0, 1):
        tt = t[:4] if side == 0 else t[-4:]
        yy = y[:4] if side == 0 else y[-4:]
        h = (tt[1] - tt[0]) if side == 0 else (tt[-1] - tt[-2])
        step = -h if side == 0 else h
        new_t = (tt[0] if side == 0 else tt[-1]) + step * np.arange(1, END_PAD + 1)
        # Lagrange cubic through the four end keyframes, evaluated at new_t (per quaternion component)
        basis = np.ones((END_PAD, 4))
        for i in range(4):
            for m in range(4):
                if m != i:
                    basis[:, i] *= (new_t - tt[m]) / (tt[i] - tt[m])
        new_q = basis @ yy
        if side == 0:
            parts_t.insert(0, new_t[::-1])
            parts_q.insert(0, new_q[::-1])
        else:
            parts_t.append(new_t)
            parts_q.append(new_q)
    qq = np.concatenate(parts_q)
    norm = np.linalg.norm(qq, axis=1, keepdims=True)
    if np.any(norm < 1e-6):  # a wild extrapolation (a jump at an end): spline the piece as it is
        return QuaternionSpline(t, q)
    return QuaternionSpline(np.concatenate(parts_t), qq / norm)


def grid_reference(gimbal, times, quats, rate_hz: float, gap_threshold_s: float) -> GridReference:
    """The GridReference of the validated log (times (N,) s strictly increasing, quats (N, 4) unit):
    the grid spans from the first sample to the last (a last partial period is dropped); the log is
    cut into pieces where consecutive samples are more than gap_threshold_s apart."""
    rel = times - times[0]
    n = int(math.floor(rel[-1] * rate_hz + 1e-9)) + 1
    t = np.arange(n) / rate_hz
    q = np.zeros((n, 4))
    q[:, 0] = 1.0
    omega = np.zeros((n, 3))
    omega_dot = np.zeros((n, 3))
    valid = np.zeros(n, dtype=bool)
    piece = np.full(n, -1, dtype=np.int64)
    cut = np.flatnonzero(np.diff(rel) > gap_threshold_s) + 1
    bounds = np.concatenate(([0], cut, [rel.shape[0]]))
    spans = []  # (k0, k1, i0, i1): grid samples k0..k1 inclusive cover log samples i0..i1-1
    for i0, i1 in zip(bounds[:-1], bounds[1:]):
        k0 = int(math.ceil(rel[i0] * rate_hz - 1e-9))
        k1 = min(n - 1, int(math.floor(rel[i1 - 1] * rate_hz + 1e-9)))
        if k1 < k0:
            continue  # a piece between two grid samples: nothing of it lands on the clock
        ks = slice(k0, k1 + 1)
        if i1 - i0 == 1:
            q[ks] = quats[i0]
        else:
            q[ks], omega[ks], omega_dot[ks] = _padded_spline(rel[i0:i1], quats[i0:i1]).sample(t[ks])
        valid[ks] = True
        piece[ks] = len(spans)
        spans.append((k0, k1, int(i0), int(i1)))
    gaps = []
    for (a0, a1, _, ai1), (b0, _, bi0, _) in zip(spans[:-1], spans[1:]):
        gaps.append(Gap(a1, b0, float(rel[ai1 - 1]), float(rel[bi0])))
        if b0 - a1 > 1:  # the target a replay shows in the gap: slerp across it
            u = (np.arange(a1 + 1, b0) - a1) / (b0 - a1)
            q[a1 + 1:b0] = slerp(np.broadcast_to(q[a1], (u.shape[0], 4)), np.broadcast_to(q[b0], (u.shape[0], 4)), u)
    fam = np.full((n, 2, 3), np.nan)
    idx = np.flatnonzero(valid)
    if idx.size:
        fam[idx] = track_branches(gimbal, q[idx])
    return GridReference(t, valid, q, omega, omega_dot, fam, gaps, piece)


def reference_rates(gimbal, theta, omega, omega_dot, piece):
    """Joint velocity and acceleration (K, 3) of the joint path theta (K, 3) that realises omega,
    omega_dot (Jacobian inverse, paths.joint_rates), defined through the lock: where the margin is
    below RATES_LOCK_MARGIN (the Jacobian is (nearly) singular and J^-1 omega is (nearly) 0/0 on a
    path through the lock) the rates are interpolated from the nearest samples of the same gap-free piece (`piece`
    (K,) int, -1 in gaps, where the rates are 0). Non-finite where a whole piece sits at the lock."""
    thd = np.zeros_like(theta)
    thdd = np.zeros_like(theta)
    ok = piece >= 0
    if not ok.any():
        return thd, thdd
    thd[ok], thdd[ok] = joint_rates(gimbal, theta[ok], omega[ok], omega_dot[ok])
    locked = ok & ((gimbal.singularity_margin(np.where(ok[:, None], theta, 0.0)) < RATES_LOCK_MARGIN)
                   | ~np.isfinite(thd).all(axis=1) | ~np.isfinite(thdd).all(axis=1))
    if not locked.any():
        return thd, thdd
    for p in np.unique(piece[locked]):
        mine = piece == p
        good = np.flatnonzero(mine & ~locked)
        fix = np.flatnonzero(mine & locked)
        if good.size == 0:
            thd[fix] = np.nan
            thdd[fix] = np.nan
            continue
        for j in range(3):
            thd[fix, j] = np.interp(fix, good, thd[good, j])
            thdd[fix, j] = np.interp(fix, good, thdd[good, j])
    return thd, thdd
