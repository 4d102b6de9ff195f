"""The `gimbal` console script's first step: load the command (controller.cli.main) and run it,
so that a Ctrl-C while its modules load is one line and exit 130, never a traceback; SIGTERM is
Ctrl-C throughout (before a run it ends the command in one line, during one the run stops safely;
it once killed the command outright while it loaded or planned); after the first, the next ones
are ignored until the command has written what it must (OneInterrupt)."""
import atexit
import contextlib
import json
import os
import signal
import sys
import threading

from controller.cli.output import EXIT_INTERRUPTED, PROG, wants_json

__all__ = ["main", "OneInterrupt", "command_signals", "REDELIVER_S"]

REDELIVER_S = 0.01   # [s] after a KeyboardInterrupt lost in a finalizer, when it is delivered again


def main(argv: list[str] | None = None) -> int:
    """Run the `gimbal` command with ``argv`` (default sys.argv[1:]); returns the exit status
    (controller.cli.main.main, after loading it). As the console script (no ``argv``, main
    thread), a Ctrl-C or SIGTERM that comes once the command has ended ends the process at once
    with that status, and in Python's last steps of shutdown is ignored (either once killed it
    with the signal: its status was lost)."""
    main_thread = threading.current_thread() is threading.main_thread()
    status = EXIT_INTERRUPTED
    try:
        with command_signals(restore=argv is not None):
            status = _run(argv)
        return status
    finally:
        if main_thread and argv is None:
            def exit_now(signum, frame):
                for stream in (sys.stdout, sys.stderr):
                    try:
                        stream.flush()
                    except (OSError, ValueError):
                        pass
                os._exit(status)
            for signum in (signal.SIGINT, signal.SIGTERM):
                signal.signal(signum, exit_now)
            # Python's own shutdown, after the exit functions, sets a signal with a handler of ours
            # back to the default (killed by it): from the exit functions on, they are ignored
            atexit.register(_ignore_signals)


@contextlib.contextmanager
def command_signals(restore: bool = True):
    """While a command runs (main thread only): SIGINT and SIGTERM go to a OneInterrupt, and a
    KeyboardInterrupt lost in a finalizer is delivered again (_redeliver_lost_interrupts). With
    `restore`, the old handlers come back after (the console script leaves its own in place)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    latch = OneInterrupt()
    old = {signum: signal.signal(signum, latch) for signum in (signal.SIGINT, signal.SIGTERM)}
    old_hook = sys.unraisablehook
    sys.unraisablehook = _redeliver_lost_interrupts(old_hook)
    try:
        yield latch
    finally:
        sys.unraisablehook = old_hook
        if restore:
            for signum, handler in old.items():
                signal.signal(signum, handler)


class OneInterrupt:
    """The command's SIGINT and SIGTERM handler: the first raises KeyboardInterrupt (the command
    stops as on Ctrl-C: before a run in one line, during one the run stops safely); the ones after
    it, and after a run that a signal stopped (``hold()``, controller.stream.restore_signal_handlers),
    are ignored, so that the stop, the figures and the outputs are not cut short (a second Ctrl-C
    once ended a stopped replay in 'interrupted', its report and figures lost)."""

    def __init__(self):
        self.held = False

    def __call__(self, signum, frame):
        if self.held:
            return
        self.held = True
        raise KeyboardInterrupt

    def hold(self) -> None:
        self.held = True


def _redeliver_lost_interrupts(previous):
    """A sys.unraisablehook: a KeyboardInterrupt that a signal raised inside a finalizer (a __del__,
    a weakref callback run by the garbage collector) is lost there, Python only printing it; this
    one delivers it again, once out of the finalizer (a SIGTERM while planning was lost so, the plan
    went on to exit 0, and its 'Exception ignored ... Traceback' reached stderr). Anything else goes
    to `previous`."""
    def hook(unraisable):
        if not isinstance(unraisable.exc_value, KeyboardInterrupt):
            previous(unraisable)
            return
        handler = signal.getsignal(signal.SIGINT)
        if isinstance(handler, OneInterrupt):
            handler.held = False             # not delivered: the next one is this one again
        # sent from another thread a moment later: sent from here, its handler ran inside this hook
        # and was lost again; should it land in a finalizer again, this hook sends it once more
        timer = threading.Timer(REDELIVER_S, os.kill, (os.getpid(), signal.SIGINT))
        timer.daemon = True
        timer.start()
    return hook


def _ignore_signals() -> None:
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.SIG_IGN)


def _run(argv) -> int:
    try:
        from controller.cli.main import main as run
    except KeyboardInterrupt:
        line = "interrupted while starting; nothing was sent to any servo"
        sys.stderr.write(f"{PROG}: {line}\n")
        if wants_json(sys.argv[1:] if argv is None else argv):
            print(json.dumps({"exit_reason": "interrupted", "error": line}), flush=True)
        return EXIT_INTERRUPTED
    return run(argv)
