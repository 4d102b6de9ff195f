"""MAVLink Gimbal Protocol v2 frames and flags <-> the rig's base frame: which frame a setpoint is
in, the joint-space (vehicle body) target it asks for, the attitude and rates a status reports,
and the device's angle limits and capabilities from a rig config. Pure functions; no I/O.

Conventions. MAVLink quaternions are (w, x, y, z), Hamilton, rotating camera FRD vectors into the
reference frame: the vehicle body (FRD), the earth (NED), or the gimbal "vehicle frame" (the earth
turned about Down to the vehicle's heading: horizon-levelled, x where the vehicle heads). The rig's
base is the vehicle body, written FLU (x forward, y left, z up); the change of basis D =
diag(1, -1, -1) maps one to the other on both sides (DESIGN.md "Frames"), so q_rig = (w, x, -y, -z)
and a MAVLink pitch of -30 deg (nose down) looks 30 deg down on the rig. Euler angles are ZYX
(yaw, pitch, roll) as MAVLink uses them: + roll right, + pitch up, + yaw right.

Decisions where the protocol leaves room (the answers ArduPilot and PX4 users expect):

- Yaw frame of a setpoint: YAW_IN_EARTH_FRAME -> earth, YAW_IN_VEHICLE_FRAME -> vehicle, neither
  (a legacy sender: ArduPilot, PX4 before 2026) -> YAW_LOCK decides (set = earth).
- Roll and pitch: a legacy sender (no frame flag) always means them relative to the horizon, as
  ArduPilot does even with flags = 0; a sender that sets a frame flag gets ROLL_LOCK / PITCH_LOCK
  literally, a "follow" axis adding the vehicle's own Euler angle as PX4's gimbal does.
- Without any AUTOPILOT_STATE_FOR_GIMBAL_DEVICE (a ground rig and a ground station), the base is
  taken as level and heading North: body = vehicle frame = earth, and earth-frame targets work.
- Rates are Euler-angle rates (yaw about the vertical, pitch about the camera's horizontal axis,
  roll about its boresight), as PX4 integrates them, turned into an angular velocity at the
  camera's attitude when the command arrives (managers repeat commands at 5-50 Hz).
- GIMBAL_MANAGER_SET_MANUAL_CONTROL's unitless -1..1 (a stick): 0 straight ahead and level, +-1
  the device's angle limits on either side, and for rates the joint's velocity limit (PX4 scales
  them by its own range and maximum rate parameters; the rig's config is ours).
- Status q is reported in the vehicle frame with YAW_IN_VEHICLE_FRAME and delta_yaw = the vehicle
  heading (NaN when unknown): what ArduPilot reads, and exact for any receiver that reads the flags.
"""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from controller.rotation import euler_from_quat, quat_conjugate, quat_from_euler, quat_from_rotvec, quat_multiply, rotvec_from_quat

__all__ = ["rig_from_mav", "mav_from_rig", "vec_rig_from_mav", "vec_mav_from_rig", "yaw_of", "yaw_quat",
           "yaw_is_earth", "locked_axes", "body_target", "vehicle_at", "target_rate", "euler_rates_to_omega", "vehicle_frame_attitude",
           "joint_axes", "device_limits", "cap_flags", "failure_flags", "manual_ranges", "from_manual", "AXES",
           "CRITICAL_FAILURES"]

AXES = ("roll", "pitch", "yaw")
F = mav  # the flag and enum values (GIMBAL_DEVICE_FLAGS_*, ...) exactly as pymavlink defines them
CRITICAL_FAILURES = (F.GIMBAL_DEVICE_ERROR_FLAGS_ENCODER_ERROR | F.GIMBAL_DEVICE_ERROR_FLAGS_POWER_ERROR
                     | F.GIMBAL_DEVICE_ERROR_FLAGS_MOTOR_ERROR | F.GIMBAL_DEVICE_ERROR_FLAGS_SOFTWARE_ERROR
                     | F.GIMBAL_DEVICE_ERROR_FLAGS_COMMS_ERROR)
_FLIP = np.array([1.0, 1.0, -1.0, -1.0])
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def rig_from_mav(q) -> np.ndarray:
    """A MAVLink (FRD/NED) quaternion in the rig's FLU base frame: (w, x, -y, -z). Its own inverse."""
    return np.asarray(q, dtype=float) * _FLIP


