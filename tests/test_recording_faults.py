"""Recordings on a fault, as a rig's user meets them: the disk fills during a run (a file-size
limit, RLIMIT_FSIZE, makes the system refuse writes as a full disk does), or the recording is
large. The run goes on to its end (or its safe stop), the file holds every tick written before
the failure and reads back, one line on stderr names the file and what went wrong; reading a
large recording (CSV or MCAP) takes memory of about the columns it holds, not many times the
file."""
from __future__ import annotations

import json
import math
import os
import resource
import signal
import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from controller.config import load_rig
from controller.recording import CsvRecorder, McapRecorder, read_recording
from controller.rotation import quat_from_euler

ROOT = Path(__file__).resolve().parents[1]
CAMERA = str(ROOT / "config" / "camera_gimbal.toml")
GIMBAL = str(Path(sys.executable).with_name("gimbal"))
LIMIT = 100_000         # bytes a file may grow to: a full disk, about 2 s into the run


def _limited(*argv, limit=LIMIT, timeout=300):
    """`argv` run with writes past `limit` bytes of a file refused (EFBIG, as a full disk refuses
    with ENOSPC; SIGXFSZ ignored, so a write fails instead of killing the process): (exit code,
    stdout, stderr lines). A process that does not end in `timeout` s (a hang) is killed with
    everything it started, and the test fails."""
    def limited():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = subprocess.Popen([str(a) for a in argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, preexec_fn=limited, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        pytest.fail(f"{argv[:3]}... did not end in {timeout} s (hung); stderr: {stderr[-500:]}")
    return proc.returncode, stdout, stderr.strip().splitlines()


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """A 10 s attitude log: a smooth turn about every axis."""
    path = tmp_path_factory.mktemp("faults") / "log.csv"
    t = np.linspace(0.0, 10.0, 501)
    u = (t / 10.0) ** 2 * (3 - 2 * t / 10.0)
    q = quat_from_euler(np.column_stack((60 * u, 30 * u, 10 * u)), "ZYX", degrees=True)
    np.savetxt(path, np.column_stack((t, q)), delimiter=",", header="t,qw,qx,qy,qz", comments="", fmt="%.9f")
    return path


@pytest.mark.parametrize("suffix", ["csv", "mcap"])
def test_a_disk_that_fills_during_a_replay_keeps_the_ticks_before_and_the_run_ends_safely(log, tmp_path, suffix):
    rec = tmp_path / f"run.{suffix}"
    code, stdout, err = _limited(GIMBAL, "--config", CAMERA, "--clock", "virtual", "--json", "replay", log,
                                 "--yaw-origin", "absolute", "--record", rec)
    # (it ended the run at the failed write, without the safe stop or the figures: "gimbal: [Errno 27]
    # File too large", no file named)
    said = [line for line in err if str(rec) in line]        # (other lines: the log's notes, if any)
    assert len(said) == 1 and "File too large" in said[0] and not any("Traceback" in line for line in err), err
    figures = json.loads(stdout)
    assert figures["exit_reason"] == "done" and figures["duration_s"] > 9.0, figures
    # the run went on to its end, and its status says an output was lost (it exited 0)
    assert code == 1 and figures["not_written"] == [said[0].removeprefix("gimbal: ")], figures
    data = read_recording(rec)
    assert 100 < len(data["t_s"]) and data["t_s"][-1] < 5.0
    assert np.all(np.diff(data["t_s"]) > 0) and np.all(np.isfinite(data["meas_qw"]))
    assert all(str(rec) in note for note in data.notes)


@pytest.mark.parametrize("suffix", ["csv", "mcap"])
def test_a_disk_that_fills_under_the_live_controller_neither_hangs_nor_stops_it(tmp_path, suffix):
    rec = tmp_path / f"live.{suffix}"
    script = textwrap.dedent(f"""
        from controller.live import RigController
        with RigController.open({CAMERA!r}, port="sim", clock="virtual", record={str(rec)!r}) as gimbal:
            for k in range(6):
                gimbal.point(hpr=(30 * (k % 2), -20, 0), degrees=True)
                gimbal.sleep(1.0)
            print("fault", gimbal.fault, "t", round(gimbal.status().t, 1))
            print("recording_error", gimbal.recording_error)
    """)
    # (the loop thread died in the recorder's close and the caller waited for it for ever)
    code, stdout, err = _limited(sys.executable, "-c", script, limit=40_000, timeout=120)
    assert code == 0 and "fault None" in stdout, (stdout, err)
    said = [line for line in err if str(rec) in line]        # (other lines: the log's notes, if any)
    assert len(said) == 1 and "File too large" in said[0] and not any("Traceback" in line for line in err), err
    assert f"recording_error {said[0].removeprefix('gimbal: ')}" in stdout.splitlines()      # and the API says it
    data = read_recording(rec)
    assert len(data["t_s"]) > 10 and np.all(np.diff(data["t_s"]) > 0)


def test_a_recording_that_cannot_be_started_names_its_file(tmp_path):
    rec = tmp_path / "start.csv"
    script = textwrap.dedent(f"""
        from controller.config import load_rig
        from controller.recording import open_recorder
        try:
            open_recorder({str(rec)!r}, load_rig({CAMERA!r}))
        except OSError as exc:
            print("refused:", exc)
    """)
    code, stdout, err = _limited(sys.executable, "-c", script, limit=10)
    # (it said only "[Errno 27] File too large")
    assert code == 0 and stdout.startswith("refused:") and str(rec) in stdout and "File too large" in stdout, (
        stdout, err)


def _read_measured(path):
    """(read_recording(path), the peak of Python's memory while it read, bytes)."""
    tracemalloc.start()
    try:
        data = read_recording(path)
        return data, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_reading_a_large_csv_recording_takes_memory_of_about_its_columns(tmp_path):
    """(a 200 MB recording took 3.4 GB: every row held as Python strings)"""
    path = tmp_path / "large.csv"
    rng = np.random.default_rng(1)
    with CsvRecorder(path, ("yaw", "pitch", "roll")) as rec:
        for k in range(60_000):
            theta = rng.normal(size=3)
            rec.write(t=k * 0.005, phase="replay" if k % 7 else "stop", late=k % 11 == 0, cmd_theta=theta,
                      meas_theta=theta + 1e-3, meas_velocity=rng.normal(size=3), current_ma=rng.normal(size=3) * 100,
                      hw_error=[0, 0, k % 3], target_q=[1, 0, 0, 0], meas_q=[0.5, 0.5, 0.5, 0.5], error_rad=0.01,
                      pointing_error_rad=math.nan, margin_rad=1.0)
    size = path.stat().st_size
    data, peak = _read_measured(path)
    assert len(data["t_s"]) == 60_000 and data.notes == []
    assert list(data["phase"][:8]) == ["stop"] + ["replay"] * 6 + ["stop"]
    assert data["late"][11] == 1.0 and data["roll_hw_error"][5] == 2.0 and np.isnan(data["pointing_error_deg"]).all()
    np.testing.assert_allclose(data["t_s"], np.arange(60_000) * 0.005, atol=1e-9)
    assert peak < 3 * size, (peak, size)


def test_reading_a_large_mcap_recording_takes_memory_of_about_its_columns(tmp_path):
    """(every message was held, then every one parsed, before the first row was made: 30 times
    the file)"""
    path = tmp_path / "large.mcap"
    cfg = load_rig(CAMERA)
    rng = np.random.default_rng(2)
    n = 12_000
    with McapRecorder(path, cfg.joint_names, gimbal=cfg.gimbal) as rec:
        for k in range(n):
            theta = rng.normal(size=3) * 0.3
            rec.write(t=k * 0.005, phase="replay", late=False, cmd_theta=theta, meas_theta=theta + 1e-3,
                      meas_velocity=rng.normal(size=3), current_ma=rng.normal(size=3) * 100, hw_error=[0, 0, 0],
                      target_q=[1, 0, 0, 0], meas_q=[0.5, 0.5, 0.5, 0.5], error_rad=0.01, pointing_error_rad=0.02,
                      margin_rad=1.0, departure="unwind" if k % 5 == 0 else "")
    size = path.stat().st_size
    data, peak = _read_measured(path)
    assert len(data["t_s"]) == n and data.notes == []
    np.testing.assert_allclose(data["t_s"], np.arange(n) * 0.005, atol=1e-9)
    assert list(data["departure"][:6]) == ["unwind", "", "", "", "", "unwind"]
    assert data["margin_deg"][7] == pytest.approx(math.degrees(1.0)) and data["meas_qx"][3] == 0.5
    assert peak < 3 * size, (peak, size)


@pytest.mark.parametrize("keep", [1, 3, 6])
def test_a_csv_cut_inside_its_last_number_drops_that_row_instead_of_reading_a_wrong_value(tmp_path, keep):
    """A crash stops the file anywhere: cut inside the last field, the row still has every field,
    and "89.6" of "89.648438" read as a number (the margin of the last tick, silently wrong)."""
    path = tmp_path / "crash.csv"
    with CsvRecorder(path, ("yaw", "pitch", "roll")) as rec:
        for k in range(4):
            rec.write(t=k * 0.005, phase="replay", late=False, cmd_theta=[0.1, 0.2, 0.3], meas_theta=[0.1, 0.2, 0.3],
                      meas_velocity=np.zeros(3), current_ma=[1.0, 2.0, 3.0], hw_error=[0, 0, 0],
                      target_q=[1, 0, 0, 0], meas_q=[1, 0, 0, 0], error_rad=0.01, pointing_error_rad=0.0,
                      margin_rad=1.5648)
    data = path.read_bytes()
    assert data.endswith(b"89.656436\r\n")
    cut = tmp_path / "cut.csv"
    cut.write_bytes(data[:len(data) - len(b"89.656436\r\n") + keep])
    part = read_recording(cut)
    assert len(part["t_s"]) == 3 and np.all(part["margin_deg"] == pytest.approx(math.degrees(1.5648), abs=1e-6))
    assert len(part.notes) == 1 and "cut.csv" in part.notes[0] and "last row" in part.notes[0], part.notes
    assert read_recording(path).notes == [] and len(read_recording(path)["t_s"]) == 4


def test_a_dry_run_report_that_cannot_be_written_keeps_the_figures(log, tmp_path):
    # (replay --dry-run wrote its report outside write_output: a full disk ended it without its
    # figures, where a real run's report keeps them)
    png = tmp_path / "plan.png"
    code, stdout, err = _limited(GIMBAL, "--config", CAMERA, "--clock", "virtual", "--json", "replay", log,
                                 "--dry-run", "--report", png, limit=2_000)
    figures = json.loads(stdout)
    assert code == 1 and figures["exit_reason"] == "dry-run" and "report" not in figures, (stdout, err)
    assert figures["not_written"] == [f"--report {png}: cannot write it (File too large)"]
    assert err[-1] == f"gimbal: --report {png}: cannot write it (File too large)", err
