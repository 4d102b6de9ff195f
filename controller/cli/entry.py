"""The `gimbal` console script's first step: load the command (controller.cli.main) and run it,
so that a Ctrl-C while its modules load is one line and exit 130, never a traceback."""
import json
import sys

from controller.cli.output import EXIT_INTERRUPTED, PROG, wants_json

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run the `gimbal` command with ``argv`` (default sys.argv[1:]); returns the exit status
    (controller.cli.main.main, after loading it)."""
    try:
        from controller.cli.main import main as run
    except KeyboardInterrupt:
        line = "interrupted while starting; nothing was sent to any servo"
        sys.stderr.write(f"{PROG}: {line}\n")
        if wants_json(sys.argv[1:] if argv is None else argv):
            print(json.dumps({"exit_reason": "interrupted", "error": line}), flush=True)
        return EXIT_INTERRUPTED
    return run(argv)
