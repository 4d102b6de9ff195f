"""The MuJoCo plant behind the emulated servos: datasheet speed and stall, overload and
overheating errors (also through the real dynamixel-sdk), gravity sag the gains predict,
determinism on the virtual clock."""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from controller.config import load_rig  # noqa: E402
from sim.clock import VirtualClock  # noqa: E402
from sim.emulator import Emulator, servos_from_config  # noqa: E402
from sim.motor import PWM_FULL_RAW, RAD_PER_TICK, servo_params  # noqa: E402
from sim.plant import make_mujoco_plant  # noqa: E402
from sim.rig import RigModelError  # noqa: E402
from sim.servo import Servo  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CAMERA = ROOT / "config" / "camera_gimbal.toml"
ATTITUDE = ROOT / "config" / "attitude_rig.toml"
XM = servo_params("XM430-W350")
OVERLOAD_BIT, OVERHEATING_BIT, ALERT_BIT = 0x20, 0x04, 0x80


def make(config_path, **options):
    config = load_rig(config_path)
    clock = VirtualClock()
    servos = servos_from_config(config)
    plant = make_mujoco_plant(config, servos, clock, **options)
    return config, clock, servos, plant


def write(servo: Servo, name: str, value: int, clock) -> None:
    """A Write instruction as the bus would deliver it (profile, checks and side effects)."""
    item = servo.item(name)
    data = int(value).to_bytes(item.size, "little", signed=item.signed)
    assert servo.write_bytes(item.address, data, clock.now()) == 0, name


def run(clock, plant, seconds: float, period: float = 0.005, probe=None) -> None:
    """Advance the virtual clock in `period` steps, as a streaming controller would."""
    for _ in range(int(round(seconds / period))):
        clock.advance(period)
        plant.advance(clock.now())
        if probe is not None:
            probe()


def torque_on(servos, clock, mode: int = 4) -> None:
    for s in servos:
        write(s, "Operating Mode", mode, clock)
        write(s, "Torque Enable", 1, clock)


@pytest.mark.parametrize("config_path, joint", [(CAMERA, "yaw"), (ATTITUDE, "yaw")])
def test_unloaded_step_peaks_at_the_no_load_speed(config_path, joint):
    config, clock, servos, plant = make(config_path)
    k = plant.rig.joint_names.index(joint)
    torque_on(servos, clock)
    run(clock, plant, 0.2)
    start = servos[k].physical_ticks
    write(servos[k], "Goal Position", int(round(start)) + 2048, clock)      # 180 deg step
    peak = [0.0]

    def probe():
        peak[0] = max(peak[0], abs(plant.rig.joint_velocities()[k]))

    run(clock, plant, 1.5, period=0.001, probe=probe)
    assert peak[0] == pytest.approx(XM.no_load_speed_rad_s, rel=0.10)
    assert abs(servos[k].physical_ticks - (start + 2048)) < 3.0                 # and it arrives
    assert abs(servos[k].get("Present Position") - (int(round(start)) + 2048)) <= 3


