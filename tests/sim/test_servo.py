"""The emulated servo on its own: control table rules, profiles, errors, watchdog, clocks."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim import protocol as P
from sim.clock import VirtualClock
from sim.profile import PROFILE_RECTANGLE, PROFILE_STEP, PROFILE_TRAPEZOID, PROFILE_TRIANGLE
from sim.servo import ACCEL_TICKS_S2_PER_UNIT, VELOCITY_TICKS_S_PER_UNIT, IdealPlant, Servo


def u32(v: int, n: int = 4) -> bytes:
    return int(v).to_bytes(n, "little", signed=v < 0)


def write(servo: Servo, name: str, value: int, t: float = 0.0) -> int:
    it = servo.item(name)
    return servo.write_bytes(it.address, int(value).to_bytes(it.size, "little", signed=it.signed), t)


def run(servo: Servo, plant: IdealPlant, t: float) -> None:
    """What the emulator does before each packet: clocked state, then the plant."""
    servo.update(t)
    plant.advance(t)


def test_defaults_differ_per_model_as_in_the_emanual():
    xm, xl = Servo(1, "XM430-W350"), Servo(2, "XL430-W250")
    assert (xm.get("Model Number"), xl.get("Model Number")) == (1020, 1060)
    assert (xm.get("Position P Gain"), xl.get("Position P Gain")) == (800, 640)
    assert (xm.get("Velocity Limit"), xl.get("Velocity Limit")) == (350, 265)
    assert (xm.get("Temperature Limit"), xl.get("Temperature Limit")) == (80, 72)
    assert xm.get("Current Limit") == 1193
    with pytest.raises(ValueError, match="XL430-W250 has no control-table item 'Current Limit'"):
        xl.get("Current Limit")
    assert xm.get("Return Delay Time") == 250 and xm.get("Status Return Level") == 2
    assert xm.get("Present Position") == 2048


def test_unknown_model_or_bad_id_is_a_clear_error():
    with pytest.raises(ValueError, match="XQ999"):
        Servo(1, "XQ999-W1")
    with pytest.raises(ValueError, match="0..252"):
        Servo(253)


def test_write_rules_access_range_length_limit_and_eeprom_lock():
    s = Servo(1)
    assert write(s, "Present Position", 5) == P.ACCESS_ERROR                  # read-only
    assert write(s, "Operating Mode", 2) == P.DATA_RANGE_ERROR                # no such mode
    assert write(s, "Velocity Limit", 2000) == P.DATA_RANGE_ERROR
    gp = s.item("Goal Position")
    assert s.write_bytes(gp.address, b"\x00\x01", 0.0) == P.DATA_LENGTH_ERROR  # half an item
    assert write(s, "Torque Enable", 1) == 0
    assert write(s, "Goal Position", 4096) == P.DATA_LIMIT_ERROR              # past Max Position Limit
    assert write(s, "Operating Mode", 4) == P.ACCESS_ERROR                    # EEPROM locked by torque
    assert s.get("Operating Mode") == 3
    assert write(s, "Torque Enable", 0) == 0
    assert write(s, "Operating Mode", 4) == 0 and s.get("Operating Mode") == 4


def test_rejected_multi_item_write_changes_nothing():
    s = Servo(1)
    pv, pa = s.item("Profile Velocity"), s.item("Profile Acceleration")
    assert pa.address + 4 == pv.address
    # Profile Acceleration fine, Profile Velocity out of range: neither is stored
    assert s.write_bytes(pa.address, u32(100) + u32(40000), 0.0) == P.DATA_RANGE_ERROR
    assert (s.get("Profile Acceleration"), s.get("Profile Velocity")) == (0, 0)


def _move(pv: int, pa: int, goal: int, time_based: bool = False, dt: float = 0.002):
    s = Servo(1, initial_ticks=0)
    plant = IdealPlant([s])
    assert write(s, "Operating Mode", 4) == 0
    if time_based:
        assert write(s, "Drive Mode", 4) == 0
    assert write(s, "Profile Velocity", pv) == 0 and write(s, "Profile Acceleration", pa) == 0
    assert write(s, "Torque Enable", 1) == 0
    assert write(s, "Goal Position", goal) == 0
    ts = np.arange(0.0, 6.0, dt)
    samples = np.array([s.setpoint(t) for t in ts])
    run(s, plant, 0.001)
    kind = s.get("Moving Status") & 0x30
    return s, plant, ts, samples, kind


def test_velocity_based_trapezoid_respects_velocity_and_acceleration():
    s, plant, ts, sp, kind = _move(pv=100, pa=20, goal=8000)
    v_max, a_max = 100 * VELOCITY_TICKS_S_PER_UNIT, 20 * ACCEL_TICKS_S2_PER_UNIT
    assert kind == PROFILE_TRAPEZOID
    assert np.all(np.abs(sp[:, 1]) <= v_max + 1e-6)
    assert np.all(np.abs(sp[:, 2]) <= a_max + 1e-6)
    assert np.isclose(sp[:, 1].max(), v_max)
    expected_end = 8000 / v_max + v_max / a_max
    assert sp[-1, 0] == 8000
    end = ts[np.argmax(sp[:, 0] >= 8000 - 1e-9)]
    assert abs(end - expected_end) < 0.005
    assert np.all(np.diff(sp[:, 0]) >= -1e-9)          # never backs up


def test_short_move_is_a_triangle_and_zero_acceleration_is_a_rectangle():
    *_, kind = _move(pv=200, pa=5, goal=300)
    assert kind == PROFILE_TRIANGLE
    s, plant, ts, sp, kind = _move(pv=50, pa=0, goal=1000)
    assert kind == PROFILE_RECTANGLE
    moving = sp[(ts > 0.01) & (ts < 1000 / (50 * VELOCITY_TICKS_S_PER_UNIT) - 0.01), 1]
    assert np.allclose(moving, 50 * VELOCITY_TICKS_S_PER_UNIT)
    s, plant, ts, sp, kind = _move(pv=0, pa=0, goal=1000)
    assert kind == PROFILE_STEP and sp[1, 0] == 1000


def test_time_based_profile_arrives_at_the_commanded_time():
    s, plant, ts, sp, kind = _move(pv=1500, pa=300, goal=3000, time_based=True)
    assert kind == PROFILE_TRAPEZOID
    arrive = ts[np.argmax(np.isclose(sp[:, 0], 3000))]
    assert abs(arrive - 1.5) < 0.003
    # acceleration only in the first and last 0.3 s
    accelerating = ts[np.abs(sp[:, 2]) > 0]
    assert accelerating.min() < 0.01 and np.all((accelerating <= 0.3 + 1e-9) | (accelerating >= 1.2 - 1e-9))
    *_, kind = _move(pv=1000, pa=800, goal=3000, time_based=True)     # accel clipped to half
    assert kind == PROFILE_TRIANGLE


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0.01, 0.5), st.integers(-20000, 20000)), min_size=1, max_size=6))
def test_retargeting_mid_motion_keeps_position_and_velocity_continuous(moves):
    s = Servo(1, initial_ticks=0)
    plant = IdealPlant([s])
    write(s, "Operating Mode", 4)
    write(s, "Profile Velocity", 150)
    write(s, "Profile Acceleration", 30)
    write(s, "Torque Enable", 1)
    t = 0.0
    a_max = 30 * ACCEL_TICKS_S2_PER_UNIT
    for dt, goal in moves:
        before = s.setpoint(t)
        assert write(s, "Goal Position", goal, t) == 0
        after = s.setpoint(t)
        assert math.isclose(before[0], after[0], abs_tol=1e-6)
        assert math.isclose(before[1], after[1], abs_tol=1e-6)
        for tau in np.linspace(t, t + dt, 25):
            assert abs(s.setpoint(tau)[2]) <= a_max + 1e-6
        t += dt
        run(s, plant, t)
    run(s, plant, t + 100.0)
    assert s.get("Present Position") == moves[-1][1]
    assert s.get("Moving") == 0 and s.get("Moving Status") & 0x01


def test_present_position_wraps_in_position_mode_not_in_extended_mode():
    s = Servo(1, initial_ticks=4096 + 100)
    assert s.get("Present Position") == 100
    assert write(s, "Operating Mode", 4) == 0
    s.update(0.0)
    assert s.get("Present Position") == 4196


def test_reverse_drive_mode_mirrors_positions_and_velocity():
    s = Servo(1, initial_ticks=0)
    plant = IdealPlant([s])
    write(s, "Operating Mode", 4)
    write(s, "Drive Mode", 1)
    write(s, "Profile Velocity", 100)
    write(s, "Torque Enable", 1)
    write(s, "Goal Position", 1000)
    run(s, plant, 0.1)
    assert s.setpoint(0.1)[0] < 0                     # the motor turns the other way
    assert s.get("Present Position") > 0 and s.get("Present Velocity") == 100
    run(s, plant, 10.0)
    assert s.get("Present Position") == 1000 and s.physical_ticks == -1000


def test_hardware_fault_shuts_down_until_reboot_and_sets_alert():
    s = Servo(1)
    write(s, "Torque Enable", 1)
    s.hardware_fault("overload")
    assert s.get("Hardware Error Status") == 0x20 and not s.torque_enabled
    assert s.error_byte() == P.ALERT and s.error_byte(P.ACCESS_ERROR) == P.ALERT | P.ACCESS_ERROR
    assert write(s, "Torque Enable", 1) == P.RESULT_FAIL
    s.reboot(1.0)
    assert s.get("Hardware Error Status") == 0 and s.error_byte() == 0
    assert write(s, "Torque Enable", 1) == 0
    # a fault outside the Shutdown mask (52 = overheat, shock, overload) keeps torque on
    s.hardware_fault("encoder")
    assert s.torque_enabled and s.alert
    with pytest.raises(ValueError, match="unknown kind 'melted'"):
        s.hardware_fault("melted")


def test_bus_watchdog_stops_the_servo_and_refuses_goals_until_cleared():
    clock = VirtualClock()
    s = Servo(1, initial_ticks=0)
    plant = IdealPlant([s])
    write(s, "Operating Mode", 4)
    write(s, "Profile Velocity", 100)
    write(s, "Torque Enable", 1)
    write(s, "Bus Watchdog", 5)                     # 100 ms
    write(s, "Goal Position", 100000)
    s.note_packet(0.0)
    clock.advance(0.5)
    run(s, plant, clock.now())
    assert s.get("Bus Watchdog") == 0xFF
    stop = s.setpoint(0.1)[0]
    assert s.setpoint(0.5)[0] == stop and s.get("Present Position") == round(stop)
    assert write(s, "Goal Position", 0, 0.5) == P.DATA_RANGE_ERROR
    assert write(s, "Bus Watchdog", 0, 0.5) == 0
    assert write(s, "Goal Position", 0, 0.5) == 0


def test_factory_reset_options_and_clear_multi_turn():
    s = Servo(7, initial_ticks=3 * 4096 + 10)
    write(s, "Operating Mode", 4)
    write(s, "Return Delay Time", 0)
    s.update(0.0)
    assert s.get("Present Position") == 3 * 4096 + 10
    assert s.clear(bytes([1, 0x44, 0x58, 0x4C, 0x22]), 0.0) == 0
    assert s.get("Present Position") == 10
    assert s.factory_reset(0x01, 0.0) == 0
    assert s.id == 7 and s.get("Return Delay Time") == 250 and s.get("Operating Mode") == 3
    assert s.factory_reset(0xFF, 0.0) == 0 and s.id == 1
    assert s.factory_reset(0x05, 0.0) == P.DATA_RANGE_ERROR


def test_indirect_addresses_map_reads_and_writes():
    s = Servo(1)
    pos = s.item("Present Position")
    ia, idata = s.item("Indirect Address 1"), s.item("Indirect Data 1")
    payload = b"".join((pos.address + k).to_bytes(2, "little") for k in range(4))
    assert s.write_bytes(ia.address, payload, 0.0) == 0
    err, data = s.read_bytes(idata.address, 4)
    assert err == 0 and int.from_bytes(data, "little") == 2048
    # writing through indirect data lands on the target item
    led = s.item("LED")
    assert s.write_bytes(s.item("Indirect Address 5").address, led.address.to_bytes(2, "little"), 0.0) == 0
    assert s.write_bytes(idata.address + 4, b"\x01", 0.0) == 0 and s.get("LED") == 1


def test_virtual_clock_never_goes_backwards():
    c = VirtualClock()
    c.advance(0.25)
    c.set(1.0)
    assert c.now() == 1.0
    with pytest.raises(ValueError, match="never goes backwards"):
        c.set(0.5)
    with pytest.raises(ValueError, match="dt must be >= 0"):
        c.advance(-0.1)
    with pytest.raises(ValueError):
        c.advance(float("nan"))


def _moved_servo() -> tuple[Servo, IdealPlant]:
    s = Servo(1, initial_ticks=2048)
    assert write(s, "Operating Mode", 4) == 0
    assert write(s, "Profile Velocity", 100) == 0 and write(s, "Profile Acceleration", 20) == 0
    for k in range(4):
        assert write(s, f"Indirect Address {k + 1}", s.item("Moving Status").address - 3 + k) == 0
    assert write(s, "Torque Enable", 1) == 0
    assert write(s, "Goal Position", 3000) == 0
    return s, IdealPlant([s])


def test_partial_reads_see_what_a_full_read_sees():
    """Present registers are refreshed lazily, the motion ones alone when only they are read;
    whatever is read, in whatever pieces, equals what a whole-table read gives."""
    a, plant_a = _moved_servo()
    b, plant_b = _moved_servo()
    vel = a.item("Present Velocity").address
    status = a.item("Moving Status").address
    indirect = a.item("Indirect Data 1").address
    for k in range(60):
        t = 0.02 * (k + 1)
        for s, plant in ((a, plant_a), (b, plant_b)):
            run(s, plant, t)
        if k % 3 == 0:
            assert a.read_bytes(vel, 8) == (0, b.read_bytes(0, len(b._mem))[1][vel: vel + 8])
        elif k % 3 == 1:
            a.read_bytes(vel, 8)                         # motion only, then the rest
            assert a.read_bytes(status, 1) == b.read_bytes(status, 1)
            assert a.read_bytes(indirect, 4) == b.read_bytes(indirect, 4)
        else:
            a.read_bytes(vel, 4)
            assert a.get("Moving") == b.get("Moving") and a.get("Position Trajectory") == b.get("Position Trajectory")
        assert a.read_bytes(0, len(a._mem)) == b.read_bytes(0, len(b._mem))


def test_present_values_out_of_register_range_wrap_as_set_does():
    s = Servo(1)
    s.report(0.0, 2048.0, 0.0, 1e9, 0.0)                # an absurd current: 2 bytes cannot hold it
    raw = int(round(1e9 / s.table.current_ma_per_unit))
    expected = ((raw + 32768) % 65536) - 32768
    assert s.get("Present Current") == expected
    assert s.get("Present Position") == 2048


def test_register_view_follows_every_write():
    """Values the servo caches per control-table revision (id, torque, mode, direction, ...)
    follow writes through the bus, set() and reboot alike."""
    s = Servo(1)
    assert s.id == 1 and not s.torque_enabled
    s.set("ID", 7)
    assert s.id == 7
    assert write(s, "Drive Mode", 1) == 0
    s.report(0.0, 1000.0, 0.0, 0.0, 0.0)
    assert s.get("Present Position") == 4096 - 1000     # reversed
    assert write(s, "Torque Enable", 1) == 0 and s.torque_enabled
    assert write(s, "Status Return Level", 1) == 0 and s.status_return_level == 1
    s.reboot(0.1)
    assert not s.torque_enabled and s.status_return_level == 2


@pytest.mark.parametrize("goal", [2048, 0x00FDFFFF])          # the second holds FF FF FD: not stuffed
def test_emulator_fast_sync_read_packet_as_the_emanual_builds_it(goal):
    """The emulator's Fast Sync Read reply (its CRCs kept up incrementally) equals the packet
    built from scratch: per servo ERR ID DATA, a CRC of the packet so far between servos, the
    length and the CRC of all of it, and no byte stuffing ("Fast Sync Read Status Packet does
    not perform Byte Stuffing(0xFD) process", e-manual; it was stuffed, which dynamixel-sdk's
    fastSyncRead took for a corrupt packet)."""
    from sim.emulator import Emulator

    servos = [Servo(i) for i in (1, 2, 3)]
    for s in servos:
        assert write(s, "Operating Mode", 4) == 0 and write(s, "Torque Enable", 0) == 0
        s.set("Goal Position", goal)
    address, size = servos[0].item("Goal Position").address, 4
    out: list = []
    emulator = Emulator(servos, VirtualClock())
    emulator._fast_read([(s.id, address, size) for s in servos], {s.id: s for s in servos}, 0.0, out)
    (_, packet), = out

    n = len(servos)
    body = bytearray([P.STATUS])
    total = 1 + n * (2 + size) + 2 * (n - 1) + 2
    head = P.HEADER + bytes([P.BROADCAST_ID, total & 0xFF, total >> 8])
    for k, s in enumerate(servos):
        body += bytes([s.error_byte(0), s.id]) + s.read_bytes(address, size)[1]
        if k < n - 1:
            crc = P.crc16(head + body)
            body += bytes([crc & 0xFF, crc >> 8])
    length = len(body) + 2
    assert length == total
    expected = P.HEADER + bytes([P.BROADCAST_ID, length & 0xFF, length >> 8]) + bytes(body)
    crc = P.crc16(expected)
    expected += bytes([crc & 0xFF, crc >> 8])
    assert packet == expected
    assert (b"\xff\xff\xfd" in packet[7:]) == (goal == 0x00FDFFFF)      # the data's FF FF FD, as it is
