"""Feasibility of a sampled joint reference under the joint limits (a step of follow()): per sample
and joint, whether velocity, acceleration, jerk (of the quintic Hermite interpolant between
samples), position or continuity is violated."""
from __future__ import annotations

import numpy as np

from controller.planner.joint_trajectory import peak_interval_jerk
from controller.planner.limits import Limits
from controller.planner.transitions import RATE_MARGIN

__all__ = ["feasibility_codes", "OK", "VELOCITY", "ACCELERATION", "JERK", "POSITION", "JUMP", "CODE_NAMES",
           "JUMP_TOLERANCE_RAD", "position_jumps", "BIG_JUMP_RAD", "piece_codes", "inner_limits", "STOP_MARGIN_RAD"]

OK, VELOCITY, ACCELERATION, JERK, POSITION, JUMP = 0, 1, 2, 3, 4, 5
CODE_NAMES = {VELOCITY: "velocity", ACCELERATION: "acceleration", JERK: "jerk", POSITION: "position",
              JUMP: "lock or unwind"}
# A position step this far [rad] from what the sampled velocities explain is a jump (an unwind, a
# branch switch, or a rate that is infinite at the lock).
JUMP_TOLERANCE_RAD = 1e-2
STOP_MARGIN_RAD = 1e-5  # follow() plans this far inside every stop (1 kHz interpolation round-off stays inside)


def inner_limits(limits: Limits) -> Limits:
    """`limits` with every stop moved STOP_MARGIN_RAD inwards: what follow() plans against."""
    pos = limits.position + np.array([STOP_MARGIN_RAD, -STOP_MARGIN_RAD])
    return Limits(pos, limits.velocity, limits.acceleration, limits.jerk)


# A step this far [rad] from what the velocities explain is a discontinuity of the reference itself
# (a whole turn, a branch switch), not fast motion: it is crossed by one transition, never smoothed.
BIG_JUMP_RAD = 0.3


def position_jumps(th, thd, dt, tolerance=BIG_JUMP_RAD):
    """(n, 3) bool: both samples of each step of th (n, 3) [rad] that is more than `tolerance` rad
    from the trapezoid of its velocities thd (n, 3) [rad/s] (non-finite velocities count as 0)."""
    n = th.shape[0]
    out = np.zeros((n, 3), dtype=bool)
    if n < 2:
        return out
    v = np.where(np.isfinite(thd), thd, 0.0)
    big = np.abs(np.diff(th, axis=0) - 0.5 * dt * (v[1:] + v[:-1])) > tolerance
    out[1:] |= big
    out[:-1] |= big
    return out


def feasibility_codes(limits: Limits, th, thd, thdd, dt):
    """Why each sample of a joint reference is infeasible: int8 codes (n, 3) per sample and joint,
    one of OK, VELOCITY, ACCELERATION, JERK, POSITION, JUMP (a position step the velocities do not
    explain, or a non-finite rate). th, thd, thdd: (n, 3) rad, rad/s, rad/s^2 at spacing dt [s];
    a rate counts as over its limit beyond RATE_MARGIN of it. Earlier codes win (velocity first);
    JUMP overrides the rate codes and POSITION fills in where the rates are fine."""
    n = th.shape[0]
    code = np.zeros((n, 3), dtype=np.int8)
    finite = np.isfinite(thd) & np.isfinite(thdd)
    v = np.where(finite, thd, 0.0)
    a = np.where(finite, thdd, 0.0)
    code[np.abs(v) > limits.velocity * RATE_MARGIN] = VELOCITY
    code[(code == OK) & (np.abs(a) > limits.acceleration * RATE_MARGIN)] = ACCELERATION
    if n > 1:
        bad = peak_interval_jerk(th, v, a, dt) > limits.jerk * RATE_MARGIN
        jb = np.zeros((n, 3), dtype=bool)
        jb[1:] |= bad
        jb[:-1] |= bad
        code[(code == OK) & jb] = JERK
        # Continuity: position step against the trapezoid of the velocities.
        step = np.diff(th, axis=0) - 0.5 * dt * (v[1:] + v[:-1])
        jump = np.zeros((n, 3), dtype=bool)
        jump[1:] = np.abs(step) > JUMP_TOLERANCE_RAD
        code[jump | ~finite] = JUMP
    else:
        code[~finite] = JUMP
    code[(code == OK) & ((th < limits.low) | (th > limits.high))] = POSITION
    return code


def piece_codes(limits: Limits, piece, th, thd, thdd, dt):
    """feasibility_codes (K, 3) of each gap-free piece of a reference on the grid (`piece` (K,) the
    piece of each sample, -1 in gaps, where the code is OK: gaps are bridged separately)."""
    code = np.zeros(th.shape, dtype=np.int8)
    idx = np.flatnonzero(piece >= 0)
    if idx.size == 0:
        return code
    cuts = np.flatnonzero((np.diff(idx) > 1) | (np.diff(piece[idx]) != 0)) + 1
    for part in np.split(idx, cuts):
        a, b = int(part[0]), int(part[-1]) + 1
        code[a:b] = feasibility_codes(limits, th[a:b], thd[a:b], thdd[a:b], dt)
    return code
