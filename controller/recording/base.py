"""What every recording holds, whatever its format: the columns of one tick (names with their
units) and the recorder interface that controller.stream writes through.

One tick (``TickRecorder.write``): time [s] on the run's clock (0 at the first tick), the phase
("move", "replay", ..., "stop" while stopping safely), the departure the plan announced there
("" where the target is followed), whether the tick started late, and per joint (outer first)
the commanded and measured angle [rad], measured velocity [rad/s], current [mA] and hardware
error byte; the target and measured payload attitude (w, x, y, z quaternions, base <- payload);
attitude and pointing error and singularity margin [rad].

The column names (``recording_columns``) are the CSV header's and the keys of
``read_recording``'s dict for every format: angles in degrees there, as a person reads them.
"""
from __future__ import annotations

import sys
from typing import Sequence

__all__ = ["TickRecorder", "Recording", "RecordingError", "recording_columns", "TEXT_COLUMNS", "JOINT_FIELDS"]

TEXT_COLUMNS = ("phase", "departure")
# Per-joint columns: (prefix, suffix) around the joint's name, in header order.
JOINT_FIELDS = (("cmd_", "_deg"), ("meas_", "_deg"), ("meas_", "_vel_dps"), ("", "_current_ma"), ("", "_hw_error"))


class RecordingError(ValueError):
    """A recording that cannot be written or read as asked (unknown suffix, not a recording, a
    file of another format): the message names the file."""


class Recording(dict):
    """A recording read back: {column: array}, one row per tick that could be read whole, and
    ``notes``, one line for each part of the file that could not be (a damaged chunk, rows cut
    or garbled) and was skipped; empty for an intact file."""

    def __init__(self, columns=(), notes=()):
        super().__init__(columns)
        self.notes = list(notes)


def recording_columns(joint_names: Sequence[str]) -> list[str]:
    """The header of a recording for joints ``joint_names`` (outer first)."""
    names = list(joint_names)
    cols = ["t_s", "phase", "departure", "late"]
    for prefix, suffix in JOINT_FIELDS:
        cols += [f"{prefix}{n}{suffix}" for n in names]
    cols += ["target_qw", "target_qx", "target_qy", "target_qz"]
    cols += ["meas_qw", "meas_qx", "meas_qy", "meas_qz"]
    cols += ["error_deg", "pointing_error_deg", "margin_deg"]
    return cols


class TickRecorder:
    """A recording being written: :meth:`write` once per tick, :meth:`add_figures` for the run's
    figures (formats that hold them), :meth:`close` when done (idempotent). A context manager.
    Subclasses write rows as they come and reach the operating system at least every
    ``flush_interval_s`` of wall time, so a crash loses at most about the last second.

    Once the file is open, writing it never raises: when the system refuses a write (a full disk,
    a file too large, an I/O error) the recording stops there, what reached the file before stays
    readable, ``error`` says so in one line naming the file, and that line is printed on stderr at
    once. The run goes on: a recording must not end a moving rig's run without its safe stop (a
    full disk once did, with "[Errno 27] File too large" and no file named; a live loop hung)."""

    path = None
    rows = 0
    error: str | None = None

    def _stop_recording(self, exc: OSError, t: float | None) -> None:
        """Writing failed with `exc` at time `t` [s] (None: while finishing the file): keep the
        reason in ``error`` and tell it on stderr, once."""
        if self.error is not None:
            return
        when = "while finishing the file" if t is None else f"at t = {t:.3f} s"
        self.error = (f"--record {self.path}: cannot write it ({exc.strerror or exc}) {when}: the recording "
                      f"stops there; the ticks before, up to its last flush, are in the file")
        try:
            print(f"gimbal: {self.error}", file=sys.stderr, flush=True)
        except (OSError, ValueError):
            pass                # no stderr to tell: ``error`` still says it

    def write(self, *, t: float, phase: str, late: bool, cmd_theta, meas_theta, meas_velocity,
              current_ma, hw_error, target_q, meas_q, error_rad: float, pointing_error_rad: float,
              margin_rad: float, departure: str = "") -> None:
        """One tick: time [s], angles [rad] and angular velocity [rad/s], current [mA], hardware
        error bytes, quaternions (w, x, y, z), errors and margin [rad]."""
        raise NotImplementedError

    def add_figures(self, figures: dict) -> None:
        """The run's figures (controller.figures.summary), written at the end where the format
        has a place for them; ignored otherwise."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
