"""What the `gimbal` command says and how it ends: exit codes, the two failures a command raises
(BadInput, Fault), the output (human lines, or one JSON object as the last line with --json), and
the progress bar on a terminal."""
from __future__ import annotations

import json
import sys

__all__ = ["EXIT_OK", "EXIT_FAULT", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED", "EXIT_PIPE", "PROG", "BadInput", "Fault",
           "Output", "StdoutError", "Progress", "exit_code", "wants_json"]

EXIT_OK, EXIT_FAULT, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_PIPE = 141                 # 128 + SIGPIPE: what reads our output closed it (`gimbal ... | head -1`)
PROG = "gimbal"


class BadInput(Exception):
    """Bad input: exit 2 with this one-line message, nothing sent to a servo."""


class Fault(Exception):
    """A runtime or hardware fault: exit 1 with this one-line message; ``reason`` is the JSON
    exit_reason ("fault", or a bus failure's, see controller.stream.EXIT_REASONS)."""

    def __init__(self, message: str, reason: str = "fault"):
        super().__init__(message)
        self.reason = reason


def exit_code(reason: str) -> int:
    """The exit status of a run that ended with `reason` (controller.stream.EXIT_REASONS)."""
    return {"done": EXIT_OK, "interrupted": EXIT_INTERRUPTED}.get(reason, EXIT_FAULT)


class StdoutError(OSError):
    """Standard output could not be written (a full disk, a closed terminal): not a closed pipe."""


def wants_json(argv) -> bool:
    """--json among the arguments, as argparse takes it: whole or abbreviated (--js, --jso)."""
    return any(a.startswith("--js") and "--json".startswith(a) for a in argv)


class Output:
    """Where a command's results go: `result(data, human)` prints the human text, or under
    --json the data as one JSON object; `error(message)` one line on stderr."""

    def __init__(self, as_json: bool):
        self.as_json = as_json

    def result(self, data: dict, human: str) -> None:
        self._print(json.dumps(data, sort_keys=False) if self.as_json else human)

    @staticmethod
    def _print(text: str) -> None:
        try:
            print(text, flush=True)
        except BrokenPipeError:
            raise
        except OSError as exc:
            raise StdoutError(exc.errno, f"cannot write standard output ({exc.strerror or exc})") from None

    def error(self, message: str) -> None:
        line = " ".join(str(message).split())          # one line, always
        print(line if line.startswith(PROG) else f"{PROG}: {line}", file=sys.stderr, flush=True)

    def failure(self, reason: str, message: str, fault: bool = False) -> None:
        """A command that did not run (or stopped before any motion): the message on stderr, and
        under --json an object too ({"exit_reason", "error"}, and "fault" when it is one)."""
        self.error(message)
        if self.as_json:
            line = " ".join(str(message).split())
            data = {"exit_reason": reason, "error": line}
            if fault:
                data["fault"] = line
            self._print(json.dumps(data))


class Progress:
    """A one-line progress bar on stderr (only to a terminal, never under --json): call it as
    progress(k, n); `note(text)` prints a line above it."""

    def __init__(self, enabled: bool, label: str):
        self.enabled = enabled and sys.stderr.isatty()
        self.label = label
        self._last = -1

    def __call__(self, k: int, n: int) -> None:
        if not self.enabled or n <= 0:
            return
        pct = int(100 * k / n)
        if pct == self._last:
            return
        self._last = pct
        bar = "#" * (pct // 4) + "-" * (25 - pct // 4)
        sys.stderr.write(f"\r{self.label} [{bar}] {pct:3d}%")
        if k >= n:
            sys.stderr.write("\n")
        sys.stderr.flush()

    def note(self, text: str) -> None:
        if self.enabled:
            sys.stderr.write(text + "\n")
