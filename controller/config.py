"""Rig configuration files (TOML): load, validate, and build the rig's Gimbal and Limits.

One file describes one rig (see config/camera_gimbal.toml for every key, with units). People
type degrees; everything returned here is radians. Every error is a ConfigError (a ValueError)
whose one-line message names the file and the key, such as
``config/rig.toml: joints[2].limits_deg: low 50 must be below high 40``.
"""
from __future__ import annotations

import dataclasses
import math
import os
import re
import stat
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from controller.dynamixel.control_table import model_by_name
from controller.kinematics import Gimbal, GimbalError
from controller.planner.limits import Limits
from controller.rotation import quat_from_euler

__all__ = ["ConfigError", "BusConfig", "JointConfig", "RigConfig", "load_rig", "rig_from_dict", "known_servo_models",
           "GAIN_KEYS", "GAIN_RANGE", "FACTORY_GAINS", "DYNAMIXEL_BAUDRATES", "SDK_BAUDRATES", "MAX_CONFIG_BYTES",
           "TIMEOUT_MS_RANGE", "RATE_HZ_RANGE", "VELOCITY_DPS_RANGE", "ACCELERATION_DPS2_RANGE", "JERK_DPS3_RANGE"]

TICKS_PER_TURN = 4096
# TOML integers are 64-bit signed (toml.io, Integer); tomllib does not enforce it.
INT64_MIN, INT64_MAX = -(2 ** 63), 2 ** 63 - 1
# Dynamixel X-series extended position mode range [ticks] (e-manual, Operating Mode 4).
EXTENDED_POSITION_TICKS = 1_048_575
# Baud rates an X-series servo can be set to (e-manual, Baud Rate (8)) [bit/s].
DYNAMIXEL_BAUDRATES = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)
# Of those, the ones dynamixel-sdk's PortHandler can set (it stops at 4,000,000 bit/s; 4.5 Mbit/s,
# Baud Rate 7, is not among its speeds): the only ones a config's bus.baudrate may name. Scans still
# try (and report as skipped) every one of DYNAMIXEL_BAUDRATES.
SDK_BAUDRATES = tuple(b for b in DYNAMIXEL_BAUDRATES if b <= 4_000_000)
# A config file is a few kB; anything past this is not one (and /dev/zero would never end).
MAX_CONFIG_BYTES = 16 * 1024 * 1024
# Ranges of the keys whose extremes break a run rather than a servo (inclusive) [units of the key]:
# - bus.timeout_ms: a status packet comes within a few ms (wire time + Return Delay Time <= 0.5 ms
#   + USB latency <= 16 ms); 10 s is longer than any adapter needs and than a stream can wait, and
#   keeps the port's deadline (now + timeout) a time the clock can hold.
TIMEOUT_MS_RANGE = (1.0, 10_000.0)                # (a reply takes at least the USB adapter's latency, 1 ms)
# - control.rate_hz: a goal stream slower than 10 Hz is no stream (a move of a few tenths of a
#   second would be one sample, the rig left short of its goal); 2000 Hz is the ceiling it had.
RATE_HZ_RANGE = (10.0, 2000.0)
# - joint rate limits: the floors keep every plan finite and short enough to hold: the longest joint
#   range (extended position mode, 2 x 1,048,575 ticks = 184,320 deg) at all three floors takes
#   1.84e6 s (184,320 / 0.1 + the ramps), under 1e7 s; the XM430's own smallest profile units are
#   1.37 deg/s and 21.5 deg/s^2, well above them. The ceilings (no servo comes near: an XM430 runs
#   at 276 deg/s) keep every product and ratio of limits the planner forms finite.
VELOCITY_DPS_RANGE = (0.1, 1e6)                   # deg/s
ACCELERATION_DPS2_RANGE = (0.1, 1e8)              # deg/s^2
JERK_DPS3_RANGE = (1.0, 1e10)                     # deg/s^3; or inf (TOML `inf`): unlimited
OPERATING_MODES = ("position", "extended_position")
# Optional per-joint servo gains: config key -> control-table item (e-manual, "Position PID Gain(84,
# 82, 80), Feedforward 1st/2nd Gains(90, 88)"). Raw register values; all five are RAM items (written
# by Rig.enable at every start, since a power cycle restores the factory values).
GAIN_KEYS = {
    "position_p_gain": "Position P Gain",
    "position_i_gain": "Position I Gain",
    "position_d_gain": "Position D Gain",
    "feedforward_1st_gain": "Feedforward 1st Gain",
    "feedforward_2nd_gain": "Feedforward 2nd Gain",
}
GAIN_RANGE = (0, 16383)       # e-manual: every one of the five is 0 ~ 16,383
# Factory (initial) values of those items per model, from each model's e-manual control table.
# A model not listed here keeps whatever its registers hold for the gains its config leaves out.
_X_FACTORY = {"Position P Gain": 800, "Position I Gain": 0, "Position D Gain": 0,
              "Feedforward 1st Gain": 0, "Feedforward 2nd Gain": 0}
