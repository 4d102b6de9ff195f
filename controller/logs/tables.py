"""CSV / whitespace-separated attitude tables: header names and time units as found in the wild.

Recognised layouts include `t,qw,qx,qy,qz` (seconds), EuRoC/ASL `#timestamp [ns],...,q_RS_w [],
q_RS_x [], q_RS_y [], q_RS_z []`, open_vins `#time(ns),px,py,pz,qw,qx,qy,qz,...`, UZH-FPV / TUM
`timestamp(s) tx ty tz qx qy qz qw` (w last, spaces), `rostopic echo -p` (`%time`,
`field.orientation.x`, ...) and PX4 `ulog2csv` (`timestamp`, `q[0]`..`q[3]`).
"""
from __future__ import annotations

import array
import codecs
import itertools
import math
import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from controller.logs.common import FRAME_ENU, LogError, Loss, RawAttitude

ROLES = ("t", "qw", "qx", "qy", "qz")
# A header longer than these is not one of an attitude table (a binary or one-line file).
MAX_COLUMNS = 10_000
MAX_HEADER_CHARS = 1_000_000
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


def _split(line: str, delimiter: str | None, maxsplit: int = -1) -> list[str]:
    """Fields of one line, without surrounding blanks or double quotes ('"0.1"' -> '0.1'); with
    maxsplit, the first maxsplit fields and the rest of the line as one more."""
    return [_unquote(f) for f in line.split(delimiter, maxsplit)]


def _width(line: str, delimiter: str | None) -> int:
    """Number of fields in a line, without splitting it."""
    return line.count(delimiter) + 1 if delimiter else len(line.split())


def _unquote(field: str) -> str:
    field = field.strip()
    if len(field) >= 2 and field[0] == field[-1] == '"':
        field = field[1:-1].strip()
    return field


def _header_fields(path: Path, number: int, header: str) -> tuple[str | None, list[str]]:
    """A header line -> (delimiter, column names), '# t qw ...' with a space after '#' included."""
    delimiter = _detect_delimiter(header)
    # (a 30 MB line of commas, taken for a header, was mapped column by column for minutes)
    if len(header) > MAX_HEADER_CHARS or _width(header, delimiter) > MAX_COLUMNS:
        raise LogError(f"{path}: line {number}: {_width(header, delimiter)} fields in {len(header)} characters: "
                       f"not the header of an attitude table (at most {MAX_COLUMNS} columns)")
    names = _split(header, delimiter)
    if names and names[0].startswith("#") and names[0].strip("#") == "" and len(names) > 1:
        names = names[1:]
    return delimiter, names


