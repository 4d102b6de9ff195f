"""The `gimbal serve` command: a live rig (controller.live.RigController) serving JSON lines over
TCP and/or MAVLink Gimbal Protocol v2 until Ctrl-C (exit 130 after a safe stop) or a fault (exit 1).

    gimbal [--config C] [--port P] serve [--mavlink URL] [--listen [HOST:PORT]] [--record OUT.csv|.mcap]
                                         [--sysid N] [--compid N] [--status-rate HZ] [--no-manager]

With neither --mavlink nor --listen it listens for JSON lines on 127.0.0.1:8765. It first prints
one line per endpoint (``mavlink <url>``, ``listen <host>:<port>``), once each is serving, so a
script can read them and connect. Every option and both endpoints are checked, and bound, before
the rig is opened: bad input exits 2 with nothing sent to a servo.
"""
from __future__ import annotations

import contextlib

from controller.cli.output import EXIT_FAULT, EXIT_INTERRUPTED, BadInput
from controller.cli.runs import command_errors, stop_signals
from controller.session import check_output_paths

__all__ = ["register", "cmd_serve", "FAULT_REPORT_S", "STOP_WAIT_S"]

FAULT_REPORT_S = 0.3      # after a fault, the endpoints keep serving this long so clients hear it [s]
STOP_WAIT_S = 30.0        # ... once the safe stop is done (it gives up on a dead bus well before this)


def register(sub, parents) -> None:
    """Add serve to the subcommand parsers `sub` (global options from `parents`)."""
    from controller.live.jsonlines import DEFAULT_HOST, DEFAULT_PORT

    p = sub.add_parser("serve", parents=parents,
                       help="live control: take targets over JSON lines (TCP) and MAVLink until Ctrl-C")
    p.add_argument("--mavlink", default=None, metavar="URL",
                   help="be a MAVLink gimbal device on this pymavlink connection (udpin:127.0.0.1:14560, "
                        "tcp:HOST:PORT, /dev/ttyACM0,115200)")
    p.add_argument("--listen", nargs="?", const=f"{DEFAULT_HOST}:{DEFAULT_PORT}", default=None, metavar="HOST:PORT",
                   help=f"JSON lines over TCP on this address (default {DEFAULT_HOST}:{DEFAULT_PORT}; "
                        "the default endpoint when --mavlink is not given)")
    p.add_argument("--record", default=None, metavar="OUT.csv|OUT.mcap",
                   help="record every tick: CSV, or MCAP (.mcap) with Foxglove schemas")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    p.add_argument("--compid", type=int, default=154, help="MAVLink component id (default 154, MAV_COMP_ID_GIMBAL)")
    p.add_argument("--status-rate", type=float, default=10.0, metavar="HZ",
                   help="GIMBAL_DEVICE_ATTITUDE_STATUS rate (default 10 Hz)")
    p.add_argument("--no-manager", action="store_true",
                   help="MAVLink: be a device only (an autopilot is the gimbal manager)")
    p.add_argument("--web", default=None, metavar="[HOST:]PORT",
                   help="also serve the rig's page (3D view, controls, camera) here; host 127.0.0.1 unless given")
    p.set_defaults(handler=cmd_serve)


def _endpoints(args):
    """The JSON-lines address (or None) and the MAVLink check, before anything is opened."""
    from controller.live.jsonlines import DEFAULT_HOST, DEFAULT_PORT, parse_listen
    from controller.live.mavlink_link import MavlinkError, check_ids, check_status_rate

    if args.clock == "virtual":
        raise BadInput("serve: runs on the wall clock (drop --clock virtual)")
    listen = args.listen
    if listen is None and args.mavlink is None:
        listen = f"{DEFAULT_HOST}:{DEFAULT_PORT}"
    try:
        address = parse_listen(listen) if listen is not None else None
        check_status_rate(args.status_rate)
        check_ids(args.sysid, args.compid)
    except (ValueError, MavlinkError) as exc:
        raise BadInput(str(exc)) from None
    return address


def _web_address(args):
    """--web's (host, port), checked free before the rig is opened (BadInput otherwise), or None."""
    if args.web is None:
        return None
    from controller.web import WebError, parse_address
    from controller.web.page import check_free

    try:
        address = parse_address(args.web)
        check_free(*address)
    except WebError as exc:
        raise BadInput(str(exc)) from None
    return address


