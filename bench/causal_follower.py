"""The causal baseline a planned replay is measured against (issue 12, DESIGN "The singularity" 3),
and the error measure both share: orientation error against the log's own clock on the control grid.

The baseline sees only the present. At each control tick k (t_k = k / rate_hz from the log's first
sample) it takes the log's orientation at t_k (slerp between the samples around t_k; inside a
capture gap, the last sample before it), the joint solution of it nearest the current joints
(either branch, whole turns per joint, moved inside the position limits by whole turns, else
clipped to them), and makes one ruckig online update per joint toward it: target velocity the
difference of consecutive targets over the period, clipped to 99% of the velocity limit, target
acceleration 0, the rig's velocity, acceleration and jerk limits. Nothing else. Its state after the
update is its joints at t_k.

    t, theta = causal_follow(gimbal, limits, rate_hz, times, quats)
    err_deg, in_gap = clock_error(gimbal, t, theta, times, quats)
"""
from __future__ import annotations

import math

import numpy as np
import ruckig

from controller.stream import LogTarget
from controller.rotation import angle_between

__all__ = ["causal_follow", "clock_error", "control_grid", "gap_mask", "TARGET_VELOCITY_FRACTION"]

TARGET_VELOCITY_FRACTION = 0.99
TWO_PI = 2.0 * math.pi


def control_grid(times, rate_hz: float) -> np.ndarray:
    """t_k = k / rate_hz [s] from the log's first sample to its last (inclusive where it lands)."""
    span = float(times[-1] - times[0])
    return np.arange(int(math.floor(span * rate_hz + 1e-9)) + 1) / rate_hz


def gap_mask(times, t_grid, gap_threshold_s: float) -> np.ndarray:
    """(n,) bool: grid times t_grid [s from the first sample] strictly inside a gap of the log
    longer than gap_threshold_s (where the log has no attitude to follow)."""
    rel = np.asarray(times, dtype=float) - times[0]
    i = np.clip(np.searchsorted(rel, t_grid, side="right") - 1, 0, rel.shape[0] - 2)
    wide = (rel[i + 1] - rel[i]) > gap_threshold_s
    return wide & (t_grid > rel[i]) & (t_grid < rel[i + 1])


def _nearest(sols, theta, lo, hi):
    """The solution (3,) of sols (2, 3) nearest theta (3,), whole turns per joint, inside [lo, hi]
    by whole turns where possible, else clipped."""
    best, best_key = None, None
    for b in range(2):
        cand, miss, dist = [0.0] * 3, 0.0, 0.0
        for j in range(3):
            s = sols[b][j]
            c = s + TWO_PI * round((theta[j] - s) / TWO_PI)
            if c < lo[j]:
                c += TWO_PI * math.ceil((lo[j] - c) / TWO_PI)
            if c > hi[j]:
                c -= TWO_PI * math.ceil((c - hi[j]) / TWO_PI)
            m = max(lo[j] - c, c - hi[j], 0.0)
            if m > 0.0:
                c = min(max(c, lo[j]), hi[j])
            cand[j] = c
            miss = max(miss, m)
            dist += (c - theta[j]) ** 2
        key = (miss > 0.0, miss, dist)
        if best_key is None or key < best_key:
            best, best_key = cand, key
    return best


def causal_follow(gimbal, limits, rate_hz: float, times, quats, gap_threshold_s: float = 0.5, start_theta=None):
    """The baseline's joints (n, 3) rad at the control grid t (n,) s (see the module docstring).
    Starts at rest on the first sample's solution nearest start_theta (default zeros)."""
    times = np.asarray(times, dtype=float)
    t = control_grid(times, rate_hz)
    rel = times - times[0]
    target_q = LogTarget(rel, quats)(t)
    in_gap = gap_mask(times, t, gap_threshold_s)
    if in_gap.any():  # inside a gap the present is the last sample seen
        last = np.clip(np.searchsorted(rel, t, side="right") - 1, 0, rel.shape[0] - 1)
        target_q[in_gap] = np.asarray(quats, dtype=float)[last[in_gap]]
    sols = gimbal.inverse(target_q).tolist()
    lo, hi = limits.low.tolist(), limits.high.tolist()
    dt = 1.0 / rate_hz
    vmax = limits.velocity
    jerk = np.where(np.isfinite(limits.jerk), limits.jerk, 1e9)
    theta0 = np.zeros(3) if start_theta is None else np.asarray(start_theta, dtype=float)
    first = _nearest(sols[0], theta0.tolist(), lo, hi)
    gens, inps, outs = [], [], []
    for j in range(3):
        inp = ruckig.InputParameter(1)
        inp.current_position = [first[j]]
        inp.current_velocity = [0.0]
        inp.current_acceleration = [0.0]
        inp.max_velocity = [float(vmax[j])]
        inp.max_acceleration = [float(limits.acceleration[j])]
        inp.max_jerk = [float(jerk[j])]
        gens.append(ruckig.Ruckig(1, dt))
        inps.append(inp)
        outs.append(ruckig.OutputParameter(1))
    vcap = (TARGET_VELOCITY_FRACTION * vmax).tolist()
    out = np.empty((t.shape[0], 3))
    out[0] = first
    theta = list(first)
    prev = list(first)
    for k in range(1, t.shape[0]):
        target = _nearest(sols[k], theta, lo, hi)
        for j in range(3):
            v = (target[j] - prev[j]) / dt
            v = min(max(v, -vcap[j]), vcap[j])
            inp, res = inps[j], outs[j]
            inp.target_position = [target[j]]
            inp.target_velocity = [v]
            inp.target_acceleration = [0.0]
            gens[j].update(inp, res)
            res.pass_to_input(inp)
            theta[j] = res.new_position[0]
        out[k] = theta
        prev = target
    return t, out


def clock_error(gimbal, t, theta, times, quats, gap_threshold_s: float = 0.5):
    """Orientation error [deg] (n,) of joints theta (n, 3) at times t (n,) [s from the log's first
    sample] against the log's attitude at the same time (slerp between its samples: its own clock),
    and the (n,) mask of times inside a capture gap (left out of the figures)."""
    rel = np.asarray(times, dtype=float) - times[0]
    err = np.degrees(angle_between(gimbal.forward(theta), LogTarget(rel, quats)(t)))
    return err, gap_mask(times, t, gap_threshold_s)