mav_from_rig = rig_from_mav


def vec_rig_from_mav(v) -> np.ndarray:
    """A MAVLink (FRD/NED) vector, e.g. an angular velocity, in the rig's base frame: D v."""
    return np.asarray(v, dtype=float) * _FLIP[1:]


vec_mav_from_rig = vec_rig_from_mav


def yaw_of(q) -> float:
    """The ZYX yaw [rad] of a MAVLink quaternion (the vehicle's heading for its attitude)."""
    return float(euler_from_quat(q, "ZYX")[0])


def yaw_quat(psi: float) -> np.ndarray:
    """The turn by psi [rad] about Down (NED z)."""
    return np.array([math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi)])


def yaw_is_earth(flags: int) -> bool:
    """True when a setpoint's yaw (and z rate) is relative to North (see the module docstring)."""
    if flags & F.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME:
        return True
    if flags & F.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME:
        return False
    return bool(flags & F.GIMBAL_DEVICE_FLAGS_YAW_LOCK)


def locked_axes(flags: int) -> tuple[bool, bool]:
    """(roll locked, pitch locked) to the horizon: always for a legacy sender, else the flags."""
    if not flags & (F.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME | F.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME):
        return True, True
    return bool(flags & F.GIMBAL_DEVICE_FLAGS_ROLL_LOCK), bool(flags & F.GIMBAL_DEVICE_FLAGS_PITCH_LOCK)


def body_target(q_mav, flags: int, vehicle_q=None) -> np.ndarray:
    """The camera attitude relative to the vehicle body (MAVLink FRD quaternion) that a setpoint
    ``q_mav`` with ``flags`` asks for, given the vehicle attitude ``vehicle_q`` (earth <- body, NED;
    None = level, heading North). Roll/pitch locked and yaw in either frame compose exactly by
    quaternions (also looking straight down); a follow axis goes through ZYX Euler angles."""
    q = np.asarray(q_mav, dtype=float)
    qv = _IDENTITY if vehicle_q is None else np.asarray(vehicle_q, dtype=float)
    psi_v = yaw_of(qv)
    roll_locked, pitch_locked = locked_axes(flags)
    earth_yaw = yaw_is_earth(flags)
    if roll_locked and pitch_locked:
        q_earth = q if earth_yaw else quat_multiply(yaw_quat(psi_v), q)
    else:
        yaw, pitch, roll = euler_from_quat(q, "ZYX")
        _, pitch_v, roll_v = euler_from_quat(qv, "ZYX")
        yaw_e = yaw if earth_yaw else yaw + psi_v
        q_earth = quat_from_euler([yaw_e, pitch if pitch_locked else pitch + pitch_v,
                                   roll if roll_locked else roll + roll_v], "ZYX")
    return quat_multiply(quat_conjugate(qv), q_earth)


def vehicle_at(vehicle_q, vehicle_omega_body, dt: float) -> np.ndarray:
    """The vehicle attitude dt [s] later, turning at vehicle_omega_body (3,) rad/s (FRD)."""
    return quat_multiply(vehicle_q, quat_from_rotvec(np.asarray(vehicle_omega_body, dtype=float) * dt))


def target_rate(q_mav, flags: int, vehicle_q, vehicle_omega_body, dt: float = 0.01) -> np.ndarray:
    """Angular velocity (3,) rad/s, FRD body frame, at which the body target of a fixed setpoint
    turns while the vehicle turns at vehicle_omega_body (an earth-held attitude seen from a turning
    base), by a difference over dt [s]."""
    if vehicle_q is None or not np.any(vehicle_omega_body):
        return np.zeros(3)
    q0 = body_target(q_mav, flags, vehicle_q)
    q1 = body_target(q_mav, flags, vehicle_at(vehicle_q, vehicle_omega_body, dt))
    return rotvec_from_quat(quat_multiply(q1, quat_conjugate(q0))) / dt


def euler_rates_to_omega(q_mav, rates) -> np.ndarray:
    """Angular velocity (3,) rad/s in q's reference frame of ZYX Euler-angle rates (roll, pitch,
    yaw rates, rad/s; NaN = 0) at the attitude q_mav: yaw rate about z of the frame, pitch rate
    about the yawed y axis, roll rate about the camera's x axis."""
    r = np.where(np.isfinite(rates), np.asarray(rates, dtype=float), 0.0)
    yaw, pitch, _ = euler_from_quat(q_mav, "ZYX")
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    z = np.array([0.0, 0.0, 1.0])
    y_yawed = np.array([-sy, cy, 0.0])
    x_cam = np.array([cy * cp, sy * cp, -sp])
    return r[2] * z + r[1] * y_yawed + r[0] * x_cam


