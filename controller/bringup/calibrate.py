"""Find each joint's zero and direction on the rig itself: the servo's Present Position with the
rig at its zero pose becomes the joint's ``zero_ticks``, and a small turn by hand in the joint's
positive direction tells its ``sign``.

The zero is kept in software (the config's ``zero_ticks``, no EEPROM write) wherever the joint's
limits about it fit the servo's operating mode: 0..4095 in Position Control Mode, +-1,048,575 in
extended position mode. Where they do not (a horn mounted so the zero pose sits near the tick
where Present Position wraps), a Homing Offset (EEPROM; Present Position = actual + offset) moves
the zero to the middle of the range that fits. In Position Control Mode the e-manual says only
offsets within +-1024 are honoured, so only those are used; a zero no such offset can place is
refused (remount the horn by a spline, or make the joint extended_position).

Present Position is read with Drive Mode 0 (``gimbal setup`` writes it; calibration refuses a
servo set up otherwise): ``sign`` +1 means ticks increase as the joint angle does (the
controller's mapping, controller.config.JointConfig.ticks_from_rad).

Extended position mode keeps no turn count across a power cycle or reboot: Present Position
comes back within one turn. A multi-turn joint must therefore be powered up within half a turn of
where it was calibrated, or calibrated again.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from controller.bringup.errors import BringupFault, BringupRefused
from controller.bringup.setup import DRIVE_MODE_NORMAL, position_limit_ticks
from controller.dynamixel import BusError, ServoError
from controller.dynamixel.bus import OPERATING_MODES

__all__ = ["ZeroPlan", "plan_zero", "check_servo_mode", "apply_zero", "measure_sign", "positive_direction",
           "MIN_TURN_DEG", "POSITION_MODE_OFFSET_LIMIT"]

TICKS_PER_TURN = 4096
EXTENDED_TICKS = 1_048_575            # extended position mode's range [ticks]
HOMING_OFFSET_LIMIT = 1_044_479       # Homing Offset's range [ticks]
POSITION_MODE_OFFSET_LIMIT = 1024     # offsets honoured in Position Control Mode [ticks] (e-manual)
MIN_TURN_DEG = 2.0                    # a sign-check turn smaller than this says nothing [deg]


@dataclass(frozen=True)
class ZeroPlan:
    """A joint's zero: ``present_ticks`` read at the zero pose under ``homing_now``;
    ``homing_new`` the Homing Offset to write (None: keep the present one); ``zero_ticks`` what
    Present Position will read at the zero pose then."""

    joint: str
    servo_id: int
    present_ticks: int
    homing_now: int
    homing_new: int | None
    zero_ticks: int


def _relative_span(joint) -> tuple[float, float]:
    """The joint's limits as ticks about its zero [ticks] (low, high)."""
    rel = sorted(float(joint.sign) * np.asarray(joint.limits) * TICKS_PER_TURN / (2 * math.pi))
    return rel[0], rel[1]


def _zero_range(joint) -> tuple[float, float]:
    """Zero ticks that keep the joint's limits inside its operating mode's range."""
    lo, hi = _relative_span(joint)
    if joint.operating_mode == "position":
        return 0 - lo, TICKS_PER_TURN - 1 - hi
    return -EXTENDED_TICKS - lo, EXTENDED_TICKS - hi


def plan_zero(joint, present_ticks: int, homing_now: int) -> ZeroPlan:
    """The zero of ``joint`` (a JointConfig) whose servo reads ``present_ticks`` at the zero pose
    with Homing Offset ``homing_now``; BringupRefused when no allowed offset fits its limits."""
    zmin, zmax = _zero_range(joint)
    if zmin > zmax:
        raise BringupRefused(f"joint {joint.name!r}: its limits are wider than its {joint.operating_mode} mode's range")

    def plan(homing: int, zero: int) -> ZeroPlan:
        return ZeroPlan(joint.name, joint.servo_id, int(present_ticks), int(homing_now),
                        None if homing == homing_now else int(homing), int(zero))

    if zmin <= present_ticks <= zmax:
        return plan(homing_now, present_ticks)
    center = (zmin + zmax) / 2
    if joint.operating_mode == "position":
        actual = (present_ticks - homing_now) % TICKS_PER_TURN
        best = None
        for offset in range(-POSITION_MODE_OFFSET_LIMIT, POSITION_MODE_OFFSET_LIMIT + 1):
            zero = (actual + offset) % TICKS_PER_TURN
            if zmin <= zero <= zmax:
                key = (abs(zero - center), abs(offset))
                if best is None or key < best[0]:
                    best = (key, offset, zero)
        if best is None:
            raise BringupRefused(
                f"joint {joint.name!r}: at its zero pose servo {joint.servo_id} reads {present_ticks}, and no Homing "
                f"Offset within +-{POSITION_MODE_OFFSET_LIMIT} (all Position Control Mode honours) brings its limits "
                f"inside 0..4095 (the zero must be {math.ceil(zmin)}..{math.floor(zmax)}): turn the horn on its spline "
                "by a quarter turn and mount it again, or make the joint extended_position")
        return plan(best[1], best[2])
    offset = int(round(homing_now + center - present_ticks))
    if abs(offset) > HOMING_OFFSET_LIMIT:
        raise BringupRefused(f"joint {joint.name!r}: servo {joint.servo_id} reads {present_ticks} at the zero pose, "
                             f"beyond what a Homing Offset (+-{HOMING_OFFSET_LIMIT}) can bring into range")
    return plan(offset, present_ticks - homing_now + offset)


