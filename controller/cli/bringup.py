"""The bring-up commands of `gimbal`: `scan --all` (every baud rate and protocol), `setup` (one
servo at a time gets its joint's id and settings) and `calibrate` (each joint's zero and sign,
written into the config's text), on controller.bringup.

Prompts go to stderr and wait for Enter on stdin (`--yes`: no waiting, for scripts); results go
to stdout (with --json, one JSON object as the last line). Exit status: 2 for bad input or a
refusal before anything was written (unknown joint, servos sharing an id, another model than
the config's), 1 for a bus fault or a step that failed part way (the message says what was
written), 0 done. A Ctrl-C or SIGTERM while one servo is being set up, or while `calibrate --write`
writes the servos and the config, takes effect once that is done (exit 130), so that neither is
left half written.
"""
from __future__ import annotations

import signal
import sys
import threading
import tomllib
from contextlib import contextmanager
from dataclasses import asdict, replace

from controller.bringup import (
    BringupFault, BringupRefused, ConfigEditError, ScanReport, apply_zero, check_editable, check_servo_mode,
    check_writable, choose_servo, edit_joint_keys, measure_sign, parse_bauds, parse_ids, plan_zero, positive_direction,
    scan_bus, setup_servo, unplaced, write_joint_keys)
from controller.cli.output import EXIT_OK, BadInput, Fault
from controller.cli.runs import command_errors
from controller.config import DYNAMIXEL_BAUDRATES, ConfigError, rig_from_dict
from controller.dynamixel import BusError, BusTimeout, DynamixelBus, ModelMismatch, sdk_supports_baudrate
from controller.session import Session
from controller.stream import exit_reason_of

__all__ = ["register", "add_scan_all_options", "cmd_scan_all", "cmd_setup", "cmd_calibrate"]


def register(sub, parents) -> None:
    """Add setup and calibrate to the subcommand parsers `sub` (global options from `parents`)."""
    p = sub.add_parser("setup", parents=parents,
                       help="give new servos, one at a time, their joint's id, baud rate, mode and limits")
    p.add_argument("--joint", action="append", default=None, metavar="NAME",
                   help="set up this joint's servo (repeat for more; default every joint, outer first)")
    p.add_argument("--yes", action="store_true", help="do not wait for Enter (the servo is connected already)")
    p.add_argument("--bauds", default=None, metavar="LIST",
                   help="look for the servo at these baud rates only, e.g. 57600,1M (default every one)")
    p.add_argument("--protocol", choices=("2", "both"), default="both",
                   help="2: look for Protocol 2.0 servos only; both (default): Protocol 1.0 too where no 2.0 "
                        "servo answers (one ping per id and speed: slow)")
    p.add_argument("--ids", default=None, metavar="LIST",
                   help="Protocol 1.0 search: these ids only, e.g. 0-20 (default every id)")
    p.set_defaults(handler=cmd_setup)
    p = sub.add_parser("calibrate", parents=parents,
                       help="record each joint's zero_ticks at the zero pose and check its sign (torque off)")
    p.add_argument("--joint", action="append", default=None, metavar="NAME",
                   help="calibrate this joint (repeat for more; default every joint)")
    p.add_argument("--here", action="store_true", help="the present pose is the zero pose (no sign check)")
    p.add_argument("--write", action="store_true", help="write the results: the config file in place, and any "
                                                        "Homing Offset and position limits on the servos")
    p.add_argument("--yes", action="store_true", help="do not wait for Enter (implies --here)")
    p.set_defaults(handler=cmd_calibrate)


def add_scan_all_options(p) -> None:
    """`scan`'s --all and its options (the plain scan stays at the config's baud rate)."""
    p.add_argument("--all", action="store_true",
                   help="every Dynamixel baud rate and Protocol 2.0 and 1.0 (slow: 1.0 pings one id at a time)")
    p.add_argument("--bauds", default=None, metavar="LIST",
                   help="--all: these baud rates only, e.g. 57600,1M (default all eight)")
    p.add_argument("--protocol", choices=("1", "2", "both"), default="both", help="--all: which protocols (default both)")
    p.add_argument("--ids", default=None, metavar="LIST",
                   help="--all: ids for one-at-a-time pings, e.g. 0-20 (default every id)")


