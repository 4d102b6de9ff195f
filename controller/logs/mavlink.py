"""ArduPilot DataFlash and MAVLink telemetry-log attitude readers (pymavlink). NED/FRD.

pymavlink's `mavutil.mavlink_connection` guesses from the path string (a ':' means UDP, '/bin/'
means "execute it"), so the readers are constructed directly.
"""
from __future__ import annotations

import math
import re
from collections import Counter
from pathlib import Path

import numpy as np

from controller import rotation
from controller.logs.common import FRAME_NED, LogError, Loss, RawAttitude, describe_exception, quiet_library_output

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


def _damage_notes(reader, chatter: str) -> list[str]:
    """What DFReader skipped (it prints 'Skipped N bad bytes in log at offset X') and whether the
    log ends inside a message (a log whose writer stopped mid-message: a crash, a power cut)."""
    notes = []
    skipped = [(int(n), int(at)) for n, at in re.findall(r"Skipped (\d+) bad bytes in log at offset (\d+)", chatter)]
    if skipped:
        notes.append(Loss(f"skipped {sum(n for n, _ in skipped)} damaged bytes in {len(skipped)} place(s) "
                          f"(first at byte {skipped[0][1]}): the messages there are lost"))
    # DFReader's index holds the offset of every message it found, the last one even when cut off.
    offsets, formats = getattr(reader, "offsets", None), getattr(reader, "formats", {})
    if offsets is not None:
        last = max(((found[-1], kind) for kind, found in enumerate(offsets) if len(found) and kind in formats),
                   default=None)
        if last is not None and last[0] + formats[last[1]].len > reader.data_len:
            notes.append(Loss(f"the log ends inside a message ({formats[last[1]].name}) at byte {last[0]} (cut off "
                              "while it was written?): read the complete messages before it"))
    return notes


def read_dataflash(path: Path) -> RawAttitude:
    """Read attitude from an ArduPilot DataFlash log (.bin, or text .log).

    Uses the EKF quaternion (XKQ, XKQ1, NKQ1, NKQ: Q1..Q4 with Q1 = w) where present, else ATT
    (Roll, Pitch, Yaw in degrees, intrinsic ZYX, yaw in 0..360 form). Time: TimeUS (µs since boot).
    Returns raw samples: t (N,) seconds, q (N, 4) FRD -> NED.
    """
    wanted = [*DATAFLASH_QUAT_TYPES, DATAFLASH_EULER_TYPE]
    found: dict[str, list] = {name: [] for name in wanted}
    try:
        with quiet_library_output() as chatter:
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

    notes = _damage_notes(reader, chatter.getvalue())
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
    # One sender: the vehicle's autopilot (component 1, MAV_COMP_ID_AUTOPILOT1) where one sends
    # attitude, else the sender of most attitude messages; of several vehicles, the busiest. (A
    # companion's sparse quaternions once won over the autopilot's ATTITUDE at ten times the rate.)
    senders = Counter()
    for (_, sysid, compid), msgs in found.items():
        senders[(sysid, compid)] += len(msgs)
    autopilots = [s for s in senders if s[1] == 1] or list(senders)
    sender = max(autopilots, key=lambda s: (senders[s], -s[0]))
    quats = found.get(("ATTITUDE_QUATERNION", *sender), [])
    eulers = found.get(("ATTITUDE", *sender), [])
    name = "ATTITUDE_QUATERNION" if len(quats) >= 0.5 * len(eulers) else "ATTITUDE"
    msgs = quats if name == "ATTITUDE_QUATERNION" else eulers
    if len(senders) > 1:
        notes.append(f"several senders of attitude; used system {sender[0]} component {sender[1]}"
                     + (" (the autopilot)" if sender[1] == 1 else ""))
    if quats and name == "ATTITUDE":
        notes.append(f"ATTITUDE_QUATERNION also sent, but sparser ({len(quats)} vs {len(eulers)} ATTITUDE): used ATTITUDE")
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
