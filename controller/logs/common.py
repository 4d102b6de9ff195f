"""Types shared by the attitude-log readers of controller.logs: the raw samples a reader returns, the
frames, the one error type (LogError) and quiet calls into chatty libraries."""
from __future__ import annotations

import contextlib
import io
import os
import sys
from dataclasses import dataclass, field

import numpy as np

FRAME_NED = "NED/FRD"
FRAME_ENU = "ENU/FLU"


class LogError(ValueError):
    """A log that cannot be read as attitude; the message is one line naming file and problem."""


class Loss(str):
    """A note that says what the reader lost or could not take as the file says: samples dropped,
    damaged bytes skipped, a cut end, a name that disagrees with the content. Notes are plain
    strings; these are the ones a user must be told of (AttitudeLog.losses; `gimbal` prints them)."""


@dataclass
class RawAttitude:
    """Samples as a reader found them, before the shared clean-up in `controller.logs._finish`.

    Attributes:
        t: (N,) float64 seconds, any origin (NaN where unknown).
        q: (N, 4) float64 quaternions (w, x, y, z) in the log's own frame; may hold NaN, zeros
            or non-unit values.
        frame: the format's native frame, FRAME_NED or FRAME_ENU.
        what: what was read, for messages ("vehicle_attitude", "XKQ messages", ...).
        record: how to name sample i in messages, e.g. "record {}" or "line {}".
        record_numbers: (N,) the file's own record/line number of each sample (None: 0..N-1).
        missing: (N,) bool, samples the source itself flags as carrying no attitude.
        notes: findings so far.
    """

    t: np.ndarray
    q: np.ndarray
    frame: str
    what: str
    record: str = "sample {}"
    record_numbers: np.ndarray | None = None
    missing: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)

    def label(self, i: int) -> str:
        """Human name of sample i, e.g. 'line 17'."""
        number = int(self.record_numbers[i]) if self.record_numbers is not None else i
        return self.record.format(number)


def describe_exception(exc: BaseException) -> str:
    """One line for a library exception: its type and first line of text."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


@contextlib.contextmanager
def quiet_library_output():
    """Silence a parsing library's own prints while it runs, at the file-descriptor level.

    pymavlink's compiled DataFlash indexer writes a line per damaged byte straight to fd 2, and
    pyulog prints its corruption warnings; the readers put their findings into notes instead.
    Yields a StringIO with what Python-level code printed. Not for use in threads that log.
    """
    chatter = io.StringIO()
    saved = []
    try:
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
            except OSError:
                continue
        with open(os.devnull, "wb") as devnull:
            for fd, _ in saved:
                sys.stdout.flush() if fd == 1 else sys.stderr.flush()
                os.dup2(devnull.fileno(), fd)
            with contextlib.redirect_stdout(chatter), contextlib.redirect_stderr(chatter):
                yield chatter
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