# ---- shared ---------------------------------------------------------------------------------------
def _say(out):
    """Progress lines: stdout for people, stderr under --json (stdout keeps its one object)."""
    stream = sys.stderr if out.as_json else sys.stdout
    return lambda text: print(text, file=stream, flush=True)


def _wait_for_enter(args, prompt: str) -> None:
    print(prompt + (" [--yes: not waiting]" if args.yes else " Press Enter when ready."), file=sys.stderr, flush=True)
    if args.yes:
        return
    stdin = sys.stdin                      # None when the command started with stdin closed (<&-)
    try:
        line = stdin.readline() if stdin is not None else ""
    except (OSError, ValueError):          # a closed or unreadable stream: no one can press Enter
        line = ""
    if not line:
        raise BadInput("stdin closed while waiting for Enter; give --yes to run without waiting")


def _joints(cfg, names):
    if not names:
        return list(cfg.joints)
    known = {j.name: j for j in cfg.joints}
    for n in names:
        if n not in known:
            raise BadInput(f"--joint {n}: {cfg.path} has no such joint (joints: {', '.join(known)})")
    if len(set(names)) != len(names):
        raise BadInput(f"--joint: a joint is named twice ({', '.join(names)})")
    return [j for j in cfg.joints if j.name in names]


@contextmanager
def _bus(cfg, args, baudrate: int):
    """A DynamixelBus at ``baudrate`` on the config's port (the simulated rig's for "sim")."""
    with command_errors(cfg.bus.port):
        session = Session(cfg, args.clock)
    try:
        b = session.cfg.bus
        try:
            bus = DynamixelBus(b.port, baudrate, timeout_ms=b.timeout_ms, retries=b.retries, warn_latency=False)
        except BusError as exc:
            raise Fault(str(exc), reason=exit_reason_of(exc)) from None
        except ValueError as exc:
            raise Fault(str(exc)) from None
        try:
            yield session, bus
        finally:
            bus.close()
    finally:
        session.close()


@contextmanager
def _bringup_errors():
    try:
        yield
    except BringupRefused as exc:
        raise BadInput(str(exc)) from None
    except BusError as exc:                  # its exit reason (port_lost, timeout, ...), as every command's
        raise Fault(str(exc), reason=exit_reason_of(exc)) from None
    except BringupFault as exc:
        raise Fault(str(exc)) from None
    except (ConfigEditError, ConfigError) as exc:
        raise BadInput(str(exc)) from None


