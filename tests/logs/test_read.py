"""controller.logs: every log format read into the rig frame, and every bad input named clearly.

Frames and units are checked against the facts in ../shared/data/README.md, with scipy's
Rotation as the oracle for Euler angles. Sign convention used throughout: a NED/FRD attitude
with ZYX angles (yaw psi, pitch theta, roll phi) maps under R_rig = D R D, D = diag(1, -1, -1),
to rig ZYX angles (-psi, -theta, phi): yaw and pitch change sign, roll keeps it. So the ArduSub
heading of about -146 deg (214 deg in 0..360 form) is rig yaw +146 deg, and the tlog's pitch
"down to -48 deg" is rig pitch up to +48 deg.
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from controller.logs import AttitudeLog, LogError, detect_format, ned_to_enu, read_attitude_log

D = np.diag([1.0, -1.0, -1.0])


def rot(q_wxyz) -> Rotation:
    """scipy Rotation from w-first quaternions."""
    return Rotation.from_quat(np.asarray(q_wxyz)[..., [1, 2, 3, 0]])


def zyx_deg(q_wxyz) -> np.ndarray:
    """(N, 3) intrinsic ZYX angles (yaw, pitch, roll) in degrees, by scipy."""
    return rot(q_wxyz).as_euler("ZYX", degrees=True)


def check_invariants(log: AttitudeLog) -> None:
    """Properties every AttitudeLog must have."""
    assert log.t.dtype == np.float64 and log.q.dtype == np.float64
    assert log.t.shape == (len(log),) and log.q.shape == (len(log), 4)
    assert log.t[0] == 0.0
    assert np.all(np.diff(log.t) > 0), "time must be strictly increasing"
    assert np.all(np.isfinite(log.q))
    np.testing.assert_allclose(np.linalg.norm(log.q, axis=1), 1.0, atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", log.q[1:], log.q[:-1]) >= 0), "signs must be continuous"
    assert log.source_frame in ("NED/FRD", "ENU/FLU")
    assert log.notes and all(isinstance(n, str) and "\n" not in n for n in log.notes)


def max_step_deg(log: AttitudeLog) -> float:
    """Largest rotation between consecutive samples, degrees."""
    return float(np.max((rot(log.q[:-1]).inv() * rot(log.q[1:])).magnitude()) * 180 / np.pi)


def assert_log_error(path: Path, **kwargs) -> str:
    with pytest.raises(LogError) as info:
        read_attitude_log(path, **kwargs)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert str(path) in message, message
    assert "\n" not in message, message
    return message


# --- real logs, each read once per module --------------------------------------------------


@pytest.fixture(scope="module")
def ulog_sample(shared_logs) -> AttitudeLog:
    return read_attitude_log(shared_logs / "px4" / "pyulog_sample.ulg")


@pytest.fixture(scope="module")
def tlog(shared_logs) -> AttitudeLog:
    return read_attitude_log(shared_logs / "mavlink" / "ardusub_2023-04-18.tlog")


@pytest.fixture(scope="module")
def broad(shared_logs) -> AttitudeLog:
    return read_attitude_log(shared_logs / "csv" / "broad_01_slow_rotation.csv")


def test_ulog_sample_duration_rate_roll_and_frame(ulog_sample, shared_logs):
    log = ulog_sample
    check_invariants(log)
    assert log.format == "ulog" and log.source_frame == "NED/FRD" and log.dropped == 0
    assert log.duration == pytest.approx(69, abs=1)
    assert log.rate_hz == pytest.approx(94, abs=3)
    roll = zyx_deg(log.q)[:, 2]
    assert 20 < np.max(np.abs(roll)) < 24  # roll +-22 deg
    assert roll.min() < -18 and roll.max() > 18
    # angular rate up to ~190 deg/s, from the quaternion sequence itself
    step = (rot(log.q[:-1]).inv() * rot(log.q[1:])).magnitude() / np.diff(log.t)
    assert 150 < np.degrees(step).max() < 240


def test_ulog_frame_map_against_pyulog_and_scipy(ulog_sample, shared_logs):
    from pyulog import ULog

    data = ULog(str(shared_logs / "px4" / "pyulog_sample.ulg"), ["vehicle_attitude"]).data_list[0].data
    q_ned = np.stack([data[f"q[{i}]"] for i in range(4)], axis=-1)
    t_us = data["timestamp"]
    np.testing.assert_allclose(ulog_sample.t, (t_us - t_us[0]) * 1e-6, atol=1e-9)
    r_rig = D @ rot(q_ned).as_matrix() @ D
    np.testing.assert_allclose(rot(ulog_sample.q).as_matrix(), r_rig, atol=1e-6)
    ned, rig = zyx_deg(q_ned), zyx_deg(ulog_sample.q)
    np.testing.assert_allclose(rig[:, 2], ned[:, 2], atol=1e-4)  # roll kept
    np.testing.assert_allclose(rig[:, 1], -ned[:, 1], atol=1e-4)  # pitch negated
    np.testing.assert_allclose(rig[:, 0], -ned[:, 0], atol=1e-4)  # yaw negated (no wrap in this log)


def test_ulog_small_rate_and_reset_counter_note(shared_logs):
    log = read_attitude_log(shared_logs / "px4" / "pyulog_sample_log_small.ulg")
    check_invariants(log)
    assert log.duration == pytest.approx(6.5, abs=0.1)
    assert log.rate_hz == pytest.approx(200, abs=5)
    assert any("quat_reset_counter" in n for n in log.notes)


def test_ulog_quat_reset_counter_jump_is_noted_without_sign_jump(shared_logs, tmp_path):
    from pyulog import ULog

    ulog = ULog(str(shared_logs / "px4" / "pyulog_sample_log_small.ulg"))
    data = next(d for d in ulog.data_list if d.name == "vehicle_attitude").data
    counter = data["quat_reset_counter"].copy()
    counter[600:] += 1
    data["quat_reset_counter"] = counter
    t_reset = (data["timestamp"][600] - data["timestamp"][0]) * 1e-6
    path = tmp_path / "reset.ulg"
    ulog.write_ulog(str(path))
    log = read_attitude_log(path)
    check_invariants(log)
    note = next(n for n in log.notes if "quat_reset_counter changed 1 time" in n)
    assert f"t={t_reset:.3f} s" in note
    assert max_step_deg(log) < 2.0  # the reader adds no jump of its own


# --- ArduPilot DataFlash --------------------------------------------------------------------


def test_ardusub_bin_yaw_near_minus_146_ned(shared_logs):
    log = read_attitude_log(shared_logs / "ardupilot" / "ardusub_small.BIN")
    check_invariants(log)
    assert log.format == "dataflash" and log.source_frame == "NED/FRD"
    assert any("used XKQ" in n for n in log.notes)
    assert log.duration == pytest.approx(23.6, abs=0.2)
    assert log.rate_hz == pytest.approx(10, abs=0.5)
    yaw_rig = zyx_deg(log.q)[:, 0]
    # NED yaw about -146 deg (214 deg in 0..360 form) is rig yaw +146 deg under D R D.
    assert np.all(np.abs(yaw_rig - 146) < 4), (yaw_rig.min(), yaw_rig.max())


def test_pymavlink_bin_nkq1_agrees_with_att_within_a_few_degrees(shared_logs):
    from pymavlink import DFReader

    path = shared_logs / "ardupilot" / "pymavlink_test.BIN"
    log = read_attitude_log(path)
    check_invariants(log)
    assert any("used NKQ1" in n for n in log.notes)
    assert log.duration == pytest.approx(1.0, abs=0.1)
    reader = DFReader.DFReader_binary(str(path))
    att = []
    while (m := reader.recv_match(type="ATT")) is not None:
        att.append((m.TimeUS * 1e-6, m.Yaw, m.Pitch, m.Roll))
    att = np.array(att)
    assert att.shape[0] > 10
    r_att_rig = D @ Rotation.from_euler("ZYX", att[:, 1:], degrees=True).as_matrix() @ D
    # nearest log sample in time to each ATT record (the log's t starts at its first sample)
    t0 = att[0, 0]  # ATT and NKQ1 are interleaved within a few ms
    index = np.clip(np.searchsorted(log.t, att[:, 0] - t0), 0, len(log) - 1)
    diff = Rotation.from_matrix(r_att_rig).inv() * rot(log.q[index])
    assert np.degrees(diff.magnitude()).max() < 6.0


def _dataflash_bytes(records: list[tuple[str, str, str, tuple]]) -> bytes:
    """A minimal DataFlash binary: FMT records, then data. records: (name, format, columns, values)."""
    sizes = {"Q": 8, "c": 2, "C": 2, "f": 4, "B": 1}
    packs = {"Q": "Q", "c": "h", "C": "H", "f": "f", "B": "B"}
    out = bytearray()
    fmt_body = struct.pack("<BB4s16s64s", 128, 89, b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns")
    out += b"\xa3\x95\x80" + fmt_body
    types = {}
    for name, fmt, columns, _ in records:
        if name not in types:
            types[name] = 129 + len(types)
            length = 3 + sum(sizes[c] for c in fmt)
            out += b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", types[name], length, name.encode(),
                                                 fmt.encode(), columns.encode())
    for name, fmt, _, values in records:
        out += b"\xa3\x95" + bytes([types[name]]) + struct.pack("<" + "".join(packs[c] for c in fmt), *values)
    return bytes(out)


def test_dataflash_att_fallback_degrees_and_0_360_yaw(tmp_path):
    # ATT in centidegrees as ArduPilot stores it: roll 10, pitch 20 (nose up), yaw 350 deg (0..360 form)
    rows = [("ATT", "QccC", "TimeUS,Roll,Pitch,Yaw", (1_000_000 + 100_000 * i, 1000, 2000, 35000 + i))
            for i in range(20)]
    path = tmp_path / "att_only.bin"
    path.write_bytes(_dataflash_bytes(rows))
    log = read_attitude_log(path)
    check_invariants(log)
    assert any("used ATT" in n for n in log.notes)
    assert log.duration == pytest.approx(1.9)
    expected_ned = Rotation.from_euler("ZYX", [350.0, 20.0, 10.0], degrees=True).as_matrix()
    np.testing.assert_allclose(rot(log.q[0]).as_matrix(), D @ expected_ned @ D, atol=1e-9)
    yaw, pitch, roll = zyx_deg(log.q[0])
    assert (yaw, pitch, roll) == pytest.approx((10.0, -20.0, 10.0))  # NED yaw 350 = -10 -> rig +10


def test_a_text_dataflash_log_with_unreadable_fields_drops_those_samples(tmp_path):
    # a text log (.log) keeps its fields as text until read: a damaged one may hold no number there
    rows = [f"XKQ, {1_000_000 + 10_000 * i}, 0, {np.cos(0.01 * i):.9f}, 0, 0, {np.sin(0.01 * i):.9f}" for i in range(40)]
    rows[7] = rows[7].replace(", 0, 0,", ", abc, 0,", 1)           # Q2 not a number
    rows[20] = "XKQ, 1200000, nan, 1, 0, 0, 0"                       # the core field C (an integer) not one
    path = tmp_path / "damaged.log"
    path.write_text("FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns\n"
                    "FMT, 129, 31, XKQ, QBffff, TimeUS,C,Q1,Q2,Q3,Q4\n" + "\n".join(rows) + "\n")
    log = read_attitude_log(path)
    check_invariants(log)
    assert len(log) == 38 and log.dropped == 1           # the NaN Q2 dropped; the core-less one is no core's
    assert log.duration == pytest.approx(0.39)


def test_dataflash_without_attitude_is_an_error(tmp_path):
    rows = [("BARO", "Qf", "TimeUS,Alt", (1000 * i, 1.0)) for i in range(5)]
    path = tmp_path / "baro_only.bin"
    path.write_bytes(_dataflash_bytes(rows))
    assert "no attitude" in assert_log_error(path)


# --- MAVLink tlog ---------------------------------------------------------------------------


def test_tlog_attitude_duration_and_pitch_down_to_minus_48(tlog):
    check_invariants(tlog)
    assert tlog.format == "tlog" and tlog.source_frame == "NED/FRD"
    assert any("used ATTITUDE " in n for n in tlog.notes)
    assert tlog.duration == pytest.approx(313, abs=1)
    pitch_rig = zyx_deg(tlog.q)[:, 1]
    # NED pitch down to -48 deg (nose down) is rig pitch up to +48 deg
    assert 45 < pitch_rig.max() < 50
    assert tlog.dropped == 0


def test_tlog_keeps_each_increasing_time_once(tlog, shared_logs):
    from pymavlink import mavutil

    reader = mavutil.mavmmaplog(str(shared_logs / "mavlink" / "ardusub_2023-04-18.tlog"))
    boot_ms = []
    while (m := reader.recv_match(type="ATTITUDE")) is not None:
        boot_ms.append(m.time_boot_ms)
    boot_ms = np.array(boot_ms)
    kept = boot_ms[boot_ms > np.maximum.accumulate(np.concatenate(([-1], boot_ms[:-1])))]
    assert len(tlog) + tlog.non_increasing == boot_ms.size
    np.testing.assert_allclose(tlog.t, (kept - kept[0]) * 1e-3)
    assert (tlog.non_increasing > 0) == any("did not increase" in n for n in tlog.notes)


def _tlog_bytes(messages: list[tuple[int, object]], sysid: int = 1) -> bytes:
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = bytearray()
    for wall_us, msg in messages:
        out += struct.pack(">Q", wall_us) + msg.pack(mav)
    return bytes(out)


def test_tlog_prefers_quaternion_drops_duplicates_and_reboots(tmp_path):
    from pymavlink.dialects.v20 import common as mavlink

    q_ned = Rotation.from_euler("ZYX", [30.0, -10.0, 5.0], degrees=True).as_quat()[[3, 0, 1, 2]]
    boot_ms = [1000, 1100, 1200, 1200, 1300, 50, 150, 1400]  # a duplicate, then a reboot
    messages = []
    for i, ms in enumerate(boot_ms):
        wall = 1_700_000_000_000_000 + 100_000 * i
        messages.append((wall, mavlink.MAVLink_attitude_quaternion_message(ms, *q_ned, 0, 0, 0, [0, 0, 0, 0])))
        messages.append((wall, mavlink.MAVLink_attitude_message(ms, 0.0, 0.0, 0.0, 0, 0, 0)))
    path = tmp_path / "synthetic.tlog"
    path.write_bytes(_tlog_bytes(messages))
    log = read_attitude_log(path)
    check_invariants(log)
    assert any("used ATTITUDE_QUATERNION" in n for n in log.notes)
    assert log.non_increasing == 3
    assert any("did not increase" in n and "reboot" in n for n in log.notes)
    np.testing.assert_allclose(log.t, [0.0, 0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(rot(log.q[0]).as_matrix(), D @ rot(q_ned).as_matrix() @ D, atol=1e-6)


def test_tlog_without_attitude_is_an_error(tmp_path):
    from pymavlink.dialects.v20 import common as mavlink

    beat = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3)
    path = tmp_path / "heartbeats.tlog"
    path.write_bytes(_tlog_bytes([(1_700_000_000_000_000 + i * 1000, beat) for i in range(5)]))
    assert "no attitude" in assert_log_error(path)


# --- ROS bags -------------------------------------------------------------------------------


def test_ros1_bag_imu_yaw_crosses_180_without_a_jump(shared_logs):
    from rosbags.highlevel import AnyReader

    path = shared_logs / "ros1" / "robot_localization_test2.bag"
    log = read_attitude_log(path)
    check_invariants(log)
    assert log.format == "rosbag" and log.source_frame == "ENU/FLU"
    assert any("/imu/data" in n for n in log.notes)
    assert log.duration == pytest.approx(61, abs=0.5)
    assert log.rate_hz == pytest.approx(50, abs=1)
    yaw = zyx_deg(log.q)[:, 0]
    assert yaw.max() > 170 and yaw.min() < -170  # crosses +-180 deg ...
    assert max_step_deg(log) < 5.0  # ... while the attitude itself moves smoothly
    with AnyReader([path]) as reader:
        conn = [c for c in reader.connections if c.topic == "/imu/data"]
        _, _, raw = next(iter(reader.messages(connections=conn)))
        o = reader.deserialize(raw, conn[0].msgtype).orientation
    # ROS order is x, y, z, w, which is scipy's default order: no frame change for ENU
    np.testing.assert_allclose(rot(log.q[0]).as_matrix(), Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix(),
                               atol=1e-9)


def _imu_bag(path: Path, topics: dict[str, list[tuple[float, tuple, float]]], ros2: bool = True, extra=None) -> None:
    """Write a bag; topics: name -> [(t_s, (x, y, z, w), covariance0), ...]."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    Imu = store.types["sensor_msgs/msg/Imu"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    Quaternion = store.types["geometry_msgs/msg/Quaternion"]
    Vector3 = store.types["geometry_msgs/msg/Vector3"]
    if ros2:
        from rosbags.rosbag2 import Writer

        writer, serialize = Writer(path, version=9), store.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer

        writer, serialize = Writer(path), store.serialize_ros1
    with writer:
        for topic, samples in topics.items():
            conn = writer.add_connection(topic, Imu.__msgtype__, typestore=store)
            for t_s, (x, y, z, w), cov0 in samples:
                ns = int(round(t_s * 1e9))
                header = (Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="imu") if ros2 else
                          Header(seq=0, stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="imu"))
                cov = np.zeros(9)
                cov[0] = cov0
                msg = Imu(header=header, orientation=Quaternion(x=x, y=y, z=z, w=w), orientation_covariance=cov,
                          angular_velocity=Vector3(x=0.0, y=0.0, z=0.0), angular_velocity_covariance=np.zeros(9),
                          linear_acceleration=Vector3(x=0.0, y=0.0, z=0.0), linear_acceleration_covariance=np.zeros(9))
                writer.write(conn, ns, serialize(msg, Imu.__msgtype__))
        if extra:
            extra(writer, store)


