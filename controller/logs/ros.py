"""ROS 1 / ROS 2 bag attitude reader (rosbags): sensor_msgs/Imu orientation, ENU/FLU (REP 103)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.logs.common import FRAME_ENU, LogError, Loss, RawAttitude, describe_exception
from controller.logs.rosbag1 import ROSBAG1_MAGIC, scan_bag1

IMU_TYPE = "sensor_msgs/msg/Imu"


STORAGE_SUFFIXES = (".db3", ".mcap")


def _bag_paths(path: Path, notes: list[str]) -> list[Path]:
    """The path rosbags' AnyReader expects: a ROS 1 .bag file, a ROS 2 bag directory, or the one
    storage file of a ROS 2 bag folder that lost its metadata.yaml (rosbags reads it alone)."""
    if path.is_file() and path.suffix.lower() in STORAGE_SUFFIXES and (path.parent / "metadata.yaml").is_file():
        return [path.parent]
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        storage = sorted(p for p in path.iterdir() if p.suffix.lower() in STORAGE_SUFFIXES and p.is_file())
        if len(storage) == 1:
            notes.append(Loss(f"bag folder without metadata.yaml: read its only storage file {storage[0].name}"))
            return storage
        names = ", ".join(p.name for p in storage[:3]) + (", ..." if len(storage) > 3 else "")
        raise LogError(f"{path}: a ROS 2 bag folder without its metadata.yaml" + (
            f" and {len(storage)} storage files ({names}): give one of them, or recreate metadata.yaml "
            "(ros2 bag reindex)" if storage else " and no .db3 or .mcap file"))
    return [path]


def _choose_topic(path: Path, connections, topic: str | None) -> tuple[str, str]:
    imu_topics = sorted({c.topic for c in connections if c.msgtype == IMU_TYPE})
    if topic is not None:
        if topic not in imu_topics:
            present = sorted({f"{c.topic} ({c.msgtype})" for c in connections})
            raise LogError(f"{path}: topic {topic!r} is not a {IMU_TYPE} topic here; topics: {', '.join(present) or 'none'}")
        return topic, f"topic {topic} chosen by topic="
    if not imu_topics:
        present = sorted({f"{c.topic} ({c.msgtype})" for c in connections})
        raise LogError(f"{path}: no attitude in this bag (no {IMU_TYPE} topic; topics: {', '.join(present) or 'none'})")
    if len(imu_topics) == 1:
        return imu_topics[0], f"topic {imu_topics[0]} (the only {IMU_TYPE} topic)"
    named = [name for name in imu_topics if name.rstrip("/").endswith("imu/data")]
    if len(named) == 1:
        return named[0], f"topic {named[0]} (named like imu/data, among {', '.join(imu_topics)})"
    raise LogError(f"{path}: several {IMU_TYPE} topics ({', '.join(imu_topics)}); choose one with topic=")


def read_rosbag(path: Path, topic: str | None = None, allow_truncated: bool = False) -> RawAttitude:
    """Read sensor_msgs/Imu orientations from a ROS 1 bag or a ROS 2 bag (directory, .db3, .mcap).

    orientation is stored x, y, z, w (reordered here to w first), FLU -> ENU. A sample whose
    orientation_covariance[0] is -1 ("no orientation") or whose quaternion is all zero is missing.
    Time: header.stamp when every message carries one, else the bag's receive time.
    A ROS 1 bag without a readable index (its recorder died: a LogError unless allow_truncated),
    or under a name other than *.bag, is read record by record (controller.logs.rosbag1).
    Returns raw samples: t (N,) seconds, q (N, 4).
    """
    bag1 = path.is_file() and _starts_with(path, ROSBAG1_MAGIC)
    if bag1 and path.suffix.lower() != ".bag":  # (rosbags tells ROS 1 from ROS 2 by the name)
        return _read_bag1_in_order(path, topic, allow_truncated, f"named {path.name!r}, not *.bag")
    opened: list[str] = []
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        reader = AnyReader(_bag_paths(path, opened), default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except LogError:
        raise
    except Exception as exc:  # rosbags raises its own error family plus OSError and friends
        if bag1:  # no index (a recorder that died), or a damaged one: read the records in file order
            return _read_bag1_in_order(path, topic, allow_truncated, f"its index: {describe_exception(exc)}")
        raise LogError(f"{path}: bag could not be opened ({describe_exception(exc)})") from None
    try:
        chosen, how = _choose_topic(path, reader.connections, topic)
        connections = [c for c in reader.connections if c.topic == chosen]
        samples = _Samples()
        try:
            for connection, timestamp, rawdata in reader.messages(connections=connections):
                samples.add(reader.deserialize(rawdata, connection.msgtype), timestamp)
        except Exception as exc:
            raise LogError(f"{path}: {chosen} message {samples.count}: could not be read "
                           f"({describe_exception(exc)})") from None
    finally:
        reader.close()
    kind = "ROS 2" if getattr(reader, "is2", False) else "ROS 1"
    return samples.raw(path, chosen, [*opened, f"{kind} bag: {how}; orientation x,y,z,w reordered to w first, FLU->ENU"])


def _starts_with(path: Path, magic: bytes) -> bool:
    try:
        with path.open("rb") as fh:
            return fh.read(len(magic)) == magic
    except OSError:
        return False


def _read_bag1_in_order(path: Path, topic: str | None, allow_truncated: bool, why: str) -> RawAttitude:
    """A ROS 1 bag read by `scan_bag1`: every complete record up to the end or the first damage."""
    try:
        scan = scan_bag1(path, (IMU_TYPE,))
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if scan.cut_at == 0:
        raise LogError(f"{path}: byte 0: the file {scan.problem}")
    unfinished = scan.cut_at is not None or not scan.indexed
    where = (f"byte {scan.cut_at}: ROS 1 bag {scan.problem}" if scan.cut_at is not None
             else "ROS 1 bag without an index (its recorder did not close it)")
    if unfinished and not any(msgtype == IMU_TYPE for _, msgtype in scan.connections.values()):
        raise LogError(f"{path}: {where}, before any {IMU_TYPE} message")
    connections = [_Connection(name, msgtype) for name, msgtype in scan.connections.values()]
    chosen, how = _choose_topic(path, connections, topic)
    ids = {conn for conn, (name, _) in scan.connections.items() if name == chosen}
    messages = [(timestamp, raw) for conn, timestamp, raw in scan.messages if conn in ids]
    if unfinished:
        if not messages:
            raise LogError(f"{path}: {where}, before any {chosen} message")
        if not allow_truncated:
            raise LogError(f"{path}: {where}; --allow-truncated (allow_truncated=True) reads the {len(messages)} "
                           f"complete {chosen} messages" + (" before it" if scan.cut_at is not None else " it holds"))
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS1_NOETIC)
    samples = _Samples()
    for timestamp, raw in messages:
        try:
            samples.add(typestore.deserialize_ros1(raw, IMU_TYPE), timestamp)
        except Exception as exc:
            raise LogError(f"{path}: {chosen} message {samples.count}: could not be read "
                           f"({describe_exception(exc)})") from None
    notes = [f"ROS 1 bag read record by record ({why}): {how}; orientation x,y,z,w reordered to w first, FLU->ENU"]
    if unfinished:
        notes.append(Loss(f"{where}: read the {len(messages)} complete {chosen} messages before it"))
    return samples.raw(path, chosen, notes)


@dataclass
class _Connection:
    topic: str
    msgtype: str


class _Samples:
    """Imu messages gathered: stamps, receive times, quaternions (w first), 'no orientation' flags."""

    def __init__(self) -> None:
        self.stamps: list[int] = []
        self.bag_ns: list[int] = []
        self.quats: list[tuple[float, float, float, float]] = []
        self.flagged: list[bool] = []

    @property
    def count(self) -> int:
        return len(self.quats)

    def add(self, msg, timestamp: int) -> None:
        o = msg.orientation
        stamp = (int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec),
                 int(timestamp), (o.w, o.x, o.y, o.z), float(msg.orientation_covariance[0]) == -1.0)
        self.stamps.append(stamp[0])
        self.bag_ns.append(stamp[1])
        self.quats.append(stamp[2])
        self.flagged.append(stamp[3])

    def raw(self, path: Path, chosen: str, notes: list[str]) -> RawAttitude:
        if not self.quats:
            raise LogError(f"{path}: topic {chosen} has no messages")
        stamps_arr = np.array(self.stamps, dtype=np.int64)
        if np.all(stamps_arr > 0):
            t_ns = stamps_arr
            notes.append("time from header.stamp")
        else:
            t_ns = np.array(self.bag_ns, dtype=np.int64)
            notes.append("time from the bag's receive time (some header.stamp are zero)")
        t = (t_ns - t_ns[0]).astype(np.float64) * 1e-9
        missing = np.array(self.flagged, dtype=bool)
        if np.any(missing):
            notes.append(f"{int(missing.sum())} messages flag 'no orientation' (covariance[0] = -1)")
        return RawAttitude(t=t, q=np.array(self.quats, dtype=np.float64), frame=FRAME_ENU, what=f"topic {chosen}",
                           record=f"{chosen} message {{}}", missing=missing, notes=notes)
