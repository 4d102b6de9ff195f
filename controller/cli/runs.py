"""Running on the rig for the `gimbal` commands: the library's errors turned into the command's
two failures (bad input, exit 2; a fault, exit 1), the rig opened and read, segments played, and
the end of a run (figures, report, the fault line, the exit status)."""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

from controller.cli.output import BadInput, Fault, Output, Progress, exit_code
from controller.dynamixel import BusError, ModelMismatch, PortError
from controller.figures import human_summary, summary
from controller.logs import LogError
from controller.replay import PlanError
from controller.rig import GoalOutsideLimits, RigError, ServoMissing
from controller.session import EnableError, Session, SessionError, finishing, play, read_start, write_output
from controller.stream import exit_reason_of, restore_signal_handlers

__all__ = ["stop_signals", "command_errors", "as_command_error", "bus_fault", "open_rig", "start_of", "play_segments", "run_figures",
           "finish_run", "print_run", "end_of_run", "outputs_lost", "recording_lost"]


@contextmanager
def stop_signals():
    """For a command that serves until stopped: inside the block SIGINT (Ctrl-C) and SIGTERM set
    the yielded threading.Event instead of raising, and its ``signum`` says which came first; the
    previous handlers come back after it."""
    stop = threading.Event()
    stop.signum = None

    def on_signal(signum, frame):
        if stop.signum is None:
            stop.signum = signum
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        restore_signal_handlers(old, stopped=stop.signum is not None)


def bus_fault(exc: BusError, prefix: str) -> Fault:
    """The Fault of a bus failure: its message (prefixed with what was being done, unless it is
    the port's own, which names the port) and its exit reason (port_lost, timeout, ...)."""
    message = str(exc) if isinstance(exc, PortError) else f"{prefix}: {exc}"
    return Fault(message, reason=exit_reason_of(exc))


def as_command_error(exc: BaseException, bus_prefix: str) -> Exception | None:
    """The BadInput or Fault a library error means for a command (None: not one of ours).
    A bus error's message is prefixed with `bus_prefix` (the port, or what was being done)."""
    if isinstance(exc, (BadInput, Fault)):
        return exc
    if isinstance(exc, GoalOutsideLimits):
        return BadInput(f"planned trajectory refused: {exc}")
    if isinstance(exc, (SessionError, PlanError, LogError, ModelMismatch)):
        return BadInput(str(exc))
    if isinstance(exc, EnableError) and exc.bus_error is not None:
        return Fault(str(exc), reason=exit_reason_of(exc.bus_error))
    if isinstance(exc, ServoMissing):                 # it did not answer: the exit reason a silent servo has
        return Fault(str(exc), reason="timeout")
    if isinstance(exc, RigError):
        return Fault(str(exc))
    if isinstance(exc, BusError):
        return bus_fault(exc, bus_prefix)
    if isinstance(exc, OSError):
        return BadInput(str(exc))
    return None


@contextmanager
def command_errors(bus_prefix: str):
    """Turn the library's errors raised inside the block into BadInput / Fault."""
    try:
        yield
    except Exception as exc:
        mapped = as_command_error(exc, bus_prefix)
        if mapped is None:
            raise
        raise mapped from None


def open_rig(session: Session):
    with command_errors(session.cfg.bus.port):
        return session.open_rig()


def start_of(rig):
    """Where the joints are (3,) rad (see controller.session.read_start), as a command's Fault."""
    with command_errors("reading the joint positions"):
        return read_start(rig)


def play_segments(session: Session, segments, args, progress: Progress, label: str, settle_s: float = 0.05,
                  figures=None):
    """Stream `segments` with the command's --record / --render, holding the end `settle_s` [s];
    `figures(result)` gives the run's figures for the recording (see controller.session.play)."""
    progress.label = label
    with command_errors(session.cfg.bus.port):
        return play(session, segments, record=getattr(args, "record", None), render=getattr(args, "render", None),
                    progress=progress, settle_s=settle_s, figures=figures)


def run_figures(cfg, phases, trajs, dropped, plan_report):
    """`figures(result)` for play_segments: the figures finish_run prints, for the recording."""
    return lambda res: summary(cfg, res, phases, trajs, dropped, res.exit_reason, plan_report)


def finish_run(cfg, args, res, phases, trajs, dropped, plan_report, out: Output, title: str, extra=None,
               problems=()) -> int:
    """Print the run's figures (and write --report), say how a fault ended, return the exit status.
    `extra`: figures to add at the end (dict), with a line each for the human output; `problems`:
    outputs of the run already lost (a line each, see controller.session.write_output)."""
    problems = list(problems)
    figures = summary(cfg, res, phases, trajs, dropped, res.exit_reason, plan_report)
    if getattr(args, "report", None):
        from controller.plots import write_report
        with finishing():
            if write_output("--report", args.report, lambda: write_report(args.report, cfg, res, title=title), problems):
                figures["report"] = str(args.report)
    if getattr(args, "record", None):
        figures["recording"] = str(args.record)
    said = recording_lost(res)
    if problems or said:
        figures["not_written"] = [*said, *problems]
    print_run(figures, out, extra)
    return outputs_lost(problems, out, end_of_run(res, out), said)


def recording_lost(res) -> list[str]:
    """The line of a run's recording that stopped part way (a full disk; the recorder said it on
    stderr when it happened), or none: for outputs_lost's `said`."""
    return [res.recording_error] if res is not None and res.recording_error else []


def outputs_lost(problems, out: Output, code: int, said=()) -> int:
    """One line for each output a finished run could not write; the exit status at least 1 then.
    `said`: outputs lost whose line is on stderr already (recording_lost): counted, not repeated."""
    for line in problems:
        out.error(line)
    return max(code, 1) if problems or said else code


def print_run(figures: dict, out: Output, extra=None) -> None:
    """The figures of a run, human or JSON; `extra` is a dict key -> (value, human line) added last."""
    human = human_summary(figures)
    for key, (value, line) in (extra or {}).items():
        figures[key] = value
        human += f"\n  {line}"
    out.result(figures, human)


def end_of_run(res, out: Output) -> int:
    """The fault line of a run that did not finish, and its exit status."""
    if res.exit_reason == "port_lost":
        # nothing can reach the servos: say so rather than claim a stop
        out.error(f"{res.fault}; no safe stop could be sent: the servos keep their last goal")
    elif res.exit_reason not in ("done",):
        out.error(f"{res.fault or res.exit_reason}; stopped safely "
                  f"({'within' if res.stopped_within_limits else 'NOT within'} the limits)")
    return exit_code(res.exit_reason)
