"""The MAVLink gimbal device (and its manager) against the real pymavlink as the client, over UDP
on 127.0.0.1, driving the simulated rig (MuJoCo behind the emulator) on the wall clock. Generous
timeouts; rates are measured on the rig's own tick times, never on the test's clock."""
from __future__ import annotations

import math
import os
import select
import socket
import time

import numpy as np
import pytest

from controller.live import RigController
from controller.live import mavlink_frames as fr
from controller.live.mavlink import MavlinkGimbal
from controller.live.mavlink_link import open_connection
from pymavlink import mavutil                       # (after controller.live.mavlink: MAVLink 2)
from pymavlink.quaternion import Quaternion

from controller.rotation import angle_between

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")
M = mavutil.mavlink
TIMEOUT_S = 30.0
NAN = float("nan")
LOCK_VEHICLE = M.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | M.GIMBAL_DEVICE_FLAGS_PITCH_LOCK | M.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
LOCK_EARTH = M.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | M.GIMBAL_DEVICE_FLAGS_PITCH_LOCK | M.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME


def mavq(roll_deg, pitch_deg, yaw_deg):
    return [float(x) for x in Quaternion([math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg)]).q]


def euler_deg(q):
    return np.degrees(Quaternion([float(x) for x in q]).euler)


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture(scope="module")
def controller():
    with RigController.open(CAMERA, port="sim", clock="wall") as c:
        yield c