def test_ros2_bag_topic_choice_and_missing_orientation(tmp_path):
    q_xyzw = Rotation.from_euler("ZYX", [170.0, 5.0, -3.0], degrees=True).as_quat()
    good = [(100.0 + 0.02 * i, tuple(q_xyzw), 0.01) for i in range(10)]
    flagged = list(good)
    flagged[3] = (flagged[3][0], tuple(q_xyzw), -1.0)  # "no orientation"
    flagged[5] = (flagged[5][0], (0.0, 0.0, 0.0, 0.0), 0.0)  # driver sending zeros
    bag = tmp_path / "bag2"
    _imu_bag(bag, {"/robot/imu/data": flagged, "/camera/imu": good[:4]})
    assert detect_format(bag) == "rosbag"
    log = read_attitude_log(bag)
    check_invariants(log)
    assert len(log) == 8 and log.dropped == 2
    assert any("/robot/imu/data" in n and "named like imu/data" in n for n in log.notes)
    assert log.t[-1] == pytest.approx(0.18)
    np.testing.assert_allclose(rot(log.q).as_matrix(), np.broadcast_to(Rotation.from_quat(q_xyzw).as_matrix(),
                                                                       (8, 3, 3)), atol=1e-9)
    other = read_attitude_log(bag, topic="/camera/imu")
    assert len(other) == 4 and other.dropped == 0
    assert "not a sensor_msgs/msg/Imu topic" in assert_log_error(bag, topic="/nope")


