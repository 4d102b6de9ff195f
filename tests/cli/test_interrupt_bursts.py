"""Ctrl-C pressed again and again (or SIGTERM sent again and again) at the installed `gimbal`
command: the first stops the run safely; the ones after it, which come while it stops and while
its figures, recording and report are written, end none of that. (Ten presses once ended a
stopped replay in 'interrupted (Ctrl-C or SIGTERM)': no figures, no report.)"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from controller.recording import read_recording

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")

pytestmark = pytest.mark.slow


def _gimbal() -> str:
    found = shutil.which("gimbal", path=os.path.dirname(sys.executable))
    assert found, "the `gimbal` console script is not installed (pip install -e .)"
    return found


def _burst(proc, signum, presses=10, gap_s=0.03) -> None:
    for _ in range(presses):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signum)           # as a terminal sends Ctrl-C: the whole group
        time.sleep(gap_s)


def _rows(path) -> int:
    try:
        return max(0, len(path.read_text().splitlines()) - 1)
    except (OSError, UnicodeDecodeError):
        return 0


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["Ctrl-C", "SIGTERM"])
def test_a_replay_stopped_by_a_burst_of_signals_keeps_its_figures_and_outputs(shared_logs, tmp_path, signum):
    rec, png = tmp_path / "rec.csv", tmp_path / "report.png"
    argv = [_gimbal(), "--config", CAMERA, "--port", "sim", "--clock", "wall", "--json", "replay",
            str(shared_logs / "mavlink" / "ardusub_2023-04-18.tlog"), "--record", str(rec), "--report", str(png)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while _rows(rec) < 200 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None and _rows(rec) >= 200, proc.stderr.read() if proc.poll() is not None else "slow"
        _burst(proc, signum)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    s = json.loads(out.strip().splitlines()[-1])
    assert s["exit_reason"] == "interrupted" and s["stopped_within_limits"] is True, s
    assert s["report"] == str(png) and png.stat().st_size > 0
    data = read_recording(rec)
    assert len(data["t_s"]) == s["ticks"] >= 200 and s["stop_ticks"] > 0     # every tick, the stop's too
    assert "stop" in set(data["phase"])


def test_an_interrupt_lost_in_a_finalizer_is_delivered_again(capsys):
    # (a SIGTERM while planning was raised inside a WeakSet's garbage-collection callback, where
    # Python only prints it: the plan went on to exit 0, with 'Exception ignored ... Traceback')
    from controller.cli.entry import command_signals

    class Collected:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)         # arrives while the finalizer runs
            time.sleep(0.01)

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        with command_signals():
            obj = Collected()
            del obj                                      # the finalizer runs here, and loses it
            deadline = time.monotonic() + 60             # (generous: it comes within milliseconds)
            while time.monotonic() < deadline:           # where it is delivered again
                pass
    assert "Exception ignored" not in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) is before