class Client:
    """A ground station (255, 190) on udpout: it speaks first, so the device learns its address."""

    def __init__(self, port: int):
        self.port = port
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
        self.mav = self.conn.mav
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def wait(self, pred, what: str, timeout: float = TIMEOUT_S, each=None):
        """The first message satisfying pred; `each()` is called between reads (to stream setpoints)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if each is not None:
                each()
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            while m is not None:
                if m.get_type() != "BAD_DATA" and pred(m):
                    return m
                m = self.conn.recv_match(blocking=False)
        raise AssertionError(f"no {what} within {timeout} s")

    def of_type(self, kind, extra=lambda m: True):
        return lambda m: m.get_type() == kind and m.get_srcComponent() == 154 and extra(m)

    def request(self, msg_id, target=(1, 154)):
        self.mav.command_long_send(*target, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)

    def ack(self, command, what=""):
        return self.wait(self.of_type("COMMAND_ACK", lambda m: m.command == command), f"COMMAND_ACK {command} {what}")

    def close(self):
        self.conn.close()


@pytest.fixture
def device(controller):
    """A fresh MAVLink device on the shared rig (no vehicle state, no manager yet), and a client."""
    port = free_udp_port()
    gimbal = MavlinkGimbal(controller, open_connection(f"udpin:127.0.0.1:{port}"))
    gimbal.start()
    client = Client(port)
    yield gimbal, client
    client.close()
    gimbal.close()


def settle(controller, what: str, done=lambda st: True, each=None, new=True, since=None):
    """Wait (streaming with each()) until a target newer than `since` (default: the latest now) has
    arrived (unless new=False) and the rig holds its latest target within 0.5 deg."""
    deadline = time.monotonic() + TIMEOUT_S
    seq0 = controller.target_seq if since is None else since
    while time.monotonic() < deadline:
        if each is not None:
            each()
        st = controller.status()
        arrived = controller.target_seq > seq0 or not new
        if arrived and st.target_seq >= controller.target_seq and not st.moving and st.error_deg <= 0.5 and done(st):
            return st
        time.sleep(0.05)
    raise AssertionError(f"{what}: not reached within {TIMEOUT_S} s: {controller.status().to_dict()}")


def test_heartbeat_with_the_gimbal_type(device):
    _, client = device
    hb = client.wait(client.of_type("HEARTBEAT"), "HEARTBEAT from 1/154")
    assert (hb.get_srcSystem(), hb.type, hb.autopilot, hb.system_status) == (1, M.MAV_TYPE_GIMBAL, M.MAV_AUTOPILOT_INVALID, M.MAV_STATE_ACTIVE)


def test_information_requested_and_acknowledged_with_the_configs_limits(device, controller):
    _, client = device
    client.request(M.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION)
    ack = client.ack(M.MAV_CMD_REQUEST_MESSAGE)
    assert ack.result == M.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
    info = client.wait(client.of_type("GIMBAL_DEVICE_INFORMATION"), "GIMBAL_DEVICE_INFORMATION")
    lim = fr.device_limits(controller.config)
    got = {"roll": (info.roll_min, info.roll_max), "pitch": (info.pitch_min, info.pitch_max), "yaw": (info.yaw_min, info.yaw_max)}
    for axis in fr.AXES:
        assert got[axis] == pytest.approx(lim[axis], abs=1e-6), axis
    assert np.degrees(got["pitch"]) == pytest.approx([-90, 45], abs=1e-4) and info.model_name == controller.config.name
    assert info.cap_flags == info.cap_flags2 == fr.cap_flags(controller.config)
    assert info.cap_flags & M.GIMBAL_DEVICE_CAP_FLAGS_HAS_RETRACT
    # PX4 broadcasts the request; an unknown message id asked directly is DENIED, broadcast ignored
    client.request(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, target=(0, 0))
    client.request(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    assert client.ack(M.MAV_CMD_REQUEST_MESSAGE, "DENIED").result == M.MAV_RESULT_DENIED
    client.request(M.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION, target=(0, 0))
    assert client.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED   # (the broadcast unknown: no ack)
    client.wait(client.of_type("GIMBAL_DEVICE_INFORMATION"), "GIMBAL_DEVICE_INFORMATION (broadcast request)")
    client.mav.command_long_send(1, 154, M.MAV_CMD_DO_SET_ROI_LOCATION, 0, 0, 0, 0, 0, 47.0, 8.0, 400.0)
    assert client.ack(M.MAV_CMD_DO_SET_ROI_LOCATION).result == M.MAV_RESULT_UNSUPPORTED
    client.mav.command_long_send(1, 154, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                 M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, 50_000, 0, 0, 0, 0, 0)
    assert client.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED


def test_an_attitude_set_is_reached(device, controller):
    _, client = device
    q = mavq(0, -30, 20)                                     # 30 deg down, 20 deg right
    send = lambda: client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, q, NAN, NAN, NAN)
    st = settle(controller, "pitch -30 yaw 20", each=send)
    assert np.degrees(st.theta) == pytest.approx([-20, 0, 30], abs=0.5)   # yaw left -20 = right 20, pitch down 30

    def near(m):
        return float(np.degrees(angle_between(np.array(m.q), np.array(q)))) <= 0.5
    status = client.wait(client.of_type("GIMBAL_DEVICE_ATTITUDE_STATUS", near), "status within 0.5 deg", each=send)
    assert status.flags & M.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
    assert status.failure_flags == 0 and math.isnan(status.delta_yaw)    # a manager sent setpoints; no vehicle state


def test_a_rate_turns_at_the_commanded_rate_and_stops_when_not_refreshed(device, controller):
    _, client = device
    q = mavq(0, 0, 0)
    settle(controller, "level", each=lambda: client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, q, NAN, NAN, NAN))
    rate = lambda: client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, [NAN] * 4, NAN, NAN, 0.5)
    samples = []
    deadline = time.monotonic() + TIMEOUT_S
    while len(samples) < 2 and time.monotonic() < deadline:    # 20 Hz refreshes; two statuses 1 s apart in rig time
        rate()
        time.sleep(0.05)
        st = controller.status()
        if st.mode == "rate" and (not samples and st.t > 0 or samples and st.t - samples[0].t >= 1.0):
            if not samples:
                time.sleep(0.3)                               # past the ramp-up
                st = controller.status()
            samples.append(st)
    a, b = samples
    yaw_deg = np.unwrap([euler_deg(fr.mav_from_rig(s.q))[2] for s in (a, b)], period=360)
    yaw_rate = math.radians(float(yaw_deg[1] - yaw_deg[0])) / (b.t - a.t)     # MAVLink yaw: + right
    assert yaw_rate == pytest.approx(0.5, rel=0.05)
    last = controller.status().t                              # (the last refresh left just before this)
    stopped = settle(controller, "stop after the rate expired", done=lambda st: st.mode == "hold", new=False)
    assert any("expired" in n for n in stopped.notes)
    assert stopped.t >= last + controller.config.command_timeout_s - 0.05   # not before it expired
    assert np.max(np.abs(stopped.omega)) < math.radians(2.0)              # (one velocity unit is 1.37 deg/s)


def test_a_target_past_a_stop_ends_at_the_stop_with_the_failure_flag(device, controller):
    _, client = device
    q = mavq(80, 0, 0)                                        # roll 80: the roll joint stops at 45
    send = lambda: client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, q, NAN, NAN, NAN)
    st = settle(controller, "roll into the stop", done=lambda st: st.clamped, each=send)
    assert math.degrees(st.theta[1]) == pytest.approx(45.0, abs=0.5)
    status = client.wait(client.of_type("GIMBAL_DEVICE_ATTITUDE_STATUS",
                                        lambda m: m.failure_flags & M.GIMBAL_DEVICE_ERROR_FLAGS_AT_ROLL_LIMIT),
                         "AT_ROLL_LIMIT", each=send)
    assert euler_deg(status.q)[0] == pytest.approx(45.0, abs=0.5)
    q = mavq(0, -10, 0)
    send = lambda: client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, q, NAN, NAN, NAN)
    settle(controller, "back inside", each=send)
    status = client.wait(client.of_type("GIMBAL_DEVICE_ATTITUDE_STATUS", lambda m: m.failure_flags == 0), "no failure", each=send)


def test_nan_garbage_and_other_targets_are_ignored_and_counted(device, controller):
    _, client = device
    q = mavq(0, -15, -10)
    held = settle(controller, "a target to hold",
                  each=lambda: client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, q, NAN, NAN, NAN))
    time.sleep(0.2)                                           # the last repeats are in
    held = controller.status()
    before = held.counters
    bad = [
        lambda: client.mav.gimbal_device_set_attitude_send(2, 154, LOCK_VEHICLE, mavq(0, 40, 0), NAN, NAN, NAN),  # other system
        lambda: client.mav.gimbal_device_set_attitude_send(1, 155, LOCK_VEHICLE, mavq(0, 40, 0), NAN, NAN, NAN),  # other component
        lambda: client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, [1, 0, math.inf, 0], NAN, NAN, NAN),
        lambda: client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, [0, 0, 0, 0], NAN, NAN, NAN),
        lambda: client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, [3, 0, 0, 0], NAN, NAN, NAN),
        lambda: client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, [NAN] * 4, NAN, math.inf, NAN),
        lambda: client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, [NAN] * 4, NAN, NAN, NAN),  # nothing asked
        lambda: client.mav.autopilot_state_for_gimbal_device_send(0, 0, 1, [0, 0, 0, 0], 0, 0, 0, 0, 0, NAN, 1, 2),
        lambda: client.mav.command_long_send(7, 154, M.MAV_CMD_REQUEST_MESSAGE, 0, 283, 0, 0, 0, 0, 0, 0),  # other system
    ]
    for send in bad:
        send()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frame = bytearray(client.mav.gimbal_device_set_attitude_encode(1, 154, LOCK_VEHICLE, mavq(0, 40, 0), NAN, NAN, NAN)
                      .pack(client.mav))
    frame[-1] ^= 0xFF                                         # bad CRC
    raw.sendto(bytes(frame), ("127.0.0.1", client.port))
    raw.sendto(b"\x00\x11garbage, not MAVLink\x42" * 3, ("127.0.0.1", client.port))
    raw.close()
    client.request(M.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION)      # a good message after them all
    client.ack(M.MAV_CMD_REQUEST_MESSAGE)
    time.sleep(0.3)
    st = controller.status()
    assert st.target_seq == held.target_seq and np.allclose(st.theta_cmd, held.theta_cmd)   # none acted on
    grew = {k: st.counters.get(k, 0) - before.get(k, 0) for k in st.counters}
    assert grew.get("mavlink_other_target", 0) == 3
    assert grew.get("mavlink_malformed", 0) == 5
    assert grew.get("mavlink_bad_data", 0) >= 2


def test_earth_frame_hold_against_a_turning_vehicle(device, controller):
    _, client = device
    q_earth = mavq(0, -20, 0)                                 # 20 deg down, looking North
    t0 = time.monotonic()

    def vehicle_yaw_deg():
        return min(60.0, 20.0 * (time.monotonic() - t0))      # turns right at 20 deg/s up to 60 deg

    def stream():
        yaw = vehicle_yaw_deg()
        client.mav.autopilot_state_for_gimbal_device_send(0, 0, int((time.monotonic() - t0) * 1e6), mavq(0, 0, yaw), 0,
                                                          0, 0, 0, 0, NAN, M.ESTIMATOR_ATTITUDE, M.MAV_LANDED_STATE_IN_AIR)
        client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_EARTH, q_earth, NAN, NAN, NAN)
        time.sleep(0.05)

    turning = []

    def during(m):
        if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS" and m.get_srcComponent() == 154 and not math.isnan(m.delta_yaw):
            turning.append((math.degrees(m.delta_yaw), euler_deg(m.q)))
        return vehicle_yaw_deg() >= 60.0 and time.monotonic() - t0 > 4.0
    client.wait(during, "the turn", each=stream)
    st = settle(controller, "earth hold after the turn", each=stream)
    assert math.degrees(st.theta[0]) == pytest.approx(60.0, abs=0.5)   # the camera turned left as far as the vehicle right
    status = client.wait(client.of_type("GIMBAL_DEVICE_ATTITUDE_STATUS"), "status", each=stream)
    assert math.degrees(status.delta_yaw) == pytest.approx(60.0, abs=0.1)
    assert status.flags & M.GIMBAL_DEVICE_FLAGS_ACCEPTS_YAW_IN_EARTH_FRAME and status.flags & M.GIMBAL_DEVICE_FLAGS_YAW_LOCK
    roll, pitch, yaw_vehicle_frame = euler_deg(status.q)
    assert pitch == pytest.approx(-20.0, abs=0.5) and yaw_vehicle_frame + math.degrees(status.delta_yaw) == pytest.approx(0.0, abs=0.5)
    moving = [(d, e) for d, e in turning if 5.0 < d < 55.0]
    assert len(moving) >= 10
    earth_yaw_error = [abs((e[2] + d + 180) % 360 - 180) for d, e in moving]
    print(f"\nearth-frame hold while the vehicle turns at 20 deg/s: yaw error median "
          f"{np.median(earth_yaw_error):.2f} deg, max {max(earth_yaw_error):.2f} deg")
    assert np.median(earth_yaw_error) < 3.0          # (the median: a stall of the loaded test machine is not the rig's)


def test_the_manager_messages(device, controller):
    gimbal, client = device
    client.request(M.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION)
    assert client.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    info = client.wait(client.of_type("GIMBAL_MANAGER_INFORMATION"), "GIMBAL_MANAGER_INFORMATION")
    assert info.gimbal_device_id == 154 and math.degrees(info.pitch_min) == pytest.approx(-90.0, abs=1e-4)
    status = client.wait(client.of_type("GIMBAL_MANAGER_STATUS"), "GIMBAL_MANAGER_STATUS")
    assert status.gimbal_device_id == 154 and status.primary_control_sysid == 0

    send = lambda: client.mav.gimbal_manager_set_pitchyaw_send(1, 154, 0, 0, math.radians(-45), NAN, NAN, NAN)
    st = settle(controller, "manager pitch -45", each=send)
    yaw_before = euler_deg(fr.mav_from_rig(st.q))[2]
    assert euler_deg(fr.mav_from_rig(st.q))[1] == pytest.approx(-45.0, abs=0.5)

    seq = controller.target_seq
    client.mav.command_long_send(1, 154, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, -10, 30, NAN, NAN, 0, 0, 0)
    assert client.ack(M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW).result == M.MAV_RESULT_ACCEPTED
    st = settle(controller, "DO_GIMBAL_MANAGER_PITCHYAW -10 / 30", since=seq)
    assert euler_deg(fr.mav_from_rig(st.q))[1:] == pytest.approx([-10.0, 30.0], abs=0.5)
    assert yaw_before != pytest.approx(30.0, abs=5)
    seq = controller.target_seq
    for pitch, flags in ((1e30, 0), (0, 3.4e38)):           # (once taken: an arbitrary attitude, flags 0)
        client.mav.command_long_send(1, 154, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, pitch, pitch, NAN, NAN, flags, 0, 0)
        assert client.ack(M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, f"{pitch} {flags}").result == M.MAV_RESULT_DENIED
    assert controller.target_seq == seq

    send = lambda: client.mav.gimbal_manager_set_attitude_send(1, 154, LOCK_VEHICLE, 0, mavq(0, 5, -25), NAN, NAN, NAN)
    st = settle(controller, "GIMBAL_MANAGER_SET_ATTITUDE", each=send)
    assert euler_deg(fr.mav_from_rig(st.q)) == pytest.approx([0, 5, -25], abs=0.5)
    client.mav.gimbal_manager_set_pitchyaw_send(1, 154, 0, 3, 0.3, 0.3, NAN, NAN)   # another gimbal's (device id 3)

    # ids a status cannot carry (a byte each): refused, the manager's status keeps coming as it was
    client.mav.command_long_send(1, 154, M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, 0, 1000, 1000, -1, -1, 0, 0, 0)
    assert client.ack(M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, "ids 1000").result == M.MAV_RESULT_DENIED
    after = client.wait(client.of_type("GIMBAL_MANAGER_STATUS", lambda m: m.time_boot_ms > status.time_boot_ms + 100),
                        "GIMBAL_MANAGER_STATUS after a refused CONFIGURE")
    assert after.primary_control_sysid == 0
    client.request(M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS)
    assert client.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED

    # someone else takes primary control: our commands are refused
    client.mav.command_long_send(1, 154, M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, 0, 42, 1, -1, -1, 0, 0, 0)
    assert client.ack(M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE).result == M.MAV_RESULT_ACCEPTED
    seq = controller.target_seq                      # (every message sent before the ack has been handled)
    client.mav.command_long_send(1, 154, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, 0, 0, NAN, NAN, 0, 0, 0)
    assert client.ack(M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, "DENIED").result == M.MAV_RESULT_DENIED
    status = client.wait(client.of_type("GIMBAL_MANAGER_STATUS", lambda m: m.primary_control_sysid == 42), "primary 42/1")
    assert status.primary_control_compid == 1
    assert controller.target_seq == seq
    client.mav.command_long_send(1, 154, M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, 0, -2, -2, -1, -1, 0, 0, 0)   # "me"
    client.ack(M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE)
    client.wait(client.of_type("GIMBAL_MANAGER_STATUS", lambda m: m.primary_control_sysid == 255), "primary 255/190")

    # RETRACT and NEUTRAL
    client.mav.gimbal_manager_set_attitude_send(1, 154, M.GIMBAL_MANAGER_FLAGS_RETRACT, 0, [NAN] * 4, 0, 0, 0)
    client.wait(client.of_type("HEARTBEAT", lambda m: m.system_status == M.MAV_STATE_STANDBY), "STANDBY (retracted)")
    assert not controller.status().torque
    seq = controller.target_seq
    client.mav.gimbal_device_set_attitude_send(1, 154, M.GIMBAL_DEVICE_FLAGS_NEUTRAL, [NAN] * 4, NAN, NAN, NAN)
    st = settle(controller, "neutral", done=lambda st: st.mode == "home", since=seq)
    assert st.torque and np.degrees(st.theta) == pytest.approx([0, 0, 0], abs=0.5)
    assert controller.status().counters.get("mavlink_other_target", 0) >= 1


def test_a_locked_yaw_written_in_the_vehicle_frame_is_held_in_the_earth_frame(device, controller):
    _, client = device
    heading = [30.0]

    def vehicle():
        client.mav.autopilot_state_for_gimbal_device_send(0, 0, 0, mavq(0, 0, heading[0]), 0, 0, 0, 0, 0, NAN,
                                                          M.ESTIMATOR_ATTITUDE, M.MAV_LANDED_STATE_IN_AIR)
        time.sleep(0.05)
    for _ in range(5):
        vehicle()
    seq = controller.target_seq
    client.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE | M.GIMBAL_DEVICE_FLAGS_YAW_LOCK, mavq(0, -10, 0),
                                               NAN, NAN, NAN)           # straight ahead now, and locked there
    st = settle(controller, "locked ahead", each=vehicle, since=seq)
    assert math.degrees(st.theta[0]) == pytest.approx(0.0, abs=0.5)
    heading[0] = 60.0                                               # the vehicle turns 30 deg right
    st = settle(controller, "held against the turn", each=vehicle, done=lambda st: abs(math.degrees(st.theta[0]) - 30) < 0.5,
                new=False)
    assert math.degrees(st.theta[2]) == pytest.approx(10.0, abs=0.5)


def test_a_device_on_tcp_talks_to_a_ground_station_listening_for_it(controller):
    """`--mavlink tcp:HOST:PORT`: the device connects out to a TCP server (a ground station or an
    autopilot's MAVLink port): its heartbeat arrives and an attitude set over TCP is reached."""
    port = free_udp_port()                                    # (a free port number on 127.0.0.1)
    gcs = mavutil.mavlink_connection(f"tcpin:127.0.0.1:{port}", source_system=255, source_component=190)
    gimbal = MavlinkGimbal(controller, open_connection(f"tcp:127.0.0.1:{port}"))
    gimbal.start()
    try:
        deadline = time.monotonic() + TIMEOUT_S
        hb = None
        while hb is None and time.monotonic() < deadline:
            m = gcs.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 154:
                hb = m
        assert hb is not None and hb.type == M.MAV_TYPE_GIMBAL
        q = mavq(0, -20, 25)                                     # 20 deg down, 25 deg right
        send = lambda: gcs.mav.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, q, NAN, NAN, NAN)
        st = settle(controller, "pitch -20 yaw 25 over TCP", each=send, since=controller.target_seq)
        assert np.degrees(st.theta) == pytest.approx([-25, 0, 20], abs=0.5)
    finally:
        gimbal.close()
        gcs.close()