def test_ros1_bag_without_imu_is_an_error(tmp_path):
    def odom(writer, store):
        String = store.types["std_msgs/msg/String"]
        conn = writer.add_connection("/chatter", String.__msgtype__, typestore=store)
        writer.write(conn, 1, store.serialize_ros1(String(data="hi"), String.__msgtype__))

    path = tmp_path / "no_imu.bag"
    _imu_bag(path, {}, ros2=False, extra=odom)
    message = assert_log_error(path)
    assert "no attitude" in message and "/chatter" in message


# --- CSV ------------------------------------------------------------------------------------


def test_broad_csv_pitch_to_88_and_gaps(broad):
    check_invariants(broad)
    assert broad.format == "csv" and broad.source_frame == "ENU/FLU" and broad.dropped == 0
    assert broad.duration == pytest.approx(199, abs=1)
    dt = np.diff(broad.t)
    assert 1 / np.median(dt) == pytest.approx(285.7, abs=1)
    assert dt.max() > 10 * np.median(dt)  # gaps where capture was lost
    pitch = zyx_deg(broad.q)[:, 1]
    assert pitch.max() > 85 and pitch.min() < -85  # pitch to +-88 deg


def test_euroc_csv_145_s_at_20_hz_with_ns_time(shared_logs):
    log = read_attitude_log(shared_logs / "csv" / "euroc_V1_01_easy.csv")
    check_invariants(log)
    assert log.source_frame == "ENU/FLU"
    assert log.duration == pytest.approx(145, abs=1)
    assert log.rate_hz == pytest.approx(20, abs=0.2)
    assert any("time unit ns" in n for n in log.notes)
    assert any("not used" in n and "px" in n for n in log.notes)


