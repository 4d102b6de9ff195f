"""The `gimbal` console script's first step: load the command (controller.cli.main) and run it,
so that a Ctrl-C while its modules load is one line and exit 130, never a traceback; SIGTERM is
Ctrl-C throughout (before a run it ends the command in one line, during one the run stops safely;
it once killed the command outright while it loaded or planned)."""
import json
import signal
import sys
import threading

from controller.cli.output import EXIT_INTERRUPTED, PROG, wants_json

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run the `gimbal` command with ``argv`` (default sys.argv[1:]); returns the exit status
    (controller.cli.main.main, after loading it)."""
    main_thread = threading.current_thread() is threading.main_thread()
    term = signal.signal(signal.SIGTERM, signal.default_int_handler) if main_thread else None
    try:
        try:
            from controller.cli.main import main as run
        except KeyboardInterrupt:
            line = "interrupted while starting; nothing was sent to any servo"
            sys.stderr.write(f"{PROG}: {line}\n")
            if wants_json(sys.argv[1:] if argv is None else argv):
                print(json.dumps({"exit_reason": "interrupted", "error": line}), flush=True)
            return EXIT_INTERRUPTED
        return run(argv)
    finally:
        if term is not None:
            signal.signal(signal.SIGTERM, term)
