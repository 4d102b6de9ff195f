"""Find every servo on a port: at each Dynamixel baud rate, a Protocol 2.0 broadcast ping (one id
per ping where replies collided) and Protocol 1.0 pings one id at a time.

A Protocol 2.0 broadcast ping reaches every servo at the host's line speed, and each answers in
its own slot; two servos with one id answer in the same slot and garble each other, which shows
as bytes that are not an intact status packet. Where that happens the scan pings each id of
``ids`` alone: an id whose reply comes back corrupt is shared (flagged as a duplicate). Protocol
1.0 has no broadcast ping, so a 1.0 scan pings each id at each speed (about 5 s per speed at the
default 20 ms timeout). Duplicates that answer in perfect step would hide (the last reply wins
in dynamixel-sdk's broadcast ping); bring new servos up one at a time.

dynamixel-sdk's PortHandler cannot set 4.5 Mbit/s (Baud Rate 7 of the X series): that speed is
reported as skipped, as is any speed the port itself refuses.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Callable, Iterable

from controller.config import DYNAMIXEL_BAUDRATES
from controller.dynamixel import BusCRCError, BusError, BusTimeout, model_by_number, ping1, read1, sdk_supports_baudrate
from controller.dynamixel.discovery import model_name

__all__ = ["FoundServo", "Duplicate", "ScanReport", "scan_bus", "parse_bauds", "parse_ids", "BAUD_REGISTER",
           "ALL_IDS", "ALL_IDS_1"]

# Baud Rate (8) register value per line speed [bit/s] (e-manual, X series; kept in Protocol 1.0 mode)
BAUD_REGISTER = {bps: value for value, bps in enumerate(DYNAMIXEL_BAUDRATES)}
ALL_IDS = range(0, 253)          # Protocol 2.0 ids (0xFD..0xFF are header / broadcast)
ALL_IDS_1 = range(0, 254)        # Protocol 1.0 ids (0xFE is broadcast)


@dataclass(frozen=True)
class FoundServo:
    """A servo that answered: ``id``, model, ``firmware`` (None if unread), the line speed
    ``baudrate`` [bit/s] and ``protocol`` (2 or 1) it answered at."""

    id: int
    model_number: int
    model_name: str
    firmware: int | None
    baudrate: int
    protocol: int


@dataclass(frozen=True)
class Duplicate:
    """Replies that collided at ``baudrate`` / ``protocol``: ``id`` the shared id, or None when
    the scan could not tell which (no per-id ping was made, or none came back corrupt)."""

    baudrate: int
    protocol: int
    id: int | None
    detail: str


@dataclass
class ScanReport:
    """What a scan found: ``servos``, ``duplicates``, and ``skipped`` {baud rate: why}."""

    servos: list[FoundServo] = field(default_factory=list)
    duplicates: list[Duplicate] = field(default_factory=list)
    skipped: dict[int, str] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"servos": [asdict(s) for s in self.servos], "duplicates": [asdict(d) for d in self.duplicates],
                "skipped": {str(b): why for b, why in self.skipped.items()}}


def parse_bauds(text: str) -> tuple[int, ...]:
    """"57600,1M,4.5M" -> (57600, 1000000, 4500000); ValueError naming a value that is not a
    Dynamixel baud rate."""
    out = []
    for word in text.replace(" ", "").split(","):
        if not word:
            continue
        scale = 1
        if word[-1] in "kKmM":
            scale = 1000 if word[-1] in "kK" else 1_000_000
            word = word[:-1]
        try:
            number = float(word) * scale
        except ValueError:
            number = math.nan
        if not math.isfinite(number):     # "fast", "nan", and "inf" or "1e400" (no int of them)
            raise ValueError(f"--bauds: {word!r} is not a number of bit/s")
        value = int(round(number))
        if value not in DYNAMIXEL_BAUDRATES:
            raise ValueError(f"--bauds: {value} is not a Dynamixel baud rate "
                             f"(one of {', '.join(map(str, DYNAMIXEL_BAUDRATES))})")
        if value not in out:
            out.append(value)
    if not out:
        raise ValueError("--bauds: give at least one baud rate, e.g. 57600,1000000")
    return tuple(out)


def parse_ids(text: str, highest: int = 252) -> tuple[int, ...]:
    """"0-10,20" -> (0, 1, ..., 10, 20); ValueError naming a bad part."""
    out: set[int] = set()
    for part in text.replace(" ", "").split(","):
        if not part:
            continue
        low, _, high = part.partition("-")
        try:
            a, b = int(low), int(high or low)
        except ValueError:
            raise ValueError(f"--ids: {part!r} is not an id or a range like 0-10") from None
        if not 0 <= a <= b <= highest:
            raise ValueError(f"--ids: {part!r} must be ids within 0..{highest}, low first")
        out.update(range(a, b + 1))
    if not out:
        raise ValueError("--ids: give at least one id, e.g. 1-10")
    return tuple(sorted(out))


def scan_bus(bus, bauds: Iterable[int] = DYNAMIXEL_BAUDRATES, protocols: Iterable[int] = (2, 1),
             ids: Iterable[int] | None = None, progress: Callable[[str], None] | None = None,
             name_duplicates: bool = True) -> ScanReport:
    """Scan ``bus`` (an open controller.dynamixel.DynamixelBus) at each of ``bauds`` [bit/s] for
    servos speaking each of ``protocols``; ``ids`` bound the one-id-at-a-time pings (default
    every id). Where Protocol 2.0 replies collided, each id is pinged alone to name the shared
    one, unless ``name_duplicates`` is False (then the collision is reported without an id).
    ``progress(text)`` is told each speed as it starts. The bus is left at the last speed
    scanned. BusError when the port itself fails."""
    ids = tuple(ids) if ids is not None else None
    report = ScanReport()
    for baud in bauds:
        if not sdk_supports_baudrate(baud):
            report.skipped[baud] = ("dynamixel-sdk cannot set this line speed (its PortHandler stops at "
                                    "4000000 bit/s); servos set to it cannot be reached from here")
            continue
        try:
            bus.set_baudrate(baud)
        except ValueError as exc:         # the port refused the speed but still works
            report.skipped[baud] = str(exc)
            continue
        if progress is not None:
            progress(f"{baud} bit/s")
        if 2 in protocols:
            _scan_protocol2(bus, baud, ids, report, name_duplicates)
        if 1 in protocols:
            _scan_protocol1(bus, baud, ids, report)
    return report


def _scan_protocol2(bus, baud: int, ids, report: ScanReport, name_duplicates: bool) -> None:
    found, garbled = bus.broadcast_ping()
    seen = [s.id for s in found]
    twice = sorted({i for i in seen if seen.count(i) > 1})
    for i in twice:
        report.duplicates.append(Duplicate(baud, 2, i, "the broadcast ping brought two intact replies"))
    if not garbled or not name_duplicates:
        for info in {s.id: s for s in found}.values():
            report.servos.append(FoundServo(info.id, info.model_number, info.model_name, info.firmware, baud, 2))
        if garbled:
            report.duplicates.append(Duplicate(baud, 2, None, f"{garbled} bytes of the broadcast ping's replies "
                                                              "were garbled: two or more servos answer as one id"))
        return
    # Replies collided: ask each id alone; a shared one answers corrupt every time.
    clean, shared = [], []
    saved, bus.retries = bus.retries, 0
    try:
        for i in (ids if ids is not None else ALL_IDS):
            if i > 252:
                continue
            try:
                clean.append(bus.ping(i))
            except BusCRCError:
                shared.append(i)
            except BusTimeout:
                pass
    finally:
        bus.retries = saved
    for info in clean:
        report.servos.append(FoundServo(info.id, info.model_number, info.model_name, info.firmware, baud, 2))
    for i in shared:
        report.duplicates.append(Duplicate(baud, 2, i, "two or more servos answer as this id: their replies collide"))
    if not shared:
        report.duplicates.append(Duplicate(baud, 2, None, f"{garbled} bytes of the broadcast ping's replies were "
                                                          "garbled, but no single id answered corrupt"))


def _scan_protocol1(bus, baud: int, ids, report: ScanReport) -> None:
    for i in (ids if ids is not None else ALL_IDS_1):
        try:
            number = ping1(bus, i)
        except BusCRCError:
            report.duplicates.append(Duplicate(baud, 1, i, "two or more servos answer as this id: their replies collide"))
            continue
        except BusTimeout:
            continue
        firmware = None
        try:
            table = model_by_number(number)
            if table.has("Firmware Version"):
                item = table.item("Firmware Version")
                firmware = read1(bus, i, item.address, item.size)
        except (ValueError, BusError):
            firmware = None               # an unknown model, or no answer: identified by model only
        report.servos.append(FoundServo(i, number, model_name(number), firmware, baud, 1))