def _random_quats(n: int, seed: int = 1) -> np.ndarray:
    """(n, 4) w-first, a smooth random walk."""
    rotvec = np.cumsum(np.random.default_rng(seed).normal(scale=0.05, size=(n, 3)), axis=0)
    return Rotation.from_rotvec(rotvec).as_quat()[:, [3, 0, 1, 2]]


def test_csv_uzh_fpv_w_last_space_separated(tmp_path):
    q = _random_quats(30)
    lines = ["# timestamp(s) tx ty tz qx qy qz qw"] + [
        f"{1500000000.0 + 0.005 * i:.6f} 1 2 3 {q[i, 1]:.9f} {q[i, 2]:.9f} {q[i, 3]:.9f} {q[i, 0]:.9f}"
        for i in range(30)]
    path = tmp_path / "uzh.txt"
    path.write_text("\n".join(lines) + "\n")
    log = read_attitude_log(path)
    check_invariants(log)
    assert any("whitespace-separated" in n for n in log.notes)
    assert any("time unit s (from the header)" in n for n in log.notes)
    np.testing.assert_allclose(log.t, 0.005 * np.arange(30), atol=1e-6)
    np.testing.assert_allclose(rot(log.q).as_matrix(), rot(q).as_matrix(), atol=1e-7)


