"""The cases of a batch validation: the logs found in the files and folders given (every format
`gimbal replay` reads), crossed with the rigs (config files), each a picklable `Case` that any
worker can run.

    cases = make_cases(["../shared/data/logs"], ["config/camera_gimbal.toml", "config/attitude_rig.toml"],
                       LogOptions(end=10.0))

A file named on the command line is always a case (a log that cannot be read is that case's
error, never the run's). In a folder, searched recursively, a file is a log when its name ends
in a suffix a reader knows (controller.logs.EXTENSIONS) or its first bytes name a binary format
(controller.logs.detect_format); a folder holding a ROS 2 bag (its metadata.yaml) is
one log. Hidden files and folders, and the run's own output folder, are skipped.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from controller.config import ConfigError, load_rig
from controller.logs import EXTENSIONS, FORMATS, LogError, detect_format

__all__ = ["Case", "LogOptions", "ValidateError", "find_logs", "make_cases", "AUTO_SPEED"]

# `--speed auto`: replay each log at the fastest speed the rig still follows exactly (its
# max_exact_speed, issue 12), as `gimbal replay --speed auto` does (controller.replay.auto_speed);
# a log exact only below controller.replay.MIN_AUTO_SPEED is that case's one-line error.
AUTO_SPEED = "auto"


class ValidateError(ValueError):
    """The validation cannot start as asked (a path that does not exist, a folder without logs, a
    bad config or option): bad usage, nothing ran. The message is one line naming what is wrong."""


@dataclass(frozen=True)
class LogOptions:
    """How every log of the run is read and played, as `gimbal replay` takes them: `format`
    ("auto" or one of controller.logs.FORMATS), `topic` (ROS bags), `columns` (CSV), `yaw_origin`
    ("first" or "absolute"), `start`/`end` [s from the log's first sample], `speed` (a multiple of
    real time, or AUTO_SPEED), `allow_truncated` (read a log cut off while written)."""

    format: str = "auto"
    topic: str | None = None
    columns: str | None = None
    yaw_origin: str = "first"
    start: float | None = None
    end: float | None = None
    speed: float | str = 1.0
    allow_truncated: bool = False

    def check(self) -> None:
        """ValidateError naming the option when it cannot apply to any log."""
        if self.format != "auto" and self.format not in FORMATS:
            raise ValidateError(f"--format {self.format}: expected auto or one of {', '.join(FORMATS)}")
        if self.yaw_origin not in ("first", "absolute"):
            raise ValidateError(f"--yaw-origin {self.yaw_origin}: expected first or absolute")
        if self.speed != AUTO_SPEED and not (isinstance(self.speed, (int, float)) and math.isfinite(self.speed)
                                             and self.speed > 0):
            raise ValidateError(f"--speed {self.speed}: expected a positive number or {AUTO_SPEED}")
        for flag, value in (("--start", self.start), ("--end", self.end)):
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValidateError(f"{flag} {value:g}: expected seconds >= 0 from the log's first sample")
        if self.start is not None and self.end is not None and self.end <= self.start:
            raise ValidateError(f"--start {self.start:g} / --end {self.end:g}: need start < end")


@dataclass(frozen=True)
class Case:
    """One log on one rig: `log` and `config` (absolute paths, so a worker anywhere on a shared
    filesystem finds them), `log_label` and `rig_label` (short unique names for reports and
    folders), how the log is played (`options`), and `dry_run` (plan only). `id` is
    "rig_label/log_label"."""

    log: Path
    config: Path
    log_label: str
    rig_label: str
    options: LogOptions = field(default_factory=LogOptions)
    dry_run: bool = False

    @property
    def id(self) -> str:
        return f"{self.rig_label}/{self.log_label}"


def find_logs(paths, skip=()) -> list[tuple[Path, str]]:
    """(absolute path, label) of every log in `paths` (files and folders, in the order given;
    each folder's logs sorted by path), without duplicates. The label is the shortest tail of the
    path that no other log shares. `skip`: folders not to search (the run's output folder).
    ValidateError for a path that does not exist or a folder without any log."""
    skip = {Path(s).resolve() for s in skip}
    found: list[Path] = []
    for given in paths:
        p = Path(given)
        try:
            p.stat()
        except OSError as exc:
            raise ValidateError(f"{given}: no such file or folder" if isinstance(exc, FileNotFoundError)
                                else f"{given}: {exc.strerror or exc}") from None
        p = p.resolve()
        if p.is_file() or _is_bag_dir(p):
            logs = [p]
        else:
            logs = sorted(_search(p, skip))
            if not logs:
                raise ValidateError(f"{given}: no logs found in this folder (looked for "
                                    f"{', '.join(sorted(EXTENSIONS))} files and ROS 2 bag folders)")
        found += [q for q in logs if q not in found]
    return list(zip(found, _labels(found)))


def make_cases(paths, configs, options: LogOptions | None = None, dry_run: bool = False,
               skip=()) -> list[Case]:
    """Every (log, rig): the logs of `paths` (see find_logs) on every config file of `configs`
    (each loaded here, so a bad config stops the run before anything runs), log-major order.
    ValidateError (one line) for bad usage."""
    options = options or LogOptions()
    options.check()
    if not configs:
        raise ValidateError("no rig: give at least one --config")
    rigs: list[tuple[Path, str]] = []
    for c in configs:
        path = Path(c).resolve()
        try:
            cfg = load_rig(path)
        except ConfigError as exc:
            raise ValidateError(f"config: {exc}") from None
        if path not in [r[0] for r in rigs]:
            rigs.append((path, cfg.name))
    names = [name for _, name in rigs]
    rig_labels = [name if names.count(name) == 1 else f"{name}[{path.stem}]" for (path, name) in rigs]
    return [Case(log, rig, label, rig_label, options, dry_run)
            for log, label in find_logs(paths, skip)
            for (rig, _), rig_label in zip(rigs, rig_labels)]


def _is_bag_dir(p: Path) -> bool:
    if not p.is_dir():
        return False
    try:
        return detect_format(p) == "rosbag"
    except LogError:
        return False


def _search(folder: Path, skip: set[Path]):
    for root, dirs, files in os.walk(folder):
        here = Path(root)
        keep = []
        for d in sorted(dirs):
            sub = here / d
            if d.startswith(".") or sub.resolve() in skip:
                continue
            if _is_bag_dir(sub):
                yield sub.resolve()
            else:
                keep.append(d)
        dirs[:] = keep
        for f in files:
            if not f.startswith(".") and _is_log_file(here / f):
                yield (here / f).resolve()


def _is_log_file(p: Path) -> bool:
    if p.suffix.lower() in EXTENSIONS:
        return True
    try:
        fmt = detect_format(p)
    except LogError:
        return False
    # Without a known suffix, only a format told by its first bytes: a text file could be anything.
    return fmt != "csv"


def _labels(paths: list[Path]) -> list[str]:
    """The shortest tail of each path (1, 2, ... parts) that is unique among `paths`."""
    depth = {p: 1 for p in paths}
    while True:
        tails = {p: Path(*p.parts[-depth[p]:]).as_posix() for p in paths}
        clash = [p for p in paths if list(tails.values()).count(tails[p]) > 1 and depth[p] < len(p.parts) - 1]
        if not clash:
            return [tails[p] for p in paths]
        for p in clash:
            depth[p] += 1
