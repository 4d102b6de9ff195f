"""Give one servo what its joint in the rig config needs: ID, Baud Rate, Operating Mode, Drive
Mode, Position Limits, Return Delay Time and Status Return Level, every write read back.

The servo is picked from a scan (controller.bringup.scan) of a bus that holds it alone, or with
servos already set up for other joints (at their config id and the config's baud rate, of their
model), which are left alone. It may be at any id and speed, and speak Protocol 1.0 (it then takes
the joint's ID and then Protocol Type 2 over 1.0 first: its 1.0 id may be none in 2.0, 253, or
another servo's there). Nothing is written when the choice is not clear or the servo is not the
config's model (BringupRefused).

Order, chosen so a servo lost part way is still found by the next scan: Status Return Level
(RAM) and torque off first, then the EEPROM items at its present id and speed, then ID, then
Baud Rate (the reply to each of those two leaves under the old settings, so the write is
confirmed by a ping under the new ones, after WAIT_AFTER_BAUD_S), then a read-back of every item;
torque goes back on at the end if it was on before.

Direction: the config's ``sign`` is applied by the controller (controller.config.JointConfig:
ticks = zero_ticks + sign x angle), never by the servo. Setup writes Drive Mode 0 (reverse bit
clear, velocity-based profile), as controller.rig.Rig.enable does at every start, so a config's
``sign`` and ``zero_ticks`` mean raw, unreversed Present Position on every servo, whatever a
previous owner set in Dynamixel Wizard. ``gimbal calibrate`` measures the sign.

Status Return Level is a RAM item on the X series: setup sets 2 (a status packet for every
instruction, which the driver's checked writes need), and every power-up restores 2 anyway.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from controller.bringup.errors import BringupFault, BringupRefused
from controller.bringup.scan import BAUD_REGISTER, FoundServo, ScanReport
from controller.dynamixel import (BusError, BusTimeout, ServoError, decode_hardware_error, model_by_name, ping1,
                                  read1, write1)
from controller.dynamixel.bus import HARDWARE_ADVICE, OPERATING_MODES

__all__ = ["JointSettings", "Step", "settings_for", "position_limit_ticks", "unplaced", "choose_servo", "setup_servo",
           "RETURN_DELAY", "STATUS_RETURN_ALL", "DRIVE_MODE_NORMAL", "WAIT_AFTER_BAUD_S"]

RETURN_DELAY = 0              # Return Delay Time [2 us units]: answer at once (Rig.enable sets the same)
STATUS_RETURN_ALL = 2         # Status Return Level: a status packet for every instruction
DRIVE_MODE_NORMAL = 0         # Drive Mode: not reversed, velocity-based profile (Rig.enable's value)
WAIT_AFTER_BAUD_S = 0.1       # after writing Baud Rate, before talking at the new speed [s]
FIND_AGAIN_TRIES = 5          # pings under new settings before a servo counts as lost
PROTOCOL_TYPE_2 = 2


@dataclass(frozen=True)
class JointSettings:
    """What a joint's servo must hold: ``servo_id``, ``baudrate`` [bit/s], ``operating_mode``
    (register value), ``position_limits`` (min, max) [ticks] in Position Control Mode (None in
    extended position mode, where the servo ignores them)."""

    joint: str
    model: str
    servo_id: int
    baudrate: int
    operating_mode: int
    position_limits: tuple[int, int] | None

    def items(self) -> list[tuple[str, int]]:
        """(control-table item, value) of the EEPROM items written at the servo's present id and
        speed, in writing order."""
        out = [("Operating Mode", self.operating_mode), ("Drive Mode", DRIVE_MODE_NORMAL)]
        if self.position_limits is not None:
            out += [("Min Position Limit", self.position_limits[0]), ("Max Position Limit", self.position_limits[1])]
        return out + [("Return Delay Time", RETURN_DELAY)]


@dataclass(frozen=True)
class Step:
    """One item set up: its value ``before`` and ``after`` (read back), and a note for people."""

    item: str
    before: int
    after: int
    note: str = ""

    @property
    def changed(self) -> bool:
        return self.before != self.after


def position_limit_ticks(joint) -> tuple[int, int] | None:
    """Min/Max Position Limit [ticks] for a joint's limits about its zero_ticks (what Rig.enable
    writes), None in extended position mode."""
    if joint.operating_mode != "position":
        return None
    lo, hi = sorted(float(t) for t in joint.ticks_from_rad(np.array(joint.limits)))
    return max(0, math.floor(lo)), min(4095, math.ceil(hi))


def settings_for(cfg, joint) -> JointSettings:
    """The settings of ``joint`` (a JointConfig of RigConfig ``cfg``)."""
    return JointSettings(joint.name, joint.servo_model, joint.servo_id, int(cfg.bus.baudrate),
                         OPERATING_MODES[joint.operating_mode], position_limit_ticks(joint))


def _in_place(servo: FoundServo, cfg, joint) -> bool:
    return (servo.protocol == 2 and servo.baudrate == cfg.bus.baudrate and servo.id == joint.servo_id
            and servo.model_name == joint.servo_model)


def _where(s: FoundServo) -> str:
    return f"ID {s.id} at {s.baudrate} bit/s (Protocol {s.protocol}.0, {s.model_name})"


def unplaced(report: ScanReport, cfg, joint) -> list[FoundServo]:
    """The servos of ``report`` that could be ``joint``'s: all but those already set up for
    another joint of ``cfg`` (at its config id and baud rate, Protocol 2.0, of its model)."""
    others = [j for j in cfg.joints if j.name != joint.name]
    return [s for s in report.servos if not any(_in_place(s, cfg, j) for j in others)]


def choose_servo(report: ScanReport, cfg, joint) -> FoundServo:
    """The servo of ``report`` to set up as ``joint``: the one servo that is not already set up
    for another joint of ``cfg``. BringupRefused when replies collided or more than one could be
    it, or when its model or the ids it must take are wrong; BringupFault when there is none."""
    if report.duplicates:
        d = report.duplicates[0]
        which = f"ID {d.id}" if d.id is not None else "one id"
        raise BringupRefused(f"joint {joint.name!r}: replies collided at {d.baudrate} bit/s (Protocol {d.protocol}.0): "
                             f"two or more servos answer as {which} (new servos all ship as ID 1); connect "
                             f"{joint.name}'s servo alone, or with only servos already set up; nothing written")
    others = [j for j in cfg.joints if j.name != joint.name]
    candidates = unplaced(report, cfg, joint)
    placed = [s for s in report.servos if s not in candidates]
    if not candidates:
        besides = f" besides those set up for {', '.join(j.name for j in others if any(_in_place(s, cfg, j) for s in placed))}" if placed else ""
        raise BringupFault(f"joint {joint.name!r}: no servo answers{besides}: connect its {joint.servo_model} "
                           "and check its power (the U2D2 does not power servos) and cable")
    if len(candidates) > 1:
        raise BringupRefused(f"joint {joint.name!r}: {len(candidates)} servos could be its servo: "
                             f"{'; '.join(map(_where, candidates))}; connect only {joint.name}'s servo; nothing written")
    found = candidates[0]
    wanted = model_by_name(joint.servo_model)
    if found.model_number != wanted.number:
        raise BringupRefused(f"joint {joint.name!r}: the servo found is {found.model_name} (model {found.model_number}), "
                             f"the config ({cfg.path}) says {wanted.name} (model {wanted.number}); nothing written")
    target_baud = int(cfg.bus.baudrate)
    for s in report.servos:
        if s is not found and s.protocol == 2 and s.id == joint.servo_id and s.baudrate in (found.baudrate, target_baud):
            raise BringupRefused(f"joint {joint.name!r}: ID {joint.servo_id} is taken at {s.baudrate} bit/s by another "
                                 f"servo ({s.model_name}); unplug it first; nothing written")
    return found


def _find_again(bus, servo_id: int):
    """The servo at ``servo_id`` on the bus's present speed, after a change: a few pings."""
    for _ in range(FIND_AGAIN_TRIES):
        try:
            return bus.ping(servo_id)
        except BusError:
            time.sleep(WAIT_AFTER_BAUD_S)
    return None


