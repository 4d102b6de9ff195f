"""Reading any attitude log into the rig's base frame: format detection, the frame change of
NED/FRD logs, and the rules every reader's samples pass (the first step of a replay).

`read_attitude_log(path)` turns a PX4 ULog, an ArduPilot DataFlash log, a MAVLink telemetry
log, a ROS 1 / ROS 2 bag or a CSV file into an `AttitudeLog`:

- ``t``: (N,) float64 seconds from the first kept sample, strictly increasing;
- ``q``: (N, 4) float64 unit quaternions (w, x, y, z), payload -> rig base (z up), sign-continuous.

Frames (DESIGN.md, "Frames"): NED/FRD logs (PX4, ArduPilot, MAVLink) are mapped to the rig by
R_rig = D R_log D with D = diag(1, -1, -1), which for a quaternion is (w, x, y, z) -> (w, x, -y, -z).
Under that map a NED yaw psi (heading, clockwise seen from above) becomes rig yaw -psi
(counter-clockwise about z up); roll keeps its sign and pitch changes sign (nose down is negative
pitch in NED and positive rotation about the rig's y-left axis). ENU/FLU logs (ROS, most CSV) need
no map.

Every reader returns raw samples in the log's own frame; `_finish` then drops missing samples,
normalises, enforces strictly increasing time, maps the frame and makes the signs continuous, so
the rules are the same for every format. Each failure is a `LogError` (a ValueError) whose message
is one line naming the file, the record or line where known, and the problem.
"""
from __future__ import annotations

import dataclasses
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from controller import rotation
from controller.logs.common import FRAME_ENU, FRAME_NED, LogError, Loss, RawAttitude
from controller.logs.tables import read_csv
from controller.logs.mavlink import read_dataflash, read_tlog
from controller.logs.px4 import read_ulog
from controller.logs.ros import read_rosbag

__all__ = [
    "AttitudeLog",
    "LogError",
    "FORMATS",
    "EXTENSIONS",
    "FRAME_NED",
    "FRAME_ENU",
    "read_attitude_log",
    "detect_format",
    "ned_to_enu",
    "apply_yaw_origin",
]

FORMATS = ("ulog", "dataflash", "tlog", "rosbag", "csv")

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95"
ROSBAG1_MAGIC = b"#ROSBAG V2.0"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
# File name suffixes each format is known by (lower case); detect_format falls back on them.
EXTENSIONS = {
    ".ulg": "ulog",
    ".ulog": "ulog",
    ".bin": "dataflash",
    ".tlog": "tlog",
    ".mavlink": "tlog",
    ".bag": "rosbag",
    ".mcap": "rosbag",
    ".db3": "rosbag",
    ".csv": "csv",
    ".tsv": "csv",
    ".txt": "csv",
}
# Quaternions shorter than this are treated as "no attitude" rather than normalised.
_MIN_QUAT_NORM = 1e-3
# Samples whose quaternion norm differs from the log's median norm by more than this fraction are
# damaged values (every format writes unit quaternions, or one scale throughout).
_MAX_NORM_SPREAD = 0.1