def test_a_device_on_a_serial_line(controller):
    """`--mavlink /dev/ttyX,115200`: the device on a serial line (a pty standing in for a USB
    telemetry radio or an autopilot's serial port): its heartbeat goes out, an attitude set comes
    in and is reached."""
    master, slave = os.openpty()

    class Line:                                              # the ground station's end of the line
        def write(self, data):
            os.write(master, data)

    gcs = M.MAVLink(Line(), srcSystem=255, srcComponent=190)
    gcs.robust_parsing = True
    gimbal = MavlinkGimbal(controller, open_connection(f"{os.ttyname(slave)},115200"))
    gimbal.start()
    try:
        deadline = time.monotonic() + TIMEOUT_S
        hb = None
        while hb is None and time.monotonic() < deadline:
            if select.select([master], [], [], 0.1)[0]:
                for m in gcs.parse_buffer(os.read(master, 4096)) or []:
                    if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 154:
                        hb = m
        assert hb is not None and hb.type == M.MAV_TYPE_GIMBAL
        q = mavq(0, -35, -15)                                    # 35 deg down, 15 deg left

        def send():                                          # (reading what the device sends, so the line never fills)
            while select.select([master], [], [], 0)[0]:
                os.read(master, 4096)
            gcs.gimbal_device_set_attitude_send(1, 154, LOCK_VEHICLE, q, NAN, NAN, NAN)
        st = settle(controller, "pitch -35 yaw -15 over a serial line", each=send, since=controller.target_seq)
        assert np.degrees(st.theta) == pytest.approx([15, 0, 35], abs=0.5)
    finally:
        gimbal.close()
        os.close(master)
        os.close(slave)