def check_servo_mode(bus, joint) -> None:
    """BringupRefused unless the joint's servo is in the config's Operating Mode with Drive Mode 0
    (calibrating any other way would record ticks the controller reads differently)."""
    mode = bus.read(joint.servo_id, "Operating Mode", allow_alert=True)
    drive = bus.read(joint.servo_id, "Drive Mode", allow_alert=True)
    if mode != OPERATING_MODES[joint.operating_mode] or drive != DRIVE_MODE_NORMAL:
        raise BringupRefused(f"joint {joint.name!r}: servo {joint.servo_id} has Operating Mode {mode} and Drive Mode "
                             f"{drive}, the config needs {OPERATING_MODES[joint.operating_mode]} ({joint.operating_mode}) "
                             f"and {DRIVE_MODE_NORMAL}: run `gimbal setup --joint {joint.name}` first; nothing written")


def apply_zero(bus, joint, plan: ZeroPlan, done: list[str] | None = None) -> tuple[int, int] | None:
    """Write the plan's Homing Offset (if any) and, in Position Control Mode, the Min/Max Position
    Limit of its zero (torque must be off: EEPROM), each read back; returns the limits written.
    The offset is checked by its effect: Present Position shifts by the change of offset, wherever
    the joint is. Each item written and read back is added to ``done`` ("servo 2 Homing Offset =
    1024"; pass one list for several joints to gather them all). BringupFault naming what was
    written when something does not read back or the bus fails (a BusError) part way."""
    sid = joint.servo_id
    done = [] if done is None else done
    try:
        if plan.homing_new is not None:
            before = bus.read(sid, "Present Position", allow_alert=True)
            _write_checked(bus, joint, sid, "Homing Offset", plan.homing_new, done)
            after = bus.read(sid, "Present Position", allow_alert=True)
            miss = after - before - (plan.homing_new - plan.homing_now)
            if joint.operating_mode == "position":
                miss = (miss + TICKS_PER_TURN // 2) % TICKS_PER_TURN - TICKS_PER_TURN // 2
            if abs(miss) > 2:
                raise BringupFault(f"joint {joint.name!r}: servo {sid}'s Present Position moved {after - before} ticks "
                                   f"when its Homing Offset changed by {plan.homing_new - plan.homing_now}: was the "
                                   "rig moving? Run calibrate again", tuple(done))
        limits = position_limit_ticks(_with_zero(joint, plan.zero_ticks))
        if limits is not None:
            _write_checked(bus, joint, sid, "Min Position Limit", limits[0], done)
            _write_checked(bus, joint, sid, "Max Position Limit", limits[1], done)
    except BusError as exc:
        raise BringupFault(f"joint {joint.name!r}: {exc}", tuple(done)) from None
    return limits


def _with_zero(joint, zero: int):
    return replace(joint, zero_ticks=int(zero))


def _write_checked(bus, joint, sid: int, item: str, value: int, done: list) -> None:
    if bus.read(sid, item, allow_alert=True) != value:
        sent = (f"servo {sid} {item} = {value}",)
        try:
            bus.write(sid, item, value)
        except ServoError:               # it answered, refusing: it holds the old value
            raise
        except BusError as exc:          # sent: the servo may hold it, though nothing confirmed it
            raise BringupFault(f"joint {joint.name!r}: {exc}", tuple(done), sent) from None
        try:
            got = bus.read(sid, item, allow_alert=True)
        except BusError as exc:
            raise BringupFault(f"joint {joint.name!r}: {exc}", tuple(done), sent) from None
    else:
        got = bus.read(sid, item, allow_alert=True)
    if got != value:
        raise BringupFault(f"joint {joint.name!r}: servo {sid}: wrote {item} = {value}, it reads back {got}", tuple(done))
    done.append(f"servo {sid} {item} = {value}")


def measure_sign(joint, before_ticks: int, after_ticks: int) -> int | None:
    """The ``sign`` a turn in the joint's positive direction shows (+1: Present Position rose),
    None when it turned less than MIN_TURN_DEG. In Position Control Mode the shorter way round
    the wrap at 4095/0 is taken."""
    delta = after_ticks - before_ticks
    if joint.operating_mode == "position":
        delta = (delta + TICKS_PER_TURN // 2) % TICKS_PER_TURN - TICKS_PER_TURN // 2
    if abs(delta) * 360.0 / TICKS_PER_TURN < MIN_TURN_DEG:
        return None
    return 1 if delta > 0 else -1


_VIEWS = {(0, 0, 1): "seen from above", (0, 0, -1): "seen from below", (1, 0, 0): "seen from the front",
          (-1, 0, 0): "seen from behind", (0, 1, 0): "seen from the left side", (0, -1, 0): "seen from the right side"}


def positive_direction(joint) -> str:
    """Words for a joint's positive turn: counter-clockwise seen from the tip of its axis (base
    frame x forward, y left, z up; right-hand rule)."""
    axis = tuple(int(v) if abs(v - round(v)) < 1e-9 else None for v in np.asarray(joint.axis, float))
    view = _VIEWS.get(axis) if None not in axis else None
    text = ", ".join(f"{v:g}" for v in np.asarray(joint.axis, float))
    if view:
        return f"counter-clockwise {view} (right-hand rule about [{text}])"
    return f"counter-clockwise looking at the rig from the tip of its axis [{text}] (right-hand rule)"
