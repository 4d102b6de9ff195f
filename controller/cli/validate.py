"""The `gimbal validate` command: many logs x rigs replayed through the simulated stack
(controller.validate), in this process, on local worker processes or on a Dask cluster, with
thresholds, a line per finished case, and JUnit XML, a Markdown summary, per-case files and JSON.

    gimbal validate [--config C]... [--jobs N | --scheduler ADDR] [--dry-run] [--speed S|auto]
                    [--max-rms DEG] [--max-p99 DEG] [--max-max DEG] [--junit FILE.xml]
                    [--summary FILE.md] [--out DIR] [--case-timeout S] [--json] LOG_OR_DIR...

Exit status: 0 every case within the thresholds, 1 any case failed or errored, 2 bad usage
(nothing ran), 130 Ctrl-C (the finished cases' outputs are written).

`--config` here is a rig of the batch and may be repeated; without one, the global `--config`
(`gimbal --config C validate ...`) or the default config is the one rig. The other global
options are taken here too: `--port` must be sim (validation is the simulated rig's job) and the
clock is always virtual.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
from pathlib import Path

from controller.cli.inputs import ALLOW_TRUNCATED_HELP, resolve_config
from controller.cli.output import EXIT_PIPE, BadInput
from controller.logs import FORMATS
from controller.session import SessionError, check_distinct, check_writable, finishing
from controller.validate import (AUTO_SPEED, DEFAULT_CASE_TIMEOUT_S, LOCAL, LogOptions, Thresholds, ValidateError,
                                 case_line, json_object, junit_xml, local_jobs, make_cases, markdown_summary, open_engine,
                                 validate)

__all__ = ["register", "cmd_validate"]


def register(sub, parents) -> None:
    """Add validate to the subcommand parsers `sub`. It declares the global options itself
    (not from `parents`): its --config appends a rig each time where the global one stores one."""
    p = sub.add_parser("validate", help="replay many logs on many rigs (simulated), with thresholds, for CI",
                       description="Replay every log (files, or folders searched recursively) on every rig "
                       "(--config, repeatable) through the simulated stack on the virtual clock, as "
                       "`gimbal --port sim --clock virtual replay LOG` does, and judge the figures.")
    p.add_argument("logs", nargs="+", metavar="LOG_OR_DIR", help="log files, or folders to search for logs")
    p.add_argument("--config", action="append", dest="configs", metavar="C", default=None,
                   help="a rig TOML file to validate on; repeat for several (default: the global --config)")
    p.add_argument("--port", default=argparse.SUPPRESS, help="must be sim: validation runs on the simulated rig")
    p.add_argument("--clock", choices=("virtual",), default=argparse.SUPPRESS, help="always virtual")
    p.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                   help="print one JSON object of every case's figures as the last line")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=_jobs, default=None, metavar="N",
                       help="local worker processes (default: the number of CPUs, at most one per case; 1 runs in this process)")
    where.add_argument("--scheduler", default=None, metavar="ADDR",
                       help=f"a running Dask cluster (tcp://HOST:PORT), or '{LOCAL}' for a LocalCluster")
    p.add_argument("--dry-run", action="store_true", help="plan each case only; run nothing")
    p.add_argument("--format", choices=("auto",) + FORMATS, default="auto", help="log format (default: detect)")
    p.add_argument("--topic", default=None, help="ROS bags: the sensor_msgs/Imu topic")
    p.add_argument("--columns", default=None, help="CSV: time and quaternion columns, as 't,qw,qx,qy,qz' header names")
    p.add_argument("--speed", type=_speed, default=1.0, metavar="S|auto",
                   help="play at this multiple of real time (default 1), or auto: the fastest exact speed")
    p.add_argument("--start", type=float, default=None, help="from this log time [s from its first sample]")
    p.add_argument("--end", type=float, default=None, help="to this log time [s from its first sample]")
    p.add_argument("--yaw-origin", choices=("first", "absolute"), default="first",
                   help="'first': the first sample is yaw 0 (default); 'absolute': the log's own heading")
    p.add_argument("--allow-truncated", action="store_true", help=ALLOW_TRUNCATED_HELP)
    for flag, what in (("--max-rms", "RMS"), ("--max-p99", "99th percentile"), ("--max-max", "largest")):
        p.add_argument(flag, type=_degrees, default=None, metavar="DEG",
                       help=f"fail a case whose {what} following error (attitude error outside the "
                       "departures the plan announces) exceeds DEG degrees")
    p.add_argument("--junit", default=None, metavar="FILE.xml", help="write JUnit XML (a testsuite per rig)")
    p.add_argument("--summary", default=None, metavar="FILE.md", help="write a Markdown table of every case")
    p.add_argument("--out", default=None, metavar="DIR", help="per case: its figures, recording and report PNG")
    p.add_argument("--case-timeout", type=_seconds, default=DEFAULT_CASE_TIMEOUT_S, metavar="S",
                   help=f"a case still running after S seconds is an error (default {DEFAULT_CASE_TIMEOUT_S:g})")
    p.set_defaults(handler=cmd_validate)


def _jobs(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return n


def _positive(text: str, what: str, allow_zero: bool) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return v


def _degrees(text: str) -> float:
    return _positive(text, "degrees >= 0", allow_zero=True)


def _seconds(text: str) -> float:
    return _positive(text, "seconds > 0", allow_zero=False)


def _speed(text: str):
    return AUTO_SPEED if text == AUTO_SPEED else _positive(text, f"a positive number or {AUTO_SPEED}", allow_zero=False)


class _Bar:
    """Finished cases as a bar on stderr (a terminal only, never under --json); the case lines
    go to stdout, so the bar is cleared before each and drawn again after it."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and sys.stderr.isatty()
        self.shown = False

    def clear(self) -> None:
        if self.enabled and self.shown:
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()
            self.shown = False

    def draw(self, k: int, n: int) -> None:
        if self.enabled and n:
            filled = 25 * k // n
            sys.stderr.write(f"\rvalidate [{'#' * filled}{'-' * (25 - filled)}] {k}/{n}")
            sys.stderr.flush()
            self.shown = True


