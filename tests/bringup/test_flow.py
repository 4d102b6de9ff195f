"""The whole bring-up of a camera gimbal on the emulator, as on a desk: three factory-new servos,
mounted in the rig wherever their horns happened to be, plugged in one at a time and set up;
`scan --all` finds them at their new ids and speed; `calibrate --here --write` records the zeros;
then `point` and `replay` with the written config reach their targets as on the bundled config,
measured from the servos (point, against the same command on the bundled config) and from the
MuJoCo rig itself."""
from __future__ import annotations

import re

import numpy as np
import pytest

from controller.config import load_rig
from controller.rotation import angle_between, quat_from_hpr

MOUNT_TICKS = (3000, 300, 1900)      # roll's zero sits near the wrap: it needs a Homing Offset


def pose_quat(desk) -> np.ndarray:
    answer = desk.command("pose")
    match = re.search(r"payload quaternion \(w, x, y, z\) \[([^\]]+)\]", answer)
    assert match, answer
    return np.array([float(v) for v in match.group(1).split(",")])


def write_sweep(path) -> np.ndarray:
    """A 3 s log (t, qw, qx, qy, qz): heading +-25 deg and pitch +-15 deg, ending level."""
    t = np.arange(0.0, 3.0001, 0.02)
    q = quat_from_hpr(25 * np.sin(2 * np.pi * t / 3), 15 * np.sin(2 * np.pi * t / 1.5), 0 * t, degrees=True)
    rows = "".join(f"{ti:.3f},{qi[0]:.9f},{qi[1]:.9f},{qi[2]:.9f},{qi[3]:.9f}\n" for ti, qi in zip(t, q))
    path.write_text("t,qw,qx,qy,qz\n" + rows)
    return q[-1]


@pytest.mark.slow
def test_factory_servos_to_a_calibrated_gimbal(rig_copy, desk_process, gimbal, tmp_path):
    path = rig_copy()
    desk = desk_process("--config", path, "--factory", "--physics", "mujoco",
                        "--mount-ticks", *MOUNT_TICKS, "--link", tmp_path / "desk")
    port = tmp_path / "desk"
    for joint in ("yaw", "roll", "pitch"):
        assert desk.command(f"connect {joint}") == f"connected: {joint}"
        run = gimbal("--config", path, "--port", port, "setup", "--joint", joint, "--yes")
        assert run.code == 0, run.err

    run = gimbal("--config", path, "--port", port, "--json", "scan", "--all", "--protocol", "2")
    assert run.code == 0, run.err
    assert [(s["id"], s["model_name"], s["baudrate"]) for s in run.json["servos"]] == [
        (1, "XM430-W350", 1_000_000), (2, "XM430-W350", 1_000_000), (3, "XM430-W350", 1_000_000)]
    assert run.json["duplicates"] == [] and list(run.json["skipped"]) == ["4500000"]

    text_before = path.read_text()
    run = gimbal("--config", path, "--port", port, "--json", "calibrate", "--here", "--write")
    assert run.code == 0, run.err
    cfg = load_rig(path)
    assert [j.zero_ticks for j in cfg.joints] == [3000, 300 + 1024, 1900]
    assert [r["homing_offset_written"] for r in run.json["joints"]] == [False, True, False]
    changed = [line for line in path.read_text().splitlines() if line not in text_before.splitlines()]
    assert changed == ["zero_ticks = 3000", "zero_ticks = 1324", "zero_ticks = 1900"]

    target = quat_from_hpr(30, -20, 0, degrees=True)
    bundled = gimbal("--clock", "virtual", "--json", "point", "--hpr", 30, -20, 0)
    assert bundled.code == 0, bundled.err
    run = gimbal("--config", path, "--port", port, "--json", "point", "--hpr", 30, -20, 0)
    assert run.code == 0, run.err
    assert run.json["final_error_deg"] <= max(2 * bundled.json["final_error_deg"], 0.2)
    assert np.degrees(float(angle_between(pose_quat(desk), target))) < 0.5      # the rig itself

    # replay on the wall clock: how closely it tracks on the way depends on the machine's load
    # (late ticks), not on the bring-up; where it ends does not
    log = tmp_path / "sweep.csv"
    last = write_sweep(log)
    run = gimbal("--config", path, "--port", port, "--json", "replay", log)
    assert run.code == 0, run.err
    assert run.json["limit_violations"] == 0 and run.json["dropped_samples"] == 0
    assert np.degrees(float(angle_between(pose_quat(desk), last))) < 0.5      # the rig itself, held there