def until(controller, done, what: str, each=None):
    """The first Status of the rig satisfying done (streaming with each() meanwhile)."""
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        if each is not None:
            each()
        st = controller.status()
        if st.target_seq >= controller.target_seq and done(st):
            return st
        time.sleep(0.05)
    raise AssertionError(f"{what}: not within {TIMEOUT_S} s: {controller.status().to_dict()}")


def handled(client):
    """Return once the device has handled everything the client sent before (it answers in order)."""
    client.request(M.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION)
    assert client.ack(M.MAV_CMD_REQUEST_MESSAGE, "(sync)").result == M.MAV_RESULT_ACCEPTED


def pitchyaw(client, pitch_deg, yaw_deg, flags=0, device_id=0):
    rad = lambda v: math.radians(v) if math.isfinite(v) else NAN
    client.mav.gimbal_manager_set_pitchyaw_send(1, 154, flags, device_id, rad(pitch_deg), rad(yaw_deg), NAN, NAN)


def test_retract_and_neutral_act_without_angles(device, controller):
    """RETRACT / NEUTRAL with every angle and rate NaN (how ArduPilot and QGC send them) act, by
    the manager message and by the command."""
    _, client = device
    settle(controller, "pitch -30 yaw 20", each=lambda: pitchyaw(client, -30, 20))
    handled(client)
    seq = controller.target_seq
    pitchyaw(client, NAN, NAN, flags=M.GIMBAL_MANAGER_FLAGS_NEUTRAL)
    st = settle(controller, "NEUTRAL by GIMBAL_MANAGER_SET_PITCHYAW", done=lambda st: st.mode == "home", since=seq)
    assert np.degrees(st.theta) == pytest.approx([0, 0, 0], abs=0.5)
    client.mav.command_long_send(1, 154, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, NAN, NAN, NAN, NAN,
                                 M.GIMBAL_MANAGER_FLAGS_RETRACT, 0, 0)
    assert client.ack(M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, "RETRACT").result == M.MAV_RESULT_ACCEPTED
    until(controller, lambda st: st.mode == "retract" and not st.torque, "RETRACT by DO_GIMBAL_MANAGER_PITCHYAW")
    seq = controller.target_seq
    client.mav.gimbal_manager_set_attitude_send(1, 154, M.GIMBAL_MANAGER_FLAGS_NEUTRAL, 0, [NAN] * 4, NAN, NAN, NAN)
    st = settle(controller, "NEUTRAL by GIMBAL_MANAGER_SET_ATTITUDE", done=lambda st: st.mode == "home", since=seq)
    assert st.torque


