"""Rig, Streamer and Recorder against the Protocol 2.0 emulator over a pty (real dynamixel-sdk),
with ideal servo physics or MuJoCo, on the virtual clock (no timed assertions)."""
from __future__ import annotations

import math
import os
import random
import signal
import tomllib

import numpy as np
import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler

from controller.config import load_rig, rig_from_dict
from controller.planner import Planner
from controller.recording import Recorder, read_recording, recording_columns
from controller.dynamixel import FEEDBACK_ITEMS
from controller.rig import GoalOutsideLimits, ModelMismatch, Rig, ServoError, ServoMissing
from controller.rotation import angle_between, quat_from_euler
from controller.stream import LATE_FRACTION, ReplayTimeline, Segment, Streamer
from sim.backend import SteppedVirtualClock, start

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")


@pytest.fixture
def camera():
    return load_rig(CAMERA)


@pytest.fixture
def sim_ideal(camera):
    backend = start(camera, clock="virtual", physics="ideal")
    yield backend
    backend.close()


def _rig(cfg, backend, enable=True):
    rig = Rig(cfg.with_port(backend.port))
    if enable:
        rig.enable()
    return rig


def _goal_registers(backend):
    return [s.get("Goal Position") for s in backend.servos]


def test_rig_checks_models_and_names_the_servo(camera, sim_ideal):
    with open(CAMERA, "rb") as f:
        data = tomllib.load(f)
    data["joints"][1]["servo_model"] = "XL430-W250"
    wrong = rig_from_dict(data, CAMERA).with_port(sim_ideal.port)
    with pytest.raises(ModelMismatch) as err:
        Rig(wrong)
    assert err.value.servo_id == 2
    assert "XL430-W250" in str(err.value) and "XM430-W350" in str(err.value)
    assert all(not s.torque_enabled for s in sim_ideal.servos)


def test_rig_reports_a_missing_servo_by_id(camera, sim_ideal):
    sim_ideal.emulator.silence(3)
    with pytest.raises(ServoMissing) as err:
        Rig(camera.with_port(sim_ideal.port))
    assert err.value.servo_id == 3 and "pitch" in str(err.value)


def test_rig_configures_and_converts_ticks(camera, sim_ideal):
    rig = _rig(camera, sim_ideal)
    try:
        servo = sim_ideal.emulator.servo(3)
        assert servo.torque_enabled
        assert servo.get("Return Delay Time") == 0
        assert servo.get("Operating Mode") == 3          # position mode, per the config
        assert sim_ideal.emulator.servo(1).get("Operating Mode") == 4
        lo, hi = sorted(camera.joints[2].ticks_from_rad(np.array(camera.joints[2].limits)))
        assert servo.get("Min Position Limit") == math.floor(lo)
        assert servo.get("Max Position Limit") == math.ceil(hi)
        goal = np.radians([100.0, -20.0, 60.0])
        rig.move(goal)
        rig.read()                       # a round trip: the emulator has served the sync write
        expected = [2048 + round(math.radians(d) * 4096 / (2 * math.pi)) for d in (100.0, -20.0, 60.0)]
        assert _goal_registers(sim_ideal) == expected
        sim_ideal.clock.sleep_until(5.0)
        fb = rig.read()
        np.testing.assert_allclose(fb.theta, goal, atol=2 * math.pi / 4096)
        assert not fb.hardware_error.any()
    finally:
        rig.close()
    rig.close()                                           # twice is fine


@pytest.mark.parametrize("goal_deg, joint", [((0, 50, 0), "roll"), ((0, 0, -46), "pitch"),
                                             ((331, 0, 0), "yaw"), ((0, float("nan"), 0), "roll")])
def test_rig_refuses_goals_outside_limits_and_sends_nothing(camera, sim_ideal, goal_deg, joint):
    rig = _rig(camera, sim_ideal)
    try:
        before = _goal_registers(sim_ideal)
        served = sim_ideal.emulator.packets_served
        with pytest.raises(GoalOutsideLimits, match=joint):
            rig.move(np.radians(goal_deg))
        assert sim_ideal.emulator.packets_served == served
        assert _goal_registers(sim_ideal) == before
        assert rig.goals_sent == 0
    finally:
        rig.close()


