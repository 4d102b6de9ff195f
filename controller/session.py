"""The bus side of a run: the rig opened on the config's serial port or on the simulated rig (found
by entry point; the controller never imports the simulator), where the joints are before a plan
starts, and planned segments played on it with recording and video. Shared by the `gimbal`
command, controller.replay and controller.validate.

    with Session(cfg, clock="virtual") as session:
        rig = session.open_rig()
        start = read_start(rig)
        result = play(session, [Segment(traj)], record="out/run.csv")   # or run.mcap
"""
from __future__ import annotations

import contextlib
import dataclasses
import importlib.metadata
import math
import signal
import sys
import threading
from pathlib import Path

import numpy as np

from controller.dynamixel import BusError
from controller.recording import SUFFIXES, open_recorder
from controller.rig import Rig, RigError
from controller.stream import StreamResult, Streamer

__all__ = ["Session", "SessionError", "EnableError", "find_simulator", "read_start", "play", "check_output_paths",
           "check_distinct", "config_inputs",
           "check_writable", "check_png", "write_output", "close_session", "finishing", "MEASURED_LIMIT_TOLERANCE_RAD", "SIM_TIMEOUT_MS", "SIM_VIRTUAL_TIMEOUT_MS",
           "AT_STOP_TOLERANCE_RAD"]

# A measured joint this far beyond a position limit counts as a violation [rad] (2 servo ticks).
MEASURED_LIMIT_TOLERANCE_RAD = 2 * 2 * math.pi / 4096
# Status timeout on the simulated rig [ms]: the emulator runs in this process, so a reply can be
# late only because the CPU was busy, never because a servo is gone (a silenced servo still fails).
# On the virtual clock a run must give the same figures however busy the machine is, so a reply
# late in wall time is waited for longer still (only a faulted servo ever uses up the wait).
SIM_TIMEOUT_MS = 250.0
SIM_VIRTUAL_TIMEOUT_MS = 1000.0
# A joint at rest this far past a position limit [rad] is taken as pressed against its stop (an
# unpowered joint falls onto it, and the stop's compliance lets it read a little beyond): the plan
# starts from the limit. Further out, it must be moved inside by hand first.
AT_STOP_TOLERANCE_RAD = math.radians(1.0)


class SessionError(ValueError):
    """The run cannot start as asked (no simulator installed, a simulator that refuses the config,
    an output that cannot be written): bad input, nothing was sent to a servo."""


class EnableError(RigError):
    """Configuring the servos or turning torque on failed (a bus fault before the first goal);
    ``bus_error`` is the BusError that did it."""

    def __init__(self, message: str, bus_error=None):
        super().__init__(message)
        self.bus_error = bus_error


def find_simulator():
    """The simulator's start function (entry point group "gimbal.backends", name "sim"), so the
    controller drives the simulated rig without importing it. SessionError when none is installed."""
    for ep in importlib.metadata.entry_points(group="gimbal.backends"):
        if ep.name == "sim":
            try:
                return ep.load()
            except ImportError as exc:
                raise SessionError(f"--port sim: the simulator is installed but does not load ({exc})") from None
    raise SessionError("--port sim: no simulated rig is installed (entry point group 'gimbal.backends', name 'sim'); "
                       "give --port /dev/ttyUSB0 for real servos")


class Session:
    """The bus side of one run on `cfg` (a RigConfig): starts the simulated rig when the port is
    "sim" (`clock` "virtual" or "wall", MuJoCo physics, injecting the config's `bus.sim_faults`),
    opens the Rig on :meth:`open_rig`, and :meth:`close` closes both whatever happened (returning
    the paths of any videos written). SessionError for sim faults on a real port or bad SPECs."""

    def __init__(self, cfg, clock: str = "wall"):
        self.cfg = cfg
        self.backend = None
        self.rig = None
        self.clock = None
        faults = cfg.bus.sim_faults
        if faults and cfg.bus.port != "sim":
            raise SessionError(f"--sim-fault {faults[0]}: faults are injected by the simulated rig only "
                               f"(--port sim), not on {cfg.bus.port}")
        if cfg.bus.port == "sim":
            start = find_simulator()
            options = {"faults": faults, "fault_seed": cfg.bus.sim_fault_seed} if faults else {}
            try:
                self.backend = start(cfg, clock=clock, physics="mujoco", **options)
            except ValueError as exc:
                raise SessionError(f"simulated rig for {cfg.path}: {exc}") from None
            try:
                # The simulated servos share this machine's CPU (and Python's lock) with the
                # controller: a busy moment is not a lost status packet, so allow it more time.
                floor_ms = SIM_VIRTUAL_TIMEOUT_MS if clock == "virtual" else SIM_TIMEOUT_MS
                bus = dataclasses.replace(cfg.bus, port=self.backend.port,
                                          timeout_ms=max(cfg.bus.timeout_ms, floor_ms),
                                          sim_faults=())          # injected by this backend already
                self.cfg = dataclasses.replace(cfg, bus=bus)
                self.clock = self.backend.clock
            except BaseException:       # (a Ctrl-C here left the simulator's threads running)
                self.backend.close()
                self.backend = None
                raise

    def open_rig(self) -> Rig:
        """The Rig on the session's bus (identified, torque untouched). Raises what Rig raises:
        ModelMismatch (a servo of another model), ServoMissing, BusError."""
        self.rig = Rig(self.cfg)
        return self.rig

    def close(self) -> list:
        if self.rig is not None:
            self.rig.close()
            self.rig = None
        backend, self.backend = self.backend, None
        return backend.close() if backend is not None else []

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_start(rig: Rig) -> np.ndarray:
    """Where the joints are (3,) rad, read one servo at a time; a joint resting against its stop,
    up to AT_STOP_TOLERANCE_RAD past its limit, starts at the limit. RigError naming the joint
    when one is further outside its limits (move it inside by hand first); BusError when the bus
    fails."""
    start = rig.positions()
    low, high = rig.limits.low, rig.limits.high
    outside = (start < low - AT_STOP_TOLERANCE_RAD) | (start > high + AT_STOP_TOLERANCE_RAD)
    if outside.any():
        j = int(np.argmax(outside))
        raise RigError(f"joint {rig.joints[j].name!r} is at {math.degrees(start[j]):.2f} deg, outside its limits "
                       f"[{math.degrees(low[j]):g}, {math.degrees(high[j]):g}] deg; move it inside by hand "
                       "(torque off) first")
    return np.clip(start, low, high)