def test_a_nan_angle_keeps_that_axis_demand(device, controller):
    """A yaw-only retarget mid-tilt keeps the pitch asked for (not the pitch the camera had on the
    way), and a NaN angle after a target from Python keeps that target's angle (not the clamped one)."""
    _, client = device
    settle(controller, "level", each=lambda: pitchyaw(client, 0, 0))
    handled(client)
    pitchyaw(client, -60, 0)
    pitchyaw(client, NAN, 30)                          # at once: the camera has hardly begun to tilt
    handled(client)
    st = settle(controller, "pitch -60 kept, yaw 30", new=False)
    assert euler_deg(fr.mav_from_rig(st.q))[1:] == pytest.approx([-60.0, 30.0], abs=0.5)

    controller.point(quat=fr.rig_from_mav(mavq(0, 70, 0)))      # 70 deg up: the pitch joint stops at 45 up
    settle(controller, "up into the stop", done=lambda st: st.clamped, new=False)
    pitchyaw(client, NAN, 20)
    handled(client)
    st = until(controller, lambda st: st.requested is not None, "the yaw-only target")
    assert euler_deg(fr.mav_from_rig(st.requested)) == pytest.approx([0.0, 70.0, 20.0], abs=0.01)


def test_configure_for_another_gimbal_device_changes_nothing(device):
    _, client = device

    def primary():
        client.request(M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS)
        client.ack(M.MAV_CMD_REQUEST_MESSAGE)
        m = client.wait(client.of_type("GIMBAL_MANAGER_STATUS"), "GIMBAL_MANAGER_STATUS")
        return m.primary_control_sysid, m.primary_control_compid

    configure = M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE
    client.mav.command_long_send(1, 154, configure, 0, 42, 1, -1, -1, 0, 0, 155)     # gimbal device 155's
    assert client.ack(configure, "device 155").result == M.MAV_RESULT_FAILED
    assert primary() == (0, 0)
    client.mav.command_long_send(1, 154, configure, 0, 42, 1, -1, -1, 0, 0, 154)     # ours, by its id
    assert client.ack(configure, "device 154").result == M.MAV_RESULT_ACCEPTED
    assert primary() == (42, 1)
    client.mav.command_long_send(1, 154, configure, 0, 0, 0, -1, -1, 0, 0, 0)        # all gimbals
    assert client.ack(configure, "all devices").result == M.MAV_RESULT_ACCEPTED
    assert primary() == (0, 0)