@dataclass(frozen=True)
class AttitudeLog:
    """An attitude log in the rig's base convention.

    Attributes:
        t: (N,) float64 seconds from the first sample, strictly increasing.
        q: (N, 4) float64 unit quaternions (w, x, y, z), payload -> rig base (z up, x forward,
            y left), sign-continuous (q[i] . q[i-1] >= 0).
        source_frame: the frame the log was recorded in, "NED/FRD" or "ENU/FLU".
        format: the reader used: "ulog", "dataflash", "tlog", "rosbag" or "csv".
        dropped: number of samples dropped because their quaternion was missing, zero or NaN.
        non_increasing: number of samples dropped because their time did not increase.
        notes: human-readable findings (source message/topic/columns, time unit, resets, ...).
        path: the file or bag directory read.
        yaw_origin_mode: "absolute" as read; "first" once `yaw_origin("first")` was applied.
    """

    t: np.ndarray
    q: np.ndarray
    source_frame: str
    format: str
    dropped: int = 0
    non_increasing: int = 0
    notes: list[str] = field(default_factory=list)
    path: Path | None = None
    yaw_origin_mode: str = "absolute"

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last sample."""
        return float(self.t[-1]) if len(self) else 0.0

    @property
    def rate_hz(self) -> float:
        """Mean sample rate in Hz ((N - 1) / duration); 0 for fewer than two samples."""
        return (len(self) - 1) / self.duration if len(self) > 1 and self.duration > 0 else 0.0

    @property
    def losses(self) -> list[str]:
        """The notes that say what was lost or not taken as the file says (common.Loss)."""
        return [note for note in self.notes if isinstance(note, Loss)]

    def yaw_origin(self, mode: str = "first") -> "AttitudeLog":
        """Return this log with the chosen yaw origin (see `apply_yaw_origin`)."""
        return apply_yaw_origin(self, mode)


def ned_to_enu(q: np.ndarray) -> np.ndarray:
    """Map (..., 4) quaternions body FRD -> NED into body FLU -> ENU (rig) terms.

    R_rig = D R D with D = diag(1, -1, -1); for q = (w, x, y, z) that is (w, x, -y, -z).
    The map is its own inverse.
    """
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, 1.0, -1.0, -1.0])


def apply_yaw_origin(log: AttitudeLog, mode: str = "first") -> AttitudeLog:
    """Choose where yaw is measured from.

    mode "first" (the replay default): left-multiply every sample by one pure rotation about the
    base z axis so the first sample has yaw 0 (intrinsic 'ZYX' yaw, i.e. the heading of the
    payload's x axis projected on the base x-y plane); roll and pitch are untouched.
    mode "absolute": the log as recorded (undoes nothing: a log already shifted stays shifted).
    """
    if mode == "absolute":
        return log
    if mode != "first":
        raise ValueError(f"yaw origin mode must be 'first' or 'absolute', got {mode!r}")
    if log.yaw_origin_mode == "first" or len(log) == 0:
        return log
    yaw0 = float(rotation.euler_from_quat(log.q[0], "ZYX")[0])
    qz = rotation.quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), -yaw0)
    q = rotation.quat_multiply(qz, log.q)
    notes = [*log.notes, f"yaw origin 'first': rotated by {np.degrees(-yaw0):.2f} deg about base z"]
    return dataclasses.replace(log, q=q, notes=notes, yaw_origin_mode="first")


def detect_format(path: str | os.PathLike) -> str:
    """Tell a log's format from its magic bytes, then its extension.

    Returns one of FORMATS; raises LogError when neither settles it.
    """
    path = Path(path)
    if path.is_dir():
        if (path / "metadata.yaml").is_file():  # (a folder of .db3 or .mcap files without it is not a bag)
            return "rosbag"
        raise LogError(f"{path}: a directory that is not a ROS 2 bag (no metadata.yaml)")
    try:
        with path.open("rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not head:
        raise LogError(f"{path}: file is empty")
    if head.startswith(ULOG_MAGIC[:4]):  # the reader checks the version bytes
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    if head.startswith(ROSBAG1_MAGIC) or head.startswith(MCAP_MAGIC) or head.startswith(SQLITE_MAGIC):
        return "rosbag"
    # A tlog has no magic, but its frames are binary (0xFE/0xFD at byte 8): no text table looks like
    # one, so the content wins over a name such as 'flight.csv' (read as text, it was 'not UTF-8').
    if _looks_like_tlog(head):
        return "tlog"
    ext = EXTENSIONS.get(path.suffix.lower())
    if ext is not None:
        return ext
    if head.startswith(b"FMT,"):
        return "dataflash"  # DataFlash text log
    if _looks_like_text(head):
        return "csv"
    raise LogError(f"{path}: cannot tell the log format from its first bytes or its name; give it (--format, "
                   "format=)")


def read_attitude_log(
    path: str | os.PathLike,
    format: str = "auto",
    *,
    topic: str | None = None,
    columns: str | Sequence[str] | Mapping[str, str | int] | None = None,
    frame: str = "auto",
    allow_truncated: bool = False,
) -> AttitudeLog:
    """Read a vehicle attitude log.

    Args:
        path: a log file, or a ROS 2 bag directory.
        format: "auto" (magic bytes, then extension) or one of "ulog", "dataflash", "tlog",
            "rosbag", "csv".
        topic: ROS bags only: the sensor_msgs/Imu topic to read (default: the only Imu topic,
            else the one named like ``imu/data``).
        columns: CSV only: which header columns hold time and quaternion, as
            "t,qw,qx,qy,qz" (header names in that order), a sequence of 5 names, or a mapping
            {"t": name_or_index, "qw": ..., "qx": ..., "qy": ..., "qz": ...}.
        frame: "auto" (the format's native frame: NED/FRD for PX4/ArduPilot/MAVLink, ENU/FLU for
            ROS and CSV), "ned" or "enu" to state the log's frame explicitly.
        allow_truncated: a ULog whose last message is cut off, a CSV whose last line is short
            or cut, or a ROS 1 bag without its index (its recorder died) or cut off, is a
            LogError unless this is True; then the complete part is read and noted.

    Returns:
        AttitudeLog with t (N,) seconds from the first sample and q (N, 4) w-first unit
        quaternions payload -> rig base (z up), yaw absolute (see `AttitudeLog.yaw_origin`).

    Raises:
        LogError: one line naming the file, the record/line where known, and the problem.
    """
    path = Path(path)
    try:
        info = path.stat()
    except OSError as exc:  # (not there, a link to nowhere or a loop of links, a folder we may not enter)
        raise LogError(f"{path}: file not found" if isinstance(exc, FileNotFoundError)
                       else f"{path}: cannot read: {exc.strerror or exc}") from None
    if not (stat.S_ISREG(info.st_mode) or stat.S_ISDIR(info.st_mode)):
        # (/dev/zero with format="csv" was read until memory ran out)
        raise LogError(f"{path}: not a regular file (a device, FIFO or socket); a log is a file or a ROS 2 bag folder")
    if format == "auto" and stat.S_ISDIR(info.st_mode) and not (path / "metadata.yaml").is_file() and any(
            p.suffix.lower() in (".db3", ".mcap") for p in path.iterdir()):
        fmt = "rosbag"  # a bag folder that lost its metadata.yaml (not a bag to detect_format: see read_rosbag)
    elif format == "auto":
        fmt = detect_format(path)
    elif format in FORMATS:
        fmt = format
    else:
        raise LogError(f"{path}: unknown format {format!r}; expected 'auto' or one of {', '.join(FORMATS)}")
    frame_key = str(frame).lower()
    if frame_key not in ("auto", "ned", "enu"):
        raise LogError(f"{path}: unknown frame {frame!r}; expected 'auto', 'ned' or 'enu'")
    if topic is not None and fmt != "rosbag":
        raise LogError(f"{path}: topic= applies to ROS bags only (this is read as {fmt})")
    if columns is not None and fmt != "csv":
        raise LogError(f"{path}: columns= applies to CSV files only (this is read as {fmt})")

    if fmt == "ulog":
        raw = read_ulog(path, allow_truncated=allow_truncated)
    elif fmt == "dataflash":
        raw = read_dataflash(path)
    elif fmt == "tlog":
        raw = read_tlog(path)
    elif fmt == "rosbag":
        raw = read_rosbag(path, topic=topic, allow_truncated=allow_truncated)
    else:
        raw = read_csv(path, columns=columns, allow_truncated=allow_truncated)

    named = EXTENSIONS.get(path.suffix.lower())
    if format == "auto" and named is not None and named != fmt:
        raw.notes.append(Loss(f"read as {fmt} by its content, though its name ({path.suffix}) says {named}"))
    if frame_key == "auto":
        source_frame = raw.frame
    else:
        source_frame = FRAME_NED if frame_key == "ned" else FRAME_ENU
        if source_frame != raw.frame:
            raw.notes.append(f"frame stated as {source_frame} (the format's native frame is {raw.frame})")
    return _finish(path, fmt, raw, source_frame)


def _finish(path: Path, fmt: str, raw: RawAttitude, source_frame: str) -> AttitudeLog:
    """Apply the rules shared by every reader to raw samples in the log's own frame."""
    t = np.asarray(raw.t, dtype=np.float64).reshape(-1)
    q = np.asarray(raw.q, dtype=np.float64).reshape(-1, 4)
    notes = list(raw.notes)
    n_total = t.shape[0]
    if n_total == 0:
        raise LogError(f"{path}: {raw.what}: no samples")

    norm = _quat_norms(q)
    good_q = np.all(np.isfinite(q), axis=1) & (norm > _MIN_QUAT_NORM)
    if raw.missing is not None:
        good_q &= ~np.asarray(raw.missing, dtype=bool)
    # A quaternion far from the log's own scale is a damaged value (a flipped exponent bit of a
    # float32 q[2] = 3e38 normalises to a 180 deg turn): counted with the missing ones, not kept.
    off_scale = np.zeros_like(good_q)
    if np.any(good_q):
        scale = float(np.median(norm[good_q]))
        off_scale = good_q & (np.abs(norm / scale - 1.0) > _MAX_NORM_SPREAD)
        good_q &= ~off_scale
    good_t = np.isfinite(t)
    dropped = int(np.count_nonzero(~good_q))
    bad_t = int(np.count_nonzero(good_q & ~good_t))
    if dropped:
        first_bad = int(np.flatnonzero(~good_q)[0])
        notes.append(Loss(
            f"dropped {dropped} of {n_total} samples with a missing, zero, NaN or damaged quaternion "
            f"(first at {raw.label(first_bad)})"
        ))
    if np.any(off_scale):
        first_off = int(np.flatnonzero(off_scale)[0])
        notes.append(Loss(f"of those, {int(np.count_nonzero(off_scale))} have a quaternion norm far from the log's "
                          f"median {scale:.3g} (first at {raw.label(first_off)}: norm {norm[first_off]:.3g}; damaged "
                          "values?)"))
    if bad_t:
        notes.append(Loss(f"dropped {bad_t} samples with a missing or NaN time"))
    keep = good_q & good_t
    if not np.any(good_q):
        raise LogError(f"{path}: {raw.what}: no valid quaternion in {n_total} samples (all missing, zero or NaN)")
    if not np.any(keep):
        raise LogError(f"{path}: {raw.what}: no valid time in {n_total} samples (every sample with a quaternion has a "
                       "missing or NaN time)")
    index = np.flatnonzero(keep)
    t, q = t[index], q[index]
    q = rotation.quat_normalize(q)
    off_unit = float(np.max(np.abs(norm[index] - 1.0)))
    if off_unit > 1e-3:
        notes.append(f"normalised quaternions (largest norm error {off_unit:.3g})")

    # A lone time far ahead of both neighbours (a damaged timestamp: one flipped bit of TimeUS) would
    # otherwise hide every later sample behind it: it is dropped and counted as not increasing.
    spikes = _time_spikes(t)
    if spikes.size:
        notes.append(Loss(f"dropped {spikes.size} samples whose time jumps ahead of both neighbours (a damaged "
                          f"timestamp?), first at {raw.label(int(index[spikes[0]]))}: {t[spikes[0]]:.6g} s"))
        spiked = np.ones(t.shape[0], dtype=bool)
        spiked[spikes] = False
        t, q, index = t[spiked], q[spiked], index[spiked]

    # Strictly increasing time: keep a sample only when it is later than every sample kept before.
    prior_max = np.maximum.accumulate(np.concatenate(([-np.inf], t[:-1])))
    increasing = t > prior_max
    non_increasing = int(np.count_nonzero(~increasing))
    if non_increasing:
        back = np.flatnonzero(t[1:] < t[:-1] - 1.0)
        detail = ""
        if back.size:
            i = int(index[back[0] + 1])
            detail = f"; time jumps back by {t[back[0]] - t[back[0] + 1]:.3f} s at {raw.label(i)} (a reboot?)"
        notes.append(Loss(f"dropped {non_increasing} samples whose time did not increase{detail}"))
        t, q, index = t[increasing], q[increasing], index[increasing]

    if source_frame == FRAME_NED:
        q = ned_to_enu(q)
        notes.append("mapped NED/FRD -> rig base (z up) by D R D, D = diag(1, -1, -1)")
    q = _sign_continuous(q)
    t = t - t[0]
    if t.shape[0] > 1:
        notes.append(f"{t.shape[0]} samples over {t[-1]:.3f} s (mean {(t.shape[0] - 1) / t[-1]:.2f} Hz)")
    else:
        notes.append("a single sample")
    return AttitudeLog(
        t=t,
        q=q,
        source_frame=source_frame,
        format=fmt,
        dropped=dropped,
        non_increasing=non_increasing + int(spikes.size),
        notes=notes,
        path=path,
    )


def _quat_norms(q: np.ndarray) -> np.ndarray:
    """(N, 4) -> (N,) Euclidean norms, without overflow for huge components (inf/NaN rows: inf/NaN)."""
    with np.errstate(all="ignore"):
        big = np.max(np.abs(q), axis=1)
        safe = np.where(np.isfinite(big) & (big > 0), big, 1.0)
        return np.linalg.norm(q / safe[:, None], axis=1) * np.where(np.isfinite(big), safe, big)


def _time_spikes(t: np.ndarray, jump: float = 1.0) -> np.ndarray:
    """Indices of samples whose time is more than `jump` s later than the next one while the next
    one still follows the previous one (t[i-1] < t[i+1] < t[i]): a single damaged time, not a
    reboot, a repeat or two samples swapped."""
    if t.shape[0] < 3:
        return np.empty(0, dtype=np.int64)
    ahead = t[:-1] > t[1:] + jump  # sample i far later than sample i + 1
    before = np.concatenate(([-np.inf], t[:-2]))  # sample i - 1 (none for the first)
    fits = before < t[1:]
    fits[0] &= t[1] < t[2]  # a damaged first time: the rest must run on from the second
    return np.flatnonzero(ahead & fits)


def _sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs so the first sample has w >= 0 and each q[i] . q[i-1] >= 0. (N, 4) -> (N, 4)."""
    q = rotation.quat_continuous(q)
    return -q if q.shape[0] and q[0, 0] < 0 else q


def _looks_like_tlog(head: bytes, frames: int = 3) -> bool:
    """True when `head` starts with `frames` MAVLink frames, each after an 8-byte timestamp."""
    offset = 0
    stamps = []
    for _ in range(frames):
        if offset + 11 > len(head):
            return len(stamps) > 0 and offset >= len(head) - 8
        stamps.append(int.from_bytes(head[offset : offset + 8], "big"))
        magic, length = head[offset + 8], head[offset + 9]
        if magic == 0xFE:  # MAVLink 1: 6 header bytes, payload, 2 CRC bytes
            offset += 8 + 6 + length + 2
        elif magic == 0xFD:  # MAVLink 2: 10 header bytes, payload, 2 CRC, optional 13-byte signature
            offset += 8 + 10 + length + 2 + (13 if head[offset + 10] & 0x01 else 0)
        else:
            return False
    # Timestamps of one recording lie within a day of each other (µs since the epoch).
    return max(stamps) - min(stamps) < 86_400_000_000


def _looks_like_text(head: bytes) -> bool:
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        # A multi-byte character cut at the end of the chunk is still text.
        try:
            text = head[:-4].decode("utf-8")
        except UnicodeDecodeError:
            return False
    printable = sum(ch.isprintable() or ch in "\r\n\t" for ch in text)
    return printable >= 0.98 * max(len(text), 1)
