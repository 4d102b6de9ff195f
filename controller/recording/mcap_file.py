"""MCAP recording of a run (``--record out.mcap``), for Foxglove and the ROS tools: the same
ticks as the CSV, as JSON messages with Foxglove schemas, timestamped on the run's clock.

``McapRecorder(path, joint_names, gimbal=None)`` writes, per tick k at time t (log time = publish
time = t in ns since the run's first tick, sequence = k):

- ``/tf/<joint>_link`` (foxglove.FrameTransform; with ``gimbal``, a controller.kinematics.Gimbal):
  each link turned by its measured joint angle, Rot(a_i, theta_i), from the previous link's frame
  ("base" for the outer joint), so Foxglove's 3D panel draws the linkage;
- ``/tf/payload`` and ``/tf/payload_target`` (foxglove.FrameTransform, parent "base"): the
  payload's measured attitude (the forward kinematics of the measured joints) and its target;
- ``/joint_states`` (gimbal.JointStates): commanded and measured angle [rad], velocity [rad/s],
  current [mA] and hardware error byte of every joint;
- ``/tracking`` (gimbal.Tracking): phase, departure, late, attitude and pointing error and
  singularity margin [deg];

and at the end ``/run/figures`` (gimbal.RunFigures, the run's figures, log time = the last
tick's) plus the metadata records "rig" (joint names) and "figures" (each figure as text).
Frames sit at the rig's centre of rotation (translation 0): the controller knows the rig's axes,
not its dimensions.

Chunks of about ``CHUNK_BYTES`` are compressed (zstd) and written as they fill, and everything is
flushed to the operating system at least every ``flush_interval_s`` (default 1 s), so a crash
loses at most about the last second; :func:`read_mcap_recording` reads such a file too.
"""
from __future__ import annotations

import json
import math
import os
import time
from array import array
from pathlib import Path
from typing import Sequence

import numpy as np

from controller.recording.base import TEXT_COLUMNS, Recording, RecordingError, TickRecorder, recording_columns
from controller.recording.schemas import (FRAME_TRANSFORM, JOINT_STATES, RUN_FIGURES, TRACKING, schema_bytes,
                                          stamp)
from controller.rotation import quat_from_axis_angle

__all__ = ["McapRecorder", "read_mcap_recording", "CHUNK_BYTES", "LIBRARY"]

CHUNK_BYTES = 256 * 1024     # ~1 s of ticks at 200 Hz: a small loss on a crash, still well compressed
LIBRARY = "gimbal-controller"
# A chunk record: opcode (1), length (8), start and end time (8 + 8), uncompressed size (8) and
# CRC (4), then its compression's name (length-prefixed): that name is found this far in.
_CHUNK_COMPRESSION_AT = 1 + 8 + 8 + 8 + 8 + 4


def _num(v: float):
    v = float(v)
    return v if math.isfinite(v) else None


def _nums(values) -> list:
    return [_num(v) for v in np.asarray(values, dtype=float).ravel()]


def _transform(t_ns: int, parent: str, child: str, q) -> bytes:
    w, x, y, z = (float(v) for v in q)
    return json.dumps({"timestamp": stamp(t_ns), "parent_frame_id": parent, "child_frame_id": child,
                       "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
                       "rotation": {"x": x, "y": y, "z": z, "w": w}}).encode()