def test_csv_euroc_asl_header_and_ned_frame(tmp_path):
    q = _random_quats(12, seed=2)
    header = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"
    rows = [f"{1403636579758555392 + 5_000_000 * i},0,0,0,{q[i, 0]},{q[i, 1]},{q[i, 2]},{q[i, 3]}" for i in range(12)]
    path = tmp_path / "asl.csv"
    path.write_text("\n".join([header, *rows]) + "\n")
    enu = read_attitude_log(path)
    np.testing.assert_allclose(enu.t, 0.005 * np.arange(12), atol=1e-12)  # exact ns arithmetic
    np.testing.assert_allclose(rot(enu.q).as_matrix(), rot(q).as_matrix(), atol=1e-12)
    ned = read_attitude_log(path, frame="ned")
    check_invariants(ned)
    assert ned.source_frame == "NED/FRD"
    np.testing.assert_allclose(rot(ned.q).as_matrix(), D @ rot(q).as_matrix() @ D, atol=1e-12)


def test_csv_columns_override_and_time_unit_guessed_from_spacing(tmp_path):
    q = _random_quats(20, seed=3)
    rows = [f"{20 * i};{q[i, 1]};{q[i, 2]};{q[i, 3]};{q[i, 0]};x" for i in range(20)]  # ms ticks, w in column 4
    path = tmp_path / "custom.csv"
    path.write_text("\n".join(["clock;a;b;c;d;label", *rows]) + "\n")
    assert "cannot map" in assert_log_error(path)
    log = read_attitude_log(path, columns="clock,d,a,b,c")
    check_invariants(log)
    assert any("ms (guessed" in n for n in log.notes)
    np.testing.assert_allclose(log.t, 0.02 * np.arange(20))
    np.testing.assert_allclose(rot(log.q).as_matrix(), rot(q).as_matrix(), atol=1e-12)
    mapped = read_attitude_log(path, columns={"t": "clock", "qw": 4, "qx": "a", "qy": "b", "qz": "c", "unit": "us"})
    np.testing.assert_allclose(mapped.t, 2e-5 * np.arange(20))
    assert "not in the header" in assert_log_error(path, columns="clock,w,a,b,c")
    # (one column in several roles once planned the time column as all four quaternion components)
    assert "several roles (qx, qz)" in assert_log_error(path, columns="clock,d,a,b,a")


