"""The emulator probed with raw bytes on its pty, as a user's own program would: packets built
here from the e-manual (Protocol 2.0), written as they are, and the status packets read back.

Each test pins a behaviour the emulator once got wrong: a fragment with a plausible LENGTH that
swallowed the good packets after it, a servo that answered a group read twice, a host that does
not read stalling the whole bus, the length field of a Fast Sync Read whose chain breaks, and
Control Table Backup (0x20) answered as an unknown instruction. One test goes through the real
dynamixel-sdk; a seeded fuzz ends the file.
"""
from __future__ import annotations

import os
import random
import select
import time
import tty

import pytest

from sim import protocol as P
from sim.clock import VirtualClock
from sim.emulator import Emulator
from sim.protocol1 import build_status1, checksum1
from sim.servo import Servo

LED, RDT, PRESENT, TORQUE = 65, 9, 132, 64
CONTROL_TABLE_BACKUP = 0x20             # the e-manual's instruction number (sim.protocol has it too)
PATIENCE_S = 5.0                  # how long a reply that must come may take on a busy machine
QUIET_S = 0.15                    # how long we listen for a reply that must not come


class Line:
    """The host's end of the emulator's pty: raw bytes out, status packets back."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)
        self.parser = P.PacketParser(max_length=100_000)

    def close(self) -> None:
        os.close(self.fd)

    def drain(self) -> bytes:
        got = b""
        while select.select([self.fd], [], [], 0.05)[0]:
            got += os.read(self.fd, 1 << 16)
        self.parser = P.PacketParser(max_length=100_000)
        return got

    def send(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(self.fd, view):]

    def packets(self, count: int, patience_s: float = PATIENCE_S) -> list[P.Packet]:
        """The next ``count`` whole packets (fewer if they do not come within ``patience_s``)."""
        out: list[P.Packet] = []
        end = time.monotonic() + patience_s
        while len(out) < count:
            left = end - time.monotonic()
            if left <= 0 or not select.select([self.fd], [], [], left)[0]:
                break
            out += self.parser.feed(os.read(self.fd, 1 << 16))
        return out

    def silent(self) -> bool:
        """No byte arrives for QUIET_S."""
        return not select.select([self.fd], [], [], QUIET_S)[0]

    def ask(self, data: bytes, count: int = 1) -> list[P.Packet]:
        self.send(data)
        return self.packets(count)


@pytest.fixture
def bus():
    servos = [Servo(1), Servo(2), Servo(3, "XL430-W250")]
    emu = Emulator(servos, VirtualClock())
    line = Line(emu.start())
    yield emu, line
    line.close()
    emu.stop()


def read(servo_id: int, address: int, length: int) -> bytes:
    return P.build_packet(servo_id, P.READ, bytes([address & 0xFF, address >> 8, length & 0xFF, length >> 8]))


def write(servo_id: int, address: int, data: bytes) -> bytes:
    return P.build_packet(servo_id, P.WRITE, bytes([address & 0xFF, address >> 8]) + bytes(data))


def status(packet: P.Packet) -> tuple[int, int, bytes]:
    """(id, error byte, data) of a status packet."""
    assert packet.instruction == P.STATUS
    return packet.id, packet.params[0], packet.params[1:]


# ---- a fragment does not swallow the packets after it -----------------------------------------
@pytest.mark.parametrize("together", [True, False], ids=["one write", "two writes"])
def test_a_fragment_with_a_plausible_length_does_not_swallow_the_next_packet(bus, together):
    """A packet cut short (a host killed mid-write, a glitch) whose LENGTH says 32 more bytes are
    coming: the next packet's header arrives inside it. An FF FF FD not followed by FD cannot be
    inside a packet (Packet Process: stuffing; reception searches for that header), so the
    fragment is given up and the good Read behind it is answered at once. It was held as part of
    the fragment until 32 more bytes had come: that Read, and the one after, went unanswered."""
    emu, line = bus
    fragment = b"\xff\xff\xfd\x00\x01\x20\x00\x02\x84"
    if together:
        line.send(fragment + read(1, PRESENT, 4))
    else:
        line.send(fragment)
        assert line.silent()
        line.send(read(1, PRESENT, 4))
    got = line.packets(1)
    assert [status(p) for p in got] == [(1, 0, (2048).to_bytes(4, "little"))]
    assert emu.rejected_packets == 1
    assert [status(p)[:2] for p in line.ask(P.build_packet(1, P.PING))] == [(1, 0)]


def test_dynamixel_sdk_is_answered_right_after_a_fragment(sdk_port):
    """The same through dynamixel-sdk: a fragment left on the line (a program killed mid-write)
    and the SDK's next calls are answered, not timed out."""
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler

    emu = Emulator([Servo(1), Servo(2)], VirtualClock())
    port = sdk_port(emu.start())
    try:
        assert port.openPort() and port.setBaudRate(1_000_000)
        ph = PacketHandler(2.0)
        port.writePort(list(b"\xff\xff\xfd\x00\x01\x20\x00\x02\x84"))   # LENGTH 32, 2 bytes came
        assert ph.ping(port, 2) == (1020, COMM_SUCCESS, 0)
        assert ph.read4ByteTxRx(port, 1, PRESENT) == (2048, COMM_SUCCESS, 0)
    finally:
        port.closePort()
        emu.stop()