class McapRecorder(TickRecorder):
    """MCAP of ticks at ``path`` (parent folders created); see the module docstring. OSError
    naming the file when it cannot be created."""

    def __init__(self, path, joint_names: Sequence[str], gimbal=None, flush_interval_s: float = 1.0,
                 metadata: dict | None = None):
        from mcap.writer import CompressionType, Writer

        if not flush_interval_s > 0:
            raise ValueError(f"McapRecorder: flush_interval_s must be > 0 s, got {flush_interval_s!r}")
        self.path = Path(path)
        self.joint_names = tuple(joint_names)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror or str(exc), str(self.path)) from None     # (the file named)
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=LIBRARY)
        w = self._writer
        tf = w.register_schema(name=FRAME_TRANSFORM["title"], encoding="jsonschema", data=schema_bytes(FRAME_TRANSFORM))
        self._axes = None if gimbal is None else np.asarray(gimbal.axes, dtype=float)
        links = [f"{n}_link" for n in self.joint_names] if gimbal is not None else []
        self._links = [(w.register_channel(f"/tf/{child}", "json", tf), parent, child)
                       for parent, child in zip(["base"] + links[:-1], links)]
        self._payload = w.register_channel("/tf/payload", "json", tf)
        self._target = w.register_channel("/tf/payload_target", "json", tf)
        js = w.register_schema(name=JOINT_STATES["title"], encoding="jsonschema", data=schema_bytes(JOINT_STATES))
        self._joints = w.register_channel("/joint_states", "json", js, metadata={"angles": "rad"})
        tr = w.register_schema(name=TRACKING["title"], encoding="jsonschema", data=schema_bytes(TRACKING))
        self._tracking = w.register_channel("/tracking", "json", tr, metadata={"angles": "deg"})
        fig = w.register_schema(name=RUN_FIGURES["title"], encoding="jsonschema", data=schema_bytes(RUN_FIGURES))
        self._figures = w.register_channel("/run/figures", "json", fig)
        w.add_metadata("rig", {"joints": ",".join(self.joint_names),
                               **{str(k): str(v) for k, v in (metadata or {}).items()}})
        self.flush_interval_s = float(flush_interval_s)
        self.rows = 0
        self._last_ns = 0
        self._last_flush = time.monotonic()
        self._closed = False

    def _add(self, channel: int, t_ns: int, data: bytes) -> None:
        self._writer.add_message(channel_id=channel, log_time=t_ns, publish_time=t_ns, sequence=self.rows, data=data)

    def write(self, *, t: float, phase: str, late: bool, cmd_theta, meas_theta, meas_velocity,
              current_ma, hw_error, target_q, meas_q, error_rad: float, pointing_error_rad: float,
              margin_rad: float, departure: str = "") -> None:
        if self.error is not None:
            return                  # the recording stopped at a failed write (TickRecorder)
        if self._closed:
            raise RecordingError(f"{self.path}: the recording is closed; ticks come before close()")
        try:
            self._write(t, phase, late, cmd_theta, meas_theta, meas_velocity, current_ma, hw_error, target_q,
                        meas_q, error_rad, pointing_error_rad, margin_rad, departure)
        except OSError as exc:      # a full disk, a file too large: the chunks flushed before stay readable
            self._stop_recording(exc, t)
            self._abandon()

    def _write(self, t, phase, late, cmd_theta, meas_theta, meas_velocity, current_ma, hw_error, target_q, meas_q,
               error_rad, pointing_error_rad, margin_rad, departure) -> None:
        t_ns = max(0, int(round(float(t) * 1e9)))
        theta = np.asarray(meas_theta, dtype=float)
        if self._axes is not None and np.all(np.isfinite(theta)):
            for (channel, parent, child), axis, angle in zip(self._links, self._axes, theta):
                self._add(channel, t_ns, _transform(t_ns, parent, child, quat_from_axis_angle(axis, angle)))
        self._add(self._payload, t_ns, _transform(t_ns, "base", "payload", meas_q))
        self._add(self._target, t_ns, _transform(t_ns, "base", "payload_target", target_q))
        self._add(self._joints, t_ns, json.dumps({
            "timestamp": stamp(t_ns), "name": list(self.joint_names),
            "commanded_position_rad": _nums(cmd_theta), "position_rad": _nums(theta),
            "velocity_rad_s": _nums(meas_velocity), "current_ma": _nums(current_ma),
            "hardware_error": [int(v) for v in hw_error]}).encode())
        self._add(self._tracking, t_ns, json.dumps({
            "timestamp": stamp(t_ns), "phase": str(phase), "departure": str(departure), "late": bool(late),
            "error_deg": _num(math.degrees(error_rad)), "pointing_error_deg": _num(math.degrees(pointing_error_rad)),
            "margin_deg": _num(math.degrees(margin_rad))}).encode())
        self.rows += 1
        self._last_ns = t_ns
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._writer.flush()
            _sync(self._file)
            self._last_flush = time.monotonic()

    def add_figures(self, figures: dict) -> None:
        """The run's figures as one /run/figures message at the last tick's time, and as text
        in the "figures" metadata record."""
        if self.error is not None:
            return                  # the recording stopped at a failed write: nothing more goes in
        if self._closed:
            raise RecordingError(f"{self.path}: the recording is closed; figures come before close()")
        clean = json.loads(json.dumps(_nulls(figures), default=str))
        try:
            self._writer.add_message(channel_id=self._figures, log_time=self._last_ns, publish_time=self._last_ns,
                                     sequence=0, data=json.dumps(clean).encode())
            self._writer.add_metadata("figures", {k: json.dumps(v) if not isinstance(v, str) else v
                                                  for k, v in clean.items()})
        except OSError as exc:
            self._stop_recording(exc, None)
            self._abandon()

    def close(self) -> None:
        """Write the summary and index and close (safe to call more than once)."""
        if self._closed:
            return
        self._closed = True
        if self.error is not None:
            return                  # closed when the write failed
        try:
            self._writer.finish()
            _sync(self._file)
        except OSError as exc:      # no room for the summary: the chunks before it still read
            self._stop_recording(exc, None)
        finally:
            _close_quietly(self._file)

    def _abandon(self) -> None:
        """After a failed write: no more records (the writer's state is past what the file holds)."""
        self._closed = True
        _close_quietly(self._file)