def test_csv_drops_nan_and_zero_normalises_and_makes_signs_continuous(tmp_path):
    q = _random_quats(10, seed=4)
    scaled = q * np.array([2.0, 2.0, 2.0, 2.0])[None, :]
    scaled[1::2] *= -1  # alternate signs, as some estimators write
    rows = [f"{0.01 * i},{','.join(str(v) for v in scaled[i])}" for i in range(10)]
    rows[3] = "0.03,nan,nan,nan,nan"
    rows[6] = "0.06,0,0,0,0"
    rows.insert(8, "0.07,,,,")  # an empty row at a repeated time: dropped as missing
    path = tmp_path / "t_q.csv"
    path.write_text("\n".join(["t,qw,qx,qy,qz", *rows]) + "\n")
    log = read_attitude_log(path)
    check_invariants(log)
    assert log.dropped == 3 and len(log) == 8
    assert any("dropped 3" in n and "line 5" in n for n in log.notes)
    keep = [0, 1, 2, 4, 5, 7, 8, 9]
    np.testing.assert_allclose(rot(log.q).as_matrix(), rot(q[keep]).as_matrix(), atol=1e-12)


def test_csv_short_last_line_needs_allow_truncated(tmp_path):
    path = tmp_path / "cut.csv"
    path.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n0.1,1,0,0,0\n0.2,1,0")
    assert "last line is short" in assert_log_error(path)
    log = read_attitude_log(path, allow_truncated=True)
    assert len(log) == 2 and any("short last line" in n for n in log.notes)


