"""What a person types to the `gimbal` command, validated before anything touches the bus: the
config path, a target orientation in any of its forms, its reachability, the log window to play,
and the options that name outputs."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from controller.cli.output import PROG, BadInput
from controller.kinematics import UnreachableError
from controller.logs import FORMATS, LogError, LogWindow, read_log_window
from controller.rotation import RotationError, look_at, quat_from_euler, quat_from_hpr, quat_normalize
from controller.live.targets import angles

__all__ = ["PROJECT_ROOT", "resolve_config", "add_target", "target_quat", "check_reachable", "add_log_options",
           "log_window", "add_outputs", "ALLOW_TRUNCATED_HELP"]

PROJECT_ROOT = Path(__file__).resolve().parents[2]


def resolve_config(path: str) -> Path:
    """The config file `path`, or the same relative path beside the project when it is not found
    from the current directory (so the bundled configs work from anywhere)."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    alt = PROJECT_ROOT / p
    return alt if alt.exists() else p


def add_target(p: argparse.ArgumentParser, required: bool) -> None:
    """The target orientation options (one of them) and their unit flags."""
    g = p.add_mutually_exclusive_group(required=required)
    g.add_argument("--quat", nargs=4, type=float, metavar=("W", "X", "Y", "Z"),
                   help="unit quaternion, scalar first, payload -> base")
    g.add_argument("--euler", nargs=3, type=float, metavar=("A", "B", "C"),
                   help="Euler angles in the order of --seq")
    g.add_argument("--hpr", nargs=3, type=float, metavar=("H", "P", "B"),
                   help="heading, pitch, bank (intrinsic YXZ of the rotation notes)")
    g.add_argument("--look-at", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="point the boresight along this base-frame direction, horizon level")
    p.add_argument("--seq", default=None, help="Euler sequence, scipy naming: 'ZYX' intrinsic, 'zyx' extrinsic")
    p.add_argument("--rad", action="store_true", help="angles are radians (default degrees)")


def target_quat(args, gimbal) -> np.ndarray | None:
    """The target of --quat/--euler/--hpr/--look-at as a unit quaternion (4,), None if none given;
    BadInput naming the option when it is not a usable orientation."""
    unit = "rad" if args.rad else "deg"
    if args.seq and args.euler is None:   # (it was dropped without a word with --quat, --hpr or --look-at)
        raise BadInput("--seq applies to --euler only (--hpr is heading, pitch, bank in that order; --quat and "
                       "--look-at have no sequence)")
    if args.rad and args.euler is None and args.hpr is None and getattr(args, "start_theta", None) is None \
            and (args.quat is not None or args.look_at is not None):
        raise BadInput("--rad applies to angles (--euler, --hpr" + (", --from" if hasattr(args, "start_theta") else "")
                       + "); --quat and --look-at have none")
    try:
        if args.quat is not None:
            q = np.array(args.quat, dtype=float)
            # any finite non-zero quaternion, normalised as scipy's Rotation.from_quat does (scaled
            # first: the norm of 1e308 overflows, and 1e-10 was refused as zero)
            if not np.all(np.isfinite(q)) or not np.any(q):
                raise BadInput(f"--quat {' '.join(f'{v:g}' for v in q)}: not a usable quaternion (zero, NaN or inf)")
            return quat_normalize(q / np.max(np.abs(q)))
        if args.euler is not None:
            if not args.seq:
                raise BadInput("--euler needs --seq (e.g. --seq ZYX for yaw, pitch, roll, intrinsic)")
            a = np.array(args.euler, dtype=float)
            _finite(a, "--euler", unit)
            return quat_from_euler(a, args.seq, degrees=not args.rad)
        if args.hpr is not None:
            a = np.array(args.hpr, dtype=float)
            _finite(a, "--hpr", unit)
            return quat_from_hpr(*a, degrees=not args.rad)
        if args.look_at is not None:
            d = np.array(args.look_at, dtype=float)
            if not np.all(np.isfinite(d)) or not np.any(d):
                raise BadInput(f"--look-at {' '.join(f'{v:g}' for v in d)}: need a non-zero direction")
            return look_at(d / np.max(np.abs(d)))   # (scaled: the norm of 1e300 overflowed, with a warning)
    except (RotationError, ValueError) as exc:
        if isinstance(exc, BadInput):
            raise
        raise BadInput(f"target: {exc}") from None
    return None


