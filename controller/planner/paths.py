"""Joint paths from orientation sequences: vectorised branch tracking and joint rates.

Shared by the planner's move() and follow(). Joint arrays (..., 3) rad, outer joint first;
orientations (..., 4) w-first payload -> base; angular rates in the base frame.
"""
from __future__ import annotations

import numpy as np

from controller.kinematics import Gimbal
from controller.rotation import wrap_angle

__all__ = ["track_branches", "joint_rates", "align_to", "LOCKED_MARGIN"]

LOCKED_MARGIN = 1e-6  # [rad] below this only t1 +- t3 is meaningful


def track_branches(gimbal: Gimbal, q: np.ndarray) -> np.ndarray:
    """Both continuous joint paths (N, 2, 3) through orientations q (N, 4).

    Per step the two solutions of sample n are matched with those of n + 1 (per-joint
    differences wrapped to +-pi), the cumulative parity of swaps orders them, and each joint is
    unwrapped. Samples at the lock (only t1 +- t3 known) take the split continuous with their
    neighbours. Path 0 starts on inverse branch 0.
    """
    q = np.asarray(q, dtype=np.float64)
    n = q.shape[0]
    sols = gimbal.inverse(q)  # (N, 2, 3)
    locked = gimbal.singularity_margin(sols[:, 0]) < LOCKED_MARGIN  # the same on both branches
    free = np.flatnonzero(~locked)
    out = np.empty((n, 2, 3))
    if free.size == 0:
        ref = np.zeros((2, 3))
        ref[1] = sols[0, 1]
        for k in range(n):  # all at the lock: chain nearest (rare, short)
            for b in range(2):
                ref[b] = gimbal.nearest(q[k], ref[b])
            out[k] = ref
        return out
    fs = sols if free.size == n else sols[free]
    two_pi = 2.0 * np.pi
    if free.size > 1:
        a, b = fs[:-1], fs[1:]
        # per-joint differences wrapped to +-pi (round, not mod: one pass each)
        d_same = b - a
        d_same -= two_pi * np.round(d_same / two_pi)
        d_swap = b[:, ::-1] - a
        d_swap -= two_pi * np.round(d_swap / two_pi)
        same = np.abs(d_same).sum(axis=(1, 2))
        swap = np.abs(d_swap).sum(axis=(1, 2))
        parity = np.concatenate(([0], np.cumsum(swap < same) % 2))
    else:
        parity = np.zeros(1, dtype=int)
    ordered = np.where((parity == 1)[:, None, None], fs[:, ::-1], fs)  # (F, 2, 3): path 0 first
    # unwrap each joint of each path: the cumulative sum of the wrapped steps
    steps = np.diff(ordered, axis=0)
    steps -= two_pi * np.round(steps / two_pi)
    paths = np.empty_like(ordered)
    paths[0] = ordered[0]
    np.cumsum(steps, axis=0, out=paths[1:])
    paths[1:] += ordered[0]
    out[free] = paths
    if locked.any():
        lk = np.flatnonzero(locked)
        # Reference for each locked sample: the nearest free neighbour (previous if any).
        pos = np.searchsorted(free, lk)
        prev = np.clip(pos - 1, 0, free.size - 1)
        nxt = np.clip(pos, 0, free.size - 1)
        use_prev = (pos > 0)
        ref_idx = np.where(use_prev, prev, nxt)
        ref = paths[ref_idx]  # (L, 2, 3)
        for b in range(2):
            out[lk, b] = gimbal.nearest(q[lk], ref[:, b])
            # Keep 2*pi continuity with the reference for every joint.
            out[lk, b] = ref[:, b] + wrap_angle(out[lk, b] - ref[:, b])
    return out


def align_to(paths: np.ndarray, theta0: np.ndarray) -> tuple[int, np.ndarray]:
    """Pick the branch path (of (N, 2, 3)) that passes through theta0 (3,) at sample 0 and
    shift it by whole turns so it starts there. Returns (branch, path (N, 3))."""
    err = wrap_angle(paths[0] - theta0)  # (2, 3)
    b = int(np.argmin(np.abs(err).sum(-1)))
    p = paths[:, b] - np.round((paths[0, b] - theta0) / (2 * np.pi)) * 2 * np.pi
    return b, p


def joint_rates(gimbal: Gimbal, theta, omega, omega_dot) -> tuple[np.ndarray, np.ndarray]:
    """Joint velocity and acceleration (..., 3) that realise base-frame omega, omega_dot (..., 3)
    at joint angles theta (..., 3):  theta_dot = J^-1 omega,  theta_ddot = J^-1 (omega_dot - J_dot theta_dot).
    Non-finite at the lock (J singular)."""
    # Cramer's rule on the Jacobian's columns (no (..., 3, 3) inverse): J^-1 x = (r_i . x) / det
    # with r1 = c2 x c3, r2 = c3 x c1, r3 = c1 x c2.
    J = gimbal.jacobian(theta)
    c1, c2, c3 = J[..., 0], J[..., 1], J[..., 2]
    r1 = np.cross(c2, c3)
    r2 = np.cross(c3, c1)
    r3 = np.cross(c1, c2)
    det = np.sum(c1 * r1, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_det = 1.0 / det
        omega = np.asarray(omega, dtype=np.float64)
        thd = np.stack((np.sum(r1 * omega, axis=-1), np.sum(r2 * omega, axis=-1), np.sum(r3 * omega, axis=-1)), axis=-1) * inv_det[..., None]
        w1 = gimbal.axes[0] * thd[..., 0:1]
        w2 = w1 + c2 * thd[..., 1:2]
        rhs = omega_dot - (np.cross(w1, c2) * thd[..., 1:2] + np.cross(w2, c3) * thd[..., 2:3])
        thdd = np.stack((np.sum(r1 * rhs, axis=-1), np.sum(r2 * rhs, axis=-1), np.sum(r3 * rhs, axis=-1)), axis=-1) * inv_det[..., None]
    # J singular (det 0): non-finite, as with the explicit inverse.
    return thd, thdd
