"""ArduPilot DataFlash and MAVLink telemetry-log attitude readers (pymavlink). NED/FRD.

pymavlink's `mavutil.mavlink_connection` guesses from the path string (a ':' means UDP, '/bin/'
means "execute it"), so the readers are constructed directly.
"""
from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np

from controller import rotation
from controller.logs.common import FRAME_NED, LogError, RawAttitude, describe_exception, quiet_library_output

# EKF quaternions, best first (XKQ: EKF3 with a core field C; XKQ1: EKF3 core 1; NKQ*: EKF2).
DATAFLASH_QUAT_TYPES = ("XKQ", "XKQ1", "NKQ1", "NKQ")
DATAFLASH_EULER_TYPE = "ATT"


def _number(msg, name: str) -> float:
    """Field `name` of a DataFlash message as a float; NaN where a damaged text log holds no number
    there (DFReader converts a text log's fields only when they are first read): that sample is
    then dropped and counted, as one with a NaN quaternion or time."""
    try:
        return float(getattr(msg, name))
    except (TypeError, ValueError, OverflowError, AttributeError):
        return math.nan


def _open_dataflash(path: Path):
    from pymavlink import DFReader

    with path.open("rb") as fh:
        head = fh.read(4)
    if head.startswith(b"FMT,"):
        return DFReader.DFReader_text(str(path), zero_time_base=False)
    return DFReader.DFReader_binary(str(path), zero_time_base=False)


def read_dataflash(path: Path) -> RawAttitude:
    """Read attitude from an ArduPilot DataFlash log (.bin, or text .log).

    Uses the EKF quaternion (XKQ, XKQ1, NKQ1, NKQ: Q1..Q4 with Q1 = w) where present, else ATT
    (Roll, Pitch, Yaw in degrees, intrinsic ZYX, yaw in 0..360 form). Time: TimeUS (µs since boot).
    Returns raw samples: t (N,) seconds, q (N, 4) FRD -> NED.
    """
    wanted = [*DATAFLASH_QUAT_TYPES, DATAFLASH_EULER_TYPE]
    found: dict[str, list] = {name: [] for name in wanted}
    try:
        with quiet_library_output():
            reader = _open_dataflash(path)
            while True:
                msg = reader.recv_match(type=wanted)
                if msg is None:
                    break
                found[msg.get_type()].append(msg)
    except Exception as exc:  # DFReader raises assorted types on damaged files
        counted = sum(len(v) for v in found.values())
        raise LogError(f"{path}: DataFlash log could not be parsed after {counted} attitude messages "
                       f"({describe_exception(exc)})") from None

    notes: list[str] = []
    present = {name: len(v) for name, v in found.items() if v}
    if present:
        notes.append("DataFlash attitude messages present: " + ", ".join(f"{k} x{v}" for k, v in present.items()))
    for name in DATAFLASH_QUAT_TYPES:
        msgs = found[name]
        if not msgs:
            continue
        if "C" in msgs[0].get_fieldnames():
            core_of = [_number(m, "C") for m in msgs]
            cores = Counter(int(c) for c in core_of if math.isfinite(c))
            if cores:  # (a message whose core cannot be read is no core's)
                core = min(cores)
                if len(cores) > 1:
                    notes.append(f"{name}: EKF cores {sorted(cores)} present; used core {core}")
                msgs = [m for m, c in zip(msgs, core_of) if c == core]
        t = np.array([_number(m, "TimeUS") for m in msgs], dtype=np.float64) * 1e-6
        q = np.array([[_number(m, f) for f in ("Q1", "Q2", "Q3", "Q4")] for m in msgs], dtype=np.float64)
        notes.append(f"used {name} (EKF quaternion Q1..Q4, Q1 = w, FRD->NED); time from TimeUS (µs)")
        if found[DATAFLASH_EULER_TYPE]:
            notes.append("ATT also present (includes AHRS trim; may differ by a few degrees)")
        return RawAttitude(t=t, q=q, frame=FRAME_NED, what=f"DataFlash {name}", record=f"{name} message {{}}",
                           notes=notes)

    msgs = found[DATAFLASH_EULER_TYPE]
    if not msgs:
        raise LogError(f"{path}: no attitude in this DataFlash log (none of {', '.join(wanted)} messages)")
    t = np.array([_number(m, "TimeUS") for m in msgs], dtype=np.float64) * 1e-6
    ypr_deg = np.array([[_number(m, f) for f in ("Yaw", "Pitch", "Roll")] for m in msgs], dtype=np.float64)
    finite = np.all(np.isfinite(ypr_deg), axis=1)
    q = np.full((len(msgs), 4), np.nan)
    if np.any(finite):
        q[finite] = rotation.quat_from_euler(ypr_deg[finite], "ZYX", degrees=True)
    notes.append("used ATT (Roll, Pitch, Yaw in degrees, ZYX intrinsic, NED; yaw 0..360 taken as is); "
                 "time from TimeUS (µs)")
    return RawAttitude(t=t, q=q, frame=FRAME_NED, what="DataFlash ATT", record="ATT message {}", notes=notes)


