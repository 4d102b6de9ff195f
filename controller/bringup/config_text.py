"""Change a few integer keys of a rig config's [[joints]] tables in the TOML text itself, keeping
every comment, blank line and the layout, then prove the edit: the new text parses to the old
data with exactly those keys changed, and controller.config.load_rig accepts the file.

Only plain ``key = 123`` lines are edited (spaces and a trailing comment kept); a key that is
absent from its table (``zero_ticks`` and ``sign`` have defaults) gets a line of its own after a
neighbouring key. Joints written another way (inline tables, dotted keys) are refused with a
ConfigEditError rather than re-serialised.
"""
from __future__ import annotations

import os
import re
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

from controller.config import ConfigError, load_rig

__all__ = ["LineChange", "ConfigEditError", "edit_joint_keys", "check_editable", "write_joint_keys", "check_writable"]

_JOINTS_HEADER = re.compile(r"^\s*\[\[\s*joints\s*\]\]\s*(#.*)?$")
_ANY_HEADER = re.compile(r"^\s*\[")
_KEY_LINE = r"^(?P<head>\s*{key}\s*=\s*)(?P<value>[+-]?\d[\d_]*)(?P<tail>\s*(#.*)?)$"
# Where a missing key goes: after the first of these keys the table has (else after its last line).
_NEIGHBOURS = {"zero_ticks": ("sign", "operating_mode", "servo_model", "servo_id"),
               "sign": ("operating_mode", "servo_model", "servo_id")}


class ConfigEditError(ValueError):
    """The config text cannot be edited in place as asked (the message names file and key)."""


@dataclass(frozen=True)
class LineChange:
    """One line changed: ``line`` (1-based, in the new text), ``old`` (None for an added line)
    and ``new``; ``joint`` and ``key`` say what it sets."""

    line: int
    old: str | None
    new: str
    joint: str
    key: str


def _tables(lines: list[str]) -> list[tuple[int, int]]:
    """(first line index, end index) of each [[joints]] table's body."""
    starts = [i for i, line in enumerate(lines) if _JOINTS_HEADER.match(line)]
    out = []
    for k, start in enumerate(starts):
        end = len(lines)
        for i in range(start + 1, len(lines)):
            if _ANY_HEADER.match(lines[i]):
                end = i
                break
        out.append((start + 1, end))
    return out


