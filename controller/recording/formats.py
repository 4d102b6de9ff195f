"""Which recording format a path names (by its suffix: .csv, the default, or .mcap), to write one
and to read any back.

    rec = open_recorder("out/run.mcap", cfg)      # an McapRecorder; "out/run.csv" -> CsvRecorder
    columns = read_recording("out/run.mcap")      # same columns as the CSV of the same run
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

from controller.recording.base import RecordingError, TickRecorder
from controller.recording.csv_file import CsvRecorder, read_csv_recording
from controller.recording.mcap_file import McapRecorder, read_mcap_recording

__all__ = ["open_recorder", "read_recording", "SUFFIXES", "check_recording_path"]

SUFFIXES = (".csv", ".mcap")
MCAP_MAGIC = b"\x89MCAP0\r\n"


def check_recording_path(path) -> Path:
    """`path` as a Path when its suffix names a format; RecordingError naming it otherwise."""
    p = Path(path)
    if p.suffix.lower() not in SUFFIXES:
        raise RecordingError(f"--record {p}: a recording ends in .csv or .mcap (got {p.suffix or 'no suffix'!r})")
    return p


def open_recorder(path, cfg, flush_interval_s: float = 1.0) -> TickRecorder:
    """A recorder for the rig `cfg` (a RigConfig: joint names, and the axes for the MCAP's link
    frames) writing to `path`, in the format its suffix names. RecordingError for another suffix,
    OSError naming the file when it cannot be created."""
    p = check_recording_path(path)
    if p.suffix.lower() == ".mcap":
        return McapRecorder(p, cfg.joint_names, gimbal=cfg.gimbal, flush_interval_s=flush_interval_s,
                            metadata={"rig": cfg.name, "config": cfg.path})
    return CsvRecorder(p, cfg.joint_names, flush_interval_s=flush_interval_s)


def read_recording(path) -> dict:
    """A recording (CSV or MCAP, told apart by the file's first bytes) as {column: array}:
    floats for numbers, strings for ``phase`` and ``departure`` (controller.recording.base).
    RecordingError naming the file when it is not a recording; OSError when it cannot be read."""
    if not stat.S_ISREG(os.stat(path).st_mode):
        # (a FIFO was read twice, its data used up by the first look: "not a recording"; without a
        # writer it blocked for ever)
        raise RecordingError(f"{path}: not a regular file (a FIFO, a device or a folder); a recording is a file")
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head == MCAP_MAGIC:
        return read_mcap_recording(path)
    return read_csv_recording(path)
