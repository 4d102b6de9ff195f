"""controller.logs on the logs users really have: cut off by a writer that died, bit-flipped, under
the wrong name, and the CSV tables people write by hand. Every damaged case is made here (seeded),
from the shared real logs or from scratch, in tmp_path.

The rules: the complete data before a cut is read (when allowed) and the user is told what happened
in one line; bad input is one LogError line naming the file and where; a damaged value never
becomes an attitude.
"""
from __future__ import annotations

import random
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest

from controller.logs import LogError, read_attitude_log

ROS1_BAG = "ros1/robot_localization_test2.bag"


def log_error(path: Path, **kwargs) -> str:
    """The one-line LogError that reading `path` gives, checked to name the file."""
    with pytest.raises(LogError) as info:
        read_attitude_log(path, **kwargs)
    message = str(info.value)
    assert str(path) in message and "\n" not in message, message
    return message


def copy_of(shared_logs: Path, name: str, tmp_path: Path, as_name: str | None = None, data: bytes | None = None) -> Path:
    out = tmp_path / (as_name or Path(name).name)
    out.write_bytes((shared_logs / name).read_bytes() if data is None else data)
    return out


# --- ROS 1 bags: the recorder died, the file was cut, or renamed ------------------------------


@pytest.fixture(scope="module")
def ros1_full(shared_logs):
    return read_attitude_log(shared_logs / ROS1_BAG)