def _finite(a, flag, unit) -> None:
    if not np.all(np.isfinite(a)):
        raise BadInput(f"{flag}: angles must be finite numbers ({unit}), got {a.tolist()}")
    try:
        angles(a, flag, degrees=unit == "deg")
    except ValueError as exc:
        raise BadInput(str(exc)) from None


def check_reachable(cfg, q) -> None:
    """BadInput naming the rig and the joint when no joint solution of q fits the limits."""
    try:
        cfg.gimbal.nearest(q, np.zeros(3), cfg.limits.position)
    except UnreachableError as exc:
        raise BadInput(f"unreachable target on {cfg.name} ({cfg.path}): {exc}") from None


def add_log_options(p) -> None:
    """How to read and play a log: format, topic, columns, speed, start/end and yaw origin."""
    p.add_argument("--format", choices=("auto",) + FORMATS, default="auto", help="log format (default: detect)")
    p.add_argument("--topic", default=None, help="ROS bags: the sensor_msgs/Imu topic")
    p.add_argument("--columns", default=None, help="CSV: time and quaternion columns, as 't,qw,qx,qy,qz' header names")
    p.add_argument("--speed", type=_speed, default=1.0, metavar="X|auto",
                   help="play at this multiple of real time (default 1); 'auto': as fast as the rig follows the "
                        "whole log within 0.05 deg (its max exact speed, up to 1)")
    p.add_argument("--start", type=float, default=None, help="from this log time [s from its first sample]")
    p.add_argument("--end", type=float, default=None, help="to this log time [s from its first sample]")
    p.add_argument("--yaw-origin", choices=("first", "absolute"), default="first",
                   help="'first': the first sample is yaw 0 (default); 'absolute': the log's own heading")
    p.add_argument("--allow-truncated", action="store_true", help=ALLOW_TRUNCATED_HELP)


# (validate takes the same option)
ALLOW_TRUNCATED_HELP = ("read a log cut off while it was written (a ULog, CSV or ROS 1 bag whose last record "
                        "is incomplete, or a ROS 1 bag without its index: a crash, a pulled card): its complete "
                        "records before the cut")


def _speed(text: str):
    """--speed: a positive number or 'auto' (argparse type; its error names the option)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number or 'auto', got {text!r}") from None
    if not (value > 0 and np.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a positive number or 'auto', got {text!r}")
    return value


def log_window(args, path) -> LogWindow:
    """The LogWindow that the log options of `args` ask for, of the log at `path` (with `--speed
    auto`, at the log's own pace: the command then asks controller.replay.auto_speed)."""
    speed = 1.0 if args.speed == "auto" else args.speed
    try:
        window = read_log_window(path, format=args.format, topic=args.topic, columns=args.columns,
                                 yaw_origin=args.yaw_origin, start=args.start, end=args.end, speed=speed,
                                 allow_truncated=args.allow_truncated)
    except LogError as exc:
        raise BadInput(str(exc).splitlines()[0] if str(exc) else f"{path}: cannot read") from None
    # what the reader lost (a cut end, damaged samples dropped, a name that disagrees with the
    # content), one line each on stderr before anything is planned; every note is in --json's log_notes
    # (the reader's notes once reached no user of the command)
    for loss in window.log.losses:
        print(f"{PROG}: {path}: {' '.join(loss.split())}", file=sys.stderr, flush=True)
    return window


def add_outputs(p, render: bool = True) -> None:
    """--record, --report (and --render) of a command that moves the rig."""
    p.add_argument("--record", default=None, metavar="OUT.csv|OUT.mcap",
                   help="record every tick: CSV, or MCAP (.mcap) with Foxglove schemas")
    p.add_argument("--report", default=None, metavar="OUT.png", help="write a report plot")
    if render:
        p.add_argument("--render", default=None, metavar="OUT.mp4", help="simulated rig only: video of the run")
