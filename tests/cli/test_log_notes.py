"""What the log reader lost reaches the user of `gimbal plan --log` and `gimbal replay`: one line
each on stderr, naming the file, before anything is planned; and every note of the reader is in
--json's log_notes. A clean log prints no such line. (The reader's notes, a cut end read with
--allow-truncated or damaged samples dropped among them, once reached no user of the command.)"""
from __future__ import annotations

import json

import numpy as np
import pytest

from controller.cli import main

EUROC = "csv/euroc_V1_01_easy.csv"


def _run(capsys, argv):
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, json.loads(cap.out.strip().splitlines()[-1]), cap.err


def _cut_copy(shared_logs, tmp_path, seed: int):
    """The EuRoC table cut inside one of its lines (a recorder that died), at a seeded place."""
    data = (shared_logs / EUROC).read_bytes()
    ends = [i for i, b in enumerate(data[:200_000]) if b == 0x0A]
    rng = np.random.default_rng(seed)
    k = int(rng.integers(20, len(ends) - 1))
    cut = int(rng.integers(ends[k] + 5, ends[k + 1] - 5))   # inside line k + 2, past its time
    path = tmp_path / f"cut_{seed}.csv"
    path.write_bytes(data[:cut])
    return path


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_cut_log_read_with_allow_truncated_says_so(shared_logs, tmp_path, capsys, seed):
    path = _cut_copy(shared_logs, tmp_path, seed)
    code, data, err = _run(capsys, ["plan", "--log", path, "--allow-truncated", "--json"])
    assert code == 0, err
    lines = err.strip().splitlines()
    said = [ln for ln in lines if ln.startswith(f"gimbal: {path}: ") and "last line" in ln]
    assert len(said) == 1, err
    assert any("last line" in note for note in data["log_notes"])
    assert any("time unit" in note for note in data["log_notes"])            # every note, not only losses


def test_damaged_samples_dropped_are_said_for_replay_too(shared_logs, tmp_path, capsys):
    lines = (shared_logs / EUROC).read_text().splitlines(keepends=True)
    rng = np.random.default_rng(7)
    bad = sorted(rng.choice(np.arange(5, 200), size=4, replace=False))
    for i in bad:                                       # quaternion cells of a few rows emptied
        cells = lines[i].rstrip("\n").split(",")
        cells[4:8] = ["", "", "", ""]
        lines[i] = ",".join(cells) + "\n"
    path = tmp_path / "holes.csv"
    path.write_text("".join(lines[:400]))
    code, data, err = _run(capsys, ["--port", "sim", "--clock", "virtual", "--json", "replay", path, "--end", "1"])
    assert code == 0, err
    said = [ln for ln in err.strip().splitlines() if ln.startswith(f"gimbal: {path}: dropped 4 of")]
    assert len(said) == 1, err
    assert any(note.startswith("dropped 4 of") for note in data["log_notes"])


def test_a_clean_log_prints_no_note(shared_logs, capsys):
    code, data, err = _run(capsys, ["plan", "--log", shared_logs / "px4" / "pyulog_sample.ulg", "--end", "2",
                                    "--json"])
    assert code == 0, err
    assert not [ln for ln in err.splitlines() if "pyulog_sample.ulg: " in ln], err
    assert data["log_notes"] and all(isinstance(n, str) for n in data["log_notes"])
