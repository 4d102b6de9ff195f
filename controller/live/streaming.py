"""The rate of a stream of orientation targets: a client that sends a moving target many times a
second (a script at 50 Hz, a ground station's stick) without saying how fast it moves gets it
estimated from the last targets, so the rig arrives at each one moving with it instead of stopping
at each; and when the stream ends, the rig comes to rest at the last target soon after.

A rate is estimated only from a consistent stream: three targets or more, each within
STREAM_GAP_S of the one before, whose successive rates agree in direction (within
CONSISTENT_DEG) and size (within RATE_RATIO). A single step (a new target after a pause, or after
a run of repeats of the same target, as autopilots resend theirs) is never read as a rate. The
estimate expires EXPIRY_INTERVALS stream intervals after the last target.

Quaternions (w, x, y, z) payload -> base; rates rad/s in the base frame; times s.
"""
from __future__ import annotations

import math

import numpy as np

from controller.rotation import quat_conjugate, quat_multiply, rotvec_from_quat

__all__ = ["TargetStream", "STREAM_GAP_S", "CONSISTENT_DEG", "RATE_RATIO", "EXPIRY_INTERVALS"]

STREAM_GAP_S = 0.25        # targets further apart than this are not a stream
CONSISTENT_DEG = 45.0      # successive rates within this angle of each other ...
RATE_RATIO = 2.0           # ... and within this factor of each other's size
EXPIRY_INTERVALS = 2.5     # an estimated rate holds this many intervals past the last target


class TargetStream:
    """Successive orientation targets -> their rate. :meth:`update` with each new target returns
    (omega (3,) rad/s or None, the time [s] after which the estimate no longer holds)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        """Forget the stream (a target of another kind came, or a target with its own rate)."""
        self._q = None
        self._t = -math.inf
        self._w = None

    def update(self, q, t: float) -> tuple[np.ndarray | None, float]:
        q = np.asarray(q, dtype=float)
        dt = t - self._t
        w = None
        if self._q is not None and 0.0 < dt <= STREAM_GAP_S:
            w = rotvec_from_quat(quat_multiply(q, quat_conjugate(self._q))) / dt
        estimate = None
        if w is not None and self._w is not None:
            a, b = float(np.linalg.norm(w)), float(np.linalg.norm(self._w))
            if a > 0.0 and b > 0.0 and 1.0 / RATE_RATIO <= a / b <= RATE_RATIO:
                if float(np.dot(w, self._w)) / (a * b) >= math.cos(math.radians(CONSISTENT_DEG)):
                    estimate = 0.5 * (w + self._w)
        self._q, self._t, self._w = q, t, w
        return estimate, (t + EXPIRY_INTERVALS * dt if estimate is not None else math.inf)
