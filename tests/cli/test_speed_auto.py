"""`gimbal plan --log ... --speed auto` and `gimbal replay --speed auto`: the log played at its max
exact speed (with a small margin), the figure in the --json output, and a one-line refusal (exit 2,
nothing sent) when no speed of at least 0.02 follows the log within 0.05 deg."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from controller.cli import main
from controller.config import load_rig
from controller.replay import AUTO_SPEED_MARGIN, MIN_AUTO_SPEED
from controller.rotation import quat_from_euler
from sim.backend import start

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ATTITUDE = os.path.join(ROOT, "config", "attitude_rig.toml")
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")


def _csv(path, t, euler_deg):
    q = quat_from_euler(np.radians(euler_deg), "ZYX")
    np.savetxt(path, np.column_stack((t, q)), delimiter=",", header="t,qw,qx,qy,qz", comments="", fmt="%.9f")
    return path


def _swing_csv(tmp_path):
    """A 5 s heading swing peaking at ~600 deg/s: beyond the attitude rig's 250 deg/s."""
    t = np.arange(0.0, 5.0, 0.005)
    env = np.sin(np.pi * t / 5.0) ** 2
    yaw = 60.0 * env * np.sin(2 * np.pi * 1.6 * t)
    return _csv(tmp_path / "swing.csv", t, np.stack((yaw, 10 * env, 0 * t), axis=1))


def _run(capsys, argv):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_plan_reports_the_max_exact_speed_and_auto_plays_just_below_it(tmp_path, capsys):
    log = _swing_csv(tmp_path)
    code, out, err = _run(capsys, ["--config", ATTITUDE, "--json", "plan", "--log", str(log)])
    assert code == 0, err
    at_pace = json.loads(out.splitlines()[-1])
    best = at_pace["max_exact_speed"]
    assert 0.1 < best < 1.0 and at_pace["speed"] == 1.0
    assert at_pace["max_error_deg"] > 0.05  # at the log's own pace the rig cannot follow it exactly
    code, out, err = _run(capsys, ["--config", ATTITUDE, "--json", "plan", "--log", str(log), "--speed", "auto"])
    assert code == 0, err
    auto = json.loads(out.splitlines()[-1])
    assert auto["max_exact_speed"] == pytest.approx(best)
    assert auto["speed"] == pytest.approx(AUTO_SPEED_MARGIN * best)
    assert auto["max_error_deg"] <= 0.05  # and at that speed it does
    assert auto["duration_s"] == pytest.approx(at_pace["duration_s"] / auto["speed"], abs=0.02)
    code, out, _ = _run(capsys, ["--config", ATTITUDE, "plan", "--log", str(log), "--speed", "auto"])
    assert code == 0 and f"max exact speed {best:.3f}" in out


def test_auto_refuses_a_log_the_rig_cannot_reach_in_one_line_and_sends_nothing(tmp_path, capsys):
    # rolled 70 deg: past the camera gimbal's 45 deg roll stop, at any speed
    t = np.arange(0.0, 3.0, 0.01)
    log = _csv(tmp_path / "rolled.csv", t, np.stack((10 * t, 0 * t, np.full_like(t, 70.0)), axis=1))
    backend = start(load_rig(CAMERA), clock="wall", physics="ideal")
    try:
        code, out, err = _run(capsys, ["--config", CAMERA, "--port", backend.port, "replay", str(log), "--speed", "auto"])
        assert backend.emulator.packets_served == 0
    finally:
        backend.close()
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--speed auto" in lines[0] and f"{MIN_AUTO_SPEED:g}" in lines[0]
    assert "reach" in lines[0]


def test_replay_dry_run_at_auto_speed_reports_both(tmp_path, capsys):
    log = _swing_csv(tmp_path)
    code, out, err = _run(capsys, ["--config", ATTITUDE, "--json", "replay", str(log), "--dry-run", "--speed", "auto"])
    assert code == 0, err
    s = json.loads(out.splitlines()[-1])
    assert s["exit_reason"] == "dry-run"
    assert 0.1 < s["max_exact_speed"] < 1.0 and s["speed"] == pytest.approx(AUTO_SPEED_MARGIN * s["max_exact_speed"])


@pytest.mark.parametrize("bad", ["fast", "0", "-1", "nan"])
def test_a_speed_that_is_neither_a_number_nor_auto_is_bad_input(capsys, bad, tmp_path):
    code, _, err = _run(capsys, ["plan", "--log", str(_swing_csv(tmp_path)), "--speed", bad])
    assert code == 2 and "--speed" in err


@pytest.mark.parametrize("command", ["plan", "replay"])
@pytest.mark.parametrize("speed, needle", [("1e-9", "more than the 2000000"), ("1e308", "less than one control period")])
def test_a_speed_that_leaves_nothing_to_plan_is_refused_in_one_line(capsys, tmp_path, command, speed, needle):
    # 5 s at 1e-9 x real time is 5e9 s, 1e12 samples at 200 Hz: refused before anything is
    # allocated or sent (it once ended in an internal MemoryError); at 1e308 x it is 5e-308 s, less
    # than a control period (its rates overflowed: "Expected `q` to be finite")
    log = str(_swing_csv(tmp_path))
    argv = ["plan", "--log", log] if command == "plan" else ["--port", "sim", "--clock", "virtual", "replay", log]
    code, out, err = _run(capsys, ["--config", CAMERA] + argv + ["--speed", speed])
    assert code == 2, (out, err)
    assert len(err.strip().splitlines()) == 1 and "swing.csv: cannot plan" in err and needle in err, err
    assert "internal error" not in err and "Traceback" not in err