def test_an_angle_with_a_rate_on_the_other_axis_is_refused(device, controller):
    _, client = device
    settle(controller, "level", each=lambda: pitchyaw(client, 0, 0))
    handled(client)
    seq, before = controller.target_seq, controller.counters.snapshot()
    client.mav.command_long_send(1, 154, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, -10, NAN, NAN, 30, 0, 0, 0)
    assert client.ack(M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, "pitch angle, yaw rate").result == M.MAV_RESULT_FAILED
    client.mav.gimbal_manager_set_pitchyaw_send(1, 154, 0, 0, NAN, math.radians(30), math.radians(10), NAN)
    handled(client)
    assert controller.target_seq == seq
    after = controller.counters.snapshot()
    assert after.get("mavlink_unsupported", 0) - before.get("mavlink_unsupported", 0) == 2


def test_a_locked_yaw_in_the_vehicle_frame_is_reported_as_yaw_lock(device, controller):
    _, client = device
    for _ in range(3):
        client.mav.autopilot_state_for_gimbal_device_send(0, 0, 0, mavq(0, 0, 30), 0, 0, 0, 0, 0, NAN,
                                                          M.ESTIMATOR_ATTITUDE, M.MAV_LANDED_STATE_IN_AIR)
    flags = M.GIMBAL_MANAGER_FLAGS_ROLL_LOCK | M.GIMBAL_MANAGER_FLAGS_PITCH_LOCK | M.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME
    pitchyaw(client, -20, 10, flags=flags | M.GIMBAL_MANAGER_FLAGS_YAW_LOCK)
    for kind, msg_id in (("GIMBAL_DEVICE_ATTITUDE_STATUS", M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS),
                         ("GIMBAL_MANAGER_STATUS", M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS)):
        client.request(msg_id)
        client.ack(M.MAV_CMD_REQUEST_MESSAGE, kind)
        status = client.wait(client.of_type(kind), kind)            # (sent after the setpoint was handled)
        assert status.flags & M.GIMBAL_DEVICE_FLAGS_YAW_LOCK, kind
    pitchyaw(client, -20, 10, flags=flags)                           # yaw following the vehicle: no lock
    client.request(M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS)
    client.ack(M.MAV_CMD_REQUEST_MESSAGE)
    assert not client.wait(client.of_type("GIMBAL_MANAGER_STATUS"), "status").flags & M.GIMBAL_DEVICE_FLAGS_YAW_LOCK


