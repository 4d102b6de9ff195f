"""The `gimbal sim` command: the simulated rig's bus served on a pseudo-terminal for other programs
(any Dynamixel program can open it like a U2D2) until Ctrl-C, with bus faults injected on purpose
(`--fault SPEC`, the simulator's fault language: README "Test your program against a failing bus");
with --factory or --servo, servos on a desk for bring-up instead (factory-new, plugged in and out
by lines typed on stdin: README "Bring-up on real servos")."""
from __future__ import annotations

import importlib.metadata
import os
import sys
import threading
from contextlib import contextmanager

from controller.cli.output import EXIT_INTERRUPTED, EXIT_OK, BadInput
from controller.cli.runs import command_errors, stop_signals
from controller.session import SessionError, find_simulator

__all__ = ["register", "cmd_sim"]


def register(sub, parents) -> None:
    """Add sim to the subcommand parsers `sub` (global options from `parents`)."""
    p = sub.add_parser("sim", parents=parents, help="serve the simulated rig's bus on a pty for other programs (until Ctrl-C)")
    p.add_argument("--physics", choices=("mujoco", "ideal"), default="mujoco")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a bus fault (repeatable): silent:ID@T, crc:P, drop:P, late:P:MS, overload:ID@T, "
                        "overheat:ID@T, voltage:V@T, unplug@T; T s after the first packet, P a fraction 0..1 "
                        "(random ones seeded by --fault-seed)")
    desk = p.add_argument_group("a desk for bring-up (lines on stdin: connect NAME|all, disconnect NAME|all, "
                                "turn NAME DEG, status, help)")
    desk.add_argument("--factory", action="store_true",
                      help="the config's servos factory-new (ID 1, 57600 bit/s), mounted in the rig, none plugged in")
    desk.add_argument("--servo", default=None, metavar="MODEL", help="one servo alone, of this model (e.g. XM430-W350)")
    desk.add_argument("--id", type=int, default=1, help="--servo: its id (default 1)")
    desk.add_argument("--baudrate", type=int, default=None, help="--servo: its baud rate [bit/s]")
    desk.add_argument("--protocol", type=int, choices=(1, 2), default=2, help="--servo: its protocol (default 2)")
    desk.add_argument("--mount-ticks", type=int, nargs=3, default=None, metavar="TICKS",
                      help="--factory: physical tick of each joint's zero pose (default: seeded random)")
    desk.add_argument("--mount-sign", type=int, nargs=3, default=None, metavar="SIGN",
                      help="--factory: +1 or -1 per joint: which way the horn turns for a positive joint turn")
    desk.add_argument("--seed", type=int, default=0, help="--factory: seed of the random mounting (default 0)")
    desk.add_argument("--connect", action="append", default=None, metavar="NAME",
                      help="--factory: plug this servo (a joint name, or all) in at start")
    desk.add_argument("--link", default=None, metavar="PATH", help="also make PATH a symlink to the desk's pty")
    p.set_defaults(handler=cmd_sim)


def cmd_sim(args, cfg, out) -> int:
    if args.factory or args.servo:
        return _cmd_desk(args, cfg, out)
    with command_errors(cfg.bus.port):
        start = find_simulator()
    faults = list(cfg.bus.sim_faults) + list(args.fault)
    try:
        backend = start(cfg, clock="wall", physics=args.physics, faults=faults, fault_seed=args.fault_seed)
    except ValueError as exc:              # a bad --fault SPEC (or id): nothing started
        raise BadInput(f"sim --fault: {exc}") from None
    try:
        out.result({"port": backend.port, "config": str(cfg.path), "faults": faults, "exit_reason": "serving"},
                   backend.port)
        with stop_signals() as done:
            while not done.wait(0.2):
                if backend.unplugged:
                    out.error(f"sim: {backend.port} closed (unplug fault); the simulated rig is gone")
                    break
    finally:
        backend.close()
    reason = "interrupted" if done.is_set() else "port_lost"     # Ctrl-C / SIGTERM, or the unplug fault
    if out.as_json:                         # the last line says how it ended (the first said "serving")
        out.result({"port": backend.port, "exit_reason": reason}, "")
    return EXIT_INTERRUPTED if reason == "interrupted" else EXIT_OK


# ---- a desk for bring-up --------------------------------------------------------------------------
def _desk_backend():
    for ep in importlib.metadata.entry_points(group="gimbal.backends"):
        if ep.name == "desk":
            return ep.load()
    raise SessionError("--factory/--servo: no desk simulator is installed (entry point group 'gimbal.backends', "
                       "name 'desk')")


@contextmanager
def _linked(link, path):
    """``link`` a symlink to ``path`` while the block runs (an old symlink there is replaced)."""
    if link is None:
        yield
        return
    try:
        if os.path.islink(link):
            os.unlink(link)
        os.symlink(path, link)
    except OSError as exc:
        raise BadInput(f"--link {link}: {exc.strerror}") from None
    try:
        yield
    finally:
        if os.path.islink(link) and os.readlink(link) == path:
            os.unlink(link)


def _cmd_desk(args, cfg, out) -> int:
    if args.fault or cfg.bus.sim_faults:
        raise BadInput("sim: --fault serves the configured rig; it does not go with --factory or --servo")
    with command_errors(cfg.bus.port):
        start = _desk_backend()
    try:
        backend = start(cfg, physics=args.physics, factory=args.factory, servo=args.servo, servo_id=args.id,
                        baudrate=args.baudrate, protocol=args.protocol, mount_ticks=args.mount_ticks,
                        mount_sign=args.mount_sign, seed=args.seed, connect=args.connect or ())
    except ValueError as exc:                 # the desk's DeskError
        raise BadInput(f"sim: {exc}") from None
    try:
        with stop_signals() as done:      # handlers first: a SIGTERM right after the port still ends cleanly
            print("\n".join(backend.status()) + "\n" + backend.help, file=sys.stderr, flush=True)
            with _linked(args.link, backend.port):
                out.result({"port": backend.port, "config": str(cfg.path), "desk": backend.status(),
                            "exit_reason": "serving"}, backend.port)
                threading.Thread(target=_answer_commands, args=(backend.command,), name="desk-commands",
                                 daemon=True).start()
                while not done.wait(0.2):
                    pass
    finally:
        backend.close()
    return EXIT_OK


def _answer_commands(command) -> None:
    """Answer each stdin line with ``command(line)`` on stdout, until stdin ends."""
    for line in sys.stdin:
        answer = command(line)
        if answer:
            print(answer, flush=True)