FACTORY_GAINS = {
    "XM430-W350": _X_FACTORY,
    "XM430-W210": _X_FACTORY,
    "XL430-W250": {**_X_FACTORY, "Position P Gain": 640, "Position D Gain": 4000},
}


class ConfigError(ValueError):
    """A rig config that cannot be used; the message names file and key."""


@dataclass(frozen=True)
class BusConfig:
    port: str  # "sim" or a serial device path
    baudrate: int  # [bit/s]
    timeout_ms: float  # status packet timeout [ms]
    retries: int  # retries of a failed transfer
    # port "sim" only: faults the simulated rig injects (sim.faults SPECs, the CLI's --sim-fault)
    # and the seed of its random ones (--fault-seed)
    sim_faults: tuple[str, ...] = ()
    sim_fault_seed: int = 0


@dataclass(frozen=True)
class JointConfig:
    name: str
    axis: np.ndarray  # (3,) unit vector, base frame, zero pose
    servo_id: int
    servo_model: str  # e.g. "XM430-W350": a model of 4096 ticks a turn with an Operating Mode (X series, MX 2.0)
    operating_mode: str  # "position" | "extended_position"
    sign: int  # +1 or -1: servo ticks increase with (+1) or against (-1) the joint angle
    zero_ticks: int  # servo position [ticks] at joint angle 0
    limits: tuple[float, float]  # [rad]
    max_velocity: float  # [rad/s]
    max_acceleration: float  # [rad/s^2]
    max_jerk: float  # [rad/s^3], inf = unlimited
    # control-table item (e.g. "Position P Gain") -> raw value that Rig.enable writes: the config's
    # position_p_gain etc., else the model's factory value (FACTORY_GAINS); unknown ones left out
    gains: dict = dataclasses.field(default_factory=dict)

    def ticks_from_rad(self, theta):
        """Servo position [ticks] (float) for joint angle(s) theta [rad]."""
        return self.zero_ticks + self.sign * np.asarray(theta, dtype=float) * (TICKS_PER_TURN / (2 * math.pi))

    def rad_from_ticks(self, ticks):
        """Joint angle [rad] for servo position(s) [ticks]."""
        return self.sign * (np.asarray(ticks, dtype=float) - self.zero_ticks) * (2 * math.pi / TICKS_PER_TURN)


@dataclass(frozen=True)
class RigConfig:
    name: str
    path: Path  # the file it came from
    model_path: Path  # the MJCF model that simulates this rig (resolved)
    bus: BusConfig
    rate_hz: float
    singularity_margin: float  # [rad]
    torque_off_on_stop: bool
    gap_threshold_s: float
    mount: np.ndarray  # (4,) quaternion of the payload on the inner link
    boresight: np.ndarray | None  # (3,) unit vector in the payload frame, or None
    joints: tuple[JointConfig, ...]
    gimbal: Gimbal
    limits: Limits
    # live control (controller.live): a rate target expires this long after its last refresh [s]
    command_timeout_s: float = 0.5
    # joint angles (3,) [rad] where `retract` parks the payload before torque off; None = where it stops
    retract_pose: np.ndarray | None = None

    def with_port(self, port: str) -> "RigConfig":
        """The same rig on another port (the CLI's --port)."""
        return dataclasses.replace(self, bus=dataclasses.replace(self.bus, port=port))

    def with_sim_faults(self, specs, seed: int = 0) -> "RigConfig":
        """The same rig whose simulated bus injects the fault SPECs ``specs`` (the CLI's --sim-fault;
        checked when the simulated rig starts) with random faults drawn from ``seed``."""
        bus = dataclasses.replace(self.bus, sim_faults=tuple(str(s) for s in specs), sim_fault_seed=int(seed))
        return dataclasses.replace(self, bus=bus)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)