def play(session: Session, segments, *, record=None, render=None, progress=None,
         settle_s: float = 0.05, figures=None, watch=()) -> StreamResult:
    """Stream `segments` (controller.stream.Segment) on the session's rig, recording every tick to
    `record` (a .csv or .mcap path: controller.recording) and, on the simulated rig, a video to
    `render`, holding the last goal `settle_s` [s]. `figures(result)` -> dict: the run's figures,
    written at the end of recordings that hold them (MCAP). Raises GoalOutsideLimits (nothing
    sent) when a planned goal is outside the limits, SessionError when the recording cannot be created,
    EnableError when configuring the servos fails; a fault during the run ends it safely and is
    in the StreamResult. `watch`: objects that also take every tick (a recorder's write(**tick)),
    e.g. a page showing the run (controller.web.live.TickWatcher)."""
    rig = session.rig
    try:
        recorder = open_recorder(record, session.cfg) if record else None
    except OSError as exc:      # (it said only "[Errno 28] No space left on device")
        raise SessionError(f"--record {record}: cannot write it ({exc.strerror or exc})") from None
    watch = tuple(watch)
    try:
        hook = session.backend.render(render) if render else None
        # The streamer closes its recorder when the ticks end; the figures come after that.
        sink = _CloseLater(recorder, watch) if recorder is not None or watch else None
        streamer = Streamer(rig, segments, clock=session.clock, recorder=sink,
                            progress=progress, on_tick=hook, settle_s=settle_s)
        try:
            rig.enable()
        except BusError as exc:
            raise EnableError(f"configuring the servos: {exc}", exc) from None
    except BaseException:
        if recorder is not None:
            recorder.close()
        raise
    try:
        res = streamer.run()
        with finishing():                    # the run is over: its recording is finished whatever comes
            if recorder is not None and figures is not None:
                recorder.add_figures(figures(res))
    finally:
        if recorder is not None:
            with finishing():
                recorder.close()
    if recorder is not None:
        res.recording_error = recorder.error       # (the run went on; the file holds the ticks before)
    return res


class _CloseLater:
    """The recorder (or None) and the watchers as one recorder for the streamer; its close() is
    left to the owner (play), which adds the figures first."""

    def __init__(self, recorder, watch=()):
        self.recorder = recorder
        self.watch = tuple(watch)

    def write(self, **tick) -> None:
        if self.recorder is not None:
            self.recorder.write(**tick)
        for watcher in self.watch:
            try:
                watcher.write(**tick)
            except Exception as exc:          # (a page showing the run must not end it, nor its recording)
                self.watch = tuple(w for w in self.watch if w is not watcher)
                print(f"gimbal: stopped showing the run to {type(watcher).__name__}: it failed "
                      f"({type(exc).__name__}: {' '.join(str(exc).split())[:200]})", file=sys.stderr, flush=True)

    def close(self) -> None:
        pass