def test_streamer_refuses_a_trajectory_leaving_the_limits_before_sending(camera, sim_ideal):
    from controller.planner.joint_trajectory import JointTrajectory
    rig = _rig(camera, sim_ideal)
    try:
        t = np.linspace(0.0, 1.0, 11)
        theta = np.zeros((11, 3))
        theta[:, 1] = np.radians(np.linspace(0, 60, 11))     # roll to 60 deg: limit is 45
        traj = JointTrajectory(t, theta, np.zeros((11, 3)), np.zeros((11, 3)))
        before = _goal_registers(sim_ideal)
        with pytest.raises(GoalOutsideLimits, match="roll"):
            Streamer(rig, traj, clock=sim_ideal.clock)
        assert rig.goals_sent == 0 and _goal_registers(sim_ideal) == before
    finally:
        rig.close()


def test_stream_a_move_records_every_tick(camera, sim_ideal, tmp_path):
    rig = _rig(camera, sim_ideal)
    target = quat_from_euler([120, 20, -30], "ZYX", degrees=True)
    traj, _ = Planner.from_config(camera).move(rig.read().theta, target)
    path = tmp_path / "run.csv"
    try:
        streamer = Streamer(rig, Segment(traj, None, "move"), clock=sim_ideal.clock,
                            recorder=Recorder(path, camera.joint_names))
        res = streamer.run()
    finally:
        rig.close()
    assert res.exit_reason == "done" and res.fault == ""
    assert res.ticks == streamer.ticks_planned and res.late_ticks == 0 and res.skipped_ticks == 0
    # tick k at k / rate exactly: drift-free schedule on the virtual clock
    np.testing.assert_allclose(res.t, np.arange(res.ticks) / camera.rate_hz, atol=1e-12)
    assert math.degrees(float(angle_between(res.meas_q[-1], target))) < 0.2
    rec = read_recording(path)
    assert list(rec) == recording_columns(camera.joint_names)
    assert len(rec["t_s"]) == res.ticks
    np.testing.assert_allclose(rec["meas_yaw_deg"], np.degrees(res.meas_theta[:, 0]), atol=1e-5)
    assert set(rec["phase"]) == {"move"}
    # every column's unit is in its name
    assert all(c in ("phase", "departure", "late") or c.endswith(("_s", "_deg", "_dps", "_ma", "_hw_error")) or "_q" in c
               for c in rec)


class JitteryClock(SteppedVirtualClock):
    """Virtual time whose sleeps overshoot by a random amount (seeded): a loaded machine."""

    def __init__(self, period, seed=1):
        super().__init__()
        self.period = period
        self.rng = random.Random(seed)
        self.requests = []

    def sleep_until(self, t):
        self.requests.append(t)
        r = self.rng.random()
        over = 0.0 if r < 0.6 else (0.4 * self.period if r < 0.9 else 2.5 * self.period)
        super().sleep_until(t + over)


def test_schedule_is_drift_free_and_counts_late_and_skipped_ticks(camera):
    period = 1.0 / camera.rate_hz
    clock = JitteryClock(period)
    from sim.backend import SimBackend
    backend = SimBackend(camera, clock="virtual", physics="ideal")
    backend.clock = clock
    backend.emulator.clock = clock
    rig = _rig(camera, backend)
    try:
        traj, _ = Planner.from_config(camera).move(np.zeros(3), quat_from_euler([60, 0, 0], "ZYX", degrees=True))
        res = Streamer(rig, traj, clock=clock).run()
    finally:
        rig.close()
        backend.close()
    assert res.exit_reason == "done"
    slots = np.array(clock.requests)
    k = np.rint(slots / period)
    # every wait is for an exact slot k/rate, however late the previous tick woke up
    np.testing.assert_allclose(slots, k * period, atol=1e-9)
    assert len(np.unique(k)) == len(k)
    assert res.skipped_ticks > 0 and res.late_ticks > 0
    assert res.late_ticks + res.skipped_ticks <= len(slots)
    # a late tick is one that started more than LATE_FRACTION of a period after its slot
    assert LATE_FRACTION < 0.4


def _run_with_hook(cfg, backend, hook, recorder=None, physics_check=True):
    rig = _rig(cfg, backend)
    target = quat_from_euler([200, 10, 30], "ZYX", degrees=True)
    traj, _ = Planner.from_config(cfg).move(rig.read().theta, target)
    streamer = Streamer(rig, traj, clock=backend.clock, recorder=recorder, on_tick=hook)
    try:
        return streamer.run(), streamer, traj
    finally:
        rig.close()


