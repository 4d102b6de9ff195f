"""controller.dynamixel.DynamixelBus against the emulator over a pty (real dynamixel-sdk beneath)."""
from __future__ import annotations

import math

import pytest

from controller.config import load_rig
from controller.dynamixel import (BusCRCError, BusError, BusTimeout, DynamixelBus, ModelMismatch,
                                  ServoError, ServoInfo, ftdi_latency_ms)
from controller.dynamixel.control_table import UnknownItem, model_by_name
from sim.clock import VirtualClock
from sim.emulator import Emulator, servos_from_config
from sim.servo import Servo


@pytest.fixture
def emu():
    servos = [Servo(1), Servo(2), Servo(3)]
    clock = VirtualClock()
    with Emulator(servos, clock) as e:
        yield e


@pytest.fixture
def bus(emu):
    with DynamixelBus(emu.port, 1_000_000, timeout_ms=250, retries=2) as b:  # generous: a busy CPU is no lost reply
        yield b


def test_scan_ping_and_model_check(emu, bus):
    assert bus.scan([1, 2, 3, 4]) == [ServoInfo(i, 1020, "XM430-W350", 52) for i in (1, 2, 3)]
    assert bus.counters.timeouts == 0                       # id 4's silence is not a failure
    wide = bus.scan()                                       # broadcast ping over 0..252
    assert [s.id for s in wide] == [1, 2, 3]
    assert bus.expect_model(2, "XM430-W350").firmware == 52
    with pytest.raises(ModelMismatch, match=r"servo 2: expected XL430-W250 \(model 1060\), found XM430-W350"):
        bus.expect_model(2, "XL430-W250")
    with pytest.raises(BusTimeout, match="servo 9: ping: no status packet"):
        bus.ping(9)


def test_read_write_by_name_with_sign(emu, bus):
    bus.configure_joint(1, operating_mode="extended_position")
    bus.torque([1], True)
    bus.write(1, "Goal Position", -5000)
    assert bus.read(1, "Present Position") == -5000
    assert bus.read(1, "Goal Position") == -5000
    assert bus.read(1, "Model Number") == 1020
    with pytest.raises(ServoError, match="servo 1: write Operating Mode = 3: Access Error") as info:
        bus.write(1, "Operating Mode", 3)                   # EEPROM while torque is on
    assert info.value.error_number == 7 and bus.counters.servo_errors == 1


def test_bad_arguments_are_refused_before_anything_is_sent(emu, bus):
    bus.ping(1)
    sent = emu.packets_served
    with pytest.raises(ValueError, match="Goal Position: 4294967296 does not fit a signed 4-byte"):
        bus.write(1, "Goal Position", 2**32)
    with pytest.raises(UnknownItem, match="XM430-W350 has no control-table item 'Goal Torque'"):
        bus.write(1, "Goal Torque", 1)
    with pytest.raises(ValueError, match="servo id must be an integer 0..252, got 300"):
        bus.read(300, "LED")
    with pytest.raises(ValueError, match="integer"):
        bus.write(1, "LED", 0.5)
    with pytest.raises(ValueError, match="ids repeat"):
        bus.sync_read("LED", [1, 1])
    assert emu.packets_served == sent


def test_retries_and_counters(emu, bus):
    bus.scan([1, 2, 3])                                     # learn the models first
    emu.drop_replies(1, count=1)
    assert bus.read(1, "Present Position") == 2048
    assert (bus.counters.timeouts, bus.counters.retries) == (1, 1)
    emu.corrupt_crc(1, count=1)
    assert bus.read(1, "Present Position") == 2048
    assert bus.counters.crc_errors == 1
    emu.drop_replies(2, count=3)
    with pytest.raises(BusTimeout, match="servo 2: read Present Position"):
        bus.read(2, "Present Position")
    assert bus.counters.timeouts == 4
    emu.corrupt_crc(3, count=3)
    with pytest.raises(BusCRCError, match="servo 3: read LED: corrupt or incomplete status packet"):
        bus.read(3, "LED")
    assert bus.counters.crc_errors == 4
    # a group read retries only the servo that did not answer
    emu.drop_replies(2, count=1)
    assert bus.sync_read("Present Position", [1, 2, 3]) == {1: 2048, 2: 2048, 3: 2048}
    assert bus.counters.timeouts == 5