def vehicle_frame_attitude(q_body_mav, vehicle_q=None) -> np.ndarray:
    """The camera attitude in the gimbal vehicle frame (yaw relative to the heading, roll and pitch
    to the horizon) from its attitude relative to the body (FRD quaternions)."""
    if vehicle_q is None:
        return np.asarray(q_body_mav, dtype=float)
    q_earth = quat_multiply(vehicle_q, q_body_mav)
    return quat_multiply(yaw_quat(-yaw_of(vehicle_q)), q_earth)


def joint_axes(cfg) -> tuple[str | None, ...]:
    """The MAVLink axis ("roll" | "pitch" | "yaw") each joint turns about at the zero pose, or
    None for a joint whose axis is not along x, y or z of the base."""
    out = []
    for a in cfg.gimbal.axes:
        k = int(np.argmax(np.abs(a)))
        out.append(AXES[k] if abs(a[k]) > 0.999 else None)
    return tuple(out)


def device_limits(cfg) -> dict[str, tuple[float, float]]:
    """Hardware angle limits [rad] per MAVLink axis, {"roll": (min, max), ...}, from the joints
    that turn about each axis (sign through D: + pitch up is - joint pitch on a FLU rig), within
    what ZYX Euler angles can say (roll and yaw +-180 deg, pitch +-90 deg); NaN where unknown."""
    span = {"roll": math.pi, "pitch": math.pi / 2, "yaw": math.pi}
    out = {name: (math.nan, math.nan) for name in AXES}
    for a, axis, (low, high) in zip(cfg.gimbal.axes, joint_axes(cfg), cfg.limits.position):
        if axis is None:
            continue
        k = AXES.index(axis)
        s = math.copysign(1.0, a[k]) * (1.0 if k == 0 else -1.0)
        lo, hi = sorted((s * low, s * high))
        out[axis] = (max(lo, -span[axis]), min(hi, span[axis]))
    return out


def manual_ranges(cfg) -> dict[str, tuple[float, float, float]]:
    """What GIMBAL_MANAGER_SET_MANUAL_CONTROL's unitless -1..1 means on this rig, per axis ("pitch",
    "yaw"): (angle at -1, angle at +1 [rad], rate at +-1 [rad/s]). The angles are the device's
    limits (device_limits; +-90 deg pitch, +-180 deg yaw where no joint turns about the axis), the
    rate the velocity limit of the joint that turns about the axis (else the slowest joint's)."""
    limits = device_limits(cfg)
    velocity = [float(v) for v in cfg.limits.velocity]
    span = {"pitch": math.pi / 2, "yaw": math.pi}
    out = {}
    for axis in ("pitch", "yaw"):
        lo, hi = limits[axis]
        if not (math.isfinite(lo) and math.isfinite(hi)):
            lo, hi = -span[axis], span[axis]
        joints = [j for j, a in enumerate(joint_axes(cfg)) if a == axis]
        out[axis] = (lo, hi, velocity[joints[0]] if joints else min(velocity))
    return out


def from_manual(ranges, pitch, yaw, pitch_rate, yaw_rate) -> tuple[float, float, float, float]:
    """GIMBAL_MANAGER_SET_MANUAL_CONTROL's unitless values (-1..1, NaN = not given) -> pitch, yaw
    [rad] and pitch, yaw rates [rad/s] by ``ranges`` (manual_ranges): 0 is straight ahead and level,
    +-1 the stops on either side (a range that excludes 0 is spread linearly instead), +-1 of a
    rate the axis's rate limit. ValueError for inf or a value outside -1..1."""
    values = [float(v) for v in (pitch, yaw, pitch_rate, yaw_rate)]
    for name, v in zip(("pitch", "yaw", "pitch_rate", "yaw_rate"), values):
        if not math.isnan(v) and not -1.0 <= v <= 1.0:
            raise ValueError(f"manual control: {name} must be -1..1 or NaN, got {v:g}")

    def angle(x, lo, hi):
        if math.isnan(x):
            return math.nan
        if lo <= 0.0 <= hi:
            return x * hi if x >= 0.0 else -x * lo
        return lo + 0.5 * (x + 1.0) * (hi - lo)
    (p_lo, p_hi, p_rate), (y_lo, y_hi, y_rate) = ranges["pitch"], ranges["yaw"]
    return (angle(values[0], p_lo, p_hi), angle(values[1], y_lo, y_hi), values[2] * p_rate, values[3] * y_rate)