def _assert_stop_within_limits(cfg, res, streamer):
    stop = res.phase.astype(str) == "stop"
    assert stop.sum() >= 2
    cmd = res.cmd_theta[stop]
    dt = 1.0 / cfg.rate_hz
    # commanded motion of the stop decelerates at no more than the acceleration limits
    acc = np.diff(cmd, 2, axis=0) / dt ** 2
    assert np.all(np.abs(acc) <= cfg.limits.acceleration * (1 + 1e-6))
    assert np.all(cfg.limits.contains(res.meas_theta, tol=math.radians(0.5)))
    # it ends at rest: the last step is no faster than one tick of deceleration
    assert np.all(np.abs(cmd[-1] - cmd[-2]) / dt <= cfg.limits.acceleration * dt * (1 + 1e-6))
    assert res.stopped_within_limits


def test_stop_event_stops_within_limits_and_records_every_tick(camera, sim_ideal, tmp_path):
    import threading
    event = threading.Event()

    def hook(t):
        if t >= 0.4:
            event.set()

    path = tmp_path / "stop.csv"
    rig = _rig(camera, sim_ideal)
    traj, _ = Planner.from_config(camera).move(rig.read().theta, quat_from_euler([200, 10, 30], "ZYX", degrees=True))
    streamer = Streamer(rig, traj, clock=sim_ideal.clock, recorder=Recorder(path, camera.joint_names),
                        stop_event=event, on_tick=hook)
    try:
        res = streamer.run()
    finally:
        rig.close()
    assert res.exit_reason == "interrupted"
    assert res.t[-1] < traj.duration
    _assert_stop_within_limits(camera, res, streamer)
    rec = read_recording(path)
    assert len(rec["t_s"]) == res.ticks
    np.testing.assert_allclose(np.diff(rec["t_s"]), 1.0 / camera.rate_hz, atol=2e-6)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_sigint_and_sigterm_stop_safely(camera, sim_ideal, signum):
    # (SIGTERM, what a service manager or `kill` sends, once killed the run mid-move)
    def hook(t):
        if abs(t - 0.3) < 1e-9:
            os.kill(os.getpid(), signum)

    old = signal.getsignal(signum)
    res, streamer, traj = _run_with_hook(camera, sim_ideal, hook)
    assert signal.getsignal(signum) is old                    # handler restored
    assert res.exit_reason == "interrupted" and "Ctrl-C" in res.fault
    _assert_stop_within_limits(camera, res, streamer)


def test_servo_hardware_error_stops_the_others_safely(camera, sim_ideal):
    def hook(t):
        if abs(t - 0.3) < 1e-9:
            sim_ideal.emulator.hardware_error(2, "overload")

    res, streamer, traj = _run_with_hook(camera, sim_ideal, hook)
    assert res.exit_reason == "servo_error"
    assert "servo 2" in res.fault and "overload" in res.fault
    assert res.t[-1] < traj.duration
    _assert_stop_within_limits(camera, res, streamer)


def test_a_reading_far_beyond_the_limits_mid_move_stops_safely(camera, sim_ideal):
    # (a Present Position of 0x7FFFFFFF ticks was streamed on against: "done", with 100 limit
    # violations and a final error of 180 deg)
    assert FEEDBACK_ITEMS[0] == "Present Position"         # the first 4 bytes of the feedback read
    def hook(t):
        if abs(t - 0.3) < 1e-9:
            sim_ideal.emulator.reshape_replies(2, lambda error, params: (error, b"\xff\xff\xff\x7f" + params[4:]))

    res, streamer, traj = _run_with_hook(camera, sim_ideal, hook)
    assert res.exit_reason == "bus_error" and res.t[-1] < traj.duration
    assert res.fault.startswith("servo 2: feedback read: joint 'roll' reads ") and "beyond its limits" in res.fault
    _assert_stop_within_limits(camera, res, streamer)


def test_a_servo_already_in_an_alert_is_refused_before_anything_is_written(camera, sim_ideal):
    sim_ideal.emulator.hardware_error(2, "overload")
    goals = _goal_registers(sim_ideal)
    rig = Rig(camera.with_port(sim_ideal.port))
    try:
        with pytest.raises(ServoError, match=r"servo 2: read Present Position: Alert: hardware error overload"):
            rig.enable()
    finally:
        rig.close()
    assert [s.get("Torque Enable") for s in sim_ideal.servos] == [0, 0, 0]   # (once: torque on, then goals)
    assert _goal_registers(sim_ideal) == goals