def test_a_fragment_ending_in_ff_ff_fd_waits_for_the_byte_that_tells(bus):
    """FF FF FD at the very end of what has come may yet be stuffed (FF FF FD FD): the packet is
    kept until the next byte says, and a stuffed one is served."""
    emu, line = bus
    packet = write(1, 20, (-131073).to_bytes(4, "little", signed=True))   # Homing Offset: FF FF FD FF
    cut = packet.index(b"\xff\xff\xfd\xfd") + 3
    line.send(packet[:cut])
    assert line.silent()
    line.send(packet[cut:])
    assert [status(p) for p in line.packets(1)] == [(1, 0, b"")]
    assert emu.servo(1).get("Homing Offset") == -131073 and emu.rejected_packets == 0


# ---- group reads: each servo answers once -----------------------------------------------------
def test_a_servo_listed_twice_in_a_sync_read_answers_once(bus):
    """One servo sends one status packet per instruction (Sync Read: "Status Packet will be
    returned in order, according to input ID"); it answered once per time it was listed."""
    emu, line = bus
    packet = P.build_packet(P.BROADCAST_ID, P.SYNC_READ, bytes([LED, 0, 1, 0, 1, 2, 1, 1]))
    got = line.ask(packet, count=2)
    assert [status(p) for p in got] == [(1, 0, b"\x00"), (2, 0, b"\x00")]
    assert line.silent()


def test_a_servo_listed_twice_in_a_bulk_read_answers_once(bus):
    """Bulk Read: "The same ID cannot be used multiple times ... it can only read once from each
    individual device": the first entry is served, the second adds no packet."""
    emu, line = bus
    params = bytes([1, PRESENT, 0, 4, 0, 3, LED, 0, 1, 0, 1, LED, 0, 1, 0])
    got = line.ask(P.build_packet(P.BROADCAST_ID, P.BULK_READ, params), count=2)
    assert [status(p) for p in got] == [(1, 0, (2048).to_bytes(4, "little")), (3, 0, b"\x00")]
    assert line.silent()


# ---- a host that does not read --------------------------------------------------------------------
def test_a_host_that_does_not_read_loses_replies_but_does_not_stall_the_bus(bus):
    """Servos transmit whether or not the host reads; a host's receive buffer that overflows
    loses bytes. The emulator wrote replies with blocking writes: once the pty's buffer was full
    it stopped serving (and then the host's own writes blocked) until the host read."""
    emu, line = bus
    n = 400                                   # 400 whole-table reads: some 270 kB of replies
    size = 662                                # XM430 control table, Indirect Data 56 included
    assert [status(p)[:2] for p in line.ask(read(1, 0, size))] == [(1, 0)]
    line.drain()
    served = emu.packets_served
    line.send(read(1, 0, size) * n)           # 5.6 kB of requests, never read back
    end = time.monotonic() + 30.0
    while emu.packets_served < served + n and time.monotonic() < end:
        time.sleep(0.05)
    assert emu.packets_served == served + n
    line.drain()
    got = line.ask(read(2, PRESENT, 4))       # and the bus answers as before
    assert [status(p) for p in got] == [(2, 0, (2048).to_bytes(4, "little"))]


