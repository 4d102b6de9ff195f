"""Damaged recordings: a real run recorded by the project's own recorder (CSV and MCAP), then
damaged as a disk, a copy or an editor damages files. Whatever is whole is read (a damaged MCAP
chunk is skipped, the chunks after it are still read; a garbled CSV row is skipped), each loss is
a note naming the file; what cannot be played back (no readable tick, a missing column, a time
column that does not increase) is refused by `gimbal view` in one line naming the file and the
problem, exit 2, before any server starts."""
from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from controller.cli import main
from controller.config import load_rig
from controller.recording import RecordingError, read_recording
from controller.rotation import quat_from_euler
from controller.web import Playback

ROOT = Path(__file__).resolve().parents[1]
CAMERA = str(ROOT / "config" / "camera_gimbal.toml")
GIMBAL = str(Path(sys.executable).with_name("gimbal"))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same 2 s replay on the virtual clock, recorded as CSV and as MCAP (several chunks)."""
    tmp = tmp_path_factory.mktemp("damage")
    t = np.linspace(0.0, 2.0, 101)
    u = (t / 2.0) ** 2 * (3 - 2 * t / 2.0)
    q = quat_from_euler(np.column_stack((60 * u, 30 * u, 10 * u)), "ZYX", degrees=True)
    log = tmp / "log.csv"
    np.savetxt(log, np.column_stack((t, q)), delimiter=",", header="t,qw,qx,qy,qz", comments="", fmt="%.9f")
    for suffix in ("csv", "mcap"):
        buf = io.StringIO()
        with redirect_stdout(buf):
            code = main(["--config", CAMERA, "--clock", "virtual", "--json", "replay", str(log),
                         "--yaw-origin", "absolute", "--record", str(tmp / f"run.{suffix}")])
        assert code == 0, buf.getvalue()
    return tmp / "run.csv", tmp / "run.mcap"


def _chunk_offsets(path) -> list[int]:
    with open(path, "rb") as f:
        return sorted(ci.chunk_start_offset for ci in make_reader(f).get_summary().chunk_indexes)


def _damaged_copy(src, dst, offsets, seed=0):
    data = bytearray(src.read_bytes())
    rng = np.random.default_rng(seed)
    for k in offsets:
        data[k] = (data[k] + 1 + int(rng.integers(0, 255))) % 256
    dst.write_bytes(bytes(data))
    return dst


def _view(path, *extra):
    """`gimbal view` that must refuse: (exit code, stderr lines, stdout)."""
    out = subprocess.run([GIMBAL, "--config", CAMERA, "view", str(path), "--web", "127.0.0.1:0", *extra],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    return out.returncode, out.stderr.strip().splitlines(), out.stdout


def _same_rows(part: dict, whole: dict) -> None:
    """Every row of `part` is the row of `whole` at the same time, to the last digit."""
    index = np.searchsorted(whole["t_s"], part["t_s"])
    np.testing.assert_array_equal(whole["t_s"][index], part["t_s"])
    for column in whole:
        if column in ("phase", "departure"):
            assert list(whole[column][index]) == list(part[column]), column
        else:
            np.testing.assert_array_equal(whole[column][index], part[column], err_msg=column)


def test_an_mcap_with_a_damaged_chunk_reads_every_other_chunk(runs, tmp_path):
    _, mcap_path = runs
    whole = read_recording(mcap_path)
    chunks = _chunk_offsets(mcap_path)
    assert len(chunks) >= 3 and whole.notes == []
    bad = _damaged_copy(mcap_path, tmp_path / "bad.mcap", [chunks[0] + 200, chunks[0] + 4000])  # its zstd data
    part = read_recording(bad)
    assert 0 < len(part["t_s"]) < len(whole["t_s"])
    assert part["t_s"][-1] == whole["t_s"][-1]          # the chunks after the damaged one are there
    _same_rows(part, whole)
    assert len(part.notes) == 1 and "bad.mcap" in part.notes[0] and f"byte {chunks[0]}" in part.notes[0]


def test_an_mcap_whose_record_stream_breaks_reads_on_from_the_next_whole_chunk(runs, tmp_path):
    """A damaged chunk length: the records after it cannot be found by reading on, but the
    chunks after it are still whole and are read."""
    _, mcap_path = runs
    whole = read_recording(mcap_path)
    chunks = _chunk_offsets(mcap_path)
    data = bytearray(mcap_path.read_bytes())
    data[chunks[1] + 1:chunks[1] + 9] = (10 ** 6).to_bytes(8, "little")       # chunk 2's record length
    (tmp_path / "len.mcap").write_bytes(bytes(data))
    part = read_recording(tmp_path / "len.mcap")
    assert part["t_s"][0] == whole["t_s"][0] and part["t_s"][-1] == whole["t_s"][-1]
    assert len(part["t_s"]) < len(whole["t_s"])
    _same_rows(part, whole)
    assert part.notes and all("len.mcap" in n for n in part.notes)


@pytest.mark.parametrize("seed", range(5))
def test_an_mcap_with_random_bytes_changed_is_read_in_part_or_refused_naming_the_file(runs, tmp_path, seed):
    _, mcap_path = runs
    size = mcap_path.stat().st_size
    rng = np.random.default_rng(seed)
    bad = _damaged_copy(mcap_path, tmp_path / f"rand{seed}.mcap", rng.integers(8, size, 40), seed)
    try:
        part = read_recording(bad)
    except RecordingError as exc:
        assert f"rand{seed}.mcap" in str(exc) and "\n" not in str(exc)
        return
    _same_rows(part, read_recording(mcap_path))
    assert all(f"rand{seed}.mcap" in n for n in part.notes)


def test_view_of_an_mcap_with_every_chunk_damaged_is_one_line_naming_it(runs, tmp_path):
    _, mcap_path = runs
    bad = _damaged_copy(mcap_path, tmp_path / "all.mcap", [c + 300 for c in _chunk_offsets(mcap_path)])
    code, err, out = _view(bad)
    assert code == 2 and len(err) == 1, err
    assert "all.mcap" in err[0] and "damaged" in err[0] and "internal error" not in err[0]


def test_view_of_a_damaged_mcap_plays_the_rest_and_says_what_was_lost(runs, tmp_path):
    _, mcap_path = runs
    chunks = _chunk_offsets(mcap_path)
    bad = _damaged_copy(mcap_path, tmp_path / "mid.mcap", [chunks[1] + 500])
    proc = subprocess.Popen([GIMBAL, "--config", CAMERA, "--json", "view", str(bad), "--web", "127.0.0.1:0"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        for line in proc.stdout:
            if line.startswith("{"):
                break
        result = json.loads(line)
        assert result["url"].startswith("http://127.0.0.1:")
        assert 0 < result["ticks"] < len(read_recording(mcap_path)["t_s"])
        assert len(result["notes"]) == 1 and "mid.mcap" in result["notes"][0]
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert any("mid.mcap" in e and "damaged" in e for e in err.splitlines())


def _rewrite_csv(src, dst, change):
    with open(src, newline="") as f:
        rows = list(csv.reader(f))
    rows = change(rows)
    with open(dst, "w", newline="") as f:
        csv.writer(f).writerows(rows)
    return dst


def _drop(names):
    def change(rows):
        keep = [k for k, c in enumerate(rows[0]) if c not in names]
        return [[r[k] for k in keep] for r in rows]
    return change


@pytest.mark.parametrize("names", [("error_deg",), ("margin_deg", "target_qw")])
def test_view_of_a_csv_without_a_column_it_shows_names_the_file_and_the_columns(runs, tmp_path, names):
    csv_path, _ = runs
    bad = _rewrite_csv(csv_path, tmp_path / "cols.csv", _drop(names))
    code, err, out = _view(bad)
    assert code == 2 and len(err) == 1, err
    assert "cols.csv" in err[0] and all(repr(n) in err[0] for n in names), err[0]
    assert "http://" not in out                     # no server was started


def _t_column(new_t):
    def change(rows):
        k = rows[0].index("t_s")
        ts = new_t(np.array([float(r[k]) for r in rows[1:]]))
        for r, t in zip(rows[1:], ts):
            r[k] = repr(float(t)) if np.isfinite(t) else str(t)
        return rows
    return change


@pytest.mark.parametrize("name, new_t, says", [
    ("same_t", lambda t: np.full_like(t, 1.0), "t_s does not increase"),
    ("back_t", lambda t: t[::-1], "t_s does not increase"),
    ("nan_t", lambda t: np.full_like(t, np.nan), "t_s is not finite"),
    ("inf_t", lambda t: np.full_like(t, np.inf), "t_s is not finite"),
])
def test_view_of_a_csv_whose_time_does_not_increase_is_refused_before_serving(runs, tmp_path, name, new_t, says):
    csv_path, _ = runs
    bad = _rewrite_csv(csv_path, tmp_path / f"{name}.csv", _t_column(new_t))
    code, err, out = _view(bad)
    assert code == 2 and err == [f"gimbal: {bad}: {says}" + err[0].split(says, 1)[1]], err
    assert "viser" not in out.lower() and "http://" not in out


def test_what_can_be_played_is_played_a_row_without_a_time_and_a_one_row_recording(runs, tmp_path):
    csv_path, _ = runs
    cfg = load_rig(CAMERA)
    whole = read_recording(csv_path)
    one_nan = _rewrite_csv(csv_path, tmp_path / "one_nan.csv",
                           _t_column(lambda t: np.where(np.arange(len(t)) == 5, np.nan, t)))
    with Playback(cfg, one_nan, host="127.0.0.1", port=0) as playback:
        assert len(playback.t) == len(whole["t_s"]) - 1 and playback.duration == pytest.approx(whole["t_s"][-1])
        assert len(playback.notes) == 1 and "one_nan.csv" in playback.notes[0]
        playback.seek(playback.duration)
    one_row = _rewrite_csv(csv_path, tmp_path / "one_row.csv", lambda rows: rows[:2])
    with Playback(cfg, one_row, host="127.0.0.1", port=0) as playback:
        assert len(playback.t) == 1 and playback.duration == 0.0 and playback.notes == []


def test_a_csv_with_random_bytes_changed_keeps_its_whole_rows(runs, tmp_path):
    csv_path, _ = runs
    whole = read_recording(csv_path)
    size = csv_path.stat().st_size
    bad = _damaged_copy(csv_path, tmp_path / "rand.csv", np.random.default_rng(7).integers(2000, size, 40), 7)
    part = read_recording(bad)
    assert len(whole["t_s"]) - 45 <= len(part["t_s"]) < len(whole["t_s"])
    assert part.notes and all("rand.csv" in n for n in part.notes)
    def rows(rec):
        return [tuple(str(rec[c][k]) for c in rec) for k in range(len(rec["t_s"]))]

    # a changed byte spoils at most the two rows around it; every other row is read as it was
    untouched = set(rows(whole))
    assert sum(r in untouched for r in rows(part)) >= len(whole["t_s"]) - 80


def test_a_csv_cut_short_by_a_crash_keeps_every_whole_row(runs, tmp_path):
    csv_path, _ = runs
    data = csv_path.read_bytes()
    cut = tmp_path / "cut.csv"
    cut.write_bytes(data[:len(data) // 2] + b'"' + data[len(data) // 2:len(data) * 3 // 4])   # a stray quote
    part = read_recording(cut)
    whole = read_recording(csv_path)
    assert len(part["t_s"]) >= len(whole["t_s"]) * 3 // 4 - 3
    assert os.path.basename(cut) in " ".join(part.notes)
