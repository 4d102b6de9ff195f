"""The emulated bus as a desk: which servos hear a packet (Protocol, line speed, silence), servos
that share an id answering at once, servos plugged in and pulled out while serving, and Protocol
1.0 packets; mixed into sim.emulator.Emulator, whose state (servos, plant, lock, pty) it uses.

- A servo hears a packet only when it speaks the packet's protocol (Protocol Type 2, or 1 for
  sim.protocol1) and, with ``check_baud``, when the host's line speed (sim.bus_line, read from the
  pty at each packet) equals the speed its Baud Rate register selects. A pty keeps no record of
  the speed bytes were written at, so a packet counts at the speed set when the emulator reads
  it: a host that sends without awaiting a reply and changes speed at once may be heard at the
  new one (a real port drains its output at the old speed first). Hosts that await each reply,
  as controller.dynamixel and gimbal's bring-up do, never meet this.
- Servos sharing an id each execute what they hear; their replies collide
  (sim.bus_line.collide) into bytes no CRC accepts.
- ``attach(servo)`` powers a servo up on the bus, ``detach(servo)`` pulls it off.
"""
from __future__ import annotations

import threading

from sim.bus_line import collide, line_speed_bps
from sim.protocol1 import BROADCAST_ID1, serve1
from sim.servo import Servo

__all__ = ["DeskBus"]


class DeskBus:
    """Mixin of sim.emulator.Emulator: the desk side of the bus (module docstring)."""

    servos: list[Servo]
    check_baud: bool
    _lock: threading.Lock

    def attach(self, servo: Servo) -> None:
        """Plug ``servo`` into the bus while serving. It powers up as a servo does: RAM items back
        to their initial values (torque off, Status Return Level 2), hardware errors cleared,
        the multi-turn count dropped; EEPROM (ID, Baud Rate, modes, limits, offset) kept."""
        with self._lock:
            if any(s is servo for s in self.servos):
                raise ValueError(f"Emulator.attach: servo {servo.id} ({servo.model}) is already on the bus")
            servo.reboot(self.clock.now())
            self.servos.append(servo)
            if self._own_plant and hasattr(self.plant, "servos"):
                self.plant.servos.append(servo)

    def detach(self, servo: Servo | int) -> Servo:
        """Pull a servo off the bus (a Servo, or an id that only one servo on the bus has); returns
        it. It keeps its EEPROM; its RAM is lost (attach powers it up again)."""
        with self._lock:
            if isinstance(servo, Servo):
                matches = [s for s in self.servos if s is servo]
            else:
                matches = [s for s in self.servos if s.id == int(servo)]
                if len(matches) > 1:
                    raise ValueError(f"Emulator.detach: {len(matches)} servos have id {servo}; pass the Servo")
            if not matches:
                raise KeyError(f"Emulator.detach: no such servo on the bus ({servo!r})")
            found = matches[0]
            self.servos = [s for s in self.servos if s is not found]
            if self._own_plant and hasattr(self.plant, "servos"):
                self.plant.servos = [s for s in self.plant.servos if s is not found]
            return found

    def line_speed_bps(self) -> int | None:
        """The line speed [bit/s] the host has set on the pty (None before start or unreadable)."""
        return line_speed_bps(self._master) if self._master >= 0 else None

    def _listeners(self, protocol: int) -> list[dict[int, Servo]]:
        """The servos that hear a packet of ``protocol`` (2 or 1) now, by id: layer 0 holds one
        servo per id, later layers the others that share an id (their replies collide). A
        silenced servo hears nothing; with check_baud, neither does one set to another speed."""
        speed = self.line_speed_bps() if self.check_baud else None
        layers: list[dict[int, Servo]] = [{}]
        for s in self.servos:
            sid = s.id
            if sid in self._faults.silent or s.protocol != protocol:
                continue
            if self.check_baud and s.baudrate_bps != speed:
                continue
            for layer in layers:
                if sid not in layer:
                    layer[sid] = s
                    break
            else:
                layers.append({sid: s})
        return layers

    @staticmethod
    def _collide(out, more, id_at: int) -> list:
        """Replies ``out`` with those of the servos in ``more`` merged in: a reply under the same
        id (byte ``id_at`` of the packet) as one in ``out`` collides with it on the wire."""
        merged = list(out)
        for servo, data in more:
            for k, (first, data0) in enumerate(merged):
                if data0[id_at] == data[id_at]:
                    merged[k] = (first, collide(data0, data))
                    break
            else:
                merged.append((servo, data))
        return merged

    def _handle1(self, packet, t_arrival: float) -> None:
        """A Protocol 1.0 instruction, for the servos whose Protocol Type is 1."""
        self.packets_served += 1
        now = self.clock.now()
        layers = self._listeners(1)
        for s in self.servos:
            s.update(now)
        self.plant.advance(now)
        out: list[tuple[Servo | None, bytes]] = []
        for alive in layers:
            if packet.id == BROADCAST_ID1:
                targets = sorted(alive.values(), key=lambda s: s.id)
            else:
                targets = [alive[packet.id]] if packet.id in alive else []
            replies = []
            for s in targets:
                r = serve1(s, packet, now)
                if r is not None:
                    replies.append((s, r))
            out = self._collide(out, replies, 2)
        self._send(out, t_arrival)

