"""The emulated bus as a desk, seen through the real dynamixel-sdk over a pty: servos answer only
at their own line speed, a new ID or baud rate takes effect after the reply, servos sharing an id
garble each other, EEPROM survives a reboot and is locked while torque is on, servos plug in and
out, and Protocol 1.0 servos share the bus."""
from __future__ import annotations

import os
import random
from contextlib import contextmanager

import pytest
import serial
from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS, PacketHandler
from dynamixel_sdk import PortHandler as SDKPortHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from sim import protocol as P
from sim.bus_line import collide, line_speed_bps
from sim.clock import VirtualClock
from sim.emulator import Emulator
from sim.servo import Servo

ID, BAUD, OPERATING_MODE, DRIVE_MODE, PROTOCOL_TYPE, HOMING = 7, 8, 11, 10, 13, 20
MIN_LIMIT, MAX_LIMIT, TORQUE, LED, STATUS_RETURN, PRESENT = 52, 48, 64, 65, 68, 132


class PortHandler(SDKPortHandler):
    """dynamixel-sdk's PortHandler, waiting ``patience_ms`` for a status packet instead of its
    34 ms: the emulator shares a busy machine's CPU with the test (bytes and SDK code unchanged)."""

    patience_ms = 2000.0

    def setPacketTimeout(self, packet_length):  # noqa: N802 (SDK name)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.patience_ms


@contextmanager
def briefly(port, ms: float = 50.0):
    """For calls that must get no answer: wait ``ms`` only (the next call flushes a late one)."""
    port.patience_ms = ms
    try:
        yield
    finally:
        port.patience_ms = PortHandler.patience_ms


def servo_at(servo_id: int, baud_register: int, model: str = "XM430-W350", protocol: int = 2) -> Servo:
    s = Servo(servo_id, model)
    s.set("Baud Rate", baud_register)
    s.set("Protocol Type", protocol)
    return s


@pytest.fixture
def bus():
    """An emulator that checks line speeds, and the SDK's port and Protocol 2.0 handler on it."""
    emu = Emulator([], VirtualClock(), check_baud=True)
    port = PortHandler(emu.start())
    assert port.openPort()
    yield emu, port, PacketHandler(2.0)
    port.closePort()
    emu.stop()


def test_the_pty_reads_back_the_speed_the_host_set():
    master, slave = os.openpty()
    try:
        assert line_speed_bps(master) == 38400          # a fresh pty
        with serial.Serial(os.ttyname(slave), 57600) as ser:
            assert line_speed_bps(master) == 57600
            ser.baudrate = 4_500_000                     # no B-code: read through TCGETS2
            assert line_speed_bps(master) == 4_500_000
    finally:
        os.close(master)
        os.close(slave)


def test_a_servo_answers_only_at_its_own_speed(bus):
    emu, port, ph = bus
    emu.attach(servo_at(1, 1))                           # 57600 bit/s, the factory speed
    emu.attach(servo_at(2, 3))                           # 1 Mbit/s
    assert port.setBaudRate(57600)
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    with briefly(port):
        assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT
    assert ph.write1ByteTxOnly(port, P.BROADCAST_ID, LED, 1) == COMM_SUCCESS
    assert ph.ping(port, 1)[1] == COMM_SUCCESS        # served in order: the write went first
    assert port.setBaudRate(1_000_000)
    with briefly(port):
        assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 2)[1] == COMM_SUCCESS
    assert (emu.servo(1).get("LED"), emu.servo(2).get("LED")) == (1, 0)   # only servo 1 heard it


def test_a_servo_at_4_5_mbit_answers_a_host_at_4_5_mbit(bus):
    emu, port, ph = bus
    emu.attach(servo_at(3, 7))
    port.closePort()
    with serial.Serial(emu.port, 4_500_000, timeout=1.0) as ser:     # pyserial can, the SDK cannot
        ser.write(P.build_packet(3, P.PING))
        assert ser.read(14) == P.build_status(3, 0, bytes([0xFC, 0x03, 52]))
        ser.baudrate = 57600
        ser.timeout = 0.1
        ser.write(P.build_packet(3, P.PING))
        assert ser.read(14) == b""
    assert port.openPort()


def test_new_id_and_baud_rate_take_effect_after_the_reply(bus):
    emu, port, ph = bus
    emu.attach(servo_at(1, 1))
    assert port.setBaudRate(57600)
    assert ph.write1ByteTxRx(port, 1, ID, 5) == (COMM_SUCCESS, 0)    # answered as id 1
    with briefly(port):
        assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 5)[1] == COMM_SUCCESS
    assert ph.write1ByteTxRx(port, 5, BAUD, 3) == (COMM_SUCCESS, 0)  # answered at 57600
    with briefly(port):
        assert ph.ping(port, 5)[1] == COMM_RX_TIMEOUT
    assert port.setBaudRate(1_000_000)
    assert ph.ping(port, 5)[:2] == (1020, COMM_SUCCESS)


def test_servos_sharing_an_id_both_act_and_their_replies_collide(bus):
    emu, port, ph = bus
    a, b, c = servo_at(1, 1), servo_at(1, 1), servo_at(2, 1)
    for s in (a, b, c):
        emu.attach(s)
    assert port.setBaudRate(57600)
    assert ph.ping(port, 1)[1] == COMM_RX_CORRUPT
    assert ph.write1ByteTxRx(port, 1, LED, 1)[0] == COMM_RX_CORRUPT
    assert a.get("LED") == b.get("LED") == 1                       # both executed the write
    assert ph.ping(port, 2)[:2] == (1020, COMM_SUCCESS)            # the others are unaffected
    found, _ = ph.broadcastPing(port)
    assert 1 not in found and 2 in found                           # the shared id hides in a broadcast ping
    emu.detach(b)
    assert ph.ping(port, 1)[:2] == (1020, COMM_SUCCESS)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=1, max_size=40), st.binary(min_size=1, max_size=40))