def cap_flags(cfg) -> int:
    """GIMBAL_DEVICE_CAP_FLAGS of the rig: each axis a joint turns about (with follow and lock:
    lock holds against the vehicle attitude from AUTOPILOT_STATE_FOR_GIMBAL_DEVICE), neutral,
    retract where the config names a retract pose, yaw in the earth frame."""
    flags = F.GIMBAL_DEVICE_CAP_FLAGS_HAS_NEUTRAL | F.GIMBAL_DEVICE_CAP_FLAGS_SUPPORTS_YAW_IN_EARTH_FRAME
    if cfg.retract_pose is not None:
        flags |= F.GIMBAL_DEVICE_CAP_FLAGS_HAS_RETRACT
    per_axis = {axis: sum(getattr(F, f"GIMBAL_DEVICE_CAP_FLAGS_HAS_{axis.upper()}_{kind}") for kind in ("AXIS", "FOLLOW", "LOCK"))
                for axis in AXES}
    for axis in joint_axes(cfg):
        if axis is not None:
            flags |= per_axis[axis]
    return flags


# Servo hardware error (controller.dynamixel names) -> GIMBAL_DEVICE_ERROR_FLAGS.
_HARDWARE = {
    "input_voltage": F.GIMBAL_DEVICE_ERROR_FLAGS_POWER_ERROR,
    "electrical_shock": F.GIMBAL_DEVICE_ERROR_FLAGS_POWER_ERROR,
    "overheating": F.GIMBAL_DEVICE_ERROR_FLAGS_MOTOR_ERROR,
    "overload": F.GIMBAL_DEVICE_ERROR_FLAGS_MOTOR_ERROR,
    "encoder": F.GIMBAL_DEVICE_ERROR_FLAGS_ENCODER_ERROR,
}
_LIMIT = {"roll": F.GIMBAL_DEVICE_ERROR_FLAGS_AT_ROLL_LIMIT, "pitch": F.GIMBAL_DEVICE_ERROR_FLAGS_AT_PITCH_LIMIT,
          "yaw": F.GIMBAL_DEVICE_ERROR_FLAGS_AT_YAW_LIMIT}
_FAULT = {"servo_error": 0, "timeout": F.GIMBAL_DEVICE_ERROR_FLAGS_COMMS_ERROR,
          "bus_error": F.GIMBAL_DEVICE_ERROR_FLAGS_COMMS_ERROR, "port_lost": F.GIMBAL_DEVICE_ERROR_FLAGS_COMMS_ERROR,
          "port_unavailable": F.GIMBAL_DEVICE_ERROR_FLAGS_COMMS_ERROR, "internal": F.GIMBAL_DEVICE_ERROR_FLAGS_SOFTWARE_ERROR}


def failure_flags(status, axes: tuple[str | None, ...], no_manager: bool) -> int:
    """GIMBAL_DEVICE_ERROR_FLAGS of a controller.live Status: servo hardware errors (power, motor,
    encoder), a fault that stopped the rig (comms, software), joints held at a limit (the axis they
    turn about), and NO_MANAGER until a manager has sent a setpoint."""
    flags = 0
    for errors in status.hardware_errors:
        for name in errors:
            flags |= _HARDWARE.get(name, F.GIMBAL_DEVICE_ERROR_FLAGS_MOTOR_ERROR)
    if status.faults:
        flags |= _FAULT.get(status.fault_kind, F.GIMBAL_DEVICE_ERROR_FLAGS_SOFTWARE_ERROR)
        if status.fault_kind == "servo_error" and not flags & CRITICAL_FAILURES:
            flags |= F.GIMBAL_DEVICE_ERROR_FLAGS_MOTOR_ERROR
    for at, axis in zip(status.at_limit, axes):
        if at and axis is not None:
            flags |= _LIMIT[axis]
    if no_manager:
        flags |= F.GIMBAL_DEVICE_ERROR_FLAGS_NO_MANAGER
    return flags