def check_output_paths(cfg, *, record=None, report=None, render=None, inputs=()) -> None:
    """Refuse outputs that cannot be written before anything moves: a recording needs a .csv or
    .mcap name, a report a .png name, a video the simulated rig and an .mp4/.gif name; none may be
    another output, the config, its rig model or one of `inputs` [(name, path)] (see
    check_distinct); every output's folder is created. SessionError naming the option."""
    for flag, value in (("record", record), ("report", report), ("render", render)):
        if value is not None and not str(value).strip():      # (an empty name once recorded nothing, silently)
            raise SessionError(f"--{flag}: needs a file name, got an empty one")
    check_distinct([("--record", record), ("--report", report), ("--render", render)], [*config_inputs(cfg), *inputs])
    if record and Path(record).suffix.lower() not in SUFFIXES:
        raise SessionError(f"--record {record}: a recording ends in .csv or .mcap")
    if render:
        if cfg.bus.port != "sim":
            raise SessionError("--render needs the simulated rig (--port sim)")
        if Path(render).suffix.lower() not in (".mp4", ".gif"):
            raise SessionError(f"--render {render}: the video must end in .mp4 or .gif")
    for flag, value in (("record", record), ("report", report), ("render", render)):
        if value:
            check_writable(f"--{flag}", value)
    if report:
        check_png("--report", report)


@contextlib.contextmanager
def finishing():
    """While a run that has stopped writes its outputs and figures: Ctrl-C and SIGTERM are held
    off (main thread only), so the outputs and the figures are not lost to a second Ctrl-C (it once
    ended them as "interrupted before any motion"); the old handlers come back after."""
    old = {}
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, lambda signum, frame: None)
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def write_output(option: str, path, write, problems: list) -> bool:
    """Run ``write()``, writing an output after a run (a report, a video): an OSError (a full disk,
    a pipe closed), or any other error of the writer (a plotting library's), becomes a line in
    ``problems`` naming ``option`` and ``path``, so that the run's figures are still printed (it
    once ended them in an internal error). True when written."""
    try:
        write()
        return True
    except OSError as exc:      # (a video encoder's error carries its whole command line: its first words)
        why = (exc.strerror or str(exc)).split(" FFMPEG COMMAND")[0]
        problems.append(f"{option} {path}: cannot write it ({why})")
        return False
    except Exception as exc:    # (a log name that matplotlib read as a formula once lost a run's figures)
        problems.append(f"{option} {path}: cannot write it ({type(exc).__name__}: "
                        f"{' '.join(str(exc).split())[:200]})")
        return False


def close_session(session, render, problems: list) -> list:
    """``session.close()``'s video paths; a video that could not be written is a line in
    ``problems`` (see write_output)."""
    videos = []
    write_output("--render", render, lambda: videos.extend(session.close()), problems)
    return videos


def check_png(option: str, path) -> None:
    """SessionError unless `path` ends in .png (a report or plot is a PNG: another name was written
    as NAME.png while the run said NAME)."""
    if Path(path).suffix.lower() != ".png":
        raise SessionError(f"{option} {path}: the picture is a PNG; end its name in .png")


def config_inputs(cfg) -> list:
    """[(name, path)]: the files a command reads from its rig config (check_distinct's inputs)."""
    return [(name, getattr(cfg, attr, None)) for name, attr in (("--config", "path"), ("the config's rig model", "model_path"))]


def check_distinct(outputs, inputs=()) -> None:
    """Refuse an output that is one of the command's inputs or another of its outputs, before
    anything is written (`plan --log L --out L` once replaced the log with the trajectory CSV, and
    `--out X --plot X` the CSV with the plot). `outputs`, `inputs`: [(name, path)], None paths left
    out; the same file by any path (a link, a relative path). SessionError naming both."""
    outputs = [(name, path) for name, path in outputs if path is not None and str(path).strip()]
    inputs = [(name, path) for name, path in inputs if path is not None and str(path).strip()]
    for i, (name, path) in enumerate(outputs):
        for other, other_path in [*outputs[:i], *inputs]:
            if _same_file(path, other_path):
                raise SessionError(f"{name} {path}: the same file as {other} {other_path}, which writing it would "
                                   f"destroy (give another file name)")


def _same_file(a, b) -> bool:
    try:
        return Path(a).resolve() == Path(b).resolve() or (Path(a).exists() and Path(b).exists()
                                                          and Path(a).samefile(b))
    except (OSError, RuntimeError, ValueError):    # (a link loop, a name the system refuses)
        return False


def check_writable(option: str, path) -> None:
    """Refuse an output file that cannot be written, before anything is done (its folder is created
    where missing; the file is opened for appending, and removed again where it was not there):
    SessionError naming `option` and `path` (a report written only after a run once failed there,
    after the rig had moved, with the bare OSError)."""
    out = Path(path)
    folder = out.resolve().parent
    if folder.exists() and not folder.is_dir():
        raise SessionError(f"{option} {path}: {folder} is a file, not a folder")
    if not folder.exists():
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SessionError(f"{option} {path}: cannot create its folder ({exc.strerror})") from None
    if out.is_dir():
        raise SessionError(f"{option} {path}: is a folder, not a file")
    existed = out.exists()
    try:
        with open(out, "ab"):
            pass
    except OSError as exc:
        raise SessionError(f"{option} {path}: cannot write it ({exc.strerror})") from None
    if not existed:
        out.unlink(missing_ok=True)