def _to_protocol2(bus, joint, found: FoundServo, new_id: int, steps, done, say) -> int:
    """A Protocol 1.0 servo: torque off, the joint's ID and then Protocol Type 2, over 1.0; then it
    answers 2.0 at ``new_id`` (returned). The ID goes first: the servo's 1.0 id may not exist in
    2.0 (253), or be another servo's there, and choose_servo checked ``new_id`` is free."""
    table = model_by_name(joint.servo_model)         # choose_servo checked the model
    torque, kind, ident = table.item("Torque Enable"), table.item("Protocol Type"), table.item("ID")
    sid = found.id
    if read1(bus, sid, torque.address, 1):
        write1(bus, sid, torque.address, 1, 0)
        if read1(bus, sid, torque.address, 1):
            raise BringupFault(f"joint {joint.name!r}: servo {sid} keeps torque on (Protocol 1.0)")
    if sid != new_id:
        try:
            write1(bus, sid, ident.address, ident.size, new_id)
        except BusTimeout:
            pass                      # the reply may be lost as the change takes effect
        if _find_again_1(bus, new_id) is None:
            raise BringupFault(f"joint {joint.name!r}: wrote ID {new_id} to servo {sid} (Protocol 1.0) at "
                               f"{found.baudrate} bit/s, and no Protocol 1.0 servo answers as {new_id}", tuple(done))
        steps.append(Step("ID", sid, new_id, "over Protocol 1.0"))
        done.append(f"ID {new_id}")
        say(f"ID {sid} -> {new_id} (over Protocol 1.0)")
        sid = new_id
    try:
        write1(bus, sid, kind.address, kind.size, PROTOCOL_TYPE_2)
    except BusTimeout:
        pass                          # the reply may be lost as the change takes effect
    if _find_again(bus, sid) is None:
        raise BringupFault(f"joint {joint.name!r}: wrote Protocol Type 2 to servo {sid} (Protocol 1.0) at "
                           f"{found.baudrate} bit/s, and it does not answer Protocol 2.0 pings", tuple(done))
    return sid


