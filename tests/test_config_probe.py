"""controller.config, probed as a user editing a rig file for their own gimbal: what once got past
the checks (a traceback, a servo driven at the wrong scale, an error naming the wrong key, output
that a name broke) is now one line naming the file and the key; and what the config says is what
the planner runs."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from controller.cli import EXIT_BAD_INPUT, main
from controller.config import ConfigError, load_rig, rig_from_dict
from controller.planner import Planner
from controller.rotation import quat_from_euler

ROOT = Path(__file__).resolve().parent.parent
CAMERA = ROOT / "config" / "camera_gimbal.toml"


def edited(tmp_path, old: str, new: str, name: str = "rig.toml") -> Path:
    """A copy of the camera gimbal's config with one line edited (`old` must occur exactly once)."""
    text = CAMERA.read_text(encoding="utf-8")
    assert text.count(old) == 1, old
    path = tmp_path / name
    path.write_text(text.replace(old, new), encoding="utf-8")
    return path


def refused(path: Path, needle: str) -> str:
    """The ConfigError message of loading `path`: one line, file first, containing `needle`."""
    with pytest.raises(ConfigError) as info:
        load_rig(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "\n" not in message, message
    assert needle in message, message
    return message


def camera_dict() -> dict:
    return tomllib.loads(CAMERA.read_text(encoding="utf-8"))


# ---- integers past TOML's 64 bits: tomllib reads them, a float cannot hold them ----------------

HUGE = "1" + "0" * 400

HUGE_INTS = [
    ("rate_hz = 200 ", f"rate_hz = {HUGE} ", "control.rate_hz"),
    ("timeout_ms = 20 ", f"timeout_ms = {HUGE} ", "bus.timeout_ms"),
    ("limits_deg = [-45, 45]", f"limits_deg = [-{HUGE}, {HUGE}]", "joints[1].limits_deg"),
    ("max_jerk_dps3 = 48000\nposition_p_gain = 2400     #", f"max_jerk_dps3 = {HUGE}\nposition_p_gain = 2400     #",
     "joints[0].max_jerk_dps3"),
    ("gap_threshold_s = 0.5 ", f"gap_threshold_s = {HUGE} ", "control.gap_threshold_s"),
    ("retract_pose_deg = [0, 0, 90]", f"retract_pose_deg = [0, 0, {HUGE}]", "control.retract_pose_deg"),
    ("mount_rpy_deg = [0, 0, 0]", f"mount_rpy_deg = [{HUGE}, 0, 0]", "payload.mount_rpy_deg"),
    ("boresight = [1, 0, 0]", f"boresight = [{HUGE}, 0, 0]", "payload.boresight"),
]


@pytest.mark.parametrize("old, new, key", HUGE_INTS, ids=[k for _, _, k in HUGE_INTS])
def test_an_integer_past_64_bits_is_refused_naming_the_key(tmp_path, old, new, key):
    # was: OverflowError (int too large to convert to float), "internal error", exit 1
    refused(edited(tmp_path, old, new), f"{key}: integer of 401 digits is beyond TOML's 64-bit integers")


def test_the_cli_refuses_a_huge_integer_as_bad_input(tmp_path, capsys):
    path = edited(tmp_path, "rate_hz = 200 ", f"rate_hz = {HUGE} ")
    code = main(["--config", str(path), "--port", "sim", "--clock", "virtual", "plan", "--hpr", "10", "0", "0"])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT == 2
    assert err.count("\n") == 1 and "control.rate_hz" in err and str(path) in err and "internal error" not in err


def test_the_64_bit_ends_still_reach_the_range_checks(tmp_path):
    # 2**63 - 1 is a TOML integer: refused by the id's own range, not by the 64-bit check
    refused(edited(tmp_path, "servo_id = 2", f"servo_id = {2 ** 63 - 1}"), "joints[1].servo_id: must be a Dynamixel id")
    refused(edited(tmp_path, "servo_id = 2", f"servo_id = {2 ** 63}"), "joints[1].servo_id: integer of 19 digits")


# ---- servo models the joints' 4096-ticks-a-turn conversion does not fit -------------------------

@pytest.mark.parametrize("model, needle", [
    ("H54-200-S500-RA", "H54-200-S500-RA turns 1003847 ticks a revolution; joints here take 4096"),
    ("YM070-210-A051", "YM070-210-A051 turns 524289 ticks a revolution"),
    ("rh-p12-rn", "RH-P12-RN turns 1481 ticks a revolution"),
    ("XL320", "XL320 has no Operating Mode"),
])
def test_a_servo_model_the_rig_cannot_drive_is_refused(tmp_path, model, needle):
    # was: accepted, and every goal converted at 4096 ticks a turn: a PRO H54 asked for 90 deg
    # would turn 0.37 deg, and its limits would be written as X-series ticks
    path = edited(tmp_path, 'servo_id = 3\nservo_model = "XM430-W350"', f'servo_id = 3\nservo_model = "{model}"')
    refused(path, f"joints[2].servo_model: {needle}")


@pytest.mark.parametrize("model", ["XL430-W250", "mx-28", "XC330-T288", "XH540-W270"])
def test_servo_models_of_4096_ticks_a_turn_load(tmp_path, model):
    path = edited(tmp_path, 'servo_id = 3\nservo_model = "XM430-W350"', f'servo_id = 3\nservo_model = "{model}"')
    joint = load_rig(path).joints[2]
    assert joint.servo_model == model.upper()
    assert joint.ticks_from_rad(math.pi / 2) == pytest.approx(2048 + 1024)


# ---- zero_ticks outside its operating mode's range is named as zero_ticks ----------------------

@pytest.mark.parametrize("joint, value, needle", [
    ("roll", 5000, "joints[1].zero_ticks: 5000 is outside position mode's 0..4095 ticks"),
    ("roll", -1, "joints[1].zero_ticks: -1 is outside position mode's 0..4095 ticks"),
    ("yaw", 2_000_000, "joints[0].zero_ticks: 2000000 is outside extended_position mode's -1048575..1048575 ticks"),
])
def test_zero_ticks_out_of_the_servos_range_names_zero_ticks(tmp_path, joint, value, needle):
    # was: blamed on joints[i].limits_deg (and, in position mode, advised extended_position)
    data = camera_dict()
    index = [j["name"] for j in data["joints"]].index(joint)
    data["joints"][index]["zero_ticks"] = value
    with pytest.raises(ConfigError) as info:
        rig_from_dict(data, tmp_path / "rig.toml")
    assert needle in str(info.value) and "limits_deg" not in str(info.value)


def test_zero_ticks_at_the_ends_of_position_mode_load(tmp_path):
    data = camera_dict()
    data["joints"][1].update(zero_ticks=0, limits_deg=[0, 45])
    data["joints"][2].update(zero_ticks=4095, limits_deg=[-135, 0])
    data["control"].pop("retract_pose_deg")
    rig = rig_from_dict(data, tmp_path / "rig.toml")
    assert (rig.joints[1].zero_ticks, rig.joints[2].zero_ticks) == (0, 4095)


# ---- text a setting cannot hold: joint names that head CSV columns, control characters, spaces

@pytest.mark.parametrize("name", ["ro,ll", "ro\nll", " roll", "roll ", '"roll"', "pan axis"])
def test_a_joint_name_that_is_not_one_word_is_refused(tmp_path, name):
    # was: accepted; "ro,ll" made `gimbal plan --out` write the columns ro,ll_rad (one column too
    # many), "ro\nll" broke the header over two lines
    data = camera_dict()
    data["joints"][1]["name"] = name
    with pytest.raises(ConfigError) as info:
        rig_from_dict(data, tmp_path / "rig.toml")
    message = str(info.value)
    assert "\n" not in message and "joints[1].name:" in message


@pytest.mark.parametrize("name", ["pan", "tilt_2", "inner-ring", "J1", "俯仰"])
def test_one_word_joint_names_load(tmp_path, name):
    data = camera_dict()
    data["joints"][1]["name"] = name
    assert rig_from_dict(data, tmp_path / "rig.toml").joint_names[1] == name


TEXT_EDITS = [
    ('name = "camera-gimbal"', 'name = "camera\\ngimbal"', "name: must be one line of text without control characters"),
    ('port = "sim"', 'port = "sim\\t"', "bus.port: must be one line of text"),
    # was: accepted; `gimbal status` then said "cannot open port sim" (exit 1) for the port " sim"
    ('port = "sim"', 'port = " sim"', "bus.port: has spaces around it: ' sim'"),
    # was: accepted, and the empty path resolved to the config's own folder
    ('model = "models/camera_gimbal.xml"', 'model = ""', "model: must not be empty"),
    ('model = "models/camera_gimbal.xml"', 'model = "models/camera_gimbal.xml "', "model: has spaces around it"),
]


@pytest.mark.parametrize("old, new, needle", TEXT_EDITS, ids=[e[1] for e in TEXT_EDITS])
def test_control_characters_and_surrounding_spaces_are_refused(tmp_path, old, new, needle):
    refused(edited(tmp_path, old, new), needle)


# ---- how the file is saved -----------------------------------------------------------------------

def test_a_config_saved_with_a_byte_order_mark_loads(tmp_path):
    # was: "not valid TOML (Invalid statement (at line 1, column 1))" for a file Notepad saved
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + CAMERA.read_bytes())
    rig = load_rig(path)
    assert rig.name == "camera-gimbal" and rig.joint_names == load_rig(CAMERA).joint_names


