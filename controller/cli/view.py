"""The `gimbal view` command: a recording (CSV or MCAP) played back in the browser, with a time
slider, the target ghost, the measured rig and the error plot, until Ctrl-C."""
from __future__ import annotations

import sys

from controller.cli.output import EXIT_INTERRUPTED, BadInput
from controller.cli.runs import stop_signals

__all__ = ["register", "cmd_view", "add_web_option"]


def add_web_option(p, help_text: str, default=None) -> None:
    """--web [HOST:]PORT (host 127.0.0.1 unless given)."""
    p.add_argument("--web", default=default, metavar="[HOST:]PORT", help=help_text)


def register(sub, parents) -> None:
    """Add view to the subcommand parsers `sub` (global options from `parents`)."""
    p = sub.add_parser("view", parents=parents, help="play a recording (CSV or MCAP) back in the browser")
    p.add_argument("recording", help="a recording written by --record (.csv or .mcap)")
    add_web_option(p, "serve the page here (default 127.0.0.1:8080; port 0 picks a free one)", default="8080")
    p.add_argument("--play", action="store_true", help="start playing at once")
    p.set_defaults(handler=cmd_view)


def cmd_view(args, cfg, out) -> int:
    from controller.recording import RecordingError
    from controller.web import Playback, WebError, parse_address

    try:
        host, port = parse_address(args.web)
        playback = Playback(cfg, args.recording, host=host, port=port)
    except (WebError, RecordingError, ValueError) as exc:
        raise BadInput(str(exc)) from None
    except OSError as exc:
        raise BadInput(f"{args.recording}: {exc.strerror or exc}") from None
    try:
        for note in playback.notes:         # what a damaged recording lost: one line each, before the page's line
            print(f"gimbal: {' '.join(note.split())}", file=sys.stderr, flush=True)
        with stop_signals() as done:
            if args.play:
                playback.play()
            ticks = len(playback.t)
            out.result({"url": playback.url, "recording": str(args.recording), "ticks": ticks,
                        "duration_s": playback.duration, "notes": list(playback.notes), "exit_reason": "serving"},
                       f"{args.recording}: {ticks} tick{'s' if ticks != 1 else ''} over {playback.duration:.1f} s at "
                       f"{playback.url} (Ctrl-C to stop)")
            while not done.wait(0.2):
                pass
    finally:
        playback.close()
    if out.as_json:                         # the last line says how it ended (the first said "serving")
        out.result({"url": playback.url, "recording": str(args.recording), "exit_reason": "interrupted"}, "")
    return EXIT_INTERRUPTED