# --- bad inputs -----------------------------------------------------------------------------


def test_missing_file(tmp_path):
    assert "not found" in assert_log_error(tmp_path / "nowhere.ulg")
    assert "not found" in assert_log_error(tmp_path / "nowhere.csv", format="csv")


def test_truncated_ulog(shared_logs, tmp_path):
    data = (shared_logs / "px4" / "pyulog_sample.ulg").read_bytes()
    for size in (10, 5000, 1_000_001):
        path = tmp_path / f"cut_{size}.ulg"
        path.write_bytes(data[:size])
        message = assert_log_error(path)
        assert "ULog" in message
    partial = read_attitude_log(tmp_path / "cut_1000001.ulg", allow_truncated=True)
    check_invariants(partial)
    assert 0 < partial.duration < 69 and any("truncated" in n for n in partial.notes)


def test_random_bytes_as_ulog(tmp_path):
    path = tmp_path / "random.ulg"
    path.write_bytes(np.random.default_rng(7).bytes(4096))
    assert "not a ULog" in assert_log_error(path)
    assert "not a ULog" in assert_log_error(path, format="ulog")
    other = tmp_path / "random.dat"
    other.write_bytes(np.random.default_rng(8).bytes(4096))
    assert_log_error(other)
    for fmt in ("dataflash", "tlog", "rosbag", "csv"):
        assert_log_error(other, format=fmt)


