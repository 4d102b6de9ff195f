"""`gimbal view` of recordings a recorder would never write: a FIFO, a time span that is not finite,
values far past any angle. One line, exit 2, for what cannot be played back; no numpy warning on
stderr for what can (controller.web.Playback in this process, its page on a free port)."""
from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from controller.config import load_rig
from controller.recording import read_recording
from controller.web import Playback

ROOT = Path(__file__).resolve().parents[2]
CAMERA = ROOT / "config" / "camera_gimbal.toml"
GIMBAL = str(Path(sys.executable).with_name("gimbal"))


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    """(header, rows) of a real CSV recording of a short move on the simulated rig."""
    path = tmp_path_factory.mktemp("inputs") / "move.csv"
    out = subprocess.run([GIMBAL, "--config", str(CAMERA), "--clock", "virtual", "--port", "sim", "point", "--hpr",
                          "40", "-10", "0", "--record", str(path)], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = path.read_text().splitlines()
    return lines[0], lines[1:]


def _view(path):
    done = subprocess.run([GIMBAL, "view", str(path), "--web", "0"], capture_output=True, text=True, cwd=ROOT,
                          timeout=120, stdin=subprocess.DEVNULL)
    return done.returncode, [ln for ln in done.stderr.splitlines() if ln.strip()]


def test_a_fifo_is_refused_without_reading_it(tmp_path):
    # (with a writer, the first look used its data up: "not a recording"; without one it blocked)
    fifo = tmp_path / "rec.csv"
    os.mkfifo(fifo)
    code, err = _view(fifo)
    assert code == 2 and len(err) == 1 and "not a regular file" in err[0], err


def test_a_time_span_that_is_not_finite_is_refused(rows, tmp_path):
    # (t_s from -1e308 to 1e308: an endless slider, "duration_s": Infinity in the JSON, warnings)
    header, body = rows
    path = tmp_path / "span.csv"
    first, last = body[0].split(","), body[1].split(",")
    first[0], last[0] = "-1e308", "1e308"
    path.write_text("\n".join([header, ",".join(first), ",".join(last)]) + "\n")
    code, err = _view(path)
    assert code == 2 and len(err) == 1 and "t_s is not a finite span" in err[0], err


def test_values_past_any_angle_are_shown_without_warnings(rows, tmp_path):
    # (a measured pitch of 1e308 deg printed numpy's overflow warning with its source line)
    header, body = rows
    names = header.split(",")
    col = names.index("meas_pitch_deg")
    path = tmp_path / "huge.csv"
    bad = [",".join("1e308" if i == col else v for i, v in enumerate(line.split(","))) for line in body[:50]]
    path.write_text("\n".join([header, *bad]) + "\n")
    assert np.all(read_recording(path)["meas_pitch_deg"] == 1e308)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        playback = Playback(load_rig(CAMERA), path, port=0)
        try:
            for t in (0.0, 0.05, 0.1):
                playback.seek(t)
        finally:
            playback.close()