def test_pwm_mode_half_duty_runs_at_half_the_no_load_speed():
    config, clock, servos, plant = make(CAMERA)
    torque_on(servos[1:], clock)
    write(servos[0], "Operating Mode", 16, clock)
    write(servos[0], "Torque Enable", 1, clock)
    write(servos[0], "Goal PWM", PWM_FULL_RAW // 2, clock)
    run(clock, plant, 1.0)
    speed = plant.rig.joint_velocities()[0]
    duty = (PWM_FULL_RAW // 2) / PWM_FULL_RAW
    # torque-speed line at this duty: tau_m (duty - w / w0_m) = friction
    w0_m = XM.supply_v / XM.back_emf_v_s_rad
    expected = w0_m * (duty - XM.friction_nm / XM.motor_stall_torque_nm)
    assert speed == pytest.approx(expected, rel=0.01)


def test_blocked_joint_saturates_at_stall_torque_then_overloads():
    config, clock, servos, plant = make(CAMERA)
    torque_on(servos, clock)
    run(clock, plant, 0.1)
    plant.rig.lock_joint("yaw")
    write(servos[0], "Goal Position", int(round(servos[0].physical_ticks)) + 1024, clock)
    run(clock, plant, 0.3)
    dof = plant.rig.dof_index[0]
    motor_torque = plant.rig.data.qfrc_applied[dof]
    # the motor pushes its full stall torque (the datasheet figure is net of gear friction)
    assert motor_torque == pytest.approx(XM.motor_stall_torque_nm, rel=1e-3)
    assert motor_torque - XM.friction_nm == pytest.approx(XM.stall_torque_nm, rel=1e-3)
    assert abs(plant.rig.joint_velocities()[0]) < 0.01
    assert servos[0].get("Present Current") * 2.69e-3 == pytest.approx(XM.stall_current_a, rel=0.01)
    assert servos[0].get("Present PWM") == PWM_FULL_RAW
    assert servos[0].get("Hardware Error Status") == 0          # not yet: not persistent enough
    run(clock, plant, XM.overload_time_s)
    assert servos[0].get("Hardware Error Status") & OVERLOAD_BIT
    assert not servos[0].torque_enabled                          # shutdown
    assert plant.rig.data.qfrc_applied[dof] == 0.0
    assert all(s.get("Hardware Error Status") == 0 for s in servos[1:])


def test_overload_raises_the_alert_bit_through_dynamixel_sdk(sdk_port):
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler

    config, clock, servos, plant = make(CAMERA)
    plant.rig.lock_joint("yaw")
    emulator = Emulator(servos, clock, plant=plant)
    port_name = emulator.start()
    port = sdk_port(port_name)
    try:
        assert port.openPort() and port.setBaudRate(int(config.bus.baudrate))
        sdk = PacketHandler(2.0)

        def ok(result):
            *values, comm, error = result if isinstance(result, tuple) and len(result) == 3 else (None, *result)
            assert comm == COMM_SUCCESS, sdk.getTxRxResult(comm)
            return values[0], error

        ok(sdk.write1ByteTxRx(port, 1, 11, 4))             # Operating Mode: extended position
        ok(sdk.write1ByteTxRx(port, 1, 64, 1))             # Torque Enable
        present, _ = ok(sdk.read4ByteTxRx(port, 1, 132))   # Present Position
        _, error = ok(sdk.write4ByteTxRx(port, 1, 116, present + 1024))
        assert error == 0

        def tick(seconds, period=0.02):
            """A controller's loop: advance the virtual clock, talk to the servo each tick."""
            errors = []
            for _ in range(int(round(seconds / period))):
                clock.advance(period)
                errors.append(ok(sdk.ping(port, 1))[1])
            return errors

        assert not any(e & ALERT_BIT for e in tick(0.5))       # stalled, not yet persistent
        errors = tick(XM.overload_time_s + 0.1)
        assert errors[-1] & ALERT_BIT
        first = next(k for k, e in enumerate(errors) if e & ALERT_BIT)
        stalled_s = 0.5 + (first + 1) * 0.02                     # since the goal was written
        assert stalled_s == pytest.approx(XM.overload_time_s, abs=0.05)
        status, error = ok(sdk.read1ByteTxRx(port, 1, 70))  # Hardware Error Status
        assert status & OVERLOAD_BIT and error & ALERT_BIT
        torque, _ = ok(sdk.read1ByteTxRx(port, 1, 64))
        assert torque == 0
        _, error = ok(sdk.ping(port, 2))
        assert not error & ALERT_BIT
    finally:
        port.closePort()
        emulator.stop()


def test_hot_ambient_raises_overheating():
    config, clock, servos, plant = make(CAMERA, ambient_c=XM.temperature_limit_c + 1.0)
    torque_on(servos, clock)
    run(clock, plant, 0.05)
    for s in servos:
        assert s.get("Hardware Error Status") & OVERHEATING_BIT
        assert s.get("Present Temperature") == round(XM.temperature_limit_c + 1.0)
        assert not s.torque_enabled


def test_cool_servos_do_not_fault_in_normal_motion():
    config, clock, servos, plant = make(ATTITUDE)
    torque_on(servos, clock)
    for s in servos:
        write(s, "Profile Velocity", 200, clock)
        write(s, "Profile Acceleration", 50, clock)
        write(s, "Goal Position", 3000, clock)
    run(clock, plant, 2.0, period=0.01)
    for s in servos:
        assert s.get("Hardware Error Status") == 0
        assert abs(s.get("Present Position") - 3000) <= 3
        assert 25 <= s.get("Present Temperature") < 30


@pytest.mark.parametrize("p_gain", [800, 200])
def test_gravity_sag_is_what_the_gains_predict(p_gain):
    config, clock, servos, plant = make(CAMERA)
    for s in servos:
        write(s, "Position P Gain", p_gain, clock)
    torque_on(servos, clock)
    run(clock, plant, 1.5, period=0.01)
    rig = plant.rig
    kpp = p_gain / 128.0
    ticks_per_nm = PWM_FULL_RAW / (XM.motor_stall_torque_nm * kpp)   # [ticks/(N·m)] at standstill
    friction_band = XM.friction_nm * ticks_per_nm
    for k in (1, 2):                       # roll and pitch carry the payload off their axes
        joint = config.joints[k]
        gravity_nm = rig.data.qfrc_bias[rig.dof_index[k]]              # at rest: gravity only
        predicted = gravity_nm * ticks_per_nm                          # setpoint - position [ticks]
        sag = -joint.sign * rig.joint_positions()[k] / RAD_PER_TICK
        assert abs(predicted) > 2.0 * friction_band, joint.name        # the load is real
        assert abs(sag - predicted) <= friction_band + 0.05, (joint.name, sag, predicted)
        assert abs(servos[k].get("Present Position") - (joint.zero_ticks - sag)) <= 1.0


def test_torque_off_lets_the_nose_heavy_camera_drop_and_attitude_follows_joints():
    config, clock, servos, plant = make(CAMERA)
    run(clock, plant, 1.0)
    theta = plant.rig.joint_positions()
    assert abs(math.degrees(theta[2])) > 10.0                         # pitch fell nose down
    q = plant.rig.payload_quat()
    q_config = config.gimbal.forward(theta)
    assert abs(float(np.dot(q, q_config))) == pytest.approx(1.0, abs=1e-12)
    assert servos[2].get("Present Position") != config.joints[2].zero_ticks


def _trajectory(period: float) -> np.ndarray:
    config, clock, servos, plant = make(ATTITUDE)
    torque_on(servos, clock)
    for k, s in enumerate(servos):
        write(s, "Goal Position", 1000 * (k + 1), clock)
    out = []
    for _ in range(10):
        run(clock, plant, 0.05, period=period)
        out.append(np.concatenate([plant.rig.joint_positions(), plant.rig.joint_velocities()]))
    return np.array(out)


def test_virtual_clock_runs_are_deterministic_and_independent_of_call_rate():
    a, b = _trajectory(0.005), _trajectory(0.005)
    assert np.array_equal(a, b)
    c = _trajectory(0.05)              # one advance per 50 ms instead of ten
    assert np.allclose(a, c, rtol=0, atol=1e-12)
    assert np.abs(a[-1, :3]).min() > 0.1                               # it did move


def test_plant_steps_to_the_clock_time():
    config, clock, servos, plant = make(CAMERA)
    clock.advance(0.0375)
    plant.advance(clock.now())
    assert plant.steps == 37 and plant.rig.time_s == pytest.approx(0.037)
    plant.advance(0.01)                # the past: nothing to do
    assert plant.steps == 37


def test_servo_ids_must_match_the_config():
    config = load_rig(CAMERA)
    servos = [Servo(1), Servo(2), Servo(7)]
    with pytest.raises(RigModelError, match=r"'pitch' wants servo id 3.*\[1, 2, 7\]"):
        make_mujoco_plant(config, servos, VirtualClock())


def _fast_vs_reference(fast: bool, config_path, modes, *, period, seconds, lock=None, ambient=25.0,
                       setup=(), stream=True) -> tuple[list, list]:
    """Everything observable of a run: joint state, applied torques and every servo's control
    table read back each call, with goals streamed every 5 ms as a 200 Hz controller would;
    and the servos' Hardware Error Status at the end."""
    config, clock, servos, plant = make(config_path, ambient_c=ambient)
    plant.fast = fast
    for s, mode in zip(servos, modes):
        write(s, "Operating Mode", mode, clock)
        write(s, "Profile Velocity", 120, clock)
        write(s, "Profile Acceleration", 30, clock)
        for k in range(4):                       # indirect data 1..4 = Present Position
            write(s, f"Indirect Address {k + 1}", s.item("Present Position").address + k, clock)
        for name, value in setup:
            write(s, name, value(s) if callable(value) else value, clock)
        write(s, "Torque Enable", 1, clock)
    if lock is not None:
        plant.rig.lock_joint(lock)
        write(servos[0], "Goal Position", config.joints[0].zero_ticks + 1024, clock)
    out, k = [], 0
    periods = period if isinstance(period, (list, tuple)) else [period]
    while clock.now() < seconds:
        clock.advance(periods[k % len(periods)])
        now = clock.now()
        if stream and k % 2 == 0:
            for j, (s, mode) in enumerate(zip(servos, modes)):
                wave = math.sin(2 * math.pi * 0.7 * now + j)
                if mode in (3, 4, 5):
                    goal = int(config.joints[j].zero_ticks + 400 * (j + 1) * wave)
                    write(s, "Goal Position", min(max(goal, 0), 4095) if mode == 3 else goal, clock)
                elif mode == 16:
                    write(s, "Goal PWM", int(400 * wave), clock)
                elif mode == 0:
                    write(s, "Goal Current", int(200 * wave), clock)
        if k == 60:                              # gains changed mid-run: the snapshot follows
            write(servos[0], "Position P Gain", 1500, clock)
            write(servos[1], "Goal PWM", 500, clock)
        plant.advance(now)
        d = plant.rig.data
        row = [d.qpos.tobytes(), d.qvel.tobytes(), d.qfrc_applied.tobytes(), plant.steps]
        for s in servos:
            if k % 3 == 0:                       # the motion registers alone, as a fast read does
                row.append(s.read_bytes(s.item("Present Velocity").address, 8))
            row += [s.read_bytes(64, 84), s.read_bytes(s.item("Indirect Data 1").address, 4),
                    s.physical_ticks, s.torque_enabled]
        out.append(row)
        k += 1
    return out, [s.get("Hardware Error Status") for s in servos]


@pytest.mark.parametrize("case", [
    dict(config_path=CAMERA, modes=(4, 4, 4), period=0.0025, seconds=0.6),
    dict(config_path=CAMERA, modes=(4, 4, 4), period=[0.001, 0.0025, 0.007, 0.0005, 0.05], seconds=0.6),
    dict(config_path=ATTITUDE, modes=(3, 4, 16), period=[0.0025, 0.005], seconds=0.6),
    dict(config_path=CAMERA, modes=(5, 1, 0), period=0.0025, seconds=0.4, setup=[("Current Limit", 300)]),
    dict(config_path=CAMERA, modes=(4, 3, 5), period=[0.0025, 0.003], seconds=0.4,
         setup=[("Drive Mode", lambda s: 1 | (4 if s.id == 2 else 0)), ("Position D Gain", 200),
                ("Feedforward 1st Gain", 100), ("Feedforward 2nd Gain", 50), ("Homing Offset", 1000),
                ("Current Limit", 300)]),
    dict(config_path=CAMERA, modes=(4, 4, 4), period=[0.0025, 0.02], seconds=2.2, lock="yaw", stream=False),
    dict(config_path=CAMERA, modes=(4, 4, 4), period=[0.05, 0.0025], seconds=0.5, ambient=85.0, stream=False),
], ids=["extended-2.5ms", "mixed-periods", "position-pwm", "current-velocity", "reverse-time-based-ff",
        "overload-trip", "overheating"])
def test_fast_loop_matches_the_reference_loop_bit_for_bit(case):
    """The fused loop and register caching (plant.fast) against the per-servo stepper closures
    with a snapshot every call: same trajectory, torques and control tables, bit for bit."""
    fast, fast_errors = _fast_vs_reference(True, **case)
    reference, reference_errors = _fast_vs_reference(False, **case)
    assert len(fast) == len(reference) and fast_errors == reference_errors
    for k, (a, b) in enumerate(zip(fast, reference)):
        assert a == b, f"call {k} differs"
    if "lock" in case:
        assert fast_errors[0] & OVERLOAD_BIT                       # the trip happened mid-run
    if case.get("ambient", 25.0) > 80.0:
        assert all(e & OVERHEATING_BIT for e in fast_errors)


def test_plant_results_do_not_depend_on_reads_between_calls():
    """Reading registers (lazy Present refresh) between advance() calls changes nothing."""
    def trajectory(read: bool) -> np.ndarray:
        config, clock, servos, plant = make(CAMERA)
        torque_on(servos, clock)
        for j, s in enumerate(servos):
            write(s, "Goal Position", config.joints[j].zero_ticks + 300 * (j + 1), clock)
        rows = []
        for _ in range(200):
            clock.advance(0.0025)
            plant.advance(clock.now())
            if read:
                for s in servos:
                    s.read_bytes(s.item("Present Position").address, 4)
                    s.get("Moving Status")
            rows.append(np.concatenate([plant.rig.joint_positions(), plant.rig.joint_velocities()]))
        return np.array(rows)

    assert np.array_equal(trajectory(True), trajectory(False))