def test_csv_unknown_columns(tmp_path):
    path = tmp_path / "unknown.csv"
    path.write_text("time,roll,pitch,yaw\n0,1,2,3\n")
    message = assert_log_error(path)
    assert "line 1" in message and "qw" in message and "roll" in message


def test_only_nan_quaternions(tmp_path):
    path = tmp_path / "nan.csv"
    path.write_text("t,qw,qx,qy,qz\n0,nan,nan,nan,nan\n0.1,NaN,0,0,1\n")
    assert "no valid quaternion" in assert_log_error(path)


def test_zero_quaternions(tmp_path):
    path = tmp_path / "zero.csv"
    path.write_text("t,qw,qx,qy,qz\n0,0,0,0,0\n0.1,0,0,0,0\n")
    assert "no valid quaternion" in assert_log_error(path)


def test_empty_file_and_bad_arguments(tmp_path):
    empty = tmp_path / "empty.ulg"
    empty.write_bytes(b"")
    assert "empty" in assert_log_error(empty)
    path = tmp_path / "ok.csv"
    path.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n")
    assert "unknown format" in assert_log_error(path, format="px4")
    assert "unknown frame" in assert_log_error(path, frame="nwu")
    assert "ROS bags only" in assert_log_error(path, topic="/imu")
    bad = tmp_path / "bad.csv"
    bad.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n0.1,one,0,0,0\n")
    message = assert_log_error(bad)
    assert "line 3" in message and "not a number" in message


# --- format detection, frames, yaw origin ---------------------------------------------------


@pytest.mark.parametrize("name, fmt", [
    ("px4/pyulog_sample.ulg", "ulog"), ("ardupilot/ardusub_small.BIN", "dataflash"),
    ("mavlink/ardusub_2023-04-18.tlog", "tlog"), ("ros1/robot_localization_test2.bag", "rosbag"),
    ("csv/euroc_V1_01_easy.csv", "csv")])
def test_detect_format_by_magic_bytes(shared_logs, tmp_path, name, fmt):
    renamed = tmp_path / "log_without_extension"
    renamed.write_bytes((shared_logs / name).read_bytes()[:65536])
    assert detect_format(shared_logs / name) == fmt
    assert detect_format(renamed) == fmt


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda v: np.linalg.norm(v) > 0.1))
def test_ned_to_enu_is_d_r_d(values):
    q = np.asarray(values) / np.linalg.norm(values)
    np.testing.assert_allclose(rot(ned_to_enu(q)).as_matrix(), D @ rot(q).as_matrix() @ D, atol=1e-12)


def test_yaw_origin_first_zeroes_first_yaw_and_keeps_relative_motion(broad, ulog_sample):
    for log in (broad, ulog_sample):
        shifted = log.yaw_origin("first")
        check_invariants(shifted)
        before, after = zyx_deg(log.q[:200]), zyx_deg(shifted.q[:200])
        assert after[0, 0] == pytest.approx(0.0, abs=1e-6)
        # a pure turn about base z: tilt (body z seen in the base frame) is unchanged ...
        np.testing.assert_allclose(rot(shifted.q).apply([0, 0, 1])[:, 2], rot(log.q).apply([0, 0, 1])[:, 2],
                                   atol=1e-9)
        # ... and so is the rotation between any two samples in body terms
        rel = lambda q: (rot(q[0]).inv() * rot(q)).as_matrix()  # noqa: E731
        np.testing.assert_allclose(rel(shifted.q[:200]), rel(log.q[:200]), atol=1e-9)
        # away from the lock the yaw of every sample moves by the same amount (mod 360)
        level = np.abs(before[:, 1]) < 60
        shift = np.exp(1j * np.radians(after[level, 0] - before[level, 0]))
        np.testing.assert_allclose(shift, shift[0], atol=1e-6)
        assert np.angle(shift[0], deg=True) == pytest.approx(-before[0, 0], abs=1e-6)
        assert log.yaw_origin("absolute") is log
    with pytest.raises(ValueError):
        broad.yaw_origin("north")
