"""The MAVLink 2 link of the live gimbal: pymavlink speaking MAVLink 2 whatever imported it first,
connection strings checked and opened (UDP, TCP, serial) as a component, and the gimbal messages'
quaternion and rate fields validated (NaN = not given).

    conn = open_connection("udpin:127.0.0.1:14560", sysid=1, compid=154)

pymavlink's udpin learns its peer from the first datagram it receives: until the ground station or
autopilot has sent something, what the device sends goes nowhere (pymavlink's behaviour).
"""
from __future__ import annotations

import math
import os

import numpy as np

os.environ["MAVLINK20"] = "1"          # before mavutil is imported: gimbal v2 messages exist only in MAVLink 2
from pymavlink import mavutil  # noqa: E402

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":       # mavutil was imported earlier, for MAVLink 1
    mavutil.set_dialect(mavutil.current_dialect)
M = mavutil.mavlink

__all__ = ["M", "MavlinkError", "open_connection", "check_status_rate", "check_ids", "quat_field", "rate_fields", "DEFAULT_SYSID",
           "DEFAULT_COMPID", "DEFAULT_STATUS_RATE_HZ", "QUAT_NORM_TOLERANCE"]

DEFAULT_SYSID = 1
DEFAULT_COMPID = M.MAV_COMP_ID_GIMBAL          # 154
DEFAULT_STATUS_RATE_HZ = 10.0
QUAT_NORM_TOLERANCE = 0.1      # a quaternion whose norm is off 1 by more is malformed
_URL_PREFIXES = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:")


class MavlinkError(ValueError):
    """A MAVLink endpoint that cannot be used (bad connection string, cannot open); one line."""


def open_connection(url: str, sysid: int = DEFAULT_SYSID, compid: int = DEFAULT_COMPID):
    """The pymavlink connection of ``url`` ("udpin:127.0.0.1:14560", "tcp:host:5760",
    "/dev/ttyACM0,115200") speaking as (sysid, compid). MavlinkError naming what is wrong."""
    if not isinstance(url, str) or not url.strip():
        raise MavlinkError("--mavlink: expected a connection string such as udpin:127.0.0.1:14560")
    check_ids(sysid, compid)
    device, baud = url.strip(), 115200
    if device.startswith(_URL_PREFIXES):
        host, _, port = device.split(":", 1)[1].rpartition(":")
        if not host or not (port.isascii() and port.isdigit()) or not 0 < int(port) <= 65535:
            raise MavlinkError(f"--mavlink {url}: expected {device.split(':', 1)[0]}:HOST:PORT")
    elif device.startswith("/dev/") or device.upper().startswith("COM"):
        if "," in device:
            device, _, baud_s = device.partition(",")
            if not (baud_s.isascii() and baud_s.isdigit()) or int(baud_s) <= 0:
                raise MavlinkError(f"--mavlink {url}: the baud rate after ',' must be a positive integer")
            baud = int(baud_s)
    else:
        raise MavlinkError(f"--mavlink {url}: not a connection string (udpin:HOST:PORT, udpout:HOST:PORT, "
                           "tcp:HOST:PORT, tcpin:HOST:PORT or a serial device such as /dev/ttyACM0,115200)")
    try:
        return mavutil.mavlink_connection(device, baud=baud, source_system=sysid, source_component=compid,
                                          autoreconnect=device.startswith("tcp:"))
    except Exception as exc:   # pymavlink raises OSError, serial.SerialException and others
        raise MavlinkError(f"--mavlink {url}: cannot open ({exc})") from None


def quat_field(values) -> tuple[np.ndarray | None, bool]:
    """(unit quaternion or None when not given, malformed?) of a MAVLink q field."""
    q = np.array(values, dtype=float)
    if q.shape != (4,) or np.any(np.isinf(q)):
        return None, True
    if np.any(np.isnan(q)):
        return None, False                      # NaN = not given (any component, as ArduPilot/PX4 test)
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > QUAT_NORM_TOLERANCE:
        return None, True
    return q / n, False


def rate_fields(values) -> tuple[np.ndarray, bool]:
    """(rates (3,) with NaN = not given, malformed?)."""
    r = np.array(values, dtype=float)
    return r, bool(np.any(np.isinf(r)))


def check_ids(sysid, compid) -> None:
    """MAVLink system and component ids are 1..255 (0 addresses everyone); MavlinkError otherwise."""
    for name, value in (("sysid", sysid), ("compid", compid)):
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
            raise MavlinkError(f"--{name}: must be an integer 1..255, got {value!r}")


def check_status_rate(status_rate_hz) -> float:
    """The GIMBAL_DEVICE_ATTITUDE_STATUS rate [Hz], (0, 100]; MavlinkError otherwise."""
    rate = float(status_rate_hz)
    if not (math.isfinite(rate) and 0.0 < rate <= 100.0):
        raise MavlinkError(f"--status-rate: must be in (0, 100] Hz, got {status_rate_hz!r}")
    return rate