# ---- Fast Sync Read whose chain breaks ----------------------------------------------------------
def test_an_unfinished_fast_sync_read_keeps_the_length_the_first_servo_announced(bus):
    """Fast Sync Read: one status packet for all servos, each adding its part; the first servo
    sends the header, whose LENGTH covers every part (e-manual example: 0x19 for three servos of 4
    bytes). When a servo in the list is absent the chain stops there, and the host sees a packet
    cut short under that full length. The emulator wrote the length of the part it had sent."""
    emu, line = bus
    line.send(P.build_packet(P.BROADCAST_ID, P.FAST_SYNC_READ, bytes([PRESENT, 0, 4, 0, 1, 9, 3])))
    end = time.monotonic() + PATIENCE_S
    got = b""
    while len(got) < 16 and time.monotonic() < end:
        if select.select([line.fd], [], [], 0.1)[0]:
            got += os.read(line.fd, 1 << 16)
    assert got[:5] == P.HEADER + bytes([P.BROADCAST_ID])
    assert int.from_bytes(got[5:7], "little") == 1 + 3 * (2 + 4) + 2 * 2 + 2 == 0x19
    assert got[7:14] == bytes([P.STATUS, 0, 1]) + (2048).to_bytes(4, "little")
    assert got[14:16] == P.crc16(got[:14]).to_bytes(2, "little")    # servo 1's CRC of the packet so far
    assert line.silent()


# ---- Control Table Backup (0x20) ------------------------------------------------------------------
def backup(servo_id: int, option: int, magic: bytes = b"\x43\x54\x52\x4c") -> bytes:
    return P.build_packet(servo_id, CONTROL_TABLE_BACKUP, bytes([option]) + magic)


def test_control_table_backup_stores_and_restores_the_eeprom(bus):
    """Control Table Backup (0x20), X430 firmware 45 on: 0x01 + 43 54 52 4C stores the control
    table, 0x02 + 43 54 52 4C restores the EEPROM data and reboots; torque on: Result Fail. It
    was answered as an undefined instruction (Instruction Error) and did nothing."""
    emu, line = bus
    store = backup(1, 0x01)
    assert store == bytes.fromhex("ff ff fd 00 01 08 00 20 01 43 54 52 4c 16 f5")    # the e-manual's
    assert [status(p)[:2] for p in line.ask(backup(1, 0x02))] == [(1, P.RESULT_FAIL)]  # nothing stored
    assert [status(p)[:2] for p in line.ask(write(1, RDT, b"\x07"))] == [(1, 0)]
    line.send(store)
    assert [p.raw for p in line.packets(1)] == [bytes.fromhex("ff ff fd 00 01 04 00 55 00 a1 0c")]
    for address, value in ((RDT, 9), (LED, 1)):
        assert [status(p)[:2] for p in line.ask(write(1, address, bytes([value])))] == [(1, 0)]
    assert [status(p)[:2] for p in line.ask(backup(1, 0x02))] == [(1, 0)]
    assert [status(p) for p in line.ask(read(1, RDT, 1))] == [(1, 0, b"\x07")]    # EEPROM restored
    assert [status(p) for p in line.ask(read(1, LED, 1))] == [(1, 0, b"\x00")]    # and rebooted
    assert [status(p)[:2] for p in line.ask(write(1, TORQUE, b"\x01"))] == [(1, 0)]
    assert [status(p)[:2] for p in line.ask(backup(1, 0x01))] == [(1, P.RESULT_FAIL)]
    # broadcast: executed, not answered (only Ping, Sync Read and Bulk Read are)
    line.send(backup(P.BROADCAST_ID, 0x01))
    assert line.silent()
    assert [status(p)[:2] for p in line.ask(backup(2, 0x02))] == [(2, 0)]     # servo 2 had stored


def test_control_table_backup_needs_firmware_45():
    emu = Emulator([Servo(1, firmware=44)], VirtualClock())
    line = Line(emu.start())
    try:
        assert [status(p)[:2] for p in line.ask(backup(1, 0x01))] == [(1, P.INSTRUCTION_ERROR)]
    finally:
        line.close()
        emu.stop()


# ---- fuzz: nothing breaks the bus -------------------------------------------------------------------
INSTRUCTIONS = (P.PING, P.READ, P.WRITE, P.REG_WRITE, P.ACTION, P.FACTORY_RESET, P.REBOOT, P.CLEAR,
                CONTROL_TABLE_BACKUP, P.STATUS, P.SYNC_READ, P.SYNC_WRITE, P.FAST_SYNC_READ,
                P.BULK_READ, P.BULK_WRITE, P.FAST_BULK_READ, 0x00, 0x07, 0x7F, 0xFF)
