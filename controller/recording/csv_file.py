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
        self.columns = recording_columns(joint_names)
        self.flush_interval_s = float(flush_interval_s)
        self.rows = 0
        self.flushes = 0
        self._file = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "w", newline="", encoding="utf-8")
            self._writer = csv.writer(self._file)
            self._writer.writerow(self.columns)
            self._flush()
        except OSError as exc:      # (a full disk said only "[Errno 28] No space left on device")
            if self._file is not None:
                _close_quietly(self._file)
            raise OSError(exc.errno, exc.strerror or str(exc), str(self.path)) from None     # (the file named)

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
        if self.error is not None:
            return                  # the recording stopped at a failed write (TickRecorder)
        try:
            self._writer.writerow(row)
            self.rows += 1
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                self._flush()
        except OSError as exc:      # a full disk, a file too large: the rows before stay in the file
            self._stop_recording(exc, t)
            _close_quietly(self._file)

    def _flush(self) -> None:
        self._file.flush()
        try:
            os.fsync(self._file.fileno())
        except OSError:
            pass            # not every file supports it (pipes); flush() already reached the OS
        self._last_flush = time.monotonic()
        self.flushes += 1

    def close(self) -> None:
        """Flush and close (safe to call more than once; never raises for a failed write, see
        TickRecorder)."""
        if self._file.closed:
            return
        try:
            self._flush()
        except OSError as exc:
            self._stop_recording(exc, None)
        _close_quietly(self._file)


def _close_quietly(file) -> None:
    """Close `file`; what its buffer still held is lost when the system refuses it (the file's
    descriptor is closed all the same)."""
    try:
        file.close()
    except OSError:
        pass


def _fmt(values, digits: int = 6) -> list[str]:
    return [("nan" if not math.isfinite(v) else f"{v:.{digits}f}") for v in np.asarray(values, dtype=float).ravel()]


def read_csv_recording(path) -> Recording:
    """A CSV recording as a Recording ({column: array}): floats for numbers, strings for
    ``phase`` and ``departure``. Rows that are not whole (cut short, a wrong number of fields, a
    number that does not read: a crash or damage) are skipped, each kind a line in ``notes``.
    RecordingError naming the file when it is not a recording or no row of it reads.

    The file is read in blocks of whole lines (``READ_BLOCK_BYTES``), each block's numbers stored
    as float64 columns at once: memory stays about the size of the columns read (a 200 MB
    recording once took 3.4 GB, every row held as Python strings)."""
    header, columns, texts = None, None, None
    numeric: list[int] = []
    body = whole = good = 0
    first_bad, lossy, cut = None, False, False
    with open(path, "rb") as f:
        for k_block, (lines, unended) in enumerate(_line_blocks(f)):
            raw = b"\n".join(lines)
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                text, lossy = raw.decode("utf-8", errors="replace"), True
            if k_block == 0:
                text = text.removeprefix("\ufeff")
            rows = _rows(text.replace("\x00", "\ufffd").split("\n"))
            if header is None:
                header = rows[0] if rows else None
                if not header or "t_s" not in header:
                    if lossy:
                        raise RecordingError(f"{path}: not a CSV recording (not text)")
                    raise RecordingError(f"{path}: not a recording (no header with a t_s column)")
                rows = rows[1:]
                numeric = [k for k, name in enumerate(header) if name not in TEXT_COLUMNS]
                columns = {header[k]: [] for k in numeric}
                texts = {name: [] for name in header if name in TEXT_COLUMNS}
            if unended and rows:            # a last line without its line end: cut inside, as a crash cuts
                rows, cut = rows[:-1], True
            body += len(rows)
            rows = [r for r in rows if len(r) == len(header)]
            whole += len(rows)
            block, kept, bad = _numbers(rows, numeric)
            if bad is not None and first_bad is None:
                first_bad = next(header[k] for k in numeric if not _is_number(bad[k]))
            good += len(kept)
            for j, k in enumerate(numeric):
                columns[header[k]].append(block[:, j].copy())
            del block
            strings: dict[str, str] = {}            # one object per distinct label, not one per row
            for k, name in enumerate(header):
                if name in TEXT_COLUMNS:
                    texts[name].extend(strings.setdefault(r[k], r[k]) for r in kept)
    if header is None:
        raise RecordingError(f"{path}: not a recording (no header with a t_s column)")
    notes = []
    if cut:
        notes.append(f"{path}: the last row has no line end (cut short by a crash?): skipped")
    if whole < body:
        notes.append(f"{path}: {body - whole} row(s) with a wrong number of fields (cut or damaged) skipped")
    if good < whole:
        if not good:
            raise RecordingError(f"{path}: column {first_bad!r} holds a value that is not a number")
        notes.append(f"{path}: {whole - good} row(s) holding a value that is not a number "
                     f"(first in {first_bad!r}) skipped")
    out: dict[str, np.ndarray] = {}
    for name in header:
        if name in TEXT_COLUMNS:
            out[name] = np.array(texts.pop(name))
        else:
            parts = columns.pop(name)
            out[name] = np.concatenate(parts) if parts else np.zeros(0)
            del parts
    return Recording(out, notes)


READ_BLOCK_BYTES = 1 << 20


def _line_blocks(f):
    """(lines, unended) of binary file `f`: its lines (bytes, without their line ends), a list per
    block of about ``READ_BLOCK_BYTES``; ``unended`` when the block's last line has no newline
    (the file's last line, cut inside by a crash: every row the recorder writes ends in one)."""
    tail = b""
    while True:
        data = f.read(READ_BLOCK_BYTES)
        if not data:
            break
        data = tail + data
        cut = data.rfind(b"\n")
        if cut < 0:
            tail = data
            continue
        tail = data[cut + 1:]
        yield [line.removesuffix(b"\r") for line in data[:cut].split(b"\n")], False
    if tail:
        yield [tail.removesuffix(b"\r")], True


def _rows(lines: list[str]) -> list[list[str]]:
    """The CSV fields of each of `lines`."""
    try:
        if any('"' in line for line in lines):
            raise csv.Error("quotes")
        return list(csv.reader(lines))
    except csv.Error:               # each line on its own: a stray quote or CR cannot swallow the rows after it
        return [_row(line) for line in lines]


def _numbers(rows, numeric: list[int]):
    """(float array (len(kept), len(numeric)) of the `numeric` fields, the rows kept, the first
    row with a field that is not a number or None)."""
    try:
        values = np.array([[r[k] for k in numeric] for r in rows], dtype=float)
        return values.reshape(len(rows), len(numeric)), rows, None
    except ValueError:
        pass
    kept, values, bad = [], [], None
    for r in rows:
        try:
            values.append([float(r[k]) for k in numeric])
        except ValueError:
            bad = r if bad is None else bad
            continue
        kept.append(r)
    return np.array(values, dtype=float).reshape(len(kept), len(numeric)), kept, bad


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
