"""The part of an attitude log to play: read it, choose its yaw origin, cut it to [start, end] s
and scale its clock by the playback speed (what `gimbal replay`, `plan --log` and `validate` play)."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from controller.logs.common import LogError
from controller.logs.reader import AttitudeLog, read_attitude_log

__all__ = ["LogWindow", "read_log_window"]


@dataclass
class LogWindow:
    """A window of `log` to play: t (N,) play times [s] from the window's first sample, already
    divided by the playback `speed` (1 = the log's own pace); q (N, 4) its attitudes (rig base
    frame); dropped: samples the reader dropped (missing attitude, or time not increasing)."""

    log: AttitudeLog
    t: np.ndarray
    q: np.ndarray
    dropped: int
    speed: float = 1.0

    def at_speed(self, speed: float) -> "LogWindow":
        """The same window played at `speed` x real time (LogError unless a positive number)."""
        _check_speed(speed)
        return dataclasses.replace(self, t=self.t * (self.speed / float(speed)), speed=float(speed))


def _check_speed(speed) -> None:
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
        raise LogError(f"--speed must be a positive number or 'auto', got {speed!r}")


def read_log_window(path, *, format: str = "auto", topic=None, columns=None, yaw_origin: str = "first",
                    start: float | None = None, end: float | None = None, speed: float = 1.0,
                    allow_truncated: bool = False) -> LogWindow:
    """Read the log at `path` (see read_attitude_log for format/topic/columns/allow_truncated), apply the yaw
    origin ("first" or "absolute"), keep [start, end] s from its first sample (None: its ends) and
    play it at `speed` x real time. Raises LogError with a one-line reason naming the file or the
    option that is wrong."""
    _check_speed(speed)
    try:
        log = read_attitude_log(path, format=format, topic=topic, columns=columns, allow_truncated=allow_truncated)
    except OSError as exc:
        raise LogError(str(exc).splitlines()[0] if str(exc) else f"{path}: cannot read") from None
    if len(log) == 0:
        raise LogError(f"{path}: no usable attitude samples")
    if len(log) == 1 and log.non_increasing:
        raise LogError(f"{path}: its time never increases: {log.non_increasing} of its samples are no later than "
                       "the first (a log to play needs two or more in time order)")
    if len(log) == 1:
        raise LogError(f"{path}: only one usable attitude sample (a log to play needs two or more)")
    log = log.yaw_origin(yaw_origin)
    first = 0.0 if start is None else float(start)
    if first >= log.duration:
        raise LogError(f"--start {first:g} s is past the end of {path} (it lasts {log.duration:.3f} s)")
    last = log.duration if end is None else float(end)
    if not (math.isfinite(first) and math.isfinite(last)) or first < 0 or last <= first:
        raise LogError(f"--start {first:g} / --end {last:g}: need 0 <= start < end (s from the log's first sample)")
    keep = (log.t >= first - 1e-9) & (log.t <= last + 1e-9)
    if keep.sum() < 2:
        raise LogError(f"{path}: fewer than 2 samples between {first:g} s and {last:g} s "
                       f"(the log lasts {log.duration:.3f} s)")
    t = (log.t[keep] - log.t[keep][0]) / speed
    return LogWindow(log, t, log.q[keep], int(log.dropped + log.non_increasing), float(speed))