def test_a_ros1_bag_cut_at_random_offsets_reads_the_messages_before_the_cut(shared_logs, tmp_path, ros1_full):
    data = (shared_logs / ROS1_BAG).read_bytes()
    rng = random.Random(7)
    for cut in sorted(rng.randrange(len(data) // 3, len(data) - 1000) for _ in range(3)):
        path = copy_of(shared_logs, ROS1_BAG, tmp_path, f"cut_{cut}.bag", data[:cut])
        message = log_error(path)
        assert "cut off" in message and "--allow-truncated" in message and "byte " in message, message
        log = read_attitude_log(path, allow_truncated=True)
        assert 0 < len(log) <= len(ros1_full)  # (a cut in the index at the end loses no message)
        assert any("cut off" in n for n in log.notes)
        # the complete messages before the cut, exactly as the whole bag gives them
        np.testing.assert_array_equal(log.t, ros1_full.t[: len(log)])
        np.testing.assert_allclose(log.q, ros1_full.q[: len(log)], atol=1e-15)


def test_a_ros1_bag_cut_before_any_imu_message_is_one_line_naming_the_offset(shared_logs, tmp_path):
    data = (shared_logs / ROS1_BAG).read_bytes()
    path = copy_of(shared_logs, ROS1_BAG, tmp_path, "stub.bag", data[:6000])
    for allow in (False, True):
        message = log_error(path, allow_truncated=allow)
        assert "byte " in message and "before any sensor_msgs/msg/Imu message" in message, message


def test_a_ros1_bag_without_its_index_is_read_in_file_order(shared_logs, tmp_path, ros1_full):
    data = bytearray((shared_logs / ROS1_BAG).read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = bytes(8)  # as `rosbag record` leaves it until it closes the bag
    path = copy_of(shared_logs, ROS1_BAG, tmp_path, "unindexed.bag", bytes(data))
    message = log_error(path)
    assert "without an index" in message and "--allow-truncated" in message, message
    log = read_attitude_log(path, allow_truncated=True)
    np.testing.assert_array_equal(log.t, ros1_full.t)
    np.testing.assert_allclose(log.q, ros1_full.q, atol=1e-15)


def test_a_ros1_bag_under_another_name_is_read(shared_logs, tmp_path, ros1_full):
    for name in ("imu_run.csv", "imu_run"):
        log = read_attitude_log(copy_of(shared_logs, ROS1_BAG, tmp_path, name))
        assert log.format == "rosbag"
        np.testing.assert_array_equal(log.t, ros1_full.t)
        np.testing.assert_allclose(log.q, ros1_full.q, atol=1e-15)


def _record(fields: dict[str, bytes], data: bytes) -> bytes:
    header = b"".join(struct.pack("<I", len(k) + 1 + len(v)) + k.encode() + b"=" + v for k, v in fields.items())
    return struct.pack("<I", len(header)) + header + struct.pack("<I", len(data)) + data


def _active_bag(quats_xyzw: np.ndarray, cut_last: int = 0) -> bytes:
    """A ROS 1 bag as a recorder that was killed leaves it: no index, and its open chunk's header
    still holds the placeholder size 0, its records written after it one by one."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    Time = types["builtin_interfaces/msg/Time"]
    vec = types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    out = bytearray(b"#ROSBAG V2.0\n")
    out += _record({"op": b"\x03", "index_pos": bytes(8), "conn_count": bytes(4), "chunk_count": bytes(4)}, b" " * 64)
    out += _record({"op": b"\x05", "compression": b"none", "size": bytes(4)}, b"")
    details = _record({"topic": b"/imu/data", "type": b"sensor_msgs/Imu", "md5sum": b"6a62c6daae103f4ff57a132d6f95cec2",
                       "message_definition": b"(omitted)"}, b"")[4:-4]
    out += _record({"op": b"\x07", "conn": struct.pack("<I", 0), "topic": b"/imu/data"}, details)
    for i, (x, y, z, w) in enumerate(quats_xyzw):
        stamp = Time(sec=100 + i // 50, nanosec=(i % 50) * 20_000_000)
        msg = types["sensor_msgs/msg/Imu"](
            header=types["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id="imu"),
            orientation=types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
            orientation_covariance=np.zeros(9), angular_velocity=vec, angular_velocity_covariance=np.zeros(9),
            linear_acceleration=vec, linear_acceleration_covariance=np.zeros(9))
        raw = bytes(store.serialize_ros1(msg, "sensor_msgs/msg/Imu"))
        out += _record({"op": b"\x02", "conn": struct.pack("<I", 0),
                        "time": struct.pack("<II", stamp.sec, stamp.nanosec)}, raw)
    return bytes(out[: len(out) - cut_last])


def test_a_bag_left_by_a_killed_recorder_is_read_up_to_its_last_complete_message(tmp_path):
    rng = np.random.default_rng(3)
    q = rng.normal(size=(40, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    path = tmp_path / "run.bag.active"
    path.write_bytes(_active_bag(q, cut_last=17))  # the last message half written
    message = log_error(path)
    assert "cut off" in message and "--allow-truncated" in message and "39 complete /imu/data" in message, message
    log = read_attitude_log(path, allow_truncated=True)
    assert len(log) == 39 and log.format == "rosbag"
    np.testing.assert_allclose(log.t, np.arange(39) * 0.02, atol=1e-9)
    w_first = q[:39][:, [3, 0, 1, 2]]
    dots = np.abs(np.einsum("ij,ij->i", log.q, w_first))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)


# --- damaged values in binary logs ---------------------------------------------------------


def test_one_damaged_dataflash_timestamp_does_not_hide_the_rest_of_the_log(shared_logs, tmp_path):
    name = "ardupilot/ardusub_small.BIN"
    full = read_attitude_log(shared_logs / name)
    data = bytearray((shared_logs / name).read_bytes())
    header = b"\xa3\x95" + bytes([84])  # XKQ: TimeUS (uint64), C, Q1..Q4: 28 bytes
    starts = [i for i in range(len(data) - 30) if data[i : i + 3] == header and data[i + 28 : i + 30] == b"\xa3\x95"]
    at = starts[10] + 3 + 6  # a high byte of the 11th XKQ's TimeUS: one flipped bit: 2**50 us, 35 years later
    data[at] ^= 0x04
    path = copy_of(shared_logs, name, tmp_path, "flipped.BIN", bytes(data))
    log = read_attitude_log(path)
    assert len(log) == len(full) - 1
    assert log.duration == pytest.approx(full.duration, abs=1e-9)
    assert any("damaged timestamp" in n and "XKQ message 10" in n for n in log.notes), log.notes


def test_a_lone_time_far_ahead_is_dropped_but_a_reboot_still_keeps_the_first_run(tmp_path):
    path = tmp_path / "spike.csv"
    times = [0.0, 0.1, 0.2, 9e5, 0.4, 0.5, 0.6]
    path.write_text("t,qw,qx,qy,qz\n" + "".join(f"{t},1,0,0,0\n" for t in times))
    log = read_attitude_log(path)
    np.testing.assert_allclose(log.t, [0.0, 0.1, 0.2, 0.4, 0.5, 0.6])
    assert log.non_increasing == 1
    reboot = tmp_path / "reboot.csv"
    reboot.write_text("t,qw,qx,qy,qz\n" + "".join(f"{t},1,0,0,0\n" for t in [10, 11, 12, 0.5, 1.5, 13]))
    np.testing.assert_allclose(read_attitude_log(reboot).t, [0, 1, 2, 3])


def test_a_quaternion_with_a_damaged_exponent_is_dropped_not_turned_into_an_attitude(tmp_path):
    path = tmp_path / "flipped.csv"
    rows = ["0,1,0,0,0", "0.1,0.99,0.1,0,0", "0.2,0.99,0.1,3.4e38,0", "0.3,1e308,1e308,0,0", "0.4,0.99,0.1,0,0"]
    path.write_text("t,qw,qx,qy,qz\n" + "\n".join(rows) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # (an overflow warning reached the user's terminal)
        log = read_attitude_log(path)
    np.testing.assert_allclose(log.t, [0.0, 0.1, 0.4])
    assert log.dropped == 2
    assert any("norm far from" in n and "line 4" in n for n in log.notes), log.notes
    # a consistent scale is not damage: quaternions written x2 throughout are normalised
    scaled = tmp_path / "scaled.csv"
    scaled.write_text("t,qw,qx,qy,qz\n0,2,0,0,0\n0.1,1.98,0.2,0,0\n")
    assert len(read_attitude_log(scaled)) == 2


# --- a log under another format's name -----------------------------------------------------


def test_a_tlog_named_csv_is_read_as_the_tlog_it_is(shared_logs, tmp_path):
    name = "mavlink/ardusub_2023-04-18.tlog"
    log = read_attitude_log(copy_of(shared_logs, name, tmp_path, "flight.csv"))
    full = read_attitude_log(shared_logs / name)
    assert log.format == "tlog" and len(log) == len(full)
    assert any("by its content" in n for n in log.notes)


# --- CSV as people write it ----------------------------------------------------------------


def test_a_csv_cut_in_its_last_line_is_not_read_with_a_number_cut_short(shared_logs, tmp_path):
    name = "csv/euroc_V1_01_easy.csv"
    data = (shared_logs / name).read_bytes()
    lines = data.splitlines(keepends=True)
    rng = random.Random(11)
    for _ in range(3):
        k = rng.randrange(5, len(lines) - 1)
        cut_in = len(b",".join(lines[k].split(b",")[:9])) + 3  # 2 characters into the 10th of 17 fields
        cut = sum(len(x) for x in lines[:k]) + cut_in
        path = copy_of(shared_logs, name, tmp_path, f"cut_{cut}.csv", data[:cut])
        message = log_error(path)
        assert f"line {k + 1}: last line is cut off" in message and "--allow-truncated" in message, message
        log = read_attitude_log(path, allow_truncated=True)
        assert len(log) == k - 1  # lines 2..k: the header is line 1
        assert any(f"last line {k + 1}" in n for n in log.notes), log.notes


def test_comment_lines_above_the_header_are_skipped(tmp_path):
    path = tmp_path / "commented.csv"
    path.write_text("# exported by mocap 2.1\n# subject: gimbal\nt,qw,qx,qy,qz\n0,1,0,0,0\n0.1,1,0,0,0\n")
    log = read_attitude_log(path)
    assert len(log) == 2 and any("skipped 2 comment line(s)" in n for n in log.notes)
    # (EuRoC's header itself starts with '#')
    euroc = tmp_path / "euroc.csv"
    euroc.write_text("#timestamp [ns],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n0,1,0,0,0\n5000000,1,0,0,0\n")
    assert read_attitude_log(euroc).duration == pytest.approx(0.005)


def test_quoted_cells_are_read(tmp_path):
    quoted = tmp_path / "quoted.csv"
    quoted.write_text('"t","qw","qx","qy","qz"\r\n"0","1","0","0","0"\r\n"0.5","1","0","0","0"\r\n')
    assert read_attitude_log(quoted).duration == pytest.approx(0.5)


def test_a_row_of_units_under_the_header_is_read_as_units(tmp_path):
    units = tmp_path / "units.csv"
    units.write_text("time,qw,qx,qy,qz\n[ms],[-],[-],[-],[-]\n0,1,0,0,0\n20,1,0,0,0\n40,1,0,0,0\n")
    log = read_attitude_log(units)
    np.testing.assert_allclose(log.t, [0.0, 0.02, 0.04])
    assert any("row of units" in n for n in log.notes)


def test_a_damaged_cell_that_python_float_would_accept_is_refused(tmp_path):
    path = tmp_path / "underscore.csv"
    path.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n0.1,1_0,0,0,0\n")  # float("1_0") == 10.0
    message = log_error(path)
    assert "line 3" in message and "not a number" in message, message


def test_a_dataflash_log_cut_mid_message_or_with_damaged_bytes_says_so(shared_logs, tmp_path):
    name = "ardupilot/ardusub_small.BIN"
    data = (shared_logs / name).read_bytes()
    full = read_attitude_log(shared_logs / name)
    assert not any("ends inside" in n or "damaged bytes" in n for n in full.notes)
    rng = random.Random(5)
    cut = rng.randrange(len(data) // 4, len(data) * 3 // 4)
    while data[cut - 2 : cut] == b"\xa3\x95" or data[cut : cut + 2] == b"\xa3\x95":
        cut += 1  # (inside a message, not on its boundary)
    log = read_attitude_log(copy_of(shared_logs, name, tmp_path, "cut.BIN", data[:cut]))
    assert 0 < len(log) < len(full)
    np.testing.assert_array_equal(log.t, full.t[: len(log)])
    assert any("ends inside a message" in n and "byte " in n for n in log.notes), log.notes
    damaged = bytearray(data)
    at = len(data) // 2
    damaged[at : at + 40] = bytes(rng.randrange(256) for _ in range(40))
    log = read_attitude_log(copy_of(shared_logs, name, tmp_path, "damaged.BIN", bytes(damaged)))
    assert any("damaged bytes" in n for n in log.notes), log.notes


def _ros2_bag(folder: Path, n: int = 10) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    vec = types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    with Writer(folder, version=8) as writer:
        conn = writer.add_connection("/imu/data", "sensor_msgs/msg/Imu", typestore=store)
        for i in range(n):
            msg = types["sensor_msgs/msg/Imu"](
                header=types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=5, nanosec=i * 10_000_000),
                                                    frame_id="imu"),
                orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(i / 20), w=np.cos(i / 20)),
                orientation_covariance=np.zeros(9), angular_velocity=vec, angular_velocity_covariance=np.zeros(9),
                linear_acceleration=vec, linear_acceleration_covariance=np.zeros(9))
            writer.write(conn, 1000 + i, store.serialize_cdr(msg, "sensor_msgs/msg/Imu"))


def test_a_ros2_bag_folder_that_lost_its_metadata_is_read_from_its_one_storage_file(tmp_path):
    bag = tmp_path / "bag"
    _ros2_bag(bag)
    (bag / "metadata.yaml").unlink()
    log = read_attitude_log(bag)
    assert len(log) == 10 and log.format == "rosbag"
    assert any("without metadata.yaml" in n for n in log.notes)
    # two storage files: which one is the user's to say
    (bag / "bag_1.db3").write_bytes(next(bag.glob("*.db3")).read_bytes())
    message = log_error(bag)
    assert "metadata.yaml" in message and "2 storage files" in message, message


def test_a_big_csv_is_read_in_memory_of_a_few_times_its_size(tmp_path):
    import tracemalloc

    n = 40_000
    rng = np.random.default_rng(9)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    path = tmp_path / "big.csv"
    with path.open("w") as fh:
        fh.write("t,qw,qx,qy,qz\n")
        np.savetxt(fh, np.column_stack([np.arange(n) * 0.005, q]), fmt="%.9f", delimiter=",")
    tracemalloc.start()
    try:
        log = read_attitude_log(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(log) == n
    # (the whole text, a list of its lines and a list per row took 11 times the file: 1.1 GB for 100 MB)
    assert peak < 5 * path.stat().st_size, (peak, path.stat().st_size)


# --- MAVLink: several vehicles and components ----------------------------------------------


def test_a_tlog_of_several_senders_follows_the_vehicles_autopilot(tmp_path):
    from pymavlink.dialects.v20 import common as mavlink

    out = bytearray()

    def send(wall_us, sysid, compid, msg):
        out.extend(struct.pack(">Q", wall_us) + msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)))

    for i in range(100):
        wall = 1_700_000_000_000_000 + i * 100_000
        send(wall, 1, 1, mavlink.MAVLink_attitude_message(1000 + 100 * i, 0.1, 0.0, 0.5, 0, 0, 0))  # autopilot, 10 Hz
        if i % 10 == 0:  # a companion computer's own estimate, 1 Hz, another clock
            send(wall, 1, 191, mavlink.MAVLink_attitude_quaternion_message(5000 + 100 * i, 1, 0, 0, 0, 0, 0, 0, [0] * 4))
        if i % 2 == 0:  # a second vehicle, 5 Hz
            send(wall, 2, 1, mavlink.MAVLink_attitude_message(700 + 200 * i, -0.3, 0.0, 0.0, 0, 0, 0))
    path = tmp_path / "two_vehicles.tlog"
    path.write_bytes(bytes(out))
    log = read_attitude_log(path)
    assert len(log) == 100
    np.testing.assert_allclose(log.t, np.arange(100) * 0.1, atol=1e-9)
    assert any("system 1 component 1" in n for n in log.notes), log.notes


def test_a_ulog_cut_before_any_attitude_names_the_cut(shared_logs, tmp_path):
    name = "px4/pyulog_sample_log_small.ulg"
    data = (shared_logs / name).read_bytes()
    path = copy_of(shared_logs, name, tmp_path, "stub.ulg", data[:3000])
    message = log_error(path, allow_truncated=True)
    assert "byte " in message and "truncated before any 'vehicle_attitude' data" in message, message


def test_a_semicolon_table_with_decimal_commas_is_read(tmp_path):
    path = tmp_path / "excel.csv"
    path.write_text("t;qw;qx;qy;qz\n0,0;1,0;0;0;0\n0,25;0,9950042;0,0998334;0;0\n")
    log = read_attitude_log(path)
    np.testing.assert_allclose(log.t, [0.0, 0.25])
    np.testing.assert_allclose(log.q[1], [0.9950042, 0.0998334, 0, 0], atol=1e-6)


def test_a_one_line_file_of_many_fields_is_refused_at_once_in_one_short_line(tmp_path):
    path = tmp_path / "oneline.csv"
    path.write_text("," * 200_000 + "\n")  # (mapped column by column: 30 MB of it ran for minutes)
    message = log_error(path)
    assert "line 1" in message and "not the header" in message and len(message) < 400, message[:400]
