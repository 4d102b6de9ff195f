"""The `gimbal` command (console script ``controller.cli:main``). The package's public names;
the parser is in controller.cli.main, one module per command group, loaded by
controller.cli.entry only when the command starts (a Ctrl-C while it loads is one line too)."""
from controller.cli.entry import main
from controller.cli.output import EXIT_BAD_INPUT, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK

__all__ = ["main", "EXIT_OK", "EXIT_FAULT", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED"]