def test_a_config_not_in_utf8_names_the_line_and_column(tmp_path):
    # was: "cannot read config file ('utf-8' codec can't decode byte 0xe9 in position 160: ...)"
    text = CAMERA.read_text(encoding="utf-8").replace('name = "camera-gimbal"', 'name = "caméra"')
    path = tmp_path / "latin1.toml"
    path.write_bytes(text.encode("latin-1"))
    line = text.splitlines().index('name = "caméra"') + 1
    refused(path, f"not UTF-8 text (byte 0xe9 at line {line}, column 12)")
    bom = tmp_path / "bom-latin1.toml"
    bom.write_bytes(b'\xef\xbb\xbfname = "\xff"\n')
    refused(bom, "not UTF-8 text (byte 0xff at line 1, column 9)")


# ---- what the config says is what runs ----------------------------------------------------------

def test_halving_a_joints_rate_limits_halves_its_planned_peaks(tmp_path):
    data = camera_dict()
    target = quat_from_euler(np.radians([0.0, 80.0, 0.0]), "ZYX")      # pitch alone

    def peaks(velocity, acceleration):
        data["joints"][2].update(max_velocity_dps=velocity, max_acceleration_dps2=acceleration, max_jerk_dps3=math.inf)
        traj, _ = Planner.from_config(rig_from_dict(data, tmp_path / "rig.toml")).move(np.zeros(3), target)
        return np.degrees(np.abs(traj.theta_dot[:, 2]).max()), np.degrees(np.abs(traj.theta_ddot[:, 2]).max())

    v_full, a_full = peaks(120.0, 600.0)
    v_half, a_half = peaks(60.0, 300.0)
    assert 0.95 * 120.0 < v_full <= 120.0 * 1.001 and 0.95 * 60.0 < v_half <= 60.0 * 1.001
    assert a_full <= 600.0 * 1.001 and a_half <= 300.0 * 1.001
    assert v_half / v_full == pytest.approx(0.5, rel=0.02)