def edit_joint_keys(text: str, changes: dict[int, dict[str, int]], source: str = "config") -> tuple[str, list[LineChange]]:
    """``text`` with ``changes`` {joint index: {key: integer}} made; the changed lines. Keys
    already at their value are left alone. ConfigEditError when the text is not laid out as
    [[joints]] tables of plain ``key = value`` lines, or the result does not parse back as asked."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigEditError(f"{source}: not valid TOML ({exc})") from None
    joints = data.get("joints")
    lines = text.splitlines(keepends=True)
    tables = _tables(lines)
    if not isinstance(joints, list) or len(tables) != len(joints):
        raise ConfigEditError(f"{source}: joints must be written as [[joints]] tables to be edited in place")
    newline = "\r\n" if text.endswith("\r\n") else "\n"
    edits: list[tuple[int, str | None, str, str, str]] = []    # (index, old, new, joint, key); old None: insert
    for k in sorted(changes):
        if not 0 <= k < len(tables):
            raise ConfigEditError(f"{source}: there is no joints[{k}]")
        start, end = tables[k]
        name = str(joints[k].get("name", f"joints[{k}]"))
        for key, value in changes[k].items():
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigEditError(f"{source}: joints[{k}].{key}: {value!r} is not an integer")
            if joints[k].get(key) == value:
                continue
            pattern = re.compile(_KEY_LINE.format(key=re.escape(key)))
            hits = [i for i in range(start, end) if pattern.match(lines[i].rstrip("\r\n"))]
            if len(hits) == 1:
                i = hits[0]
                m = pattern.match(lines[i].rstrip("\r\n"))
                ending = lines[i][len(lines[i].rstrip("\r\n")):]
                edits.append((i, lines[i].rstrip("\r\n"), f"{m['head']}{value}{m['tail']}" + (ending or newline), name, key))
            elif not hits and key not in joints[k]:
                after = end - 1
                while after > start and not lines[after].strip():
                    after -= 1
                for neighbour in _NEIGHBOURS.get(key, ()):
                    near = [i for i in range(start, end) if re.match(rf"^\s*{neighbour}\s*=", lines[i])]
                    if near:
                        after = near[0]
                        break
                indent = re.match(r"^\s*", lines[after]).group(0) if lines[after].strip() else ""
                edits.append((after, None, f"{indent}{key} = {value}{newline}", name, key))
            else:
                raise ConfigEditError(f"{source}: joints[{k}].{key} is not written as one plain `{key} = <integer>` "
                                      "line; edit it by hand")
    out = list(lines)
    if out and not out[-1].endswith(("\n", "\r")):
        out[-1] += newline
    for i, old, new, _, _ in sorted(edits, key=lambda e: e[0], reverse=True):
        if old is None:
            out.insert(i + 1, new)
        else:
            out[i] = new
    new_text = "".join(out)
    if not text.endswith(("\n", "\r")):
        new_text = new_text[: -len(newline)] if new_text.endswith(newline) else new_text
    report = _changed_lines(edits)
    _check_parse(new_text, data, changes, source)
    return new_text, report


def check_editable(text: str, keys: dict[int, tuple[str, ...]], source: str = "config") -> None:
    """ConfigEditError (the one edit_joint_keys would raise) unless edit_joint_keys(``text``, ...)
    can set each of ``keys`` {joint index: key names} of ``text`` to a new integer, whatever it
    turns out to be: so that a command can refuse a config it could not edit before it measures
    anything or touches a servo. Tried by an edit of each key to another value (not written)."""
    try:
        joints = tomllib.loads(text).get("joints")
    except tomllib.TOMLDecodeError:
        joints = None                 # edit_joint_keys names the TOML error
    trial = {}
    for k, names in keys.items():
        table = joints[k] if isinstance(joints, list) and 0 <= k < len(joints) and isinstance(joints[k], dict) else {}
        now = {key: table.get(key) for key in names}
        trial[k] = {key: (v + 1 if isinstance(v, int) and not isinstance(v, bool) else 0) for key, v in now.items()}
    edit_joint_keys(text, trial, source)


def _changed_lines(edits) -> list[LineChange]:
    """Line numbers in the new text (inserted lines shift those after them)."""
    out = []
    shift = 0
    for i, old, new, joint, key in sorted(edits, key=lambda e: e[0]):
        if old is None:
            shift += 1
            out.append(LineChange(i + 1 + shift, None, new.rstrip("\r\n"), joint, key))
        else:
            out.append(LineChange(i + 1 + shift, old, new.rstrip("\r\n"), joint, key))
    return out


def _check_parse(new_text: str, old_data: dict, changes, source: str) -> None:
    expected = _copy(old_data)
    for k, keys in changes.items():
        expected["joints"][k].update(keys)
    try:
        got = tomllib.loads(new_text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigEditError(f"{source}: the edited text is not valid TOML ({exc}); nothing written") from None
    if got != expected:
        raise ConfigEditError(f"{source}: the edited text does not parse to the intended values; nothing written")


def _copy(data):
    """A deep copy of parsed TOML data (dicts, lists, scalars)."""
    if isinstance(data, dict):
        return {k: _copy(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_copy(v) for v in data]
    return data


def check_writable(path) -> Path:
    """The file write_joint_keys(``path``) would replace (symlinks followed: the link is kept and
    its target edited), once it is shown that it can be: a file can be made in its folder and
    the file opens for writing (nothing in it is changed). ConfigEditError naming the file
    otherwise, so that a run can refuse before writing anything anywhere."""
    path = Path(path)
    target = path.resolve()
    where = str(path) if target == path.absolute() else f"{path} (-> {target})"
    tmp = None
    step = f"no file can be made in its folder {target.parent}"
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
        os.close(fd)
        step = "it cannot be opened for writing"
        with open(target, "r+b"):
            pass
    except OSError as exc:
        raise ConfigEditError(f"{where}: cannot be rewritten in place: {step} ({exc.strerror or exc}); "
                              "nothing written") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
    return target


def _replace(target: Path, text: str, info: os.stat_result) -> None:
    """``target`` becomes ``text`` at once (a file beside it with the mode, and where it can the
    owner and group, of ``info``, then a rename): a config edited under sudo stays its owner's."""
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        if (info.st_uid, info.st_gid) != (os.geteuid(), os.getegid()):
            try:
                os.chown(tmp, info.st_uid, info.st_gid)
            except PermissionError:   # only root gives a file away: it is ours then, as any edit's
                pass
        os.chmod(tmp, info.st_mode & 0o7777)
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_joint_keys(path, changes: dict[int, dict[str, int]]) -> list[LineChange]:
    """Make ``changes`` in the config file ``path`` in place (atomically: a file beside it, then a
    rename; the file's mode, and where it can its owner and group, are kept; a symlink is kept and the file it points to edited) and
    check it with load_rig; the changed lines. On any failure the file is as it was, and
    ConfigEditError (or ConfigError) says why in one line naming the file."""
    path = Path(path)
    target = path.resolve()
    try:
        text = target.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigEditError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigEditError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    new_text, report = edit_joint_keys(text, changes, str(path))
    if not report:
        return report
    try:
        info = target.stat()
        _replace(target, new_text, info)
    except OSError as exc:
        raise ConfigEditError(f"{path}: cannot write ({exc.strerror or exc}); the file is unchanged") from None
    try:
        load_rig(path)
    except ConfigError:
        try:
            _replace(target, text, info)
        except OSError as exc:
            raise ConfigEditError(f"{path}: the edited file does not load, and putting it back failed "
                                  f"({exc.strerror or exc}): restore it by hand") from None
        raise
    return report
