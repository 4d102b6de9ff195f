"""The `gimbal` command's entry point: the parser (global options before or after the command
name), the command groups it dispatches to, and the exit status of every failure.

    gimbal [--config FILE] [--port PORT] [--clock virtual|wall] [--json] COMMAND ...

Exit status: 0 done; 1 a runtime or hardware fault (after a safe stop); 2 bad input (usage,
config, log, unreachable target: a one-line reason on stderr and nothing sent to any servo);
130 stopped by Ctrl-C or SIGTERM (after a safe stop); 141 the output pipe was closed. Every
input is validated and every trajectory planned before the bus is opened; the only bus traffic
before the first goal is identification (ping) and reading where the joints are.

``--port sim`` (the bundled configs' default) starts the simulated rig in-process. The
controller never imports the simulator: it finds it through the Python entry point group
``gimbal.backends`` (name "sim"), so the product runs without it.

Angles on the command line are degrees unless ``--rad``; printed angles say their unit.
"""
from __future__ import annotations

import argparse
import os
import re
import sys
import traceback
from pathlib import Path

from controller.cli.bringup import register as register_bringup
from controller.cli.bus import register as register_bus
from controller.cli.live import register as register_live
from controller.cli.motion import register as register_motion
from controller.cli.replay import register as register_replay
from controller.cli.simulate import register as register_simulate
from controller.cli.validate import register as register_validate
from controller.cli.view import register as register_view
from controller.cli.inputs import resolve_config
from controller.cli.output import (EXIT_BAD_INPUT, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, EXIT_PIPE, PROG, BadInput, Fault,
                                   Output, StdoutError, wants_json)
from controller.config import ConfigError, load_rig
from controller.dynamixel import BusError
from controller.rig import RigError
from controller.stream import exit_reason_of

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_FAULT", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED", "DEFAULT_CONFIG",
           "COMMAND_GROUPS"]

DEFAULT_CONFIG = "config/camera_gimbal.toml"
# Set to show the Python traceback of an internal error instead of its one-line summary.
DEBUG_ENV = "GIMBAL_DEBUG"
# Each command group's register(subparsers, parents) adds its commands, in this order.
COMMAND_GROUPS = (register_motion, register_replay, register_bus, register_simulate, register_validate,
                  register_bringup, register_view, register_live)


class _Parser(argparse.ArgumentParser):
    # A word that starts with '-' is a value, not an option, when it reads as a number: also with an
    # exponent, and -inf / -nan (argparse's own test knows only -1 and -1.5: `--euler -1e-3 0 0`
    # said "expected 3 arguments"). No option of ours looks like a number.
    NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = self.NEGATIVE_NUMBER

    def error(self, message):               # one line, exit 2 (POSIX usage error)
        raise BadInput(f"{self.prog}: {message} (see {self.prog} --help)")


def _global_options(p: argparse.ArgumentParser, defaults: bool) -> None:
    """The options every command takes. On the main parser they carry the defaults; repeated on
    each command (defaults suppressed) they may also follow the command name."""
    def d(value):
        return value if defaults else argparse.SUPPRESS
    p.add_argument("--config", default=d(DEFAULT_CONFIG),
                   help=f"rig TOML file (default {DEFAULT_CONFIG}, found beside the project if not in cwd)")
    p.add_argument("--port", default=d(None), help="serial device, or 'sim' for the simulated rig (default: the config's)")
    p.add_argument("--clock", choices=("virtual", "wall"), default=d("wall"),
                   help="simulated rig only: virtual runs as fast as the CPU allows (default wall)")
    p.add_argument("--json", action="store_true", default=d(False), help="print one JSON object as the last line of output")
    p.add_argument("--sim-fault", action="append", default=d(None), metavar="SPEC",
                   help="simulated rig only (--port sim): inject a bus fault, repeatable, e.g. silent:2@1.5 "
                        "(the specs of `gimbal sim --fault`; README: Test your program against a failing bus)")
    p.add_argument("--fault-seed", type=int, default=d(0), metavar="N",
                   help="seed of the random faults (crc, drop, late) of --sim-fault and `sim --fault` (default 0)")


def build_parser() -> argparse.ArgumentParser:
    """The `gimbal` argument parser; each parsed command carries its `handler(args, cfg, out)`."""
    parser = _Parser(prog=PROG, description="Command a servo-driven 3-axis gimbal: point it, replay attitude "
                     "logs, plan trajectories; --port sim drives the simulated rig.")
    _global_options(parser, defaults=True)
    common = _Parser(add_help=False)
    _global_options(common, defaults=False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for register in COMMAND_GROUPS:
        register(sub, [common])
    parser.set_defaults(handler=None, command_names=list(sub.choices))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the `gimbal` command with ``argv`` (default sys.argv[1:]); returns the exit status."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    argv = list(sys.argv[1:] if argv is None else argv)
    out = Output(wants_json(argv))
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:           # --help
            return int(exc.code or 0)
        out = Output(args.json)
        if args.command is None:
            names = ", ".join(args.command_names)
            raise BadInput(f"{PROG}: a COMMAND is required ({names}; see {PROG} --help)")
        cfg = load_rig(resolve_config(args.config))
        if args.port is not None:
            if not args.port.strip():
                raise BadInput("--port must not be empty")
            cfg = cfg.with_port(args.port)
        if args.sim_fault:
            cfg = cfg.with_sim_faults(args.sim_fault, args.fault_seed)
        return args.handler(args, cfg, out)
    except BadInput as exc:
        out.failure("bad_input", str(exc))
        return EXIT_BAD_INPUT
    except ConfigError as exc:
        out.failure("bad_input", f"config: {exc}")
        return EXIT_BAD_INPUT
    except (Fault, BusError, RigError) as exc:
        reason = exc.reason if isinstance(exc, Fault) else exit_reason_of(exc) if isinstance(exc, BusError) else "fault"
        out.failure(reason, str(exc), fault=True)
        return EXIT_FAULT
    except KeyboardInterrupt:
        out.failure("interrupted", "interrupted (Ctrl-C or SIGTERM)")
        return EXIT_INTERRUPTED
    except BrokenPipeError:                 # what read our output closed it: stop quietly, as a pipeline does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # (nor a traceback at exit's flush)
        return EXIT_PIPE
    except StdoutError as exc:
        out.error(exc.strerror)
        return EXIT_FAULT
    except Exception as exc:                # a bug of ours: still one line, never a traceback
        if os.environ.get(DEBUG_ENV):
            raise
        where = traceback.extract_tb(exc.__traceback__)[-1]
        out.failure("internal_error", f"internal error: {type(exc).__name__}: {exc} (at {Path(where.filename).name}:"
                                      f"{where.lineno}; please report it; {DEBUG_ENV}=1 shows the traceback)", fault=True)
        return EXIT_FAULT


if __name__ == "__main__":
    sys.exit(main())
