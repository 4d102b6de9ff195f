"""The `gimbal` command (console script ``controller.cli:main``). The package's public names;
the parser is in controller.cli.main, one module per command group, imported only when the
command starts, so that a Ctrl-C while it loads is one line too."""
import sys

from controller.cli.output import EXIT_BAD_INPUT, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, PROG

__all__ = ["main", "EXIT_OK", "EXIT_FAULT", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED"]


def main(argv: list[str] | None = None) -> int:
    """Run the `gimbal` command with ``argv`` (default sys.argv[1:]); returns the exit status
    (controller.cli.main.main, after loading it)."""
    try:
        from controller.cli.main import main as run
    except KeyboardInterrupt:
        sys.stderr.write(f"{PROG}: interrupted while starting; nothing was sent to any servo\n")
        return EXIT_INTERRUPTED
    return run(argv)
