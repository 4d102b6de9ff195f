"""PX4 ULog attitude reader (pyulog): `vehicle_attitude.q`, body FRD -> earth NED, w first."""
from __future__ import annotations

import mmap
import os
import struct
from pathlib import Path

import numpy as np

from controller.logs.common import FRAME_NED, LogError, Loss, RawAttitude, describe_exception, quiet_library_output

ULOG_MAGIC = b"ULog\x01\x12\x35"
TOPIC = "vehicle_attitude"


def _cut_offset(path: Path) -> int | None:
    """Byte offset of a ULog message cut off by the end of the file, or None if the file ends cleanly.

    Walks the message headers (uint16 size, uint8 type) after the 16-byte file header; pyulog
    itself stops silently at a cut message.
    """
    with path.open("rb") as fh:
        end = os.fstat(fh.fileno()).st_size
        if end <= 16:
            return None
        # mapped, not read: a flight's log of a gigabyte stays on disk (the headers are what is read)
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
            size = struct.Struct("<H").unpack_from
            pos = 16
            while pos < end:
                if pos + 3 > end:
                    return pos  # a message header cut in two
                following = pos + 3 + size(data, pos)[0]
                if following > end:
                    return pos
                pos = following
    return None


def read_ulog(path: Path, allow_truncated: bool = False) -> RawAttitude:
    """Read `vehicle_attitude` from a ULog file.

    Returns raw samples: t (N,) seconds since boot (the `timestamp` field, µs in the file),
    q (N, 4) FRD -> NED quaternions (q[0] = w). Changes of `quat_reset_counter` are noted; the
    quaternion sequence is taken as it stands (it already is the attitude after each reset).
    """
    try:
        with path.open("rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not head.startswith(ULOG_MAGIC[:4]) or len(head) < 16:  # pyulog checks the version byte
        raise LogError(f"{path}: byte 0: not a ULog file (no 'ULog' magic header)")

    try:
        from pyulog import ULog

        with quiet_library_output():
            ulog = ULog(str(path), message_name_filter_list=[TOPIC])
    except Exception as exc:  # pyulog raises many types on corrupt input; wrap them all
        raise LogError(f"{path}: ULog could not be parsed ({describe_exception(exc)})") from None

    notes: list[str] = []
    cut = _cut_offset(path)
    if cut is not None:
        if not allow_truncated:
            raise LogError(f"{path}: byte {cut}: ULog truncated (the last message is cut off); "
                           "--allow-truncated (allow_truncated=True) reads the complete messages before it")
        notes.append(Loss(f"ULog truncated at byte {cut}: read the complete messages before it"))
    if getattr(ulog, "file_corruption", False):
        notes.append(Loss("pyulog reports file corruption (damaged or truncated data was skipped)"))
    datasets = sorted((d for d in ulog.data_list if d.name == TOPIC), key=lambda d: d.multi_id)
    if not datasets and cut is not None:
        raise LogError(f"{path}: byte {cut}: ULog truncated before any '{TOPIC}' data")
    if not datasets:
        raise LogError(f"{path}: no '{TOPIC}' data in this ULog (truncated, or attitude not logged)")
    data = datasets[0].data
    if len(datasets) > 1:
        others = ", ".join(str(d.multi_id) for d in datasets[1:])
        notes.append(f"used {TOPIC} instance {datasets[0].multi_id}; ignored instance(s) {others}")
    fields = [f"q[{i}]" for i in range(4)]
    missing_fields = [name for name in ["timestamp", *fields] if name not in data]
    if missing_fields:
        raise LogError(f"{path}: '{TOPIC}' has no field(s) {', '.join(missing_fields)}")

    t_us = np.asarray(data["timestamp"], dtype=np.int64)
    t = t_us.astype(np.float64) * 1e-6  # µs since boot: exact in float64 for centuries
    q = np.stack([np.asarray(data[name], dtype=np.float64) for name in fields], axis=-1)
    notes.append(f"ULog topic {TOPIC} instance {datasets[0].multi_id}: fields q[0..3] (w first, FRD->NED), "
                 f"time from 'timestamp' in µs")

    if "quat_reset_counter" in data:
        counter = np.asarray(data["quat_reset_counter"])
        changes = np.flatnonzero(np.diff(counter) != 0) + 1
        if changes.size:
            where = ", ".join(f"t={(t_us[i] - t_us[0]) * 1e-6:.3f} s" for i in changes[:10])
            more = f" and {changes.size - 10} more" if changes.size > 10 else ""
            notes.append(f"quat_reset_counter changed {changes.size} time(s) (at {where}{more}); "
                         "the attitude jumps there as the estimator reset it")
        else:
            notes.append(f"quat_reset_counter constant ({int(counter[0]) if counter.size else 0}): no resets")
    return RawAttitude(t=t, q=q, frame=FRAME_NED, what=f"ULog '{TOPIC}'", record=f"{TOPIC} message {{}}",
                       notes=notes)