def test_fast_sync_read_and_its_fall_back():
    servos = [Servo(1), Servo(2, firmware=44), Servo(3)]     # servo 2 predates Fast Sync Read
    with Emulator(servos, VirtualClock()) as emu, DynamixelBus(emu.port, timeout_ms=250) as bus:
        for s, pos in zip(servos, (100, 200, 300)):
            s.report(0.0, pos, 0.0, 0.0, 0.0)
        assert bus.fast_sync_read("Present Position", [1, 2, 3]) == {1: 100, 2: 200, 3: 300}
        assert bus.counters.fast_read_fallbacks == 0            # routed by firmware, not a failure
        emu.drop_replies(3, count=1)                            # a fast reply breaks off
        assert bus.fast_sync_read("Present Position", [1, 3]) == {1: 100, 3: 300}
        assert bus.counters.fast_read_fallbacks == 1


def test_group_reads_check_error_byte_and_alert(emu, bus):
    emu.hardware_error(2, "overload")
    for read in (bus.sync_read, bus.fast_sync_read):
        with pytest.raises(ServoError, match="servo 2: .*Alert: hardware error overload") as info:
            read("Present Position", [1, 2, 3])
        assert info.value.alert and info.value.hardware_errors == ("overload",)
        assert info.value.values == {1: 2048, 2: 2048, 3: 2048}
    assert bus.sync_read("Present Position", [1, 2, 3], allow_alert=True)[2] == 2048
    assert bus.hardware_errors(2) == ("overload",)
    bus.reboot(2)
    assert bus.hardware_errors(2) == ()
    assert bus.fast_sync_read("Present Position", [1, 2, 3]) == {1: 2048, 2: 2048, 3: 2048}


class StatePlant:
    """A plant that holds each servo at a given (position, velocity, current) state."""

    def __init__(self, servos, states):
        self.servos, self.states = servos, states

    def advance(self, t):
        for s in self.servos:
            position, velocity, current = self.states[s.id]
            s.report(t, position, velocity, current, 0.0)


def test_feedback_block_through_indirect_addresses():
    servos = [Servo(1), Servo(2), Servo(3)]
    plant = StatePlant(servos, {i: (999 + i, 50.0, 2.69 * (9 + i)) for i in (1, 2, 3)})
    with Emulator(servos, VirtualClock(), plant=plant) as emu, DynamixelBus(emu.port, timeout_ms=250) as bus:
        _check_feedback(emu, bus)


def _check_feedback(emu, bus):
    bus.configure_feedback([1, 2, 3])
    got = bus.read_feedback([1, 2, 3])
    assert got[2] == {"Present Position": 1001, "Present Velocity": 3, "Present Current": 11,
                      "Hardware Error Status": 0}
    emu.hardware_error(3, "electrical_shock")
    with pytest.raises(ServoError, match="servo 3: .*electrical_shock") as info:
        bus.read_feedback([1, 2, 3])
    assert info.value.values[1]["Present Position"] == 1000
    # contiguous items need no indirection
    bus.configure_feedback([1], ["Present Velocity", "Present Position"])
    assert bus.read_feedback([1], fast=False)[1] == {"Present Velocity": 3, "Present Position": 1000}


def test_packets_needing_stuffing_are_stuffed_by_the_driver(emu, bus):
    with bus.torque_disabled([1, 2]):
        bus.write(1, "Homing Offset", -131073)             # bytes FF FF FD FF
        bus.sync_write("Homing Offset", {2: -131073, 3: 5})
    assert bus.counters.stuffed_packets == 2
    assert emu.rejected_packets == 0
    assert bus.sync_read("Homing Offset", [1, 2, 3]) == {1: -131073, 2: -131073, 3: 5}
    assert bus.fast_sync_read("Homing Offset", [1, 2, 3]) == {1: -131073, 2: -131073, 3: 5}


