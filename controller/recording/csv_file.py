"""CSV recording of a run, written as it happens (the default format).

``CsvRecorder(path, joint_names)`` writes one header line (every column named with its unit,
controller.recording.base.recording_columns) and then one row per streaming tick. Rows go to the
file through a small buffer that is flushed to the operating system at least every
``flush_interval_s`` of wall time (default 1 s) and on close, so a crash of the controller loses
at most the last second of a run.

Columns (angles in degrees, time in seconds, current in milliamperes):
    t_s, phase, departure, late,
    cmd_<joint>_deg..., meas_<joint>_deg..., meas_<joint>_vel_dps..., <joint>_current_ma...,
    <joint>_hw_error..., target_qw..target_qz, meas_qw..meas_qz,
    error_deg, pointing_error_deg, margin_deg
``phase`` is the segment label ("move", "replay", ...) or "stop" while stopping safely;
``departure`` the cause of the departure the plan announced at that tick ("unwind", "bridge", ...:
controller.planner.departures), empty where the target is to be followed; ``late`` is 1 where the
tick started after its slot. :func:`read_csv_recording` reads a file back.
"""
from __future__ import annotations

import csv
import math
import os
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from controller.recording.base import TEXT_COLUMNS, Recording, RecordingError, TickRecorder, recording_columns

__all__ = ["CsvRecorder", "read_csv_recording"]


class CsvRecorder(TickRecorder):
    """Append-only CSV of ticks at ``path`` (parent folders created). Use as a context manager
    or call :meth:`close`; every row written before a crash, up to the last flush, is on disk.
    OSError naming the file when it cannot be created."""

    def __init__(self, path, joint_names: Sequence[str], flush_interval_s: float = 1.0):
        if not flush_interval_s > 0:
            raise ValueError(f"Recorder: flush_interval_s must be > 0 s, got {flush_interval_s!r}")
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "w", newline="", encoding="utf-8")
        except OSError as exc:
            raise OSError(f"{self.path}: cannot write the recording ({exc.strerror or exc})") from None
        self.columns = recording_columns(joint_names)
        self._writer = csv.writer(self._file)
        self._writer.writerow(self.columns)
        self.flush_interval_s = float(flush_interval_s)
        self.rows = 0
        self.flushes = 0
        self._last_flush = time.monotonic()
        self._flush()

    def write(self, *, t: float, phase: str, late: bool, cmd_theta, meas_theta, meas_velocity,
              current_ma, hw_error, target_q, meas_q, error_rad: float, pointing_error_rad: float,
              margin_rad: float, departure: str = "") -> None:
        row = [f"{t:.6f}", phase, departure, int(bool(late))]
        row += _fmt(np.degrees(cmd_theta))
        row += _fmt(np.degrees(meas_theta))
        row += _fmt(np.degrees(meas_velocity))
        row += _fmt(current_ma, 2)
        row += [int(v) for v in hw_error]
        row += _fmt(target_q, 9)
        row += _fmt(meas_q, 9)
        row += _fmt([math.degrees(error_rad), math.degrees(pointing_error_rad), math.degrees(margin_rad)])
        self._writer.writerow(row)
        self.rows += 1
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._flush()

    def _flush(self) -> None:
        self._file.flush()
        try:
            os.fsync(self._file.fileno())
        except OSError:
            pass            # not every file supports it (pipes); flush() already reached the OS
        self._last_flush = time.monotonic()
        self.flushes += 1

    def close(self) -> None:
        """Flush and close (safe to call more than once)."""
        if not self._file.closed:
            self._flush()
            self._file.close()


def _fmt(values, digits: int = 6) -> list[str]:
    return [("nan" if not math.isfinite(v) else f"{v:.{digits}f}") for v in np.asarray(values, dtype=float).ravel()]


def read_csv_recording(path) -> Recording:
    """A CSV recording as a Recording ({column: array}): floats for numbers, strings for
    ``phase`` and ``departure``. Rows that are not whole (cut short, a wrong number of fields, a
    number that does not read: a crash or damage) are skipped, each kind a line in ``notes``.
    RecordingError naming the file when it is not a recording or no row of it reads."""
    with open(path, "rb") as f:
        raw = f.read()
    try:
        text, lossy = raw.decode("utf-8"), False
    except UnicodeDecodeError:
        text, lossy = raw.decode("utf-8", errors="replace"), True
    text = text.removeprefix("\ufeff").replace("\x00", "\ufffd")
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    lines = [line.removesuffix("\r") for line in lines]
    try:
        if '"' in text:
            raise csv.Error("quotes")
        rows = list(csv.reader(lines))
    except csv.Error:               # each line on its own: a stray quote or CR cannot swallow the rows after it
        rows = [_row(line) for line in lines]
    header = rows[0] if rows else None
    if not header or "t_s" not in header:
        if lossy:
            raise RecordingError(f"{path}: not a CSV recording (not text)")
        raise RecordingError(f"{path}: not a recording (no header with a t_s column)")
    body = rows[1:]
    whole = [r for r in body if len(r) == len(header)]
    notes = []
    if len(whole) < len(body):
        notes.append(f"{path}: {len(body) - len(whole)} row(s) with a wrong number of fields (cut or damaged) "
                     "skipped")
    numeric = [k for k, name in enumerate(header) if name not in TEXT_COLUMNS]
    good, first_bad = [], None
    for r in whole:
        try:
            good.append((r, [float(r[k]) for k in numeric]))
        except ValueError:
            if first_bad is None:
                first_bad = next(header[k] for k in numeric if not _is_number(r[k]))
            continue
    if len(good) < len(whole):
        if not good:
            raise RecordingError(f"{path}: column {first_bad!r} holds a value that is not a number")
        notes.append(f"{path}: {len(whole) - len(good)} row(s) holding a value that is not a number "
                     f"(first in {first_bad!r}) skipped")
    out: dict[str, np.ndarray] = {}
    values = np.array([v for _, v in good], dtype=float).reshape(len(good), len(numeric))
    for j, k in enumerate(numeric):
        out[header[k]] = values[:, j]
    for k, name in enumerate(header):
        if name in TEXT_COLUMNS:
            out[name] = np.array([r[k] for r, _ in good])
    return Recording({name: out[name] for name in header}, notes)


def _row(line: str) -> list[str]:
    """One CSV line's fields ([] when it does not parse)."""
    try:
        return next(csv.reader([line]), [])
    except csv.Error:
        return []


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