def _find_again_1(bus, servo_id: int):
    """The model number of the Protocol 1.0 servo at ``servo_id`` after a change: a few pings."""
    for _ in range(FIND_AGAIN_TRIES):
        try:
            return ping1(bus, servo_id)
        except BusError:
            time.sleep(WAIT_AFTER_BAUD_S)
    return None


def setup_servo(bus, cfg, joint, found: FoundServo, say=None) -> list[Step]:
    """Set up ``found`` (chosen by :func:`choose_servo`) on ``bus`` (an open DynamixelBus) as
    ``joint`` of ``cfg``; returns the steps, each read back. ``say(text)`` hears of each one as it
    is done. BringupFault (exit 1) naming what was already written when a write does not read
    back or the servo stops answering; torque is back as it was whatever happens."""
    say = say or (lambda text: None)
    target = settings_for(cfg, joint)
    steps: list[Step] = []
    done: list[str] = []
    sid = found.id
    was_on = False
    try:
        bus.set_baudrate(found.baudrate)
        if found.protocol == 1:
            sid = _to_protocol2(bus, joint, found, target.servo_id, steps, done, say)
            steps.append(Step("Protocol Type", 1, 2, "Protocol 1.0 -> 2.0"))
            done.append("Protocol Type 2")
            say("Protocol Type 1 -> 2 (Protocol 2.0 from now on)")
        bus.expect_model(sid, joint.servo_model)
        _status_return_level(bus, joint, sid, steps, say)
        was_on = bool(bus.read(sid, "Torque Enable", allow_alert=True))
        if was_on:
            _ensure(bus, joint, sid, "Torque Enable", 0, steps, done, say, "off while EEPROM is written")
        for item, value in target.items():
            _ensure(bus, joint, sid, item, value, steps, done, say, _note(item, value))
        if sid != target.servo_id:
            sid = _change_id(bus, joint, sid, target.servo_id, steps, done, say)
        elif sid == found.id:
            say(f"ID {sid}, as it was")
        if found.baudrate != target.baudrate:
            _change_baud(bus, joint, sid, found.baudrate, target.baudrate, steps, done, say)
        else:
            say(f"Baud Rate {BAUD_REGISTER[target.baudrate]} ({target.baudrate} bit/s), as it was")
        for item, value in target.items() + [("ID", target.servo_id), ("Baud Rate", BAUD_REGISTER[target.baudrate])]:
            got = bus.read(sid, item, allow_alert=True)
            if got != value:
                raise BringupFault(f"joint {joint.name!r}: servo {sid}: {item} reads {got}, expected {value}", tuple(done))
        _hardware_errors(bus, sid, say)
        return steps
    except BusError as exc:
        raise BringupFault(f"joint {joint.name!r}: {exc}; run setup again (it finds the servo wherever it is now)",
                           tuple(done)) from None
    finally:
        if was_on:
            _restore_torque(bus, sid, say)


def _note(item: str, value: int) -> str:
    if item == "Operating Mode":
        return {3: "position", 4: "extended position (multi-turn)"}.get(value, "")
    if item == "Drive Mode":
        return "normal direction; the config's sign is applied by the controller"
    if item == "Return Delay Time":
        return f"{2 * value} us"
    return ""


def _ensure(bus, joint, sid, item, value, steps, done, say, note="") -> None:
    before = after = bus.read(sid, item, allow_alert=True)
    if before != value:
        try:
            bus.write(sid, item, value)
        except ServoError:               # it answered, refusing: it holds the old value
            raise
        except BusError as exc:          # sent: the servo may hold it, though nothing confirmed it
            raise _unconfirmed(joint, exc, done, f"{item} {value}") from None
        try:
            after = bus.read(sid, item, allow_alert=True)
        except BusError as exc:
            raise _unconfirmed(joint, exc, done, f"{item} {value}") from None
    if after != value:
        raise BringupFault(f"joint {joint.name!r}: servo {sid}: wrote {item} = {value}, it reads back {after}",
                           tuple(done))
    steps.append(Step(item, before, after, note))
    if before != value:
        done.append(f"{item} {value}")
    detail = f" ({note})" if note else ""
    say(f"{item} {before} -> {after}{detail}" if before != after else f"{item} {after}{detail}, as it was")


