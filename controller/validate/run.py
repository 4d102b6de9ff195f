"""One case, run wherever a worker is: exactly what `gimbal --config C --port sim --clock virtual
replay LOG` does (controller.replay.replay on controller.logs.read_log_window, so the figures are
the same bit for bit), or the plan alone for a dry run, with a time limit; the outcome as a
picklable `CaseRun` that never raises for a bad log or a faulty run.

    run = run_case(case, timeout_s=600, artifacts=True)
    run.figures["rms_error_deg"], run.error, run.files["report.png"]

The figures are the replay summary as a whole (every key it has, so figures added there appear
here unchanged), without the paths of the files it wrote: those come back as bytes in `files`
(so a worker on another machine needs no shared output folder) and the caller writes them.
"""
from __future__ import annotations

import os
import socket
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from controller.config import ConfigError, load_rig
from controller.dynamixel import BusError, ModelMismatch
from controller.logs import LogError, read_log_window
from controller.replay import PlanError, auto_speed, replay
from controller.rig import GoalOutsideLimits, RigError
from controller.session import SessionError
from controller.validate.cases import AUTO_SPEED, Case
from controller.validate.verdict import OUTPUT_KEYS

__all__ = ["run_case", "warm_up", "CaseRun", "CaseTimeout", "RECORDING", "REPORT"]

RECORDING, REPORT = "recording.csv", "report.png"


class CaseTimeout(KeyboardInterrupt):
    """Raised from the stream's progress callback when a case runs past its time limit. It is a
    KeyboardInterrupt because that is the path on which the streamer stops the rig safely."""


@dataclass
class CaseRun:
    """What running a case gave: `figures` (the replay summary; None when it never ran), or an
    `error` (one line) of a kind: "log" (cannot be read), "input" (the plan, the config or an
    output refused it), "fault" (the run faulted; figures up to the stop are kept), "timeout",
    "worker" (its workers kept dying) or "internal" (a bug: the exception's type and message).
    `elapsed_s` is the wall time it took, `where` the host:pid that ran it, `files` the recording
    and report as bytes by file name (when asked for), `attempts` how many workers tried it."""

    case: Case
    figures: dict | None = None
    error: str | None = None
    error_kind: str | None = None
    elapsed_s: float = 0.0
    where: str = ""
    files: dict = field(default_factory=dict)
    attempts: int = 1


def run_case(case: Case, *, timeout_s: float | None = None, artifacts: bool = False) -> CaseRun:
    """Run `case` on the simulated rig (virtual clock) and return its CaseRun; `timeout_s` is its
    wall-time limit (None: none), `artifacts` asks for the recording and the report PNG.
    Raises only KeyboardInterrupt (Ctrl-C in the process that runs it)."""
    t0 = time.monotonic()
    where = f"{socket.gethostname()}:{os.getpid()}"
    deadline = None if timeout_s is None else t0 + float(timeout_s)

    def progress(k, n):
        if deadline is not None and time.monotonic() > deadline:
            raise CaseTimeout

    def done(**kw) -> CaseRun:
        return CaseRun(case, elapsed_s=time.monotonic() - t0, where=where, **kw)

    with tempfile.TemporaryDirectory(prefix="gimbal-validate-") as tmp:
        record = Path(tmp) / RECORDING if artifacts and not case.dry_run else None
        report = Path(tmp) / REPORT if artifacts else None
        try:
            cfg = load_rig(case.config).with_port("sim")
            o = case.options
            auto = o.speed == AUTO_SPEED
            window = read_log_window(case.log, format=o.format, topic=o.topic, columns=o.columns,
                                     yaw_origin=o.yaw_origin, start=o.start, end=o.end,
                                     speed=1.0 if auto else o.speed, allow_truncated=o.allow_truncated)
            planned, best = None, None
            if auto:  # the log's max exact speed, measured at its own pace, and the plan at it
                window, best, planned = auto_speed(cfg, window)
            outcome = replay(cfg, window, clock="virtual", dry_run=case.dry_run, record=record, report=report,
                             progress=progress, planned=planned)
            if best is not None:
                outcome.summary["max_exact_speed"] = min(1.0, best)
        except LogError as exc:
            return done(error=_line(exc), error_kind="log")
        except ConfigError as exc:
            return done(error=f"config: {_line(exc)}", error_kind="input")
        except (PlanError, SessionError, GoalOutsideLimits, ModelMismatch, OSError) as exc:
            return done(error=_line(exc), error_kind="input")
        except (RigError, BusError) as exc:
            return done(error=_line(exc), error_kind="fault")
        except CaseTimeout:
            return done(error=_timeout(timeout_s), error_kind="timeout")
        except Exception as exc:                       # a bug: this case's error, never the run's
            return done(error=f"internal error: {type(exc).__name__}: {_line(exc)}", error_kind="internal")
        figures = {k: v for k, v in outcome.summary.items() if k not in OUTPUT_KEYS}
        files = {p.name: p.read_bytes() for p in (record, report) if p is not None and p.exists()}
        reason = outcome.exit_reason
        if reason == "interrupted":
            if deadline is not None and time.monotonic() > deadline:
                return done(figures=figures, files=files, error=_timeout(timeout_s), error_kind="timeout")
            raise KeyboardInterrupt                    # Ctrl-C: the stream stopped safely; stop the batch
        if deadline is not None and time.monotonic() > deadline:
            return done(figures=figures, files=files, error=_timeout(timeout_s), error_kind="timeout")
        if reason not in ("done", "dry-run"):
            return done(figures=figures, files=files, error=_line(figures.get("fault") or reason), error_kind="fault")
        return done(figures=figures, files=files)


def warm_up() -> None:
    """Import what every case needs (the simulator, found by its entry point as a run finds it,
    and the report plots), so that a fresh worker's first case does not pay for it."""
    import importlib

    from controller.session import find_simulator
    find_simulator()
    importlib.import_module("controller.plots")


def _timeout(timeout_s) -> str:
    return f"timed out: still running after --case-timeout {timeout_s:g} s (stopped safely)"


def _line(exc) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__