def test_a_command_for_another_gimbal_device_is_answered_failed(device, controller):
    _, client = device
    handled(client)
    seq, before = controller.target_seq, controller.counters.snapshot().get("mavlink_other_target", 0)
    client.mav.command_long_send(1, 154, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, -20, 30, NAN, NAN, 0, 0, 155)
    assert client.ack(M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, "device 155").result == M.MAV_RESULT_FAILED
    assert controller.target_seq == seq
    assert controller.counters.snapshot().get("mavlink_other_target", 0) == before + 1


def test_delta_yaw_is_nan_once_the_vehicle_state_is_stale(device):
    _, client = device

    def vehicle():
        client.mav.autopilot_state_for_gimbal_device_send(0, 0, 0, mavq(0, 0, 40), 0, 0, 0, 0, 0, NAN,
                                                          M.ESTIMATOR_ATTITUDE, M.MAV_LANDED_STATE_IN_AIR)
        time.sleep(0.05)
    kind = "GIMBAL_DEVICE_ATTITUDE_STATUS"
    fresh = client.wait(client.of_type(kind, lambda m: not math.isnan(m.delta_yaw)), "delta_yaw", each=vehicle)
    assert math.degrees(fresh.delta_yaw) == pytest.approx(40.0, abs=0.01)
    stale = client.wait(client.of_type(kind, lambda m: math.isnan(m.delta_yaw)), "NaN delta_yaw (stale)")
    assert math.isnan(stale.delta_yaw_velocity) and not stale.flags & M.GIMBAL_DEVICE_FLAGS_ACCEPTS_YAW_IN_EARTH_FRAME
    again = client.wait(client.of_type(kind, lambda m: not math.isnan(m.delta_yaw)), "delta_yaw again", each=vehicle)
    assert math.degrees(again.delta_yaw) == pytest.approx(40.0, abs=0.01)