def test_torque_disabled_restores_torque_and_configure_joint(emu, bus):
    bus.torque([1, 2], True)
    with bus.torque_disabled([1, 2, 3]):
        assert bus.sync_read("Torque Enable", [1, 2, 3]) == {1: 0, 2: 0, 3: 0}
        bus.write(1, "Return Delay Time", 10)
    assert bus.sync_read("Torque Enable", [1, 2, 3]) == {1: 1, 2: 1, 3: 0}
    bus.configure_joint(3, operating_mode="position", reverse=True, time_based_profile=True,
                        profile_velocity=500, profile_acceleration=100, position_limits=(1000, 3000),
                        bus_watchdog=10)
    s = emu.servo(3)
    assert (s.get("Operating Mode"), s.get("Drive Mode"), s.get("Return Delay Time")) == (3, 5, 0)
    assert (s.get("Min Position Limit"), s.get("Max Position Limit")) == (1000, 3000)
    assert (s.get("Profile Velocity"), s.get("Profile Acceleration"), s.get("Bus Watchdog")) == (500, 100, 10)
    with pytest.raises(ValueError, match="operating_mode must be one of"):
        bus.configure_joint(3, operating_mode="velocity")


def test_bus_watchdog_expiry_refuses_goals_until_cleared(emu, bus):
    bus.configure_joint(1, bus_watchdog=1)                  # 20 ms
    bus.torque([1], True)
    emu.clock.advance(0.5)
    with pytest.raises(ServoError, match="servo 1: write Goal Position = 2100: Data Range Error"):
        bus.write(1, "Goal Position", 2100)
    assert bus.read(1, "Bus Watchdog") == 255
    bus.configure_joint(1, bus_watchdog=0)
    bus.write(1, "Goal Position", 2100)
    assert bus.read(1, "Present Position") == 2100


def test_unit_conversions_per_model():
    xm, xl = model_by_name("XM430-W350"), model_by_name("XL430-W250")
    assert xm.ticks_to_rad(2048) == 0.0
    assert math.isclose(xm.ticks_to_rad(3072), math.pi / 2, rel_tol=1e-8)   # file: pi = 3.14159265
    assert xm.rad_to_ticks(-math.pi / 2) == 1024
    assert math.isclose(xm.velocity_to_rad_s(100), 100 * 0.229 * 2 * math.pi / 60, rel_tol=1e-3)  # 0.229 rpm
    assert math.isclose(xm.current_to_ma(100), 269.0)
    with pytest.raises(UnknownItem, match="XL430-W250 has no current scale"):
        xl.current_to_ma(1)
    assert xl.item("Present Load").address == xm.item("Present Current").address == 126
    assert math.isclose(xm.voltage_to_v(120), 12.0) and xm.temperature_to_c(40) == 40.0
    assert math.isclose(xm.acceleration_to_rad_s2(xm.rad_s2_to_acceleration(10.0)), 10.0, rel_tol=0.05)


def test_servos_from_config_and_the_bus_agree(project_root):
    rig = load_rig(project_root / "config" / "camera_gimbal.toml")
    servos = servos_from_config(rig)
    with Emulator(servos, VirtualClock()) as emu, DynamixelBus(emu.port, rig.bus.baudrate,
                                                               timeout_ms=rig.bus.timeout_ms) as bus:
        for joint in rig.joints:
            assert bus.expect_model(joint.servo_id, joint.servo_model).model_name == joint.servo_model
        assert bus.sync_read("Present Position", [j.servo_id for j in rig.joints]) == {
            j.servo_id: j.zero_ticks for j in rig.joints}


def test_ftdi_latency_timer_is_found_in_sysfs(tmp_path):
    (tmp_path / "ttyUSB7").mkdir()
    (tmp_path / "ttyUSB7" / "latency_timer").write_text("16\n")
    assert ftdi_latency_ms("/dev/ttyUSB7", sysfs_root=str(tmp_path)) == 16
    assert ftdi_latency_ms("/dev/ttyUSB8", sysfs_root=str(tmp_path)) is None