ADDRESSES = (0, 20, 24, 31, 64, 65, 69, 70, 98, 100, 104, 116, 120, 132, 146, 168, 224, 251, 578, 634,
             661, 662, 700, 0xFFFF)
KEEP = {7, 13}                     # ID and Protocol Type: the fuzz leaves the servos findable


def _address_and_data(rng: random.Random) -> tuple[int, bytes]:
    address = rng.choice(ADDRESSES) if rng.random() < 0.8 else rng.randrange(100, 1 << 16)
    data = bytes(rng.randrange(256) for _ in range(rng.randrange(7)))
    if rng.random() < 0.2:
        data = b"\xff\xff\xfd" + data                    # stuffing in the request (and the reply)
    return address, data


def _fuzz_packet(rng: random.Random) -> bytes:
    inst = rng.choice(INSTRUCTIONS)
    sid = rng.choice((1, 2, 3, 4, 9, P.BROADCAST_ID, 0xFD, 0xFF))
    if inst in (P.WRITE, P.REG_WRITE):
        address, data = _address_and_data(rng)
        params = address.to_bytes(2, "little") + data
    elif inst in (P.READ, P.SYNC_READ, P.FAST_SYNC_READ, P.SYNC_WRITE):
        address, _ = _address_and_data(rng)
        params = address.to_bytes(2, "little") + rng.randrange(8).to_bytes(2, "little")
        params += bytes(rng.choice((1, 2, 3, 9, rng.randrange(256))) for _ in range(rng.randrange(10)))
    elif inst in (P.BULK_READ, P.FAST_BULK_READ, P.BULK_WRITE):
        params = b""
        for _ in range(rng.randrange(4)):
            address, data = _address_and_data(rng)
            params += bytes([rng.choice((1, 2, 3, 9))]) + address.to_bytes(2, "little")
            params += rng.randrange(6).to_bytes(2, "little") + data[: rng.randrange(6)]
    elif inst == P.FACTORY_RESET:
        params = bytes([rng.choice((0x02, 0x03, 0x7F))])[: rng.randrange(2)]     # 0x02 keeps the ID
    elif inst in (P.CLEAR, CONTROL_TABLE_BACKUP):
        params = bytes([rng.randrange(4)]) + rng.choice((b"\x44\x58\x4c\x22", b"CTRL", b""))
    else:
        params = bytes(rng.randrange(256) for _ in range(rng.randrange(6)))
    if inst in (P.WRITE, P.REG_WRITE, P.SYNC_WRITE, P.BULK_WRITE) and _touches(inst, params):
        return P.build_packet(1, P.PING)
    return P.build_packet(sid, inst, params)


def _touches(inst: int, params: bytes) -> bool:
    """A write that could reach ID or Protocol Type (directly; indirect data cannot, 64..661)."""
    spans = []
    if inst in (P.WRITE, P.REG_WRITE) and len(params) >= 2:
        spans.append((params[0] | params[1] << 8, len(params) - 2))
    elif inst == P.SYNC_WRITE and len(params) >= 4:
        spans.append((params[0] | params[1] << 8, params[2] | params[3] << 8))
    elif inst == P.BULK_WRITE:
        k = 0
        while k + 5 <= len(params):
            length = params[k + 3] | params[k + 4] << 8
            spans.append((params[k + 1] | params[k + 2] << 8, length))
            k += 5 + length
    return any(a <= keep < a + max(n, 1) for a, n in spans for keep in KEEP)