@contextmanager
def _finish_first(say, what: str):
    """The body runs to its end whatever Ctrl-C or SIGTERM come meanwhile (main thread only): a
    write sequence cut part way would leave servos, or servos and config, disagreeing with no one
    told. A signal that came is then delivered as it would have been (the command stops: exit 130),
    unless the body failed (its error says what was written, and the command ends anyway)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def hold(signum, frame):             # (no printing here: it may land inside another print)
        caught.append(signum)

    old = {signum: signal.signal(signum, hold) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler)
    if caught:                           # (only reached when the body ended normally)
        say(f"interrupted: {what} was finished first (stopped part way, it would be left half done); "
            "stopping now")
        signum = caught[0]
        handler = old[signum]
        if callable(handler):
            handler(signum, None)        # the command's own (OneInterrupt): KeyboardInterrupt, or held
        elif handler != signal.SIG_IGN:
            raise KeyboardInterrupt


def _where(s) -> str:
    firmware = f", firmware {s.firmware}" if s.firmware is not None else ""
    return f"ID {s.id} at {s.baudrate} bit/s, Protocol {s.protocol}.0: {s.model_name} (model {s.model_number}{firmware})"


# ---- scan --all -----------------------------------------------------------------------------------
def cmd_scan_all(args, cfg, out) -> int:
    """`gimbal scan --all`: every servo at every baud rate and protocol asked for."""
    if not args.all:
        raise BadInput("scan: --bauds, --ids and --protocol go with --all")
    try:
        bauds = parse_bauds(args.bauds) if args.bauds else DYNAMIXEL_BAUDRATES
        ids = parse_ids(args.ids, 253 if args.protocol != "2" else 252) if args.ids else None
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    protocols = {"1": (1,), "2": (2,), "both": (2, 1)}[args.protocol]
    first = next((b for b in bauds if sdk_supports_baudrate(b)), None)
    say = _say(out)
    report = ScanReport()
    if first is None:
        report.skipped = {b: "dynamixel-sdk cannot set this line speed" for b in bauds}
    else:
        with _bus(cfg, args, first) as (session, bus), _bringup_errors():
            say(f"scanning {cfg.bus.port if cfg.bus.port != 'sim' else 'the simulated rig'}: "
                f"Protocol {' and '.join(f'{p}.0' for p in protocols)} at {', '.join(map(str, bauds))} bit/s")
            report = scan_bus(bus, bauds, protocols, ids, progress=lambda text: say(f"  {text} ..."))
    lines = [f"{'id':>3}  {'model':<12} {'number':>6}  {'firmware':>8}  {'baud [bit/s]':>12}  protocol"]
    for s in sorted(report.servos, key=lambda s: (s.baudrate, s.protocol, s.id)):
        lines.append(f"{s.id:>3}  {s.model_name:<12} {s.model_number:>6}  {s.firmware if s.firmware is not None else '-':>8}  "
                     f"{s.baudrate:>12}  {s.protocol}.0")
    if not report.servos:
        lines = ["no servo answered"]
    for d in report.duplicates:
        which = f"id {d.id}" if d.id is not None else "some id"
        lines.append(f"duplicate: {which} at {d.baudrate} bit/s (Protocol {d.protocol}.0): {d.detail}; "
                     "connect those servos one at a time and give each its own id (gimbal setup)")
    for baud, why in report.skipped.items():
        lines.append(f"skipped {baud} bit/s: {why}")
    out.result({**report.as_dict(), "exit_reason": "done"}, "\n".join(lines))
    return EXIT_OK


# ---- setup ----------------------------------------------------------------------------------------
def cmd_setup(args, cfg, out) -> int:
    joints = _joints(cfg, args.joint)
    if not sdk_supports_baudrate(cfg.bus.baudrate):
        raise BadInput(f"{cfg.path}: bus.baudrate {cfg.bus.baudrate}: dynamixel-sdk cannot talk at this speed "
                       "(it stops at 4000000 bit/s); choose another in the config")
    try:
        bauds = [b for b in (parse_bauds(args.bauds) if args.bauds else DYNAMIXEL_BAUDRATES) if sdk_supports_baudrate(b)]
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    if not bauds:
        raise BadInput(f"--bauds {args.bauds}: dynamixel-sdk can set none of these speeds")
    if args.ids and args.protocol == "2":
        raise BadInput("--ids bounds the Protocol 1.0 search, which --protocol 2 leaves out: give one of them")
    try:
        ids = parse_ids(args.ids, 253) if args.ids else None
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    if cfg.bus.baudrate not in bauds:     # servos already set up sit there: they must be seen
        bauds.append(cfg.bus.baudrate)
    say = _say(out)
    results = []
    with _bus(cfg, args, cfg.bus.baudrate) as (session, bus), _bringup_errors():
        for joint in joints:
            _wait_for_enter(args, f"joint {joint.name!r}: connect its servo ({joint.servo_model}, to become ID "
                                  f"{joint.servo_id} at {cfg.bus.baudrate} bit/s) alone, or with servos already set up.")
            say(f"{joint.name}: looking for its servo at {', '.join(map(str, bauds))} bit/s (Protocol 2.0) ...")
            report = scan_bus(bus, bauds, (2,), name_duplicates=False)
            if not unplaced(report, cfg, joint) and not report.duplicates and args.protocol == "both":
                none = "no Protocol 2.0 servo" + (" but those set up already" if report.servos else "")
                say(f"{joint.name}: {none}; looking for Protocol 1.0 ones (one ping per id and "
                    "speed: about 5 s per speed at a 20 ms timeout) ...")
                older = scan_bus(bus, bauds, (1,), ids)    # beside the set-up ones, which choose_servo must see
                report = ScanReport(report.servos + older.servos, older.duplicates, {**report.skipped, **older.skipped})
            found = choose_servo(report, cfg, joint)
            say(f"{joint.name}: found {_where(found)}")
            with _finish_first(say, f"setting up {joint.name}'s servo"):
                steps = setup_servo(bus, cfg, joint, found, say=lambda text, n=joint.name: say(f"  {n}: {text}"))
            say(f"{joint.name}: servo ID {joint.servo_id} at {cfg.bus.baudrate} bit/s, every item read back")
            results.append({"joint": joint.name, "found": {"id": found.id, "baudrate": found.baudrate,
                                                           "protocol": found.protocol, "model": found.model_name,
                                                           "firmware": found.firmware},
                            "servo_id": joint.servo_id, "baudrate": cfg.bus.baudrate,
                            "steps": [{"item": s.item, "before": s.before, "after": s.after} for s in steps]})
    out.result({"joints": results, "exit_reason": "done"},
               f"set up {len(results)} joint(s): " + ", ".join(f"{r['joint']} (ID {r['servo_id']})" for r in results))
    return EXIT_OK


# ---- calibrate ------------------------------------------------------------------------------------
def cmd_calibrate(args, cfg, out) -> int:
    joints = _joints(cfg, args.joint)
    here = args.here or args.yes
    say = _say(out)
    index = {j.name: k for k, j in enumerate(cfg.joints)}
    # Before any servo is touched (torque off lets a joint sag): the config's text must take the
    # edit (its zero_ticks, and sign where a turn may change it), and with --write be replaceable.
    try:
        text = cfg.path.read_text(encoding="utf-8")
        check_editable(text, {index[j.name]: ("zero_ticks",) + (() if here else ("sign",)) for j in joints},
                       str(cfg.path))
        if args.write:
            check_writable(cfg.path)
    except ConfigEditError as exc:
        raise BadInput(str(exc)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BadInput(f"{cfg.path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    with _bus(cfg, args, cfg.bus.baudrate) as (session, bus), _bringup_errors():
        for joint in joints:
            try:
                bus.expect_model(joint.servo_id, joint.servo_model)
            except ModelMismatch as exc:
                raise BadInput(f"joint {joint.name!r}: {exc.cause} (config {cfg.path})") from None
            except BusTimeout:
                raise Fault(f"joint {joint.name!r}: servo {joint.servo_id} does not answer at {cfg.bus.baudrate} "
                            f"bit/s on {cfg.bus.port}: run `gimbal setup --joint {joint.name}` first") from None
            check_servo_mode(bus, joint)
        was_on = [j for j in joints if bus.read(j.servo_id, "Torque Enable", allow_alert=True)]
        try:
            for j in was_on:
                bus.write(j.servo_id, "Torque Enable", 0)
            say(f"torque off on {', '.join(j.name for j in joints)}")
            result = _calibrate(args, cfg, text, bus, joints, here, index, say)
        except Exception as exc:
            _torque_back(bus, was_on, say, pending=exc)
            raise
        except BaseException:
            _torque_back(bus, was_on, say, pending=None, quiet=True)
            raise
        _torque_back(bus, was_on, say)
    human = [f"{cfg.path}:{c.line}: {c.old if c.old is not None else '(new line)'}  ->  {c.new}" for c in result["lines"]]
    verdict = ("written: " + str(cfg.path) + " (it loads)") if args.write and result["lines"] else \
        ("nothing to change" if not result["lines"] else "not written (give --write to apply)")
    out.result({"joints": result["joints"], "changes": [asdict(c) for c in result["lines"]],
                "written": bool(args.write and result["lines"]), "sign_checked": not here, "exit_reason": "done"},
               "\n".join(["config lines that change:"] + (human or ["  (none)"]) + [verdict]))
    return EXIT_OK


def _torque_back(bus, was_on, say, pending: Exception | None = None, quiet: bool = False) -> None:
    """Torque back on where calibrate found it on, each servo tried whatever the others do. A
    servo that cannot be given it back is a Fault, its message after ``pending``'s (the failure
    that ended the run, if any)."""
    back, failed = [], []
    for j in was_on:
        try:
            bus.write(j.servo_id, "Torque Enable", 1)
            back.append(j.name)
        except BusError as exc:
            failed.append(f"{j.name} ({exc})")
    if back and not quiet:
        say(f"torque back on on {', '.join(back)}, as it was")
    if failed and not quiet:
        first = f"{pending}; " if pending is not None else ""
        raise Fault(f"{first}torque could not be put back on: {'; '.join(failed)}") from None


def _calibrate(args, cfg, text, bus, joints, here, index, say) -> dict:
    if here:
        say("the present pose is the zero pose" + (" (--yes)" if args.yes and not args.here else " (--here)"))
    else:
        _wait_for_enter(args, "Move the rig to its zero pose (every joint angle 0: the pose the config's zero_ticks "
                              "describe) and hold it there.")
    present = {j.name: bus.read(j.servo_id, "Present Position", allow_alert=True) for j in joints}
    homing = {j.name: bus.read(j.servo_id, "Homing Offset", allow_alert=True) for j in joints}
    signs = {}
    if here:
        say("sign: not checked (nobody turns the joints with --here/--yes; run calibrate without them to check it)")
    else:
        for j in joints:
            before = bus.read(j.servo_id, "Present Position", allow_alert=True)
            _wait_for_enter(args, f"Turn {j.name} a little (10 to 30 deg) in its positive direction: "
                                  f"{positive_direction(j)}.")
            measured = measure_sign(j, before, bus.read(j.servo_id, "Present Position", allow_alert=True))
            signs[j.name] = measured
            if measured is None:
                say(f"{j.name}: sign not checked: it turned less than 2 deg")
            elif measured == j.sign:
                say(f"{j.name}: sign {j.sign} checked")
            else:
                say(f"{j.name}: sign MISMATCH: turning it positive moved servo {j.servo_id} the other way; "
                    f"the config says sign = {j.sign}, the rig says {measured}")
    # Every joint planned before anything is written: a zero that cannot be placed refuses the
    # whole run, so no servo gets an offset the config does not follow.
    plans = []
    for j in joints:
        sign = signs.get(j.name) or j.sign
        joint = j if sign == j.sign else replace(j, sign=int(sign))
        plans.append((j, joint, plan_zero(joint, present[j.name], homing[j.name])))
    changes: dict[int, dict[str, int]] = {}
    rows = []
    for j, joint, plan in plans:
        note = ""
        if plan.homing_new is not None:
            note = (f"; Homing Offset {plan.homing_now} -> {plan.homing_new} (its limits about {plan.present_ticks} "
                    f"leave the {j.operating_mode} range)" + ("" if args.write else ", to write with --write"))
        say(f"  {j.name}: servo {j.servo_id} reads {plan.present_ticks} at the zero pose -> zero_ticks "
            f"{plan.zero_ticks}{note}")
        changes[index[j.name]] = {"zero_ticks": plan.zero_ticks, **({"sign": joint.sign} if joint.sign != j.sign else {})}
        rows.append({"joint": j.name, "servo_id": j.servo_id, "present_ticks": plan.present_ticks,
                     "zero_ticks": plan.zero_ticks, "homing_offset": plan.homing_new if plan.homing_new is not None
                     else plan.homing_now, "homing_offset_written": bool(args.write and plan.homing_new is not None),
                     "position_limits": None, "sign": joint.sign, "sign_measured": signs.get(j.name)})
    # The new text is made and checked (it parses and loads) before any servo is written to.
    new_text, lines = edit_joint_keys(text, changes, str(cfg.path))
    rig_from_dict(tomllib.loads(new_text), cfg.path)
    if args.write:
        with _finish_first(say, f"writing the calibration to the servos and {cfg.path}"):
            lines = _write_calibration(cfg, bus, plans, rows, changes)
    return {"joints": rows, "lines": lines}


def _write_calibration(cfg, bus, plans, rows, changes) -> list:
    """Each plan's Homing Offset and limits on its servo, then the config's lines; the lines."""
    written: list[str] = []              # each servo item written and read back, across the joints
    try:
        for (j, joint, plan), row in zip(plans, rows):
            limits = apply_zero(bus, joint, plan, written)
            row["position_limits"] = list(limits) if limits else None
    except BringupFault as exc:
        if exc.done or exc.unconfirmed:
            raise Fault(f"{exc}; {cfg.path} was not changed: run calibrate --write again before moving the rig "
                        "(until then its zero_ticks may not match the servos)") from None
        raise Fault(f"{exc} (nothing was written before it); {cfg.path} was not changed") from None
    try:
        return write_joint_keys(cfg.path, changes)
    except (ConfigEditError, ConfigError) as exc:
        if not written:
            raise
        raise Fault(f"{exc}; the servos were written already ({', '.join(written)}): the config and the "
                    "servos now disagree, run calibrate --write again once the file can be written") from None

