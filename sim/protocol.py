"""Dynamixel Protocol 2.0 bytes: CRC-16, byte stuffing, packet building and a streaming parser.

Written from the ROBOTIS e-manual (Protocol 2.0), independently of dynamixel-sdk and of
controller.dynamixel, so that tests of one against the other compare two implementations.

Packet layout (instruction and status alike)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | [ERR] PARAM... | CRC_L CRC_H

LEN counts INST, ERR (status only), the parameters and the CRC, after stuffing. Stuffing: in
INST..PARAM, every ``FF FF FD`` is followed by an extra ``FD``; the CRC covers the stuffed bytes.
"""
from __future__ import annotations

from dataclasses import dataclass

from controller.dynamixel import stuff, unstuff  # one implementation for the driver and the emulator

__all__ = ["HEADER", "BROADCAST_ID", "MAX_ID", "PING", "READ", "WRITE", "REG_WRITE", "ACTION", "FACTORY_RESET",
           "REBOOT", "CLEAR", "CONTROL_TABLE_BACKUP", "STATUS", "SYNC_READ", "SYNC_WRITE", "FAST_SYNC_READ",
           "BULK_READ", "BULK_WRITE", "FAST_BULK_READ", "RESULT_FAIL", "INSTRUCTION_ERROR", "CRC_ERROR",
           "DATA_RANGE_ERROR", "DATA_LENGTH_ERROR", "DATA_LIMIT_ERROR", "ACCESS_ERROR", "ALERT", "crc16",
           "stuff", "unstuff", "has_unstuffed_header", "build_packet", "build_status", "Packet",
           "FramingError", "PacketParser"]

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

# Instructions (e-manual).
PING, READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET, REBOOT, CLEAR = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x08, 0x10
CONTROL_TABLE_BACKUP = 0x20
STATUS = 0x55
SYNC_READ, SYNC_WRITE, FAST_SYNC_READ = 0x82, 0x83, 0x8A
BULK_READ, BULK_WRITE, FAST_BULK_READ = 0x92, 0x93, 0x9A

# Status error numbers (bits 0..6 of the error byte) and the Alert bit.
RESULT_FAIL, INSTRUCTION_ERROR, CRC_ERROR, DATA_RANGE_ERROR = 0x01, 0x02, 0x03, 0x04
DATA_LENGTH_ERROR, DATA_LIMIT_ERROR, ACCESS_ERROR = 0x05, 0x06, 0x07
ALERT = 0x80

_POLY = 0x8005


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ _POLY) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_TABLE = _make_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16 of the e-manual (poly 0x8005, initial 0, no reflection, no final xor)."""
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


def has_unstuffed_header(body: bytes | bytearray) -> bool:
    """True if ``body`` (as received, stuffed) holds FF FF FD not followed by the FD stuffing."""
    n = len(body)
    i = 0
    while i + 2 < n:
        if body[i] == 0xFF and body[i + 1] == 0xFF and body[i + 2] == 0xFD:
            if i + 3 >= n or body[i + 3] != 0xFD:
                return True
            i += 4
            continue
        i += 1
    return False


def _unstuffed_header_in_part(buf: bytes | bytearray, total: int) -> bool:
    """True if the first ``len(buf)`` bytes of a ``total``-byte packet already show FF FF FD,
    with its next byte arrived and not the FD of stuffing, inside INST..PARAM."""
    end = total - 2                       # INST..PARAM are buf[7:end]
    i = buf.find(b"\xff\xff\xfd", 7)
    while 0 <= i and i + 2 < end and i + 3 < len(buf):
        if buf[i + 3] != 0xFD:
            return True
        i = buf.find(b"\xff\xff\xfd", i + 4)
    return False


def build_packet(packet_id: int, instruction: int, params: bytes | bytearray = b"",
                 error: int | None = None) -> bytes:
    """A complete packet: instruction (``error`` None) or status (``error`` the error byte)."""
    body = bytes([instruction]) + (bytes([error]) if error is not None else b"") + bytes(params)
    body = stuff(body)
    length = len(body) + 2
    head = HEADER + bytes([packet_id, length & 0xFF, length >> 8])
    packet = head + body
    crc = crc16(packet)
    return packet + bytes([crc & 0xFF, crc >> 8])


def build_status(packet_id: int, error: int, params: bytes | bytearray = b"") -> bytes:
    return build_packet(packet_id, STATUS, params, error=error)


@dataclass(frozen=True)
class Packet:
    """A received packet, unstuffed. ``raw`` is exactly the bytes that arrived."""

    id: int
    instruction: int
    params: bytes
    raw: bytes

    @property
    def error(self) -> int:
        """Error byte of a status packet."""
        return self.params[0]


class FramingError(ValueError):
    """A packet that arrived whole but cannot be accepted (bad CRC, unstuffed header...)."""


class PacketParser:
    """Incremental Protocol 2.0 receiver: :meth:`feed` bytes, get whole packets.

    Bytes before a header are discarded (resynchronisation). A packet with a bad CRC, a bad
    reserved byte or an unstuffed header pattern inside is rejected and counted in ``rejected``
    (with the reason in ``last_rejection``); parsing resumes after its header. So is a packet
    still arriving in which such a header has shown up: it cannot be one packet, and the header
    inside may begin the next (a fragment with a plausible length would otherwise swallow the
    packets after it until that many bytes had come).
    """

    def __init__(self, max_length: int = 1024) -> None:
        self._buf = bytearray()
        self.max_length = max_length
        self.rejected = 0
        self.last_rejection = ""

    def pending(self) -> int:
        """Bytes held waiting for the rest of a packet."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Packet]:
        self._buf += data
        out: list[Packet] = []
        while True:
            start = self._buf.find(b"\xff\xff\xfd")
            if start < 0:
                # keep a trailing FF / FF FF that may begin a header
                keep = 2 if self._buf.endswith(b"\xff\xff") else 1 if self._buf.endswith(b"\xff") else 0
                del self._buf[: len(self._buf) - keep]
                return out
            if start:
                del self._buf[:start]
            if len(self._buf) < 7:
                return out
            if self._buf[3] != 0x00:       # FF FF FD FD is stuffing, not a header; 00 is reserved
                del self._buf[:3]
                continue
            length = self._buf[5] | (self._buf[6] << 8)
            if length < 3 or length > self.max_length:
                self._reject(f"implausible length {length}")
                del self._buf[:3]
                continue
            total = 7 + length
            if len(self._buf) < total:
                if _unstuffed_header_in_part(self._buf, total):
                    # not a packet: a header that arrived inside it starts the next one (the
                    # e-manual's reception: FF FF FD not followed by FD is a header)
                    self._reject(f"a new header inside an unfinished packet for id {self._buf[4]}")
                    del self._buf[:3]
                    continue
                return out
            raw = bytes(self._buf[:total])
            crc = raw[-2] | (raw[-1] << 8)
            if crc16(raw[:-2]) != crc:
                self._reject(f"bad CRC {crc:#06x} (expected {crc16(raw[:-2]):#06x}) from id {raw[4]}")
                del self._buf[:3]
                continue
            body = raw[7:-2]
            if has_unstuffed_header(body):
                self._reject(f"unstuffed FF FF FD inside a packet for id {raw[4]}")
                del self._buf[:3]
                continue
            del self._buf[:total]
            body = unstuff(body)
            out.append(Packet(id=raw[4], instruction=body[0], params=bytes(body[1:]), raw=raw))

    def _reject(self, why: str) -> None:
        self.rejected += 1
        self.last_rejection = why
