"""The bus commands of `gimbal`: `scan` (the servos that answer at the config's baud rate; with
--all, at every baud rate and protocol: controller.cli.bringup), `status` (each joint's servo:
position, temperature, voltage, errors) and `torque on|off`."""
from __future__ import annotations

from contextlib import contextmanager

from controller.cli.bringup import add_scan_all_options, cmd_scan_all
from controller.cli.output import EXIT_FAULT, EXIT_OK, Fault
from controller.cli.runs import bus_fault, command_errors, open_rig
from controller.dynamixel import BusCRCError, BusError, BusTimeout, DynamixelBus
from controller.rig import release_torque
from controller.session import Session

__all__ = ["register", "cmd_scan", "cmd_status", "cmd_torque"]


def register(sub, parents) -> None:
    """Add scan, status and torque to the subcommand parsers `sub` (global options from `parents`)."""
    p = sub.add_parser("scan", parents=parents, help="list the servos that answer on the bus")
    add_scan_all_options(p)
    p.set_defaults(handler=cmd_scan)
    p = sub.add_parser("status", parents=parents, help="id, model, position, temperature, voltage and errors of each joint's servo")
    p.set_defaults(handler=cmd_status)
    p = sub.add_parser("torque", parents=parents, help="turn torque on or off on every joint")
    p.add_argument("state", choices=("on", "off"))
    p.set_defaults(handler=cmd_torque)


def _session(cfg, args) -> Session:
    with command_errors(cfg.bus.port):
        return Session(cfg, args.clock)


@contextmanager
def _open_rig(cfg, args, what: str):
    """The config's rig on its bus for the body; a bus error in it is the fault of `what`."""
    session = _session(cfg, args)
    try:
        rig = open_rig(session)
        try:
            yield rig
        except BusError as exc:
            raise bus_fault(exc, what) from None
    finally:
        session.close()


def cmd_scan(args, cfg, out) -> int:
    if args.all or args.bauds or args.ids or args.protocol != "both":
        return cmd_scan_all(args, cfg, out)
    session = _session(cfg, args)
    try:
        try:
            bus = DynamixelBus(session.cfg.bus.port, session.cfg.bus.baudrate,
                               timeout_ms=session.cfg.bus.timeout_ms, retries=session.cfg.bus.retries)
        except BusError as exc:
            raise bus_fault(exc, "scan") from None
        except ValueError as exc:
            raise Fault(str(exc)) from None
        try:
            found = bus.scan()
            unheard = _unheard(bus, session.cfg, found)
        except BusError as exc:
            raise bus_fault(exc, "scan") from None
        finally:
            bus.close()
    finally:
        session.close()
    found = sorted(found, key=lambda s: s.id)
    rows = [{"id": s.id, "model": s.model_name, "model_number": s.model_number, "firmware": s.firmware} for s in found]
    human = "id  model         firmware\n" + "\n".join(f"{r['id']:<3d} {r['model']:<13s} {r['firmware']}" for r in rows)
    lines = [f"servo {u['id']} (joint {u['joint']!r}): " + ("no reply" if u["reply"] == "none" else
                                                              "corrupt reply (CRC mismatch)") for u in unheard]
    data = {"servos": rows, "not_answering": unheard, "exit_reason": "done"}
    corrupt = [u for u in unheard if u["reply"] == "corrupt"]
    if corrupt:
        data["exit_reason"] = "fault"
        data["fault"] = (f"corrupt replies from servo(s) {', '.join(str(u['id']) for u in corrupt)} at "
                         f"{session.cfg.bus.baudrate} bit/s: noise on the line (cable, termination, power), "
                         "or servos at another speed (gimbal scan --all)")
    out.result(data, "\n".join([human if rows else "no servo answered", *lines]))
    if corrupt:
        out.error(data["fault"])
        return EXIT_FAULT
    return EXIT_OK


def _unheard(bus, cfg, found) -> list[dict]:
    """The config's joints whose servo the broadcast ping did not find, each pinged on its own:
    {"id", "joint", "reply": "none" or "corrupt"} (a servo whose reply is corrupt was left out of
    the list without a word, as if it were not there); a servo that answers now joins `found`."""
    seen = {s.id for s in found}
    out = []
    for joint in cfg.joints:
        if joint.servo_id in seen:
            continue
        try:
            found.append(bus.ping(joint.servo_id))
        except BusCRCError:
            out.append({"id": joint.servo_id, "joint": joint.name, "reply": "corrupt"})
        except BusTimeout:
            out.append({"id": joint.servo_id, "joint": joint.name, "reply": "none"})
    return out


def cmd_status(args, cfg, out) -> int:
    with _open_rig(cfg, args, "status") as rig:
        rows = rig.status()
    head = f"{'id':>3} {'joint':<8} {'model':<12} {'position [deg]':>14} {'temp [C]':>8} {'voltage [V]':>11} torque  errors"
    lines = [head] + [f"{r['id']:>3} {r['joint']:<8} {r['model']:<12} {r['position_deg']:>14.2f} {r['temperature_c']:>8.0f} "
                      f"{r['voltage_v']:>11.1f} {'on ' if r['torque'] else 'off'}     {', '.join(r['errors']) or '-'}" for r in rows]
    out.result({"servos": rows, "exit_reason": "done"}, "\n".join(lines))
    return EXIT_OK


def cmd_torque(args, cfg, out) -> int:
    if args.state == "off":
        return _torque_off(args, cfg, out)
    with _open_rig(cfg, args, f"torque {args.state}") as rig:
        rig.torque(args.state == "on")
    out.result({"torque": args.state, "servos": list(rig.ids), "exit_reason": "done"},
               f"torque {args.state} on servos {', '.join(map(str, rig.ids))}")
    return EXIT_OK


def _torque_off(args, cfg, out) -> int:
    """Every servo that answers is released, whichever do not (controller.rig.release_torque); a
    fault naming those that were not, and those that were."""
    session = _session(cfg, args)
    try:
        try:
            left = release_torque(session.cfg)
        except BusError as exc:            # the port itself
            raise bus_fault(exc, "torque off") from None
        except ValueError as exc:
            raise Fault(str(exc)) from None
    finally:
        session.close()
    ids = {j.name: j.servo_id for j in session.cfg.joints}
    released = [ids[name] for name, why in left.items() if why is None]
    failed = {name: why for name, why in left.items() if why is not None}
    if failed:
        raise Fault(f"torque off: released {'servos ' + ', '.join(map(str, released)) if released else 'no servo'}; "
                    "not released: " + "; ".join(f"joint {name!r} ({why})" for name, why in failed.items()))
    out.result({"torque": "off", "servos": released, "exit_reason": "done"},
               f"torque off on servos {', '.join(map(str, released))}")
    return EXIT_OK
