"""Dynamixel Protocol 1.0 for emulated servos whose Protocol Type (13) is 1: framing, and the
instructions a bring-up needs (Ping, Read, Write).

Packet layout (e-manual, Protocol 1.0)::

    FF FF | ID | LEN | INST or ERR | PARAM... | CHK        LEN = params + 2
    CHK = ~(ID + LEN + INST + sum(PARAM)) & 0xFF

IDs 0..253; 0xFE is broadcast (never answered). Ping is always answered; Read at Status Return
Level >= 1; Write at level 2. Status error byte bits: 0 input voltage, 1 angle limit, 2
overheating, 3 range, 4 checksum, 5 overload, 6 instruction.

An X-series servo switched to Protocol 1.0 keeps its Protocol 2.0 control table (addresses below
256 reachable) and its Baud Rate encoding; the e-manual does not say which 1.0 error bit reports
a refused write (EEPROM with torque on, read-only item, value out of range): this emulator uses
the Range bit (3) for all of them, and the Instruction bit (6) for instructions it does not serve.
A Protocol 2.0 packet (FF FF FD 00 ...) never parses as 1.0 here (ID 0xFD with LEN 0 is
invalid), and a 1.0 packet has no 2.0 header, so both protocols share one bus.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Packet1", "Parser1", "build_status1", "checksum1", "serve1", "BROADCAST_ID1",
           "RANGE_ERROR_BIT", "INSTRUCTION_ERROR_BIT"]

BROADCAST_ID1 = 0xFE
PING1, READ1, WRITE1 = 0x01, 0x02, 0x03
RANGE_ERROR_BIT, INSTRUCTION_ERROR_BIT = 0x08, 0x40
MAX_LENGTH1 = 250


def checksum1(body: bytes | bytearray) -> int:
    """Protocol 1.0 checksum of ID, LEN, INST/ERR and the parameters."""
    return (~sum(body)) & 0xFF


def build_status1(servo_id: int, error: int, params: bytes = b"") -> bytes:
    """A Protocol 1.0 status packet."""
    body = bytes([servo_id, len(params) + 2, error]) + bytes(params)
    return b"\xff\xff" + body + bytes([checksum1(body)])


@dataclass(frozen=True)
class Packet1:
    """A received Protocol 1.0 instruction packet."""

    id: int
    instruction: int
    params: bytes


class Parser1:
    """Incremental Protocol 1.0 receiver: :meth:`feed` bytes, get whole instruction packets.
    Bytes that do not frame (a bad length, ID or checksum) are skipped one at a time."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[Packet1]:
        self._buf += data
        out: list[Packet1] = []
        while True:
            start = self._buf.find(b"\xff\xff")
            if start < 0:
                del self._buf[: max(0, len(self._buf) - 1)]
                return out
            del self._buf[:start]
            if len(self._buf) < 4:
                return out
            packet_id, length = self._buf[2], self._buf[3]
            if packet_id == 0xFF or not 2 <= length <= MAX_LENGTH1:
                del self._buf[:1]
                continue
            total = 4 + length
            if len(self._buf) < total:
                return out
            body = bytes(self._buf[2: total - 1])
            if checksum1(body) != self._buf[total - 1]:
                del self._buf[:1]
                continue
            del self._buf[:total]
            out.append(Packet1(packet_id, body[2], body[3:]))


def serve1(servo, packet: Packet1, now: float) -> bytes | None:
    """Run ``packet`` on ``servo`` (a sim.servo.Servo addressed by it) at time ``now`` [s]; the
    status packet to send back, or None (broadcast, or Status Return Level says no)."""
    broadcast = packet.id == BROADCAST_ID1
    servo_id = servo.id                    # the reply goes out under the id the packet reached
    level = servo.status_return_level
    servo.note_packet(now)
    inst, params = packet.instruction, packet.params
    if inst == PING1:
        return None if broadcast else build_status1(servo_id, 0)
    if inst == READ1:
        if len(params) != 2:
            err, data = INSTRUCTION_ERROR_BIT, b""
        else:
            code, data = servo.read_bytes(params[0], params[1])
            err = RANGE_ERROR_BIT if code else 0
        return None if broadcast or level < 1 else build_status1(servo_id, err, data if not err else b"")
    if inst == WRITE1:
        err = RANGE_ERROR_BIT if len(params) < 2 or servo.write_bytes(params[0], params[1:], now) else 0
        return None if broadcast or level < 2 else build_status1(servo_id, err)
    return None if broadcast or level < 2 else build_status1(servo_id, INSTRUCTION_ERROR_BIT)