def test_communication_timeout_stops(camera, sim_ideal, sdk_port):
    def hook(t):
        if abs(t - 0.3) < 1e-9:
            sim_ideal.emulator.silence(1)

    res, streamer, traj = _run_with_hook(camera, sim_ideal, hook)
    assert res.exit_reason == "timeout" and "servo 1" in res.fault
    assert res.t[-1] < 0.3 + 1e-9
    # the servos still on the bus stopped: a second later no goal is far from where they are.
    # The emulator moves its physics on each packet, so a ping a second on brings Present
    # Position to then, after every goal the stop wrote (the bytes on the line are in order).
    sim_ideal.clock.sleep_until(sim_ideal.clock.now() + 1.0)
    port, ph = sdk_port(sim_ideal.port), PacketHandler(2.0)
    assert port.openPort() and port.setBaudRate(camera.bus.baudrate)
    try:
        for servo in sim_ideal.servos[1:]:
            assert ph.ping(port, servo.id)[1] == COMM_SUCCESS
            assert abs(servo.get("Goal Position") - servo.get("Present Position")) <= 2
    finally:
        port.closePort()


def test_a_lost_port_ends_the_run_at_once_keeping_the_recording(camera, tmp_path):
    """The adapter is pulled out mid-run (the emulator's pty closes): the run ends port_lost, no
    stop is pretended, and every tick before the loss is on disk."""
    backend = start(camera, clock="virtual", physics="ideal", faults=["unplug@0.3"])
    path = tmp_path / "lost.csv"
    try:
        res, streamer, traj = _run_with_hook(camera, backend, None, recorder=Recorder(path, camera.joint_names))
    finally:
        backend.close()
    assert res.exit_reason == "port_lost" and backend.unplugged
    assert res.fault.startswith(f"port {backend.port} lost while ") and "unplugged" in res.fault
    assert not res.stopped_within_limits and res.stop_ticks == 0 and not res.torque_off
    assert 0.25 <= res.t[-1] < 0.3 + 1e-9 and set(res.phase.astype(str)) == {"run"}
    rec = read_recording(path)
    assert len(rec["t_s"]) == res.ticks and rec["t_s"][-1] == pytest.approx(res.t[-1], abs=1e-6)
    np.testing.assert_allclose(np.diff(rec["t_s"]), 1.0 / camera.rate_hz, atol=2e-6)


def test_torque_off_on_stop_when_configured(camera, tmp_path):
    with open(CAMERA, "rb") as f:
        data = tomllib.load(f)
    data["control"]["torque_off_on_stop"] = True
    cfg = rig_from_dict(data, CAMERA)
    backend = start(cfg, clock="virtual", physics="ideal")
    try:
        def hook(t):
            if abs(t - 0.3) < 1e-9:
                os.kill(os.getpid(), signal.SIGINT)
        res, _, _ = _run_with_hook(cfg, backend, hook)
        assert res.exit_reason == "interrupted" and res.torque_off
        assert all(not s.torque_enabled for s in backend.servos)
    finally:
        backend.close()


def test_recorder_flushes_rows_before_close(tmp_path):
    path = tmp_path / "r.csv"
    rec = Recorder(path, ("a", "b", "c"), flush_interval_s=1e-9)
    for k in range(5):
        rec.write(t=k * 0.005, phase="run", late=False, cmd_theta=np.zeros(3), meas_theta=np.ones(3) * 0.1,
                  meas_velocity=np.zeros(3), current_ma=np.zeros(3), hw_error=[0, 0, 0],
                  target_q=[1, 0, 0, 0], meas_q=[1, 0, 0, 0], error_rad=0.0, pointing_error_rad=0.0,
                  margin_rad=1.0)
    # read while still open: a crash now would keep all five rows
    assert len(read_recording(path)["t_s"]) == 5
    np.testing.assert_allclose(read_recording(path)["meas_b_deg"], math.degrees(0.1), atol=1e-6)
    rec.close()
    rec.close()
    with pytest.raises(ValueError):
        Recorder(tmp_path / "x.csv", ("a", "b", "c"), flush_interval_s=0)