def read_tlog(path: Path) -> RawAttitude:
    """Read attitude from a MAVLink telemetry log (.tlog: 8-byte µs timestamp before each frame).

    Uses ATTITUDE_QUATERNION (q1..q4, q1 = w) where present, else ATTITUDE (roll, pitch, yaw in
    radians, intrinsic ZYX, NED), from the system/component that sent most of them.
    Time: time_boot_ms. Returns raw samples: t (N,) seconds since boot, q (N, 4) FRD -> NED.
    """
    wanted = ["ATTITUDE_QUATERNION", "ATTITUDE"]
    found: dict[tuple[str, int, int], list] = {}
    try:
        from pymavlink import mavutil

        with quiet_library_output():
            reader = mavutil.mavmmaplog(str(path))
            while True:
                msg = reader.recv_match(type=wanted)
                if msg is None:
                    break
                if msg.get_type() == "BAD_DATA":
                    continue
                key = (msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent())
                found.setdefault(key, []).append(msg)
    except Exception as exc:  # pymavlink raises assorted types on damaged files
        raise LogError(f"{path}: MAVLink log could not be parsed ({describe_exception(exc)})") from None

    if not found:
        raise LogError(f"{path}: no attitude in this MAVLink log (no ATTITUDE_QUATERNION or ATTITUDE messages)")
    notes = ["MAVLink attitude messages: " + ", ".join(
        f"{name} from {sysid}/{compid} x{len(v)}" for (name, sysid, compid), v in sorted(found.items()))]
    for name in wanted:
        candidates = {key: msgs for key, msgs in found.items() if key[0] == name}
        if candidates:
            key = max(candidates, key=lambda k: len(candidates[k]))
            msgs = candidates[key]
            break
    if len(candidates) > 1:
        notes.append(f"several senders of {name}; used system {key[1]} component {key[2]}")
    t = np.array([m.time_boot_ms for m in msgs], dtype=np.float64) * 1e-3
    if name == "ATTITUDE_QUATERNION":
        q = np.array([[m.q1, m.q2, m.q3, m.q4] for m in msgs], dtype=np.float64)
        notes.append("used ATTITUDE_QUATERNION (q1..q4, q1 = w, FRD->NED); time from time_boot_ms")
    else:
        ypr = np.array([[m.yaw, m.pitch, m.roll] for m in msgs], dtype=np.float64)
        finite = np.all(np.isfinite(ypr), axis=1)
        q = np.full((len(msgs), 4), np.nan)
        if np.any(finite):
            q[finite] = rotation.quat_from_euler(ypr[finite], "ZYX")
        notes.append("used ATTITUDE (roll, pitch, yaw in radians, ZYX intrinsic, NED); time from time_boot_ms")
    return RawAttitude(t=t, q=q, frame=FRAME_NED, what=f"MAVLink {name}", record=f"{name} message {{}}",
                       notes=notes)
