"""The `gimbal replay` command: an attitude log reproduced on the rig (controller.replay), with
its figures, recording, report and video."""
from __future__ import annotations

from controller.cli.inputs import add_log_options, add_outputs, log_window
from controller.cli.output import BadInput, Progress
from controller.cli.runs import command_errors, end_of_run, outputs_lost, print_run, recording_lost
from controller.replay import auto_speed, replay

__all__ = ["register", "cmd_replay"]


def register(sub, parents) -> None:
    """Add replay to the subcommand parsers `sub` (global options from `parents`)."""
    p = sub.add_parser("replay", parents=parents, help="reproduce an attitude log on the rig")
    p.add_argument("log", help="PX4 .ulg, ArduPilot .bin, MAVLink .tlog, ROS bag or CSV")
    add_log_options(p)
    p.add_argument("--dry-run", action="store_true", help="plan and report; move nothing")
    add_outputs(p)
    p.add_argument("--web", default=None, metavar="[HOST:]PORT",
                   help="show the replay live in the browser here (host 127.0.0.1 unless given)")
    p.set_defaults(handler=cmd_replay)


def _page(args, cfg):
    """The replay's page for --web (its URL printed first), or None. BadInput for a bad address."""
    if args.web is None or args.dry_run:
        return None
    from controller.web import RigPage, WebError, parse_address

    try:
        page = RigPage(cfg, *parse_address(args.web), title=f"{cfg.name}: replay of {args.log}")
    except WebError as exc:
        raise BadInput(str(exc)) from None
    print(f"web {page.url}", flush=True)
    return page


def cmd_replay(args, cfg, out) -> int:
    progress = Progress(not args.json, "replay")
    window = log_window(args, args.log)
    planned = None
    page = _page(args, cfg)
    try:
        watch = ()
        if page is not None:
            from controller.web.live import TickWatcher
            watch = (TickWatcher(page),)
        with command_errors(cfg.bus.port):
            best = None
            if args.speed == "auto":
                window, best, planned = auto_speed(cfg, window, progress.note)
            outcome = replay(cfg, window, clock=args.clock, dry_run=args.dry_run, record=args.record,
                             report=args.report, render=args.render, progress=progress, note=progress.note,
                             planned=planned, watch=watch)
    finally:
        if page is not None:
            page.close()
    s = outcome.summary
    if page is not None:
        s["web"] = page.url
    if best is not None:  # the speed auto played at came from the log at its own pace
        s["max_exact_speed"] = min(1.0, best)
    said = recording_lost(outcome.result)
    if outcome.problems or said:
        s["not_written"] = [*said, *outcome.problems]
    line = f"played at {s['speed']:.3f} x real time; max exact speed {s.get('max_exact_speed', 0):.3f}"
    print_run(s, out, {"speed": (s["speed"], line)})
    code = 0 if outcome.result is None else end_of_run(outcome.result, out)
    return outputs_lost(outcome.problems, out, code, said)