def _output_path(flag: str, value):
    """The output file/folder of `flag`, its folder created now (BadInput when it cannot be)."""
    if value is None:
        return None
    path = Path(value)
    if flag != "--out":  # a file: written at the end, so tried now (it once failed after every case had run)
        try:
            check_writable(flag, path)
        except SessionError as exc:
            raise BadInput(str(exc)) from None
        return path
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"{flag} {value}: cannot create {path} ({exc.strerror or exc})") from None
    return path


def cmd_validate(args, cfg, out) -> int:
    if getattr(args, "port", None) not in (None, "sim"):
        raise BadInput(f"--port {args.port}: validate runs on the simulated rig only (--port sim)")
    try:
        thresholds = Thresholds(args.max_rms, args.max_p99, args.max_max)
        options = LogOptions(format=args.format, topic=args.topic, columns=args.columns, yaw_origin=args.yaw_origin,
                             start=args.start, end=args.end, speed=args.speed,
                             allow_truncated=args.allow_truncated)
        junit, summary = _output_path("--junit", args.junit), _output_path("--summary", args.summary)
        out_dir = _output_path("--out", args.out)
        configs = [resolve_config(c) for c in (args.configs or [args.config])]
        cases = make_cases(args.logs, configs, options, dry_run=args.dry_run, skip=[out_dir] if out_dir else ())
        read = {("a log", c.log) for c in cases} | {("--config", c.config) for c in cases}
        check_distinct([("--junit", junit), ("--summary", summary)], sorted(read, key=str))
        # By default no more local workers than cases (one case runs here, without starting any).
        # (nor more than cases when --jobs asks for more; past what this machine runs, refused)
        jobs = args.jobs if args.jobs is not None or args.scheduler else os.cpu_count() or 1
        if not args.scheduler:
            jobs = local_jobs(jobs, len(cases))
        engine = open_engine(jobs, args.scheduler)
    except (ValidateError, ValueError, SessionError) as exc:
        raise BadInput(str(exc)) from None
    logging.getLogger("distributed").setLevel(logging.ERROR)    # a lost worker is reported per case
    bar = _Bar(not args.json)
    dashboard = getattr(engine, "dashboard", None)            # Dask engines only
    if dashboard and not args.json:
        print(f"Dask dashboard: {dashboard}", file=sys.stderr, flush=True)

    piped = []                              # set when what reads stdout closed it: the run goes on, its files written

    def on_result(result, finished, total):
        bar.clear()
        if not piped:
            try:
                print(case_line(result, finished, total), flush=True)
            except BrokenPipeError:         # (it once ended the run at its first case, losing --junit and --summary)
                piped.append(True)
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        bar.draw(finished, total)

    # SIGTERM (a CI job cancelled, `kill`) ends the run as Ctrl-C does: the finished cases' outputs are
    # written (it once killed the run, and they were lost)
    term = signal.signal(signal.SIGTERM, signal.default_int_handler)
    def close():
        signal.signal(signal.SIGTERM, term)
        bar.clear()
        engine.close()

    # another Ctrl-C or SIGTERM while the workers close and the outputs are written is held off
    # (one inside Dask's close once ended the command there, the finished cases' outputs lost)
    try:
        bar.draw(0, len(cases))
        v = validate(cases, thresholds=thresholds, case_timeout_s=args.case_timeout, out_dir=out_dir,
                     on_result=on_result, engine=engine)
    except BaseException:
        with finishing():
            close()
        raise
    with finishing():
        close()
        return _report(v, args, out, junit, summary, out_dir, piped)


def _report(v, args, out, junit, summary, out_dir, piped) -> int:
    """Write --junit and --summary, print the outcome; the exit status."""
    written, unwritten = [], []
    files = (("--junit", "JUnit", junit, lambda: junit_xml(v)),
             ("--summary", "summary", summary, lambda: markdown_summary(v, summary)))
    for flag, label, path, text in files:
        if path is not None:
            try:  # (a file that could be written before the cases ran may not be now: the figures still print)
                path.write_text(text())
                written.append(f"{label} {path}")
            except OSError as exc:
                unwritten.append(f"{flag} {path}: cannot write it ({exc.strerror or exc})")
    if out_dir is not None:
        written.append(f"per case {out_dir}/")
    data = json_object(v)
    if unwritten:
        data["not_written"] = unwritten
    human = (f"{len(v.results)} cases: {v.count('pass')} passed, {v.count('fail')} failed, {v.count('error')} errors"
             f" ({v.wall_s:.1f} s on {v.engine})" + (f"; {', '.join(written)}" if written else ""))
    if v.interrupted:
        human = f"interrupted by Ctrl-C: {len(v.cancelled)} cases cancelled; " + human
        out.error(f"interrupted: {len(v.cancelled)} cases cancelled, outputs written for the {len(v.results)} finished")
    if out.as_json:
        print(json.dumps(data), flush=True)
    else:
        print(human, flush=True)
    for line in unwritten:
        out.error(line)
    if piped:
        return EXIT_PIPE
    return v.exit_status if not unwritten else max(v.exit_status, 1)