def test_closed_bus_and_bad_port():
    with pytest.raises(BusError, match=r"cannot open port /nonexistent/tty: \[Errno 2\] No such file"):
        DynamixelBus("/nonexistent/tty")
    with pytest.raises(ValueError, match="baud rate 12345"):
        DynamixelBus("/dev/null", 12345)


def test_needs_stuffing_only_for_a_header_inside_the_packet():
    from controller.dynamixel.packets import needs_stuffing, stuff, unstuff
    from dynamixel_sdk import robotis_def as D

    assert not needs_stuffing(D.INST_WRITE, bytes([116, 0, 0xFF, 0xFF, 0x00, 0x00]))
    assert needs_stuffing(D.INST_WRITE, bytes([116, 0, 0xFF, 0xFF, 0xFD, 0x00]))
    assert needs_stuffing(0xFF, bytes([0xFF, 0xFD]))        # the instruction byte starts the header
    body = bytes([D.INST_WRITE, 116, 0, 0xFF, 0xFF, 0xFD, 0x00])
    assert unstuff(stuff(body)) == body and b"\xff\xff\xfd\xfd" in stuff(body)


# ---- replies a servo gets wrong, with a valid CRC (Emulator.reshape_replies) ---------------------


def test_an_error_number_with_the_alert_bit_is_one_servo_error(emu):
    # (the Alert made the driver read Hardware Error Status, whose reply carried the same error
    # number: a RecursionError, an internal error in every command)
    emu.reshape_replies(2, lambda error, params: (0x81, params), count=20)
    with DynamixelBus(emu.port, 1_000_000, timeout_ms=250, retries=2) as bus:     # the model not yet known
        with pytest.raises(ServoError, match=r"^servo 2: ping: Result Fail .*; Alert: hardware error") as info:
            bus.ping(2)
        assert info.value.error_number == 1 and info.value.alert
        emu.clear_faults()
        bus.ping(2)
        emu.reshape_replies(2, lambda error, params: (0x84, params), count=20)
        with pytest.raises(ServoError, match=r"^servo 2: read Present Position: Data Range Error .*; Alert: "
                                             r"hardware error \(Hardware Error Status reads 0\)"):
            bus.read(2, "Present Position")


@pytest.mark.parametrize("reshape", [lambda e, p: (e, p[:-1]), lambda e, p: (e, p + b"\0")],
                         ids=["a byte short", "a byte long"])
def test_a_reply_of_the_wrong_length_is_corrupt_never_data(emu, bus, reshape):
    # (a reply one byte short read its CRC as the value's last byte, silently)
    bus.ping(2)                                             # (its model known: a read is one packet)
    emu.reshape_replies(2, reshape, count=3)                # every try of one read
    with pytest.raises(BusCRCError, match="servo 2: read Present Position: corrupt or incomplete"):
        bus.read(2, "Present Position")
    emu.reshape_replies(2, reshape, count=1)                # once: the retry reads it right
    assert bus.read(2, "Present Position") == 2048
    emu.reshape_replies(2, reshape, count=3)
    with pytest.raises(BusCRCError, match="^servo 2: sync read Present Position: corrupt"):    # (it said servo 3)
        bus.sync_read("Present Position", [1, 2, 3])


def test_a_group_read_asks_again_where_its_packet_arrived_corrupt(emu, bus):
    # (a one-off error 3 ended a move, though single reads resend on it)
    assert bus.sync_read("Present Position", [1, 2, 3]) == {1: 2048, 2: 2048, 3: 2048}   # (models known)
    emu.reshape_replies(2, lambda error, params: (3, b""), count=1)     # error 3: the servo got a bad CRC
    retries = bus.counters.retries
    assert bus.sync_read("Present Position", [1, 2, 3]) == {1: 2048, 2: 2048, 3: 2048}
    assert bus.counters.retries == retries + 1
