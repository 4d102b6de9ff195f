"""What records or watches a run's ticks never ends it without its safe stop: a recorder that
raises (other than a refused write, which the recorders take themselves) ends the run as
recording_failed, after the safe stop, with the ticks before it recorded and the recorder closed;
a watcher of the ticks (a page showing the run) that raises is dropped, and the run and its
recording go on. Either once escaped the stream, leaving the servos heading for their last goal."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.config import load_rig
from controller.planner import Planner
from controller.recording import Recorder, read_recording
from controller.rig import Rig
from controller.rotation import quat_from_euler
from controller.session import Session, play
from controller.stream import Segment, Streamer
from sim.backend import start

CAMERA = Path(__file__).resolve().parents[1] / "config" / "camera_gimbal.toml"
TARGET = quat_from_euler([120, 10, 30], "ZYX", degrees=True)


class FailsAt(Recorder):
    """A recording (CSV, the real one) whose program fails at its `at`-th tick: a user's own
    recorder with a bug, say."""

    def __init__(self, path, names, at: int):
        super().__init__(path, names)
        self.at, self.calls, self.closed = at, 0, False

    def write(self, **tick):
        self.calls += 1
        if self.calls == self.at:
            raise RuntimeError("a bug in the recorder")
        super().write(**tick)

    def close(self):
        self.closed = True
        super().close()


class WatcherFailsAt:
    def __init__(self, at: int):
        self.at, self.calls = at, 0

    def write(self, **tick):
        self.calls += 1
        if self.calls >= self.at:
            raise ValueError("the page went away")


@pytest.mark.parametrize("at", [1, 40, 110])
def test_a_recorder_that_raises_ends_the_run_with_its_safe_stop(tmp_path, at):
    cfg = load_rig(CAMERA)
    backend = start(cfg, clock="virtual", physics="ideal")
    try:
        rig = Rig(cfg.with_port(backend.port))
        rig.enable()
        traj, _ = Planner.from_config(cfg).move(rig.read().theta, TARGET)
        recorder = FailsAt(tmp_path / "run.csv", cfg.joint_names, at)
        try:
            res = Streamer(rig, traj, clock=backend.clock, recorder=recorder).run()
        finally:
            rig.close()
    finally:
        backend.close()
    assert res.exit_reason == "recording_failed"
    assert res.fault == "the recording failed (RuntimeError: a bug in the recorder)"
    assert res.stop_ticks > 0 and res.stopped_within_limits              # the safe stop was sent
    assert res.ticks >= at and res.t[-1] < traj.duration
    assert recorder.closed and recorder.calls == at                       # closed; no row after the failure
    assert len(read_recording(tmp_path / "run.csv")["t_s"]) == at - 1     # the ticks before it, in the file


def test_a_watcher_that_raises_is_dropped_and_the_run_and_recording_go_on(tmp_path, capsys):
    cfg = load_rig(CAMERA)
    with Session(cfg, "virtual") as session:
        rig = session.open_rig()
        traj, _ = Planner.from_config(session.cfg).move(rig.read().theta, TARGET)
        watcher = WatcherFailsAt(30)
        res = play(session, [Segment(traj)], record=tmp_path / "run.csv", watch=[watcher])
    assert res.exit_reason == "done" and watcher.calls == 30
    data = read_recording(tmp_path / "run.csv")
    assert len(data["t_s"]) == res.ticks and np.all(np.diff(data["t_s"]) > 0)
    said = [ln for ln in capsys.readouterr().err.splitlines() if "WatcherFailsAt" in ln]
    assert said == ["gimbal: stopped showing the run to WatcherFailsAt: it failed (ValueError: the page went away)"]