def _pick_header(path: Path, lines: list[tuple[int, str]], columns) -> int:
    """Position in `lines` of the header: the first line, unless it and the lines after it start
    with '#' or '%' and do not name the columns while a later one of them (or the first line that
    does not start so) does: comment lines above a header ('# exported by ...')."""
    lead = 0
    while lead < len(lines) and lines[lead][1].lstrip().startswith(("#", "%")):
        lead += 1
    for position in range(min(lead + 1, len(lines))):
        _, names = _header_fields(path, *lines[position])
        if all(_is_number(name) for name in names):
            return position if position == lead and position else 0
        keys = [_normalise(name)[0] for name in names]
        if columns is None:
            found = _auto_map(keys, [])
        else:
            try:
                found, _ = _override_map(path, columns, keys, names)
            except LogError:
                continue
            if isinstance(columns, Mapping):
                found = {**_auto_map(keys, []), **found}
        if all(role in found for role in ROLES):
            return position
    return 0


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
    '%' is part of it) unless comment lines stand above it; later lines starting with '#' or '%'
    are comments. Read line by line (a 100 MB table needs about 100 bytes of memory per row).
    """
    try:
        with path.open(encoding="utf-8-sig", newline=None) as fh:
            return _read_table(path, _text_lines(fh), columns, allow_truncated)
    except UnicodeDecodeError:
        raise LogError(f"{path}: byte {_first_bad_byte(path)}: not a UTF-8 text table") from None
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None


def _text_lines(fh):
    """Yield (line number, text without its line end, whether it had one) of each non-blank line."""
    for number, line in enumerate(fh, start=1):
        if line.strip():
            ended = line.endswith("\n")
            yield number, line[:-1] if ended else line, ended


def _first_bad_byte(path: Path) -> int:
    """Offset of the first byte that is not UTF-8 (after a BOM), for the message."""
    decoder, offset = codecs.getincrementaldecoder("utf-8-sig")(), 0
    with path.open("rb") as fh:
        while chunk := fh.read(1 << 20):
            try:
                decoder.decode(chunk)
            except UnicodeDecodeError as exc:
                return offset + exc.start
            offset += len(chunk)
    return offset


def _read_table(path: Path, stream, columns, allow_truncated: bool) -> RawAttitude:
    head = []  # the comment lines above the header, and the first line that is not one
    for item in stream:
        head.append(item[:2])
        if not item[1].lstrip().startswith(("#", "%")):
            break
    if not head:
        raise LogError(f"{path}: no lines (empty table)")
    notes: list[str] = []
    first = _pick_header(path, head, columns)
    if first:
        notes.append(f"skipped {first} comment line(s) above the header (line {head[first][0]})")
    header_no, header = head[first]
    delimiter, names = _header_fields(path, header_no, header)
    normalised = [_normalise(name) for name in names]
    keys = [k for k, _ in normalised]
    header_is_data = all(_is_number(name) for name in names)
    if header_is_data and not isinstance(columns, Mapping):
        raise LogError(f"{path}: line {header_no}: no header line; pass columns={{'t': 0, 'qw': 1, ...}} with column indices")
    # (a header that is a comment line ends `head` only when it is not the last comment)
    ended_head = [(n, line, True) for n, line in head[first if header_is_data else first + 1:]]
    data_lines = ((n, line, ended) for n, line, ended in itertools.chain(ended_head, stream)
                  if not line.lstrip().startswith(("#", "%")))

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
    row_unit = None
    pending = next(data_lines, None)
    if pending is not None and not header_is_data:
        row_unit = _unit_row(_split(pending[1], delimiter, widest + 1), mapping)
        if row_unit is not None:
            notes.append(f"line {pending[0]} is a row of units, not data" + (f" (time in {row_unit})" if row_unit else ""))
            pending = next(data_lines, None)
    t_text: list[str] = []
    q_values = array.array("d")
    numbers = array.array("q")
    truncated_last = None
    previous_line = None
    comma_decimals = delimiter == ";" and pending is not None and "," in pending[1]
    if comma_decimals:
        notes.append("semicolon-separated with decimal commas ('0,25' read as 0.25)")
    q_columns = [mapping[role] for role in ROLES[1:]]
    while pending is not None:
        (n, line, ended), pending = pending, next(data_lines, None)
        fields = _split(line, delimiter, widest + 1)  # (the columns used, not every one of a long row)
        last = pending is None
        # A last line without its line end, with fewer fields than the line before it, was cut off
        # while it was written: its last field may be a number cut short ('0.7071' written as '0.70').
        if last and not ended and previous_line is not None and len(fields) > widest:
            width, previous_width = _width(line, delimiter), _width(previous_line, delimiter)
            if width < previous_width:
                if allow_truncated:
                    truncated_last = n
                    break
                raise LogError(f"{path}: line {n}: last line is cut off ({width} fields where the line before has "
                               f"{previous_width}, and no line end): file cut off while writing? --allow-truncated "
                               "(allow_truncated=True) ignores it")
        previous_line = line
        if len(fields) <= widest:
            if last and allow_truncated:
                truncated_last = n
                break
            if last:
                raise LogError(f"{path}: line {n}: last line is short ({len(fields)} fields, need {widest + 1}): "
                               "file cut off while writing? --allow-truncated (allow_truncated=True) ignores it")
            raise LogError(f"{path}: line {n}: {len(fields)} fields, need at least {widest + 1} ({len(names)} in the header)")
        if comma_decimals:  # 't;qw;...' rows of '0,25;0,97;...' (a spreadsheet in a comma-decimal locale)
            fields = [f.replace(",", ".") for f in fields[: widest + 1]]
        t_text.append(fields[mapping["t"]])
        for role, column in zip(ROLES[1:], q_columns):
            cell = fields[column]
            try:
                q_values.append(_to_float(cell))
            except ValueError:
                raise LogError(f"{path}: line {n}: column {names[column] if not header_is_data else column} "
                               f"({role}) is not a number: {cell[:40]!r}") from None
        numbers.append(n)
    if truncated_last is not None:
        notes.append(Loss(f"ignored the short last line {truncated_last} (file cut off while writing?)"))
    if not numbers:
        raise LogError(f"{path}: no data rows after the header")

    t_raw, integers, first_time = _parse_times(path, t_text, numbers)
    del t_text
    unit = unit_override
    time_name = names[mapping["t"]] if not header_is_data else ""
    source = "the header" if unit_override is None else "columns="
    if unit is None:
        key, bracket_unit = _normalise(time_name) if time_name else ("", None)
        suffix = _TIME_WITH_SUFFIX.match(key)
        unit = bracket_unit or (suffix.group(2) if suffix else None) or (
            "ns" if key in ("%time",) else "us" if key == "utime" else None)
        if unit is None and row_unit:
            unit, source = row_unit, "the row of units"
    if unit is not None:
        if unit not in TIME_UNITS:
            raise LogError(f"{path}: line {header_no}: unknown time unit {unit!r}; expected one of ns, us, ms, s")
        scale, how = TIME_UNITS[unit], f"{unit} (from {source})"
    else:
        scale, how = _guess_time_unit(t_raw, integers, first_time)
    notes.append(f"time unit {how}")
    q = np.frombuffer(q_values, dtype=np.float64).reshape(-1, 4).copy()
    return RawAttitude(t=t_raw * scale, q=q, frame=FRAME_ENU, what="CSV table", record="line {}",
                       record_numbers=np.frombuffer(numbers, dtype=np.int64).copy(), notes=notes)


def _to_float(cell: str) -> float:
    """A table cell as a float, NaN when empty; ValueError unless a plain decimal number ('1_0',
    which Python's float() reads as 10, is a damaged cell)."""
    if not cell:
        return math.nan
    if "_" in cell:
        raise ValueError(cell)
    return float(cell)


def _unit_row(fields: list[str], mapping: dict[str, int]) -> str | None:
    """For the line after the header: None when it holds data; else it is a row of units
    ('s,-,-,-,-', '[ns],[],[],[],[]') and this returns its time unit ('' when not one of TIME_UNITS)."""
    cells = [fields[i] for i in mapping.values() if i < len(fields)]
    if len(cells) < len(mapping) or any(_is_number(c) for c in cells) or not any(cells):
        return None
    unit = re.sub(r"[\[\]()]", "", cells[list(mapping).index("t")]).strip().lower()
    return unit if unit in TIME_UNITS else ""


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _parse_times(path: Path, cells: list[str], numbers) -> tuple[np.ndarray, bool, float]:
    """Time cells -> (values relative to the first, float64; whether all were integers; |first|).

    Integer ticks (e.g. ns since 1970) are differenced exactly before conversion to float.
    """
    if all(_INTEGER.match(c) for c in cells):
        first = int(cells[0])
        try:
            relative = np.fromiter((int(c) - first for c in cells), dtype=np.float64, count=len(cells))
            return relative, True, float(abs(first))
        except OverflowError:
            at = next(i for i, c in enumerate(cells) if abs(int(c) - first) > 1e300 or abs(int(c)) > 1e300)
            raise LogError(f"{path}: line {numbers[at]}: time out of range: {cells[at][:40]!r}") from None
    values = np.empty(len(cells))
    for i, cell in enumerate(cells):
        try:
            values[i] = _to_float(cell)
        except ValueError:
            raise LogError(f"{path}: line {numbers[i]}: time is not a number: {cell[:40]!r}") from None
    finite = values[np.isfinite(values)]
    if not finite.size:
        return values, False, 0.0
    return values - finite[0], False, float(abs(finite[0]))
