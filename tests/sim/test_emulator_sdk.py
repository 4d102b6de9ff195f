"""The real, unmodified dynamixel-sdk against the emulator over a pseudo-terminal."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from dynamixel_sdk import (COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS, GroupBulkRead, GroupBulkWrite,
                           GroupSyncRead, GroupSyncWrite, PacketHandler)

from sim import protocol as P
from sim.clock import VirtualClock
from sim.emulator import Emulator
from sim.servo import Servo

GOAL, PRESENT, TORQUE, HOMING, LED = 116, 132, 64, 20, 65


@pytest.fixture
def rig(sdk_port):
    servos = [Servo(1), Servo(2), Servo(3, "XL430-W250")]
    emu = Emulator(servos, VirtualClock())
    port_path = emu.start()
    port = sdk_port(port_path)
    assert port.openPort() and port.setBaudRate(1_000_000)
    ph = PacketHandler(2.0)
    yield emu, port, ph
    port.closePort()
    emu.stop()


def raw_reply(port, packet: bytes, wait_s: float = 0.05, patience_s: float = 2.0) -> bytes:
    """Send bytes as they are and collect what comes back (SDK port, no SDK framing): silence for
    ``wait_s``, or a reply waited for up to ``patience_s`` until its length field is complete."""
    port.clearPort()
    port.writePort(list(packet))
    start = time.monotonic()
    got = b""
    while True:
        got += bytes(port.readPort(256))
        elapsed = time.monotonic() - start
        if len(got) >= 7 and len(got) >= 7 + int.from_bytes(got[5:7], "little"):
            return got
        if (not got and elapsed > wait_s) or elapsed > patience_s:
            return got


def test_ping_read_write_unicast(rig):
    emu, port, ph = rig
    assert ph.ping(port, 1) == (1020, COMM_SUCCESS, 0)
    assert ph.ping(port, 3) == (1060, COMM_SUCCESS, 0)
    with port.briefly():
        assert ph.ping(port, 9)[1] == COMM_RX_TIMEOUT
    assert ph.read4ByteTxRx(port, 1, PRESENT) == (2048, COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 1, GOAL, 3000) == (COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 1, PRESENT) == (3000, COMM_SUCCESS, 0)   # ideal plant, step profile
    # a servo's refusal reaches the SDK as the error number
    assert ph.write1ByteTxRx(port, 1, 11, 4) == (COMM_SUCCESS, P.ACCESS_ERROR)
    assert ph.write4ByteTxRx(port, 1, 132, 1) == (COMM_SUCCESS, P.ACCESS_ERROR)


def test_broadcast_ping_and_broadcast_write(rig):
    emu, port, ph = rig
    found, result = ph.broadcastPing(port)
    assert result == COMM_SUCCESS and found == {1: [1020, 52], 2: [1020, 52], 3: [1060, 52]}
    assert ph.write1ByteTxOnly(port, P.BROADCAST_ID, LED, 1) == COMM_SUCCESS
    assert [ph.read1ByteTxRx(port, i, LED)[0] for i in (1, 2, 3)] == [1, 1, 1]
    # a broadcast Read has no reply (the SDK refuses to send one, so send the bytes ourselves)
    assert raw_reply(port, P.build_packet(P.BROADCAST_ID, P.READ, bytes([LED, 0, 1, 0]))) == b""


def test_reg_write_then_action(rig):
    emu, port, ph = rig
    assert ph.regWriteTxRx(port, 2, LED, 1, [1]) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, LED)[0] == 0
    assert ph.read1ByteTxRx(port, 2, 69)[0] == 1             # Registered Instruction
    assert ph.action(port, P.BROADCAST_ID) == COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 2, LED)[0] == 1
    assert ph.read1ByteTxRx(port, 2, 69)[0] == 0


def test_reboot_factory_reset_and_clear(rig):
    emu, port, ph = rig
    assert ph.write1ByteTxRx(port, 2, 9, 0) == (COMM_SUCCESS, 0)       # Return Delay Time
    assert ph.write1ByteTxRx(port, 2, LED, 1) == (COMM_SUCCESS, 0)
    assert ph.reboot(port, 2) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, LED)[0] == 0                   # RAM back to initial
    assert ph.read1ByteTxRx(port, 2, 9)[0] == 0                     # EEPROM kept
    assert ph.factoryReset(port, 2, 0x01) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, 9)[0] == 250
    # broadcast Reset All is never executed (e-manual, firmware 42+)
    ph.write1ByteTxRx(port, 2, 9, 0)
    assert ph.factoryReset(port, P.BROADCAST_ID, 0xFF)[0] == COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 2, 9)[0] == 0
    # Clear drops the multi-turn count in extended position mode
    emu.servo(1).set("Operating Mode", 4)
    emu.servo(1).report(0.0, 3 * 4096 + 5, 0.0, 0.0, 0.0)
    assert ph.read4ByteTxRx(port, 1, PRESENT)[0] == 3 * 4096 + 5
    assert ph.clearMultiTurn(port, 1) == (COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 1, PRESENT)[0] == 5


def test_sync_write_sync_read_and_fast_sync_read(rig):
    emu, port, ph = rig
    for i in (1, 2, 3):
        ph.write1ByteTxRx(port, i, TORQUE, 1)
    writer = GroupSyncWrite(port, ph, GOAL, 4)
    for i, goal in ((1, 100), (2, 2000), (3, 4000)):
        writer.addParam(i, list(goal.to_bytes(4, "little")))
    assert writer.txPacket() == COMM_SUCCESS
    reader = GroupSyncRead(port, ph, PRESENT, 4)
    for i in (1, 2, 3):
        reader.addParam(i)
    assert reader.txRxPacket() == COMM_SUCCESS
    assert [reader.getData(i, PRESENT, 4) for i in (1, 2, 3)] == [100, 2000, 4000]
    reader2 = GroupSyncRead(port, ph, PRESENT, 4)
    for i in (3, 1, 2):
        reader2.addParam(i)
    assert reader2.fastSyncRead() == COMM_SUCCESS
    assert {i: reader2.getData(i, PRESENT, 4) for i in (1, 2, 3)} == {1: 100, 2: 2000, 3: 4000}


def test_bulk_read_bulk_write_and_fast_bulk_read(rig):
    emu, port, ph = rig
    writer = GroupBulkWrite(port, ph)
    writer.addParam(1, LED, 1, [1])
    writer.addParam(2, 9, 1, [7])                    # Return Delay Time (EEPROM, torque off)
    assert writer.txPacket() == COMM_SUCCESS
    reader = GroupBulkRead(port, ph)
    reader.addParam(1, LED, 1)
    reader.addParam(2, 9, 1)
    reader.addParam(3, 0, 2)                         # Model Number
    assert reader.txRxPacket() == COMM_SUCCESS
    assert (reader.getData(1, LED, 1), reader.getData(2, 9, 1), reader.getData(3, 0, 2)) == (1, 7, 1060)
    assert reader.fastBulkRead() == COMM_SUCCESS
    assert (reader.getData(1, LED, 1), reader.getData(2, 9, 1), reader.getData(3, 0, 2)) == (1, 7, 1060)


def test_status_return_levels(rig):
    emu, port, ph = rig
    assert ph.write1ByteTxRx(port, 1, 68, 1) == (COMM_SUCCESS, 0)   # answered at the old level
    # level 1: Read and Ping answer, Write does not
    with port.briefly():
        assert ph.write1ByteTxRx(port, 1, LED, 1)[0] == COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 1, LED) == (1, COMM_SUCCESS, 0)
    assert ph.write1ByteTxOnly(port, 1, 68, 0) == COMM_SUCCESS
    # level 0: only Ping
    with port.briefly():
        assert ph.read1ByteTxRx(port, 1, LED)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    reader = GroupSyncRead(port, ph, LED, 1)
    reader.addParam(1)
    with port.briefly():
        assert reader.txRxPacket() == COMM_RX_TIMEOUT


def test_bad_crc_instruction_is_ignored(rig):
    emu, port, ph = rig
    packet = bytearray(P.build_packet(1, P.WRITE, bytes([LED, 0, 1])))
    packet[-2] ^= 0x5A
    assert raw_reply(port, bytes(packet)) == b""
    assert emu.rejected_packets == 1
    assert ph.read1ByteTxRx(port, 1, LED) == (0, COMM_SUCCESS, 0)


def test_injected_faults_reach_the_sdk(rig):
    emu, port, ph = rig
    emu.corrupt_crc(1)
    assert ph.read4ByteTxRx(port, 1, PRESENT)[1] == COMM_RX_CORRUPT
    assert ph.read4ByteTxRx(port, 1, PRESENT)[1] == COMM_SUCCESS
    emu.drop_replies(2)
    with port.briefly():
        assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 2)[1] == COMM_SUCCESS
    emu.delay_replies(2, 0.2)
    with port.briefly(50.0):                           # the SDK's own 34 ms, give or take
        assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT
    time.sleep(0.25)
    assert ph.ping(port, 2) == (1020, COMM_SUCCESS, 0)   # the late reply was flushed, not taken
    emu.silence(3)
    with port.briefly():
        assert ph.ping(port, 3)[1] == COMM_RX_TIMEOUT
    assert ph.write1ByteTxOnly(port, 3, LED, 1) == COMM_SUCCESS
    assert ph.ping(port, 1)[1] == COMM_SUCCESS       # a round trip: the write has been served
    emu.silence(3, False)
    assert ph.read1ByteTxRx(port, 3, LED) == (0, COMM_SUCCESS, 0)    # it heard nothing meanwhile
    emu.hardware_error(1, "overheating")
    value, result, error = ph.read1ByteTxRx(port, 1, 70)
    assert result == COMM_SUCCESS and error == P.ALERT and value == 0x04
    assert ph.ping(port, 1)[2] == P.ALERT
    # in a fast sync read the Alert travels in that servo's error byte
    reader = GroupSyncRead(port, ph, PRESENT, 4)
    for i in (1, 2):
        reader.addParam(i)
    emu.corrupt_crc(2)
    assert reader.fastSyncRead() == COMM_RX_CORRUPT
    emu.drop_replies(2)
    with port.briefly():
        assert reader.fastSyncRead() != COMM_SUCCESS  # the chain breaks at servo 2


def test_stuffing_both_ways(rig):
    emu, port, ph = rig
    # dynamixel-sdk sends FF FF FD FF unstuffed: the emulator, like a receiver that resyncs on
    # headers, drops that packet
    with port.briefly():
        assert ph.write4ByteTxRx(port, 1, HOMING, -131073 & 0xFFFFFFFF)[0] == COMM_RX_TIMEOUT
    assert emu.servo(1).get("Homing Offset") == 0 and emu.rejected_packets == 1
    # the same write stuffed as the e-manual says is accepted
    reply = raw_reply(port, P.build_packet(1, P.WRITE, bytes([HOMING, 0]) + (-131073).to_bytes(4, "little", signed=True)))
    assert reply == P.build_status(1, 0)
    assert emu.servo(1).get("Homing Offset") == -131073
    # the reply carrying those bytes is stuffed, and the SDK unstuffs it
    raw = raw_reply(port, P.build_packet(1, P.READ, bytes([HOMING, 0, 4, 0])))
    assert b"\xff\xff\xfd\xfd\xff" in raw[7:]
    assert ph.read4ByteTxRx(port, 1, HOMING) == (-131073 & 0xFFFFFFFF, COMM_SUCCESS, 0)


def test_wire_timing_serves_the_same_bytes(sdk_port):
    servos = [Servo(1), Servo(2)]
    with Emulator(servos, VirtualClock(), baudrate=57600, wire_timing=True) as emu:
        port = sdk_port(emu.port)
        assert port.openPort() and port.setBaudRate(57600)
        ph = PacketHandler(2.0)
        ph.write1ByteTxRx(port, 1, 9, 0)
        assert ph.read4ByteTxRx(port, 1, PRESENT) == (2048, COMM_SUCCESS, 0)
        reader = GroupSyncRead(port, ph, PRESENT, 4)
        reader.addParam(1)
        reader.addParam(2)
        assert reader.fastSyncRead() == COMM_SUCCESS
        port.closePort()


def test_command_line_serves_the_config_and_exits_cleanly(project_root, sdk_port):
    proc = subprocess.Popen([sys.executable, "-m", "sim.emulator", "--config", "config/camera_gimbal.toml"],
                            cwd=project_root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert os.path.exists(path), path
        port = sdk_port(path)
        assert port.openPort()
        ph = PacketHandler(2.0)
        assert [ph.ping(port, i)[:2] for i in (1, 2, 3)] == [(1020, COMM_SUCCESS)] * 3
        port.closePort()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_command_line_mujoco_physics_absent_or_served(project_root):
    try:
        from sim.plant import make_mujoco_plant  # noqa: F401
        available = True
    except ImportError:
        available = False
    proc = subprocess.run([sys.executable, "-m", "sim.emulator", "--config", "config/camera_gimbal.toml",
                           "--physics", "mujoco"], cwd=project_root, capture_output=True, text=True,
                          timeout=60) if not available else None
    if available:
        proc = subprocess.Popen([sys.executable, "-m", "sim.emulator", "--config", "config/camera_gimbal.toml",
                                 "--physics", "mujoco"], cwd=project_root, stdout=subprocess.PIPE, text=True)
        try:
            assert os.path.exists(proc.stdout.readline().strip())
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=20)
    else:
        assert proc.returncode == 2
        assert "MuJoCo physics is not available yet" in proc.stderr
        assert proc.stdout == ""