def test_manual_control_maps_the_stick_to_the_rigs_range_and_rate(device, controller):
    """GIMBAL_MANAGER_SET_MANUAL_CONTROL: -1..1 spans the camera gimbal's pitch -90..45 deg and yaw
    -180..180 deg (0 straight ahead), and for rates its joints' 240 deg/s limit."""
    _, client = device
    manual = client.mav.gimbal_manager_set_manual_control_send
    st = settle(controller, "pitch -0.5, yaw 0.25", each=lambda: manual(1, 154, 0, 0, -0.5, 0.25, NAN, NAN))
    assert euler_deg(fr.mav_from_rig(st.q))[1:] == pytest.approx([-45.0, 45.0], abs=0.5)
    st = settle(controller, "pitch 1 (NaN yaw kept)", each=lambda: manual(1, 154, 0, 0, 1.0, NAN, NAN, NAN))
    assert euler_deg(fr.mav_from_rig(st.q))[1:] == pytest.approx([45.0, 45.0], abs=0.5)
    st = until(controller, lambda st: st.mode == "rate", "a yaw rate of 0.5", each=lambda: manual(1, 154, 0, 0, NAN, NAN, 0.0, 0.5))
    assert np.degrees(st.rate) == pytest.approx([0.0, 0.0, -120.0], abs=1e-6)     # + right is - z on the rig
    settle(controller, "level", each=lambda: manual(1, 154, 0, 0, 0.0, 0.0, NAN, NAN))
    handled(client)
    seq, before = controller.target_seq, controller.counters.snapshot()
    manual(1, 154, 0, 0, 1.5, 0.0, NAN, NAN)                          # past the stick
    manual(1, 154, 0, 0, 0.5, NAN, NAN, 0.5)                          # an angle with a rate on the other axis
    manual(1, 154, 0, 7, 0.5, 0.5, NAN, NAN)                          # gimbal device 7's
    handled(client)
    assert controller.target_seq == seq
    grew = {k: controller.counters.snapshot().get(k, 0) - before.get(k, 0) for k in
            ("mavlink_malformed", "mavlink_unsupported", "mavlink_other_target")}
    assert grew == {"mavlink_malformed": 1, "mavlink_unsupported": 1, "mavlink_other_target": 1}