def _unconfirmed(joint, exc, done, sent: str) -> BringupFault:
    return BringupFault(f"joint {joint.name!r}: {exc}; run setup again (it finds the servo wherever it is now)",
                        tuple(done), (sent,))


def _status_return_level(bus, joint, sid, steps, say) -> None:
    try:
        level = bus.read(sid, "Status Return Level", allow_alert=True)
    except BusTimeout:                # level 0 answers pings only
        level = 0
    if level != STATUS_RETURN_ALL:    # levels 0 and 1 do not answer writes: send, then read back
        bus.write_no_reply(sid, "Status Return Level", STATUS_RETURN_ALL)
    after = bus.read(sid, "Status Return Level", allow_alert=True)
    if after != STATUS_RETURN_ALL:
        raise BringupFault(f"joint {joint.name!r}: servo {sid}: Status Return Level reads {after} after writing "
                           f"{STATUS_RETURN_ALL}")
    steps.append(Step("Status Return Level", level, after, "RAM: every power-up restores 2"))
    say(f"Status Return Level {level} -> {after} (RAM: every power-up restores 2)" if level != after
        else f"Status Return Level {after} (RAM: every power-up restores 2)")


def _change_id(bus, joint, old: int, new: int, steps, done, say) -> int:
    bus.write_once(old, "ID", new)    # the reply (if any) leaves under the old id
    bus.forget(old)
    if _find_again(bus, new) is None:
        where = "it still answers as the old one" if _find_again(bus, old) is not None else "nor as the old one"
        raise BringupFault(f"joint {joint.name!r}: wrote ID {new} to servo {old}: no servo answers as {new}, {where}",
                           tuple(done))
    got = bus.read(new, "ID", allow_alert=True)
    if got != new:
        raise BringupFault(f"joint {joint.name!r}: servo answers as {new} but its ID reads {got}", tuple(done))
    steps.append(Step("ID", old, new))
    done.append(f"ID {new}")
    say(f"ID {old} -> {new}")
    return new


def _change_baud(bus, joint, sid, old_bps: int, new_bps: int, steps, done, say) -> None:
    bus.write_once(sid, "Baud Rate", BAUD_REGISTER[new_bps])
    time.sleep(WAIT_AFTER_BAUD_S)
    bus.set_baudrate(new_bps)
    if _find_again(bus, sid) is None:
        bus.set_baudrate(old_bps)
        where = f"it still answers at {old_bps}" if _find_again(bus, sid) is not None else f"nor at {old_bps}"
        raise BringupFault(f"joint {joint.name!r}: wrote Baud Rate {BAUD_REGISTER[new_bps]} ({new_bps} bit/s) to "
                           f"servo {sid}: it does not answer at {new_bps} bit/s, {where}", tuple(done))
    got = bus.read(sid, "Baud Rate", allow_alert=True)
    if got != BAUD_REGISTER[new_bps]:
        raise BringupFault(f"joint {joint.name!r}: servo {sid} answers at {new_bps} bit/s but its Baud Rate reads {got}",
                           tuple(done))
    steps.append(Step("Baud Rate", BAUD_REGISTER[old_bps], got, f"{old_bps} -> {new_bps} bit/s"))
    done.append(f"Baud Rate {got}")
    say(f"Baud Rate {BAUD_REGISTER[old_bps]} -> {got} ({old_bps} -> {new_bps} bit/s)")


def _hardware_errors(bus, sid, say) -> None:
    """Say what a servo's Hardware Error Status reports (set up all the same: EEPROM takes writes
    whatever it holds, but the servo will refuse torque until the cause is gone and it rebooted)."""
    errors = decode_hardware_error(bus.read(sid, "Hardware Error Status", allow_alert=True))
    for name in errors:
        say(f"WARNING: servo {sid} reports hardware error {name}: it will not take torque until you "
            f"{HARDWARE_ADVICE.get(name, 'remove the cause')} and reboot it (power off and on)")


def _restore_torque(bus, sid, say) -> None:
    try:
        bus.write(sid, "Torque Enable", 1)
        say("torque back on, as it was")
    except BusError as exc:
        say(f"could not turn torque back on on servo {sid}: {exc}")
