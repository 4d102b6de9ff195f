"""CSV / whitespace-separated attitude tables: header names and time units as found in the wild.

Recognised layouts include `t,qw,qx,qy,qz` (seconds), EuRoC/ASL `#timestamp [ns],...,q_RS_w [],
q_RS_x [], q_RS_y [], q_RS_z []`, open_vins `#time(ns),px,py,pz,qw,qx,qy,qz,...`, UZH-FPV / TUM
`timestamp(s) tx ty tz qx qy qz qw` (w last, spaces), `rostopic echo -p` (`%time`,
`field.orientation.x`, ...) and PX4 `ulog2csv` (`timestamp`, `q[0]`..`q[3]`).
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from controller.logs.common import FRAME_ENU, LogError, RawAttitude

ROLES = ("t", "qw", "qx", "qy", "qz")
# Seconds per unit of each time unit a header may name.
TIME_UNITS = {"ns": 1e-9, "us": 1e-6, "µs": 1e-6, "usec": 1e-6, "ms": 1e-3, "msec": 1e-3,
              "s": 1.0, "sec": 1.0, "secs": 1.0, "seconds": 1.0}
_TIME_NAMES = ("t", "time", "timestamp", "stamp", "times", "sec", "secs", "seconds", "%time",
               "header.stamp", "field.header.stamp", "utime")
_UNIT_IN_NAME = re.compile(r"[\[(]\s*([a-zµ]*)\s*[\])]")
_TIME_WITH_SUFFIX = re.compile(r"^(t|time|timestamp|stamp)_(ns|us|ms|s|sec|usec|msec)$")
_QUAT_PREFIX = r"^(?:.*[._])?(?:q|quat|quaternion|orientation)"
_QUAT_COMPONENT = {c: re.compile(_QUAT_PREFIX + r"(?:_[a-z0-9]+)?[._]?" + c + r"$") for c in "wxyz"}
_QUAT_INDEX = re.compile(_QUAT_PREFIX + r"[\[_]?([0-4])\]?$")
_INTEGER = re.compile(r"^[+-]?\d+$")


def _normalise(name: str) -> tuple[str, str | None]:
    """Header name -> (lower-case key without '#', quotes and unit, unit named in brackets or None)."""
    raw = name.strip().strip('"').strip("'").lower()
    match = _UNIT_IN_NAME.search(raw)
    unit = match.group(1) if match and match.group(1) else None
    key = _UNIT_IN_NAME.sub("", raw).strip().lstrip("#").strip()
    return key, unit


def _split(line: str, delimiter: str | None) -> list[str]:
    return [f.strip() for f in (line.split(delimiter) if delimiter else line.split())]


def _detect_delimiter(header: str) -> str | None:
    for delimiter in (",", "\t", ";"):
        if delimiter in header:
            return delimiter
    return None  # runs of whitespace


def _auto_map(keys: list[str], notes: list[str]) -> dict[str, int]:
    """Find the time and quaternion columns among normalised header keys."""
    found: dict[str, list[int]] = {role: [] for role in ROLES}
    for i, key in enumerate(keys):
        if key in _TIME_NAMES or _TIME_WITH_SUFFIX.match(key):
            found["t"].append(i)
            continue
        for c, pattern in _QUAT_COMPONENT.items():
            if pattern.match(key):
                found["q" + c].append(i)
    if not all(found["q" + c] for c in "wxyz"):
        # Numbered components: q[0..3] / q0..q3 (0 = w), else q1..q4 (1 = w, ArduPilot style).
        numbered = {int(m.group(1)): i for i, key in enumerate(keys) if (m := _QUAT_INDEX.match(key))}
        first = 0 if 0 in numbered else 1
        if all(first + k in numbered for k in range(4)):
            for k, c in enumerate("wxyz"):
                found["q" + c] = [numbered[first + k]]
            notes.append(f"numbered quaternion columns read with {first} as the scalar (w first)")
    mapping = {}
    for role, hits in found.items():
        if hits:
            mapping[role] = hits[0]
            if len(hits) > 1:
                notes.append(f"several columns look like {role} ({', '.join(keys[i] for i in hits)}); used {keys[hits[0]]}")
    return mapping


def _override_map(path: Path, spec, keys: list[str], names: list[str]) -> tuple[dict[str, int], str | None]:
    """Column indices from a columns= override; also a time unit given as {"unit": ...}."""
    unit = None
    if isinstance(spec, str):
        spec = [s.strip() for s in spec.split(",")]
    if isinstance(spec, Mapping):
        items = dict(spec)
        unit = items.pop("unit", None)
        bad = [k for k in items if k not in ROLES]
        if bad:
            raise LogError(f"{path}: columns= has unknown role(s) {', '.join(map(str, bad))}; roles are {', '.join(ROLES)}")
    elif isinstance(spec, Sequence) and len(spec) == len(ROLES):
        items = dict(zip(ROLES, spec))
    else:
        raise LogError(f"{path}: columns= must name {len(ROLES)} columns for {','.join(ROLES)}, got {spec!r}")
    mapping = {}
    for role, ref in items.items():
        if isinstance(ref, (int, np.integer)) and not isinstance(ref, bool):
            if not 0 <= int(ref) < max(len(keys), 1) and keys:
                raise LogError(f"{path}: columns= {role}={ref} is past the {len(keys)} columns")
            mapping[role] = int(ref)
            continue
        want = str(ref).strip()
        hits = [i for i, name in enumerate(names) if name.strip() == want]
        hits = hits or [i for i, key in enumerate(keys) if key == _normalise(want)[0]]
        if not hits:
            raise LogError(f"{path}: line 1: columns= names {want!r} for {role}, not in the header ({', '.join(names)})")
        mapping[role] = hits[0]
    shared = {}
    for role, index in mapping.items():
        shared.setdefault(index, []).append(role)
    twice = next((roles for roles in shared.values() if len(roles) > 1), None)
    if twice:
        name = names[mapping[twice[0]]] if mapping[twice[0]] < len(names) else str(mapping[twice[0]])
        raise LogError(f"{path}: columns= gives column {name!r} several roles ({', '.join(twice)}); each role needs its own")
    return mapping, unit


def _guess_time_unit(values: np.ndarray, integers: bool, first: float) -> tuple[float, str]:
    """Seconds per unit from the magnitude of the first time (epoch-like) or the sample spacing.

    values: (N,) times relative to the first; first: the first time as written. -> (scale, how).
    """
    finite = values[np.isfinite(values)]
    for limit, unit in ((1e17, "ns"), (1e14, "us"), (1e11, "ms"), (1e8, "s")):
        if first > limit:
            return TIME_UNITS[unit], f"{unit} (guessed: values look like time since 1970 in {unit})"
    steps = np.diff(finite)
    steps = steps[steps > 0]
    if not integers or steps.size == 0:
        return 1.0, "s (assumed: fractional values)" if not integers else "s (assumed)"
    # Integer ticks: the unit that makes the median step closest to 20 ms (50 Hz, log scale).
    step = float(np.median(steps))
    best = min(("ns", "us", "ms", "s"), key=lambda u: abs(math.log10(step * TIME_UNITS[u] / 0.02)))
    return TIME_UNITS[best], f"{best} (guessed from the median step {step:g} of integer ticks)"


def read_csv(path: Path, columns=None, allow_truncated: bool = False) -> RawAttitude:
    """Read a delimited text table of time and quaternion columns (body FLU -> ENU unless stated).

    Returns raw samples: t (N,) seconds from the first row, q (N, 4) w first; empty or 'nan'
    cells become NaN (dropped later). The header is the first non-blank line (a leading '#' or
    '%' is part of it); later lines starting with '#' are comments.
    """
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise LogError(f"{path}: byte {exc.start}: not a UTF-8 text table") from None
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    lines = [(n, line) for n, line in enumerate(text.splitlines(), start=1) if line.strip()]
    if not lines:
        raise LogError(f"{path}: no lines (empty table)")
    header_no, header = lines[0]
    delimiter = _detect_delimiter(header)
    names = _split(header, delimiter)
    if names and names[0].startswith("#") and names[0].strip("#") == "" and len(names) > 1:
        names = names[1:]  # "# t qw ..." with a space after the '#'
    normalised = [_normalise(name) for name in names]
    keys = [k for k, _ in normalised]
    notes: list[str] = []
    header_is_data = all(_is_number(name) for name in names)
    if header_is_data and not isinstance(columns, Mapping):
        raise LogError(f"{path}: line {header_no}: no header line; pass columns={{'t': 0, 'qw': 1, ...}} with column indices")
    if header_is_data:
        data_lines = lines
    else:
        data_lines = [(n, line) for n, line in lines[1:] if not line.lstrip().startswith(("#", "%"))]

    if columns is not None:
        mapping, unit_override = _override_map(path, columns, [] if header_is_data else keys, names)
        notes.append("columns chosen by columns=: " + ", ".join(
            f"{role}={names[i] if not header_is_data else i}" for role, i in mapping.items()))
        if len(mapping) < len(ROLES):
            auto = _auto_map(keys, notes) if not header_is_data else {}
            for role in ROLES:
                if role not in mapping and role in auto:
                    mapping[role] = auto[role]
    else:
        mapping, unit_override = _auto_map(keys, notes), None
    missing_roles = [role for role in ROLES if role not in mapping]
    if missing_roles:
        raise LogError(
            f"{path}: line {header_no}: cannot map column(s) {', '.join(missing_roles)} from header "
            f"({', '.join(names)}); pass columns='t,qw,qx,qy,qz' naming the header columns")
    sep_name = {",": "comma", "\t": "tab", ";": "semicolon", None: "whitespace"}[delimiter]
    if not header_is_data:
        notes.append(f"{sep_name}-separated; columns " + ", ".join(f"{role}={names[mapping[role]]!r}" for role in ROLES))
        unused = [names[i] for i in range(len(names)) if i not in mapping.values()]
        if unused:
            notes.append("not used: " + ", ".join(unused))

    widest = max(mapping.values())
    t_text, q_rows, numbers = [], [], []
    truncated_last = False
    for position, (n, line) in enumerate(data_lines):
        fields = _split(line, delimiter)
        if len(fields) <= widest:
            if position == len(data_lines) - 1 and allow_truncated:
                truncated_last = True
                break
            if position == len(data_lines) - 1:
                raise LogError(f"{path}: line {n}: last line is short ({len(fields)} fields, need {widest + 1}): "
                               "file cut off while writing? --allow-truncated (allow_truncated=True) ignores it")
            raise LogError(f"{path}: line {n}: {len(fields)} fields, need at least {widest + 1} ({len(names)} in the header)")
        t_text.append(fields[mapping["t"]])
        row = []
        for role in ROLES[1:]:
            cell = fields[mapping[role]]
            try:
                row.append(float(cell) if cell else math.nan)
            except ValueError:
                raise LogError(f"{path}: line {n}: column {names[mapping[role]] if not header_is_data else mapping[role]} "
                               f"({role}) is not a number: {cell[:40]!r}") from None
        q_rows.append(row)
        numbers.append(n)
    if truncated_last:
        notes.append(f"ignored the short last line {data_lines[-1][0]} (file cut off while writing?)")
    if not q_rows:
        raise LogError(f"{path}: no data rows after the header")

    t_raw, integers, first_time = _parse_times(path, t_text, numbers)
    unit = unit_override
    time_name = names[mapping["t"]] if not header_is_data else ""
    if unit is None:
        key, bracket_unit = _normalise(time_name) if time_name else ("", None)
        suffix = _TIME_WITH_SUFFIX.match(key)
        unit = bracket_unit or (suffix.group(2) if suffix else None) or (
            "ns" if key in ("%time",) else "us" if key == "utime" else None)
    if unit is not None:
        if unit not in TIME_UNITS:
            raise LogError(f"{path}: line {header_no}: unknown time unit {unit!r}; expected one of ns, us, ms, s")
        scale, how = TIME_UNITS[unit], f"{unit} (from the header)" if unit_override is None else f"{unit} (from columns=)"
    else:
        scale, how = _guess_time_unit(t_raw, integers, first_time)
    notes.append(f"time unit {how}")
    return RawAttitude(t=t_raw * scale, q=np.array(q_rows, dtype=np.float64), frame=FRAME_ENU,
                       what="CSV table", record="line {}", record_numbers=np.array(numbers), notes=notes)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _parse_times(path: Path, cells: list[str], numbers: list[int]) -> tuple[np.ndarray, bool, float]:
    """Time cells -> (values relative to the first, float64; whether all were integers; |first|).

    Integer ticks (e.g. ns since 1970) are differenced exactly before conversion to float.
    """
    if all(_INTEGER.match(c) for c in cells):
        ticks = [int(c) for c in cells]
        return np.array([tick - ticks[0] for tick in ticks], dtype=np.float64), True, float(abs(ticks[0]))
    values = np.empty(len(cells))
    for i, cell in enumerate(cells):
        try:
            values[i] = float(cell) if cell else math.nan
        except ValueError:
            raise LogError(f"{path}: line {numbers[i]}: time is not a number: {cell[:40]!r}") from None
    finite = values[np.isfinite(values)]
    if not finite.size:
        return values, False, 0.0
    return values - finite[0], False, float(abs(finite[0]))