def test_replay_timeline_keeps_the_logs_clock_across_gaps():
    t = np.array([0.0, 1.0, 2.0, 5.0, 6.0])      # a 3 s gap from 2 to 5
    q = quat_from_euler(np.column_stack((t * 10, 0 * t, 0 * t)), "ZYX", degrees=True)
    # a lead-in of 0.5 s, then the log at its own pace: the gap takes its own 3 s, nothing shifts
    tl = ReplayTimeline(6.5, t, q, [(2.0, 5.0, 0.0)], lead_s=0.5)
    np.testing.assert_allclose(tl.log_time([0.5, 1.5, 2.5, 5.5, 6.5]), [0.0, 1.0, 2.0, 5.0, 6.0])
    assert np.isnan(tl.log_time(0.2))
    assert list(tl.label(np.array([0.1, 1.0, 4.0, 5.6, 6.4]))) == ["lead-in", "replay", "gap", "replay", "replay"]
    # a bridge that could not fit (caught up 0.7 s late) does not shift the log either
    late = ReplayTimeline(6.5, t, q, [(2.0, 5.0, 0.7)], lead_s=0.5)
    np.testing.assert_allclose(late.log_time([5.5, 6.0]), [5.0, 5.5])
    np.testing.assert_allclose(late.target(6.0), tl.target(6.0))
    # without a lead-in the trajectory may end up to a control period before the log's last sample
    assert ReplayTimeline(5.996, t, q).lead_s == 0.0


def test_mujoco_tracking_of_a_move(camera):
    backend = start(camera, clock="virtual", physics="mujoco")
    try:
        rig = _rig(camera, backend)
        target = quat_from_euler([90, 30, 0], "ZYX", degrees=True)
        traj, _ = Planner.from_config(camera).move(rig.read().theta, target)
        res = Streamer(rig, traj, clock=backend.clock, settle_s=0.3).run()
        rig.close()
    finally:
        backend.close()
    err = np.degrees(res.error)
    assert res.exit_reason == "done"
    assert np.sqrt(np.mean(err ** 2)) < 1.0          # servo lag is fed forward
    assert err[-1] < 0.5


def test_enable_writes_the_configured_gains_and_leads_by_the_configured_p(camera, sim_ideal):
    with open(CAMERA, "rb") as f:
        data = tomllib.load(f)
    gains = [(1200, 0, 0, 0, 0), (2000, 350, 1500, 0, 0), (3000, 700, 2500, 12, 3)]
    keys = ("position_p_gain", "position_i_gain", "position_d_gain", "feedforward_1st_gain", "feedforward_2nd_gain")
    items = ("Position P Gain", "Position I Gain", "Position D Gain", "Feedforward 1st Gain", "Feedforward 2nd Gain")
    for joint, values in zip(data["joints"], gains):
        joint.update(zip(keys, values))
    cfg = rig_from_dict(data, CAMERA).with_port(sim_ideal.port)
    servo3 = sim_ideal.emulator.servo(3)
    servo3.set("Position P Gain", 123)        # a previous program's tuning, still in RAM
    rig = Rig(cfg)
    try:
        assert servo3.get("Position P Gain") == 123          # nothing written before enable()
        lead = rig.velocity_lead_s.copy()
        rig.enable()
        for servo_id, values in zip((1, 2, 3), gains):
            servo = sim_ideal.emulator.servo(servo_id)
            assert tuple(servo.get(item) for item in items) == values
            assert servo.torque_enabled
        # lag = 885 x 128 / (P x no-load speed): inversely proportional to the configured P
        np.testing.assert_allclose(lead * np.array([g[0] for g in gains]), lead[0] * 1200, rtol=1e-12)
        assert 0.02 < lead[0] < 0.04
    finally:
        rig.close()


def test_absent_gains_restore_the_factory_values(camera, sim_ideal):
    with open(CAMERA, "rb") as f:
        data = tomllib.load(f)
    for joint in data["joints"]:
        for key in [k for k in joint if k.endswith("_gain")]:
            del joint[key]
    cfg = rig_from_dict(data, CAMERA).with_port(sim_ideal.port)
    for servo in sim_ideal.servos:
        servo.set("Position P Gain", 3000)
        servo.set("Position I Gain", 900)
    rig = _rig(cfg, sim_ideal)
    try:
        assert all(s.get("Position P Gain") == 800 and s.get("Position I Gain") == 0 for s in sim_ideal.servos)
        assert rig.velocity_lead_s == pytest.approx(np.full(3, 885 * 128 / (800 * 46 / 60 * 4096)), rel=1e-6)
    finally:
        rig.close()