def known_servo_models() -> dict[str, int]:
    """Servo model names (e.g. 'XM430-W350') -> model number, from dynamixel-sdk's control tables."""
    table = resources.files("dynamixel_easy_sdk").joinpath("control_table", "dynamixel.model")
    models = {}
    for line in table.read_text().splitlines()[1:]:
        parts = line.split()
        if len(parts) == 2 and parts[0].isdigit() and parts[1].endswith(".model"):
            models[parts[1][: -len(".model")].upper().replace("_", "-")] = int(parts[0])
    return models


class _Reader:
    """Pulls typed values out of a TOML table and names file and key in every error."""

    def __init__(self, source: str, table: dict, prefix: str = ""):
        self.source, self.table, self.prefix = source, table, prefix
        self.used: set[str] = set()

    def error(self, key: str, message: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.prefix}{key}: {message}")

    def _present(self, key: str, default: Any) -> bool:
        """Mark `key` as known; False if it is absent with a default, an error if it is required."""
        self.used.add(key)
        if key in self.table:
            return True
        if default is ...:
            raise self.error(key, "missing (required)")
        return False

    def get(self, key: str, kind, default: Any = ..., check=None, allow_inf: bool = False):
        if not self._present(key, default):
            return default
        value = self.table[key]
        self._plain(key, value)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if kind is bool and not isinstance(value, bool) or kind is not bool and isinstance(value, bool) or not isinstance(value, kind):
            raise self.error(key, f"expected {_kind_name(kind)}, got {type(value).__name__} {value!r}")
        if kind is float and not (math.isfinite(value) or allow_inf and value == math.inf):
            raise self.error(key, f"expected a finite number, got {value!r}")
        if check is not None:
            problem = check(value)
            if problem:
                raise self.error(key, problem)
        return value

    def vector(self, key: str, n: int, default: Any = ...):
        if not self._present(key, default):
            return default
        value = self.table[key]
        for v in value if isinstance(value, list) else ():
            if isinstance(v, int):
                self._plain(key, v)     # an integer past 64 bits, which no float holds
        if (
            not isinstance(value, list)
            or len(value) != n
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
        ):
            raise self.error(key, f"expected a list of {n} finite numbers, got {value!r}")
        return np.array(value, dtype=np.float64)

    def _plain(self, key: str, value) -> None:
        """Refuse what no setting can be: an integer past TOML's 64-bit range (tomllib reads any
        number of digits; past a float's range it would not convert), or text of more than one
        line or with control characters (every string a config holds is a name, a path or a
        keyword, and each is printed in one-line messages and CSV headers)."""
        if isinstance(value, int) and not isinstance(value, bool) and not INT64_MIN <= value <= INT64_MAX:
            raise self.error(key, f"integer of {len(str(abs(value)))} digits is beyond TOML's 64-bit integers "
                                  f"({INT64_MIN}..{INT64_MAX})")
        if isinstance(value, str) and any(ord(c) < 0x20 or 0x7F <= ord(c) < 0xA0 for c in value):
            raise self.error(key, f"must be one line of text without control characters, got {value!r}")

    def direction(self, key: str, default: Any = ...):
        """A (3,) unit vector from a list of 3 finite numbers of any size (a direction of huge or
        tiny components is still a direction: scaled by its largest component before it is
        normalised, so nothing overflows); an error if it is the zero vector."""
        v = self.vector(key, 3, default)
        if v is None or v is default:
            return v
        biggest = float(np.max(np.abs(v)))
        if biggest == 0.0:
            raise self.error(key, "must be a non-zero vector")
        v = v / biggest
        return v / np.linalg.norm(v)

    def table_of(self, key: str, required: bool = True) -> "_Reader":
        self.used.add(key)
        value = self.table.get(key)
        if value is None:
            if required:
                raise self.error(key, "missing table (required)")
            value = {}
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {type(value).__name__}")
        return _Reader(self.source, value, f"{self.prefix}{key}.")

    def finish(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise self.error(unknown[0], f"unknown key (known here: {', '.join(sorted(self.used))})")


def _kind_name(kind) -> str:
    return {str: "a string", int: "an integer", float: "a number", bool: "true or false"}.get(kind, kind.__name__)


def _trimmed(what: str):
    """A check: a non-empty name or path without spaces around it (" sim" is no port "sim")."""
    def check(v):
        if not v.strip():
            return f"must not be empty ({what})"
        return None if v == v.strip() else f"has spaces around it: {v!r} ({what})"
    return check


def _positive(v):
    return None if v > 0 else f"must be positive, got {v!r}"


def _within(low: float, high: float, unit: str, low_open: bool = False, inf_ok: bool = False):
    """A check: the value in [low, high] (in (low, high] with low_open; inf too with inf_ok)."""
    def check(v):
        if (low < v if low_open else low <= v) and v <= high or inf_ok and v == math.inf:
            return None
        span = f"{'(' if low_open else '['}{low:g}, {high:g}] {unit}{' or inf (unlimited)' if inf_ok else ''}"
        return f"must be {'positive and ' if v <= 0 and low >= 0 else ''}in {span}, got {v:g}"
    return check


def _read_config_text(path: Path) -> str:
    """The text of the config file at `path`: a regular file of at most MAX_CONFIG_BYTES (checked
    before it is opened, and again while it is read), UTF-8."""
    try:
        info = path.stat()
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: cannot read config file ({exc})") from None
    if not stat.S_ISREG(info.st_mode):
        mode = info.st_mode
        kind = ("a directory" if stat.S_ISDIR(mode) else "a character device" if stat.S_ISCHR(mode)
                else "a block device" if stat.S_ISBLK(mode) else "a FIFO" if stat.S_ISFIFO(mode)
                else "a socket" if stat.S_ISSOCK(mode) else "a special file")
        try:
            null = os.stat(os.devnull)
            if (info.st_dev, info.st_ino) == (null.st_dev, null.st_ino):
                kind += ", which reads as an empty file"
        except OSError:
            pass
        raise ConfigError(f"{path}: not a regular file ({kind}); a config is a TOML file")
    cap = f"larger than {MAX_CONFIG_BYTES // (1024 * 1024)} MiB, far beyond any config"
    if info.st_size > MAX_CONFIG_BYTES:
        raise ConfigError(f"{path}: config file is {info.st_size} bytes, {cap}")
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
        if len(raw) > MAX_CONFIG_BYTES:              # it grew since the stat
            raise ConfigError(f"{path}: config file is {cap}")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file ({exc})") from None
    try:
        # A UTF-8 byte-order mark (as Windows editors save) is no part of the text.
        raw = raw.removeprefix(b"\xef\xbb\xbf")
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line_start = raw.rfind(b"\n", 0, exc.start) + 1
        line = raw.count(b"\n", 0, exc.start) + 1
        column = len(raw[line_start:exc.start].decode("utf-8")) + 1      # in characters, as TOML errors count
        raise ConfigError(f"{path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at line {line}, column {column}); "
                          "a config is a TOML file, saved as UTF-8") from None
    if not text.strip():
        raise ConfigError(f"{path}: config file is empty")
    # Universal newlines, as Path.read_text gives them (a CRLF file parses the same).
    return text.replace("\r\n", "\n").replace("\r", "\n")


def load_rig(path) -> RigConfig:
    """Load and validate a rig config file; raises ConfigError naming file and key."""
    path = Path(path)
    text = _read_config_text(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML (values nested too deeply to read)") from None
    return rig_from_dict(data, path)


def rig_from_dict(data: dict, path) -> RigConfig:
    """Validate a parsed config (`path` names the source in messages and anchors relative paths)."""
    path = Path(path)
    source = str(path)
    top = _Reader(source, data)
    name = top.get("name", str, check=lambda v: None if v.strip() else "must not be empty")
    model = top.get("model", str, check=_trimmed("the MJCF file of the rig"))
    model_path = _resolve_model(path, model, top)

    bus_r = top.table_of("bus")
    bus = BusConfig(
        port=bus_r.get("port", str, check=_trimmed('"sim" or a serial device')),
        baudrate=bus_r.get("baudrate", int, check=_baudrate),
        timeout_ms=bus_r.get("timeout_ms", float, 20.0, check=_within(*TIMEOUT_MS_RANGE, "ms")),
        retries=bus_r.get("retries", int, 2, check=lambda v: None if 0 <= v <= 10 else f"must be 0..10, got {v}"),
    )
    bus_r.finish()

    ctl = top.table_of("control")
    rate_hz = ctl.get("rate_hz", float, check=_within(*RATE_HZ_RANGE, "Hz"))
    margin_deg = ctl.get("singularity_margin_deg", float, 10.0, check=lambda v: None if 0 <= v < 45 else f"must be in [0, 45) degrees, got {v}")
    torque_off = ctl.get("torque_off_on_stop", bool, False)
    gap_s = ctl.get("gap_threshold_s", float, 0.5, check=_positive)
    command_timeout_s = ctl.get("command_timeout_s", float, 0.5,
                                check=lambda v: None if 0 < v <= 60 else f"must be in (0, 60] s, got {v}")
    retract_deg = ctl.vector("retract_pose_deg", 3, None)
    ctl.finish()

    pay = top.table_of("payload", required=False)
    mount_rpy = pay.vector("mount_rpy_deg", 3, np.zeros(3))
    if np.abs(mount_rpy).max() > 360.0:
        raise pay.error("mount_rpy_deg", f"each angle within a turn (-360..360 deg), got {mount_rpy.tolist()}")
    mount = quat_from_euler(mount_rpy, "xyz", degrees=True)
    boresight = pay.direction("boresight", None)
    pay.finish()

    top.used.add("joints")
    raw_joints = data.get("joints")
    if not isinstance(raw_joints, list) or len(raw_joints) != 3 or not all(isinstance(j, dict) for j in raw_joints):
        count = len(raw_joints) if isinstance(raw_joints, list) else "none"
        raise top.error("joints", f"expected three [[joints]] tables, outer first, got {count}")
    models = known_servo_models()
    joints = tuple(_joint(_Reader(source, raw, f"joints[{i}]."), models) for i, raw in enumerate(raw_joints))
    top.finish()

    for key, values in (("servo_id", [j.servo_id for j in joints]), ("name", [j.name for j in joints])):
        for i, v in enumerate(values):
            if v in values[:i]:
                raise ConfigError(f"{source}: joints[{i}].{key}: {v!r} is already used by joints[{values.index(v)}]")

    retract_pose = None
    if retract_deg is not None:
        for j, (joint, value) in enumerate(zip(joints, retract_deg)):
            low, high = np.degrees(joint.limits)
            if not low <= value <= high:
                raise ctl.error("retract_pose_deg", f"joint {joint.name!r} at {value:g} deg is outside its limits "
                                                    f"[{low:g}, {high:g}] deg")
        retract_pose = np.radians(retract_deg)

    try:
        gimbal = Gimbal(np.stack([j.axis for j in joints]), mount=mount, names=[j.name for j in joints])
    except GimbalError as exc:
        raise ConfigError(f"{source}: joints[*].axis: {exc}") from None
    limits = Limits(
        position=np.array([j.limits for j in joints]),
        velocity=np.array([j.max_velocity for j in joints]),
        acceleration=np.array([j.max_acceleration for j in joints]),
        jerk=np.array([j.max_jerk for j in joints]),
    )
    return RigConfig(
        name=name,
        path=path,
        model_path=model_path,
        bus=bus,
        rate_hz=rate_hz,
        singularity_margin=math.radians(margin_deg),
        torque_off_on_stop=torque_off,
        gap_threshold_s=gap_s,
        mount=mount,
        boresight=boresight,
        joints=joints,
        gimbal=gimbal,
        limits=limits,
        command_timeout_s=command_timeout_s,
        retract_pose=retract_pose,
    )


def _baudrate(v):
    if v in SDK_BAUDRATES:
        return None
    rates = ", ".join(map(str, SDK_BAUDRATES))
    if v in DYNAMIXEL_BAUDRATES:
        return (f"{v}: dynamixel-sdk cannot talk at this speed (it stops at {SDK_BAUDRATES[-1]} bit/s), though the "
                f"servos can be set to it; use one of {rates}")
    return f"{v} is not a Dynamixel baud rate (one of {rates})"


def _resolve_model(config_path: Path, model: str, top: _Reader) -> Path:
    """The model path: relative to the config's folder or, failing that, the folder above it.

    The file need not exist here (real hardware needs no model); the simulator says so if it is missing.
    """
    candidate = Path(model)
    if candidate.is_absolute():
        return candidate
    base = config_path.resolve().parent
    for option in (base / candidate, base.parent / candidate):
        if option.exists():
            return option
    return base.parent / candidate


def _joint_name(v: str):
    """A joint name is a word: it heads CSV columns (`yaw_rad`) and is quoted in messages."""
    if not v.strip():
        return "must not be empty"
    if not re.fullmatch(r"[\w-]+", v):
        return f"must be one word of letters, digits, '_' or '-' (it names CSV columns), got {v!r}"
    return None


def _servo_model(v: str, models: dict[str, int]):
    """None if model `v` is one this controller can drive: a Protocol 2.0 servo with an Operating
    Mode (position / extended position) and the 4096 ticks a turn that the joints' tick <-> radian
    conversion (and Rig.enable's position limits) use; else why not."""
    if v.upper() not in models:
        return f"unknown servo model {v!r} (known: e.g. XM430-W350, XL430-W250)"
    table = model_by_name(v)
    if not table.has("Operating Mode"):
        return f"{table.name} has no Operating Mode to set position control (supported: X series and MX 2.0 servos)"
    if table.ticks_per_turn != TICKS_PER_TURN:
        return (f"{table.name} turns {table.ticks_per_turn} ticks a revolution; joints here take {TICKS_PER_TURN} "
                f"(supported: X series and MX 2.0 servos)")
    return None


def _joint(r: _Reader, models: dict[str, int]) -> JointConfig:
    name = r.get("name", str, check=_joint_name)
    axis = r.direction("axis")
    servo_id = r.get("servo_id", int, check=lambda v: None if 0 <= v <= 252 else f"must be a Dynamixel id 0..252, got {v}")
    servo_model = r.get("servo_model", str, check=lambda v: _servo_model(v, models)).upper()
    mode = r.get("operating_mode", str, "position", check=lambda v: None if v in OPERATING_MODES else f"expected one of {OPERATING_MODES}, got {v!r}")
    sign = r.get("sign", int, 1, check=lambda v: None if v in (1, -1) else f"must be 1 or -1, got {v}")
    span = (0, TICKS_PER_TURN - 1) if mode == "position" else (-EXTENDED_POSITION_TICKS, EXTENDED_POSITION_TICKS)
    zero = r.get("zero_ticks", int, 2048, check=lambda v: None if span[0] <= v <= span[1] else
                 f"{v} is outside {mode} mode's {span[0]}..{span[1]} ticks")
    lim_deg = r.vector("limits_deg", 2)
    if lim_deg[0] >= lim_deg[1]:
        raise r.error("limits_deg", f"low {lim_deg[0]:g} must be below high {lim_deg[1]:g}")
    vel = r.get("max_velocity_dps", float, check=_within(*VELOCITY_DPS_RANGE, "deg/s"))
    acc = r.get("max_acceleration_dps2", float, check=_within(*ACCELERATION_DPS2_RANGE, "deg/s^2"))
    jerk = r.get("max_jerk_dps3", float, math.inf, check=_within(*JERK_DPS3_RANGE, "deg/s^3", inf_ok=True),
                 allow_inf=True)  # TOML `inf` = unlimited
    gains = dict(FACTORY_GAINS.get(servo_model, {}))
    low, high = GAIN_RANGE
    for key, item in GAIN_KEYS.items():
        value = r.get(key, int, None,
                      check=lambda v: None if low <= v <= high else f"must be {low}..{high} (raw {item}), got {v}")
        if value is not None:
            gains[item] = value
    r.finish()

    # The limits must map to ticks the servo's operating mode can reach.
    with np.errstate(over="ignore"):      # limits of 1e308 deg need ticks past any float: inf, refused below
        ticks = sorted(zero + sign * lim_deg * TICKS_PER_TURN / 360.0)
    if ticks[0] < span[0] or ticks[1] > span[1]:
        hint = '; use operating_mode = "extended_position"' if mode == "position" else ""
        raise r.error(
            "limits_deg",
            f"[{lim_deg[0]:g}, {lim_deg[1]:g}] deg about zero_ticks {zero} needs ticks {ticks[0]:.0f}..{ticks[1]:.0f}, "
            f"outside {mode} mode's {span[0]}..{span[1]}{hint}",
        )
    return JointConfig(
        name=name,
        axis=axis,
        servo_id=servo_id,
        servo_model=servo_model,
        operating_mode=mode,
        sign=sign,
        zero_ticks=zero,
        limits=(math.radians(lim_deg[0]), math.radians(lim_deg[1])),
        max_velocity=math.radians(vel),
        max_acceleration=math.radians(acc),
        max_jerk=math.radians(jerk),
        gains=gains,
    )