def _sync(file) -> None:
    """What was written, to the operating system (OSError when it refuses) and onto the disk (as
    the CSV recorder does; not every file can)."""
    file.flush()
    try:
        os.fsync(file.fileno())
    except OSError:
        pass


def _close_quietly(file) -> None:
    """Close `file`; what its buffer still held is lost when the system refuses it."""
    try:
        file.close()
    except OSError:
        pass


def _nulls(value):
    """`value` with every non-finite float as None (JSON null)."""
    if isinstance(value, dict):
        return {str(k): _nulls(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_nulls(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _mcap_messages(path, sink):
    """Each Message of the MCAP at `path`, as it is read, to ``sink(message, topic)`` (topic None
    where its channel record was lost), reading every chunk that is whole: a chunk that does not
    decompress or fails its CRC is skipped (a note), and where the record stream itself breaks (a
    cut file, a damaged length) the chunks the summary indexes beyond that point are still read.
    Returns the notes. RecordingError when not even the header can be read."""
    import struct

    import zstandard
    from mcap.exceptions import EndOfFile, McapError
    from mcap.records import Channel, Chunk, Message
    from mcap.reader import SeekingReader
    from mcap.stream_reader import StreamReader, breakup_chunk

    broken = (McapError, EOFError, ValueError, struct.error, zstandard.ZstdError, MemoryError, OverflowError,
              IndexError, KeyError, TypeError)        # what a cut or corrupt file raises
    size = os.path.getsize(path)
    channels: dict[int, str] = {}
    notes: list[str] = []
    read_at: set[int] = set()

    def take(records) -> None:
        for r in records:
            if isinstance(r, Channel):
                channels.setdefault(r.id, r.topic)
            elif isinstance(r, Message):
                sink(r, channels.get(r.channel_id))

    def take_chunk(chunk, offset: int) -> None:
        read_at.add(offset)
        try:
            take(breakup_chunk(chunk, validate_crc=True))
        except broken as exc:
            notes.append(f"{path}: the chunk at byte {offset} is damaged ({type(exc).__name__}): its ticks "
                         f"(about {chunk.message_start_time * 1e-9:.2f} to {chunk.message_end_time * 1e-9:.2f} s) "
                         "skipped")

    with open(path, "rb") as f:
        stop, offset, records = None, 0, StreamReader(f, emit_chunks=True, record_size_limit=size).records
        while True:
            offset = f.tell()
            try:
                record = next(records)
            except StopIteration:
                break
            except broken as exc:
                if offset == 0:
                    why = str(exc) or type(exc).__name__
                    if isinstance(exc, (EOFError, EndOfFile)):
                        why = f"it ends after {size} bytes"
                    raise RecordingError(f"{path}: not an MCAP recording ({why})") from None
                stop = exc
                break
            if isinstance(record, Chunk):
                take_chunk(record, offset)
            else:
                take([record])
        if stop is None:
            return notes
        try:
            summary = SeekingReader(f, record_size_limit=size).get_summary()
        except broken:
            summary = None
        starts = set()
        if summary is not None:
            for channel in summary.channels.values():
                channels.setdefault(channel.id, channel.topic)
            starts |= {ci.chunk_start_offset for ci in summary.chunk_indexes}
        f.seek(offset)
        rest = f.read()
        for compression in (b"zstd", b"lz4", b""):      # where a chunk record's compression field is
            pattern = struct.pack("<I", len(compression)) + compression
            k = rest.find(pattern, 1)
            while k >= 0:
                if k >= _CHUNK_COMPRESSION_AT and rest[k - _CHUNK_COMPRESSION_AT] == 0x06:
                    starts.add(offset + k - _CHUNK_COMPRESSION_AT)
                k = rest.find(pattern, k + 1)
        resumed, end = [], offset
        for start in sorted(x for x in starts if x > offset):
            if start < end or start in read_at:
                continue
            try:
                f.seek(start)
                record = next(StreamReader(f, skip_magic=True, emit_chunks=True, record_size_limit=size).records)
                if not isinstance(record, Chunk):
                    continue
                inner = breakup_chunk(record, validate_crc=True)
            except (StopIteration, *broken):
                continue                        # not a chunk there after all, or a damaged one
            take(inner)
            resumed.append(start)
            end = f.tell()
        if resumed:
            notes.append(f"{path}: damaged at byte {offset} of {size}; read on from byte {resumed[0]} "
                         f"({len(resumed)} more whole chunk(s))")
        elif summary is None:
            notes.append(f"{path}: ends or is damaged at byte {offset} of {size} (cut short by a crash?): "
                         "read up to there")
        else:
            notes.append(f"{path}: damaged at byte {offset} of {size}; nothing whole after it")
    return notes


def _topic_of(data) -> str | None:
    """The topic of one of our messages told by its fields, for a message whose channel record
    was lost with a damaged chunk."""
    if not isinstance(data, dict):
        return None
    if "child_frame_id" in data:
        return f"/tf/{data['child_frame_id']}"
    if "position_rad" in data:
        return "/joint_states"
    if "margin_deg" in data and "phase" in data:
        return "/tracking"
    return None


def read_mcap_recording(path, figures: bool = False):
    """An MCAP recording as a Recording ({column: array} with the CSV's columns,
    controller.recording.base: angles in degrees, strings for phase and departure), one row per
    tick. A file cut short by a crash reads up to its last complete chunk; a damaged chunk is
    skipped and the chunks after it are read (each loss a line in ``notes``). With
    ``figures=True``, returns (columns, figures dict or None). RecordingError naming the file when
    it is not a recording of ours or no tick of it can be read."""
    ticks: dict[int, dict] = {}         # sequence -> {topic: message} until the tick is whole
    wanted = {"/joint_states", "/tracking", "/tf/payload", "/tf/payload_target", "/run/figures"}
    rows = _Rows()

    def take(message, topic) -> None:
        if topic is not None and topic not in wanted:
            return
        try:
            data = json.loads(message.data)
        except ValueError:
            rows.garbled += 1
            return
        if topic is None:                       # its channel record was in a damaged chunk
            topic = _topic_of(data)
            if topic not in wanted:
                return
        if topic == "/run/figures":
            rows.figures = data
            return
        tick = ticks.setdefault(message.sequence, {"t_ns": message.log_time})
        tick[topic] = data
        if len(tick) == 5:                      # whole: a row now, so that memory holds rows, not messages
            rows.add(message.sequence, ticks.pop(message.sequence))

    notes = _mcap_messages(path, take)
    if not rows.sequence:
        if notes:
            why = "; ".join(n.removeprefix(f"{path}: ").removesuffix(": read up to there") for n in notes)
            raise RecordingError(f"{path}: no whole tick can be read ({why})")
        raise RecordingError(f"{path}: no ticks (not a gimbal recording: no /joint_states and /tracking)")
    if rows.columns is None:
        raise RecordingError(f"{path}: /joint_states names no joints (not a gimbal recording)")
    if rows.garbled or rows.bad:
        notes.append(f"{path}: {rows.garbled + rows.bad} garbled message(s) or tick(s) skipped")
    result = Recording(rows.arrays(), notes)
    run_figures = rows.figures
    return (result, run_figures) if figures else result


class _Rows:
    """The ticks of an MCAP as the CSV's columns, growing a row per whole tick: floats in
    array('d') (8 bytes each), one string object per distinct phase or departure."""

    def __init__(self):
        self.sequence = array("q")
        self.names = self.columns = None
        self.values: dict[str, array] = {}
        self.texts: dict[str, list] = {}
        self.strings: dict[str, str] = {}
        self.garbled = self.bad = 0
        self.figures = None

    def add(self, sequence: int, tick: dict) -> None:
        if self.names is None:                  # the first whole tick names the joints
            first = tick["/joint_states"]
            names = first.get("name") if isinstance(first, dict) else None
            self.names = names
            if isinstance(names, list) and all(isinstance(n, str) for n in names):
                self.columns = recording_columns(names)
                self.values = {c: array("d") for c in self.columns if c not in TEXT_COLUMNS}
                self.texts = {c: [] for c in self.columns if c in TEXT_COLUMNS}
        if self.columns is None:
            self.sequence.append(sequence)
            return
        row = _row_of(tick)
        if row is None or len(row) != len(self.columns) or tick["/joint_states"].get("name") != self.names:
            self.bad += 1
            return
        self.sequence.append(sequence)
        for c, v in zip(self.columns, row):
            if c in self.texts:
                self.texts[c].append(self.strings.setdefault(v, v))
            else:
                self.values[c].append(v)

    def arrays(self) -> dict:
        """{column: array}, rows in sequence order."""
        order = np.argsort(np.frombuffer(self.sequence, dtype=np.int64), kind="stable")
        ordered = bool(np.all(order == np.arange(len(order))))
        out = {}
        for c in self.columns:
            if c in self.texts:
                v = np.array(self.texts[c])
            else:
                v = np.frombuffer(self.values.pop(c), dtype=float)
            out[c] = v if ordered else v[order]
        return out


def _row_of(tick: dict) -> list | None:
    """One whole tick as a row of the CSV's columns (None when a field is missing or garbled)."""
    def deg(values):
        return [math.degrees(v) if v is not None else math.nan for v in values]

    def num(v):
        return math.nan if v is None else float(v)

    try:
        js, tr = tick["/joint_states"], tick["/tracking"]
        tq, mq = tick["/tf/payload_target"]["rotation"], tick["/tf/payload"]["rotation"]
        row = [tick["t_ns"] * 1e-9, str(tr["phase"]), str(tr["departure"]), float(tr["late"])]
        row += deg(js["commanded_position_rad"]) + deg(js["position_rad"]) + deg(js["velocity_rad_s"])
        row += [num(v) for v in js["current_ma"]] + [float(v) for v in js["hardware_error"]]
        row += [float(tq[c]) for c in "wxyz"] + [float(mq[c]) for c in "wxyz"]
        row += [num(tr["error_deg"]), num(tr["pointing_error_deg"]), num(tr["margin_deg"])]
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError):
        return None
    return row