def _mangle(rng: random.Random, packet: bytes) -> bytes:
    k = rng.random()
    if k < 0.08:                                       # garbage glued in front
        return bytes(rng.randrange(256) for _ in range(rng.randrange(40))) + packet
    if k < 0.14:                                       # one byte changed (CRC, length, header...)
        b = bytearray(packet)
        b[rng.randrange(len(b))] = rng.randrange(256)
        return bytes(b)
    if k < 0.20:                                       # cut short
        return packet[: rng.randrange(len(packet))]
    if k < 0.24:                                       # a LENGTH far too big or too small
        b = bytearray(packet)
        b[5:7] = rng.choice((0, 1, 2, 0x400, 0x401, 0xFFFF)).to_bytes(2, "little")
        return bytes(b)
    if k < 0.28:                                       # a Protocol 1.0 packet for servo 4
        params = bytes([rng.choice((0, 24, 65, 68, 116, 146, 200, 255))])
        params += bytes(rng.randrange(256) for _ in range(rng.randrange(4)))
        body = bytes([rng.choice((4, 0xFE)), len(params) + 2, rng.randrange(8)]) + params
        return b"\xff\xff" + body + bytes([checksum1(body)])
    return packet


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_seeded_random_bytes_never_break_the_bus(seed):
    """A few thousand packets, valid and mangled (CRC, length, cut short, glued to garbage, every
    instruction with odd parameters, Protocol 1.0 among them), written in bursts without reading
    every reply: no packet raises inside the emulator, and afterwards every servo answers."""
    rng = random.Random(seed)
    servos = [Servo(1), Servo(2), Servo(3, "XL430-W250"), Servo(4)]
    servos[3].set("Protocol Type", 1)
    emu = Emulator(servos, VirtualClock())
    line = Line(emu.start())
    try:
        errors = []
        for n in range(1500):
            line.send(_mangle(rng, _fuzz_packet(rng)))
            if n % 25 == 24:
                line.send(P.build_packet(1, P.PING))   # a round trip: the burst has been served
                line.packets(1)
                line.drain()
            if emu.last_error:
                errors.append(emu.last_error)
                emu.last_error = ""
        assert not errors, "\n".join(errors[:5])
        # a fragment may be pending (Protocol 1.0 has no stuffing: nothing tells its end but its
        # length, at most 255 bytes), the servos' RAM in any state: fill, reboot them all, ask
        line.send(bytes(300))
        line.send(P.build_packet(P.BROADCAST_ID, P.REBOOT))
        got = line.ask(P.build_packet(P.BROADCAST_ID, P.PING), count=3)
        assert sorted(status(p)[:2] for p in got) == [(1, 0), (2, 0), (3, 0)]
        line.drain()
        ping1 = bytes([4, 2, 0x01])
        line.send(b"\xff\xff" + ping1 + bytes([checksum1(ping1)]))
        end = time.monotonic() + PATIENCE_S
        got1 = b""
        while len(got1) < 6 and time.monotonic() < end:
            if select.select([line.fd], [], [], 0.1)[0]:
                got1 += os.read(line.fd, 1 << 16)
        assert got1 == build_status1(4, 0)
        assert not emu.last_error
    finally:
        line.close()
        emu.stop()


# ---- fast replies are not byte-stuffed -----------------------------------------------------------
HOMING = 20                                   # Homing Offset (4 bytes, signed), writable with torque off


@pytest.mark.parametrize("value", [-131073, -196609, 0x00FDFFFF, 1234])   # FF FF FD FF, FF FF FC FF, FF FF FD 00
def test_a_fast_sync_read_of_data_holding_ff_ff_fd_reads_right_with_dynamixel_sdk_and_our_driver(sdk_port, value):
    """("Fast Sync Read Status Packet does not perform Byte Stuffing(0xFD) process", e-manual:
    the emulator stuffed it, dynamixel-sdk's fastSyncRead took the reply for a corrupt packet,
    and our driver removed stuffing no servo sends)"""
    from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, PacketHandler

    from controller.dynamixel import DynamixelBus

    servos = [Servo(1), Servo(2)]
    for s in servos:
        s.set("Homing Offset", value if -(1 << 31) <= value < (1 << 31) else value - (1 << 32))
    emu = Emulator(servos, VirtualClock())
    path = emu.start()
    try:
        port = sdk_port(path)
        try:
            assert port.openPort() and port.setBaudRate(1_000_000)
            group = GroupSyncRead(port, PacketHandler(2.0), HOMING, 4)
            for s in servos:
                assert group.addParam(s.id)
            assert group.fastSyncRead() == COMM_SUCCESS
            got = [group.getData(s.id, HOMING, 4) for s in servos]
            assert got == [value & 0xFFFFFFFF] * 2
        finally:
            port.closePort()
        with DynamixelBus(path, 1_000_000, timeout_ms=250, retries=0) as bus:
            assert bus.fast_sync_read("Homing Offset", [1, 2]) == {1: value, 2: value}
            assert bus.counters.fast_read_fallbacks == 0 and bus.counters.crc_errors == 0
    finally:
        emu.stop()