def test_collided_bytes_never_carry_a_header(first, second):
    # While both talk, the second's start bit lands on the first's data bit 0 in every frame, so
    # every byte read has bit 0 clear: no FF FF (the start of a 1.0 or 2.0 header) can appear.
    got = collide(first, second)
    both = min(len(first), len(second))
    assert len(got) >= len(first)
    assert all(byte & 1 == 0 for byte in got[:both])
    assert b"\xff\xff" not in got[:both]


def test_identical_replies_collide_into_garbage():
    reply = P.build_status(1, 0, bytes([0xFC, 0x03, 52]))
    assert collide(reply, reply) != reply


def test_eeprom_persists_across_reboot_and_is_locked_while_torque_is_on(bus):
    emu, port, ph = bus
    emu.attach(servo_at(1, 3))
    assert port.setBaudRate(1_000_000)
    for address, size, value in ((OPERATING_MODE, 1, 4), (DRIVE_MODE, 1, 1), (HOMING, 4, 300),
                                 (MIN_LIMIT, 4, 100), (MAX_LIMIT, 4, 3900)):
        write = ph.write1ByteTxRx if size == 1 else ph.write4ByteTxRx
        assert write(port, 1, address, value) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, STATUS_RETURN, 1) == (COMM_SUCCESS, 0)
    with briefly(port):
        assert ph.write1ByteTxRx(port, 1, TORQUE, 1)[0] == COMM_RX_TIMEOUT        # level 1: reads only
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 1
    # torque on: every EEPROM write is refused with the Access error, and changes nothing
    with briefly(port):
        assert ph.write1ByteTxRx(port, 1, STATUS_RETURN, 2)[0] == COMM_RX_TIMEOUT
    assert ph.write1ByteTxRx(port, 1, ID, 9) == (COMM_SUCCESS, P.ACCESS_ERROR)
    assert ph.write1ByteTxRx(port, 1, BAUD, 1) == (COMM_SUCCESS, P.ACCESS_ERROR)
    assert ph.read1ByteTxRx(port, 1, ID)[0] == 1 and ph.read1ByteTxRx(port, 1, BAUD)[0] == 3
    assert ph.reboot(port, 1) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, TORQUE)[0] == 0 and ph.read1ByteTxRx(port, 1, STATUS_RETURN)[0] == 2
    assert [ph.read1ByteTxRx(port, 1, a)[0] for a in (OPERATING_MODE, DRIVE_MODE)] == [4, 1]
    assert [ph.read4ByteTxRx(port, 1, a)[0] for a in (HOMING, MIN_LIMIT, MAX_LIMIT)] == [300, 100, 3900]


def test_a_servo_plugged_in_powers_up_and_one_pulled_out_is_gone(bus):
    emu, port, ph = bus
    s = servo_at(4, 3)
    emu.attach(s)
    assert port.setBaudRate(1_000_000)
    assert ph.write1ByteTxRx(port, 4, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert emu.detach(4) is s
    with briefly(port):
        assert ph.ping(port, 4)[1] == COMM_RX_TIMEOUT
    with pytest.raises(KeyError):
        emu.detach(4)
    emu.attach(s)
    assert ph.ping(port, 4)[1] == COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 4, TORQUE)[0] == 0                 # a power-up: torque off
    with pytest.raises(ValueError):
        emu.attach(s)


def test_protocol_1_servos_share_the_bus_and_switch_to_protocol_2(bus):
    emu, port, ph = bus
    old = servo_at(9, 2, "XL430-W250", protocol=1)
    emu.attach(old)
    emu.attach(servo_at(1, 2))
    ph1 = PacketHandler(1.0)
    assert port.setBaudRate(115200)
    assert ph1.ping(port, 9)[:2] == (1060, COMM_SUCCESS)
    with briefly(port):
        assert ph1.ping(port, 1)[1] == COMM_RX_TIMEOUT                  # a 2.0 servo ignores 1.0
    with briefly(port):
        assert ph.ping(port, 9)[1] == COMM_RX_TIMEOUT                   # and a 1.0 servo ignores 2.0
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    assert ph1.read1ByteTxRx(port, 9, 6) == (52, COMM_SUCCESS, 0)   # Firmware Version, 2.0 address
    assert ph1.write1ByteTxRx(port, 9, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert ph1.write1ByteTxRx(port, 9, ID, 3)[1] & 0x08             # EEPROM locked: the Range bit
    assert ph1.write1ByteTxRx(port, 9, TORQUE, 0) == (COMM_SUCCESS, 0)
    assert ph1.write1ByteTxRx(port, 9, PROTOCOL_TYPE, 2) == (COMM_SUCCESS, 0)
    with briefly(port):
        assert ph1.ping(port, 9)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 9)[:2] == (1060, COMM_SUCCESS)


def test_shuffled_desks_answer_only_where_they_are(bus):
    """Random servos at random ids and speeds: each speed's broadcast ping finds exactly those."""
    emu, port, ph = bus
    rng = random.Random(14)
    where = {}
    for sid in rng.sample(range(1, 40), 6):
        reg = rng.choice([1, 2, 3, 4])
        emu.attach(servo_at(sid, reg))
        where[sid] = reg
    for reg, bps in ((1, 57600), (2, 115200), (3, 1_000_000), (4, 2_000_000)):
        assert port.setBaudRate(bps)
        found, result = ph.broadcastPing(port)
        assert sorted(found) == sorted(i for i, r in where.items() if r == reg)