def cmd_serve(args, cfg, out) -> int:
    from controller.live import RigController
    from controller.live.jsonlines import JsonLinesServer
    from controller.live.mavlink_link import MavlinkError, open_connection

    address = _endpoints(args)
    with command_errors(cfg.bus.port):
        check_output_paths(cfg, record=args.record)
    json_server = conn = None
    with stop_signals() as stop:           # Ctrl-C (or SIGTERM) at any point: a safe stop, exit 130
        try:
            if address is not None:
                json_server = JsonLinesServer(None, *address)
                try:
                    json_server.bind()
                except OSError as exc:
                    raise BadInput(str(exc)) from None
            if args.mavlink is not None:
                try:
                    conn = open_connection(args.mavlink, args.sysid, args.compid)
                except MavlinkError as exc:
                    raise BadInput(str(exc)) from None
            web = _web_address(args)      # after the others are bound: --web on --listen's port is refused here
            with command_errors(cfg.bus.port):
                controller = RigController.open(cfg, clock="wall", record=args.record)
        except BaseException:
            if json_server is not None:
                json_server.close()
            if conn is not None:
                conn.close()
            raise
        return _serve(args, controller, json_server, conn, stop, out, web)


def _serve(args, controller, json_server, conn, stop, out, web=None) -> int:
    """Serve until a signal or a fault; report a fault to every client; stop safely."""
    from controller.live.mavlink import MavlinkGimbal

    gimbal = None
    fault = None
    view = None
    try:
        if web is not None:
            from controller.web.live import LiveView
            view = LiveView(controller, *web)
            print(f"web {view.url}", flush=True)
        if conn is not None:
            gimbal = MavlinkGimbal(controller, conn, status_rate_hz=args.status_rate, manager=not args.no_manager)
            gimbal.start()
            print(f"mavlink {args.mavlink}", flush=True)
        if json_server is not None:
            host, port = json_server.start(controller)
            print(f"listen {host}:{port}", flush=True)
        while not stop.wait(0.05):
            if controller.fault:
                break
        fault = controller.fault
        if fault:
            controller.wait_stopped(STOP_WAIT_S)          # the safe stop done: its final status is the fault's
            if json_server is not None:
                json_server.broadcast({"event": "fault", "error": fault})
            if gimbal is not None:
                gimbal.report_now()
            stop.wait(FAULT_REPORT_S)
    finally:
        # No command source may move the rig any more, and it stops now; then the page closes, which
        # may take seconds (a client that does not answer): the rig went on taking JSON-lines and
        # MAVLink commands for those seconds after Ctrl-C
        if json_server is not None:
            json_server.close()
        if gimbal is not None:
            gimbal.close()
        elif conn is not None:
            conn.close()
        if view is not None:
            view.controls.close()
        with contextlib.suppress(Exception):      # (a faulted controller has stopped already)
            controller.stop()
        if view is not None:
            view.close()
        final = controller.close()
    return _finish(args, final, fault, controller.fault_kind, controller.stopped_safely, out,
                   controller.recording_error)


def _finish(args, final, fault, kind, safe, out, recording_error=None) -> int:
    """The run's figures (human, or one JSON object: exit_reason as `gimbal` commands give it, and
    "fault" on a fault), the one line on stderr, the exit status."""
    reason = ("fault" if kind in ("", "internal") else kind) if fault else "interrupted"
    figures = {"exit_reason": reason, "ticks": final.ticks if final else 0,
               "late_ticks": final.late_ticks if final else 0, "skipped_ticks": final.skipped_ticks if final else 0,
               "counters": dict(final.counters) if final else {}}
    if args.record:
        figures["recording"] = str(args.record)
    if recording_error:                 # (said on stderr when it happened)
        figures["not_written"] = [recording_error]
    if fault:
        figures["fault"] = fault
    figures["stopped_safely"] = safe
    human = (f"served {figures['ticks']} ticks ({figures['late_ticks']} late, {figures['skipped_ticks']} skipped)"
             + (f"; bad or ignored messages: {figures['counters']}" if figures["counters"] else "")
             + (f"\n  recording: {args.record}" if args.record else ""))
    out.result(figures, human)
    stop = "stopped safely" if safe else "no safe stop could be sent: the servos keep their last goal"
    if fault:
        out.error(f"{fault}; {stop}")
        return EXIT_FAULT
    out.error(f"stopped by Ctrl-C; {stop}")
    return EXIT_INTERRUPTED
