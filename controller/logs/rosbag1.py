"""ROS 1 bags read record by record, in file order, without their index: the bag a recorder left
when it died (`rosbag record` writes the index only when it closes, so a crash, a pulled card or
a `.bag.active` file has none), a bag cut short, or a bag under another name.

The format (ROS 1 bag format 2.0): the line ``#ROSBAG V2.0``, then records, each a uint32 header
length, header fields (uint32 length + ``name=value``, ``op`` the record kind), a uint32 data
length and the data. Chunk records (op 0x05, compression none/bz2/lz4) hold connection (0x07) and
message data (0x02) records; the index records after them are not needed.
"""
from __future__ import annotations

import bz2
import mmap
import struct
from dataclasses import dataclass, field
from pathlib import Path

from controller.logs.common import describe_exception

__all__ = ["ROSBAG1_MAGIC", "Bag1Scan", "scan_bag1"]

ROSBAG1_MAGIC = b"#ROSBAG V2.0\n"
_OP_MESSAGE, _OP_BAG_HEADER, _OP_CHUNK, _OP_CONNECTION = 0x02, 0x03, 0x05, 0x07


@dataclass
class Bag1Scan:
    """What a scan found.

    Attributes:
        connections: {connection id: (topic, message type as 'pkg/msg/Name')}.
        messages: (connection id, receive time ns, serialized ROS 1 message) in file order, of
            the connections `scan_bag1` was asked for.
        indexed: the bag header names an index (the recorder closed the bag).
        cut_at: byte offset of the first record that is incomplete or unreadable (None: the bag
            ends cleanly); problem: what is wrong there.
    """

    connections: dict[int, tuple[str, str]] = field(default_factory=dict)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)
    indexed: bool = False
    cut_at: int | None = None
    problem: str = ""


class _Cut(Exception):
    """A record that ends past the data, or cannot be read."""


def _fields(header: bytes) -> dict[str, bytes]:
    out, pos = {}, 0
    while pos < len(header):
        if pos + 4 > len(header):
            raise _Cut("has a damaged record header")
        size = struct.unpack_from("<I", header, pos)[0]
        item = header[pos + 4 : pos + 4 + size]
        if len(item) < size or b"=" not in item:
            raise _Cut("has a damaged record header")
        name, value = item.split(b"=", 1)
        out[name.decode("latin-1")] = value
        pos += 4 + size
    return out


def _records(data: bytes, start: int):
    """Yield (offset, header fields, data, complete) of each record in data[start:]; the last may
    be a record cut off by the end of `data` (complete False), then _Cut(offset, why) follows; so
    it does at the first record that is damaged."""
    pos, end = start, len(data)
    while pos < end:
        try:
            if pos + 4 > end:
                raise _Cut("is cut off inside a record (the recording stopped there?)")
            size = struct.unpack_from("<I", data, pos)[0]
            if pos + 4 + size + 4 > end:
                raise _Cut("is cut off inside a record (the recording stopped there?)")
            fields = _fields(data[pos + 4 : pos + 4 + size])
            if "op" not in fields or len(fields["op"]) != 1:
                raise _Cut("has a damaged record header (no 'op' field)")
            body_at = pos + 4 + size + 4
            body_size = struct.unpack_from("<I", data, body_at - 4)[0]
        except _Cut as exc:
            raise _Cut(pos, str(exc)) from None
        if body_at + body_size > end:
            yield pos, fields, data[body_at:end], False
            raise _Cut(pos, "is cut off inside a record (the recording stopped there?)")
        yield pos, fields, data[body_at : body_at + body_size], True
        pos = body_at + body_size


def _msgtype(name: bytes) -> str:
    """'sensor_msgs/Imu' (ROS 1) -> 'sensor_msgs/msg/Imu' (rosbags' type names)."""
    text = name.decode("utf-8", "replace")
    package, _, rest = text.partition("/")
    return f"{package}/msg/{rest}" if rest and "/" not in rest else text


def _decompress(compression: bytes, payload: bytes) -> tuple[bytes, bool]:
    """A chunk's records -> (bytes, complete); a cut-off chunk gives what can be decompressed."""
    if compression == b"none":
        return payload, True
    if compression == b"bz2":
        decompressor = bz2.BZ2Decompressor()
        try:
            out = decompressor.decompress(payload)
        except (OSError, EOFError, ValueError):
            return b"", False
        return out, decompressor.eof
    if compression == b"lz4":
        import lz4.frame

        decompressor = lz4.frame.LZ4FrameDecompressor()
        try:
            out = decompressor.decompress(payload)
        except RuntimeError:
            return b"", False
        return out, decompressor.eof
    raise _Cut(f"uses chunk compression {compression.decode('latin-1')!r}, not supported")


def scan_bag1(path: Path, wanted_types: tuple[str, ...] = ()) -> Bag1Scan:
    """Read every record of the ROS 1 bag at `path` in file order, keeping the messages of the
    connections whose type is in `wanted_types` ('sensor_msgs/msg/Imu', ...). Stops at the first
    incomplete or damaged record and says where (Bag1Scan.cut_at, .problem). OSError if unreadable."""
    with path.open("rb") as fh:
        if fh.read(len(ROSBAG1_MAGIC)) != ROSBAG1_MAGIC:
            return Bag1Scan(cut_at=0, problem="is not a ROS 1 bag (no '#ROSBAG V2.0' line)")
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:  # (a bag may be larger than memory)
            return _scan(data, wanted_types)


def _scan(data, wanted_types: tuple[str, ...]) -> Bag1Scan:
    scan = Bag1Scan()
    wanted: set[int] = set()

    def take(fields: dict[str, bytes], body: bytes) -> None:
        op = fields["op"][0]
        if op == _OP_CONNECTION:
            conn = struct.unpack("<I", fields["conn"][:4])[0]
            details = _fields(body)
            topic = fields.get("topic", details.get("topic", b"")).decode("utf-8", "replace")
            scan.connections[conn] = (topic, _msgtype(details.get("type", b"")))
            if scan.connections[conn][1] in wanted_types:
                wanted.add(conn)
        elif op == _OP_MESSAGE:
            conn = struct.unpack("<I", fields["conn"][:4])[0]
            if conn in wanted:
                sec, nsec = struct.unpack("<II", fields["time"][:8])
                scan.messages.append((conn, sec * 1_000_000_000 + nsec, body))

    try:
        for offset, fields, body, whole in _records(data, len(ROSBAG1_MAGIC)):
            op = fields["op"][0]
            try:
                if op == _OP_BAG_HEADER:
                    scan.indexed = struct.unpack("<Q", fields.get("index_pos", b"\0" * 8)[:8])[0] != 0
                elif op == _OP_CHUNK:
                    # (of a chunk cut off by the end of the file, the complete messages it holds)
                    records, complete = _decompress(fields.get("compression", b"none"), body)
                    try:
                        for _, inner, inner_body, inner_whole in _records(records, 0):
                            if inner_whole:
                                take(inner, inner_body)
                    except _Cut as exc:
                        if whole:
                            raise _Cut(offset, f"has a damaged chunk (its records: {exc.args[1]})") from None
                    if whole and not complete:
                        raise _Cut(offset, "has a damaged chunk (its compressed data)")
                elif whole:
                    take(fields, body)
            except _Cut as exc:
                if len(exc.args) == 2:
                    raise
                raise _Cut(offset, exc.args[0]) from None
            except (KeyError, struct.error) as exc:
                raise _Cut(offset, f"has a damaged record ({describe_exception(exc)})") from None
    except _Cut as exc:
        scan.cut_at, scan.problem = exc.args[0], exc.args[1]
    return scan
