"""controller.config: both bundled rigs load; every bad file names the file and the key."""
from __future__ import annotations

import math
import os
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from controller.config import ConfigError, load_rig
from controller.planner import Planner
from controller.planner.limits import Limits
from controller.planner.straight import rest_to_rest_time
from controller.planner.timing import HermitePath, time_path
from controller.rotation import quat_from_euler

BUNDLED = ("camera_gimbal.toml", "attitude_rig.toml")


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_configs_load(project_root, name):
    rig = load_rig(project_root / "config" / name)
    assert len(rig.joints) == 3
    assert rig.model_path.name == name.replace(".toml", ".xml")
    assert rig.bus.port == "sim"
    assert rig.limits.position.shape == (3, 2)
    assert rig.singularity_margin == pytest.approx(math.radians(10))
    np.testing.assert_allclose(rig.gimbal.axes, [j.axis for j in rig.joints])
    assert rig.gimbal.names == rig.joint_names
    assert sorted(j.servo_id for j in rig.joints) == [1, 2, 3]
    # ticks <-> radians round trip per joint
    for j in rig.joints:
        assert j.rad_from_ticks(j.ticks_from_rad(0.7)) == pytest.approx(0.7)
        assert j.ticks_from_rad(0.0) == j.zero_ticks


def test_camera_gimbal_geometry(project_root):
    rig = load_rig(project_root / "config" / "camera_gimbal.toml")
    assert rig.joint_names == ("yaw", "roll", "pitch")
    np.testing.assert_allclose(np.degrees(rig.limits.position), [[-330, 330], [-45, 45], [-45, 135]])
    assert [j.servo_model for j in rig.joints] == ["XM430-W350"] * 3
    np.testing.assert_allclose(rig.boresight, [1, 0, 0])
    # it can look straight down (pitch +90° turns the boresight to -z)
    q = rig.gimbal.forward(np.radians([0, 0, 90]))
    from controller.rotation import quat_apply

    np.testing.assert_allclose(quat_apply(q, rig.boresight), [0, 0, -1], atol=1e-12)


def test_attitude_rig_is_multi_turn(project_root):
    rig = load_rig(project_root / "config" / "attitude_rig.toml")
    assert rig.joint_names == ("yaw", "pitch", "roll")
    assert all(j.operating_mode == "extended_position" for j in rig.joints)
    assert np.all(np.degrees(rig.limits.position[:, 1]) > 90_000)  # ±256 turns
    # velocity limit near the XM430-W350's no-load speed (46 rpm = 276 °/s)
    assert np.all((np.degrees(rig.limits.velocity) > 200) & (np.degrees(rig.limits.velocity) < 276))


def write(tmp_path, project_root, edit):
    data = tomllib.loads((project_root / "config" / "camera_gimbal.toml").read_text())
    edit(data)
    path = tmp_path / "rig.toml"
    path.write_text(_dump(data))
    return path


def _dump(data) -> str:
    """Minimal TOML writer for the config's shapes (tables, arrays of tables, scalars, lists)."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        if isinstance(v, float) and math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, (dict, list)) or (isinstance(v, list) and not (v and isinstance(v[0], dict)))]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines.append(f"[[{k}]]")
                lines += [f"{kk} = {value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def _set(path, value):
    def edit(data):
        node = data
        for key in path[:-1]:
            node = node[key]
        if value is KeyError:
            del node[path[-1]]
        else:
            node[path[-1]] = value

    return edit


BAD = [
    (("name",), KeyError, r"name: missing"),
    (("bus", "baudrate"), 123, r"bus\.baudrate: 123 is not a Dynamixel baud rate"),
    (("bus", "port"), 5, r"bus\.port: expected a string, got int"),
    (("control", "rate_hz"), "fast", r"control\.rate_hz: expected a number"),
    (("control", "colour"), "blue", r"control\.colour: unknown key"),
    (("surprise",), 1, r"surprise: unknown key"),
    (("joints", 1, "limits_deg"), [50, 40], r"joints\[1\]\.limits_deg: low 50 must be below high 40"),
    (("joints", 2, "servo_id"), 1, r"joints\[2\]\.servo_id: 1 is already used by joints\[0\]"),
    (("joints", 2, "servo_id"), 300, r"joints\[2\]\.servo_id: must be a Dynamixel id"),
    (("joints", 0, "axis"), [0, 0, 0], r"joints\[0\]\.axis: must be a non-zero vector"),
    (("joints", 1, "axis"), [0, 0.3, 1], r"joints\[\*\]\.axis: .*Davenport"),
    (("joints", 0, "servo_model"), "XM999", r"joints\[0\]\.servo_model: unknown servo model"),
    (("joints", 0, "sign"), 2, r"joints\[0\]\.sign: must be 1 or -1"),
    (("joints", 1, "operating_mode"), "velocity", r"joints\[1\]\.operating_mode: expected one of"),
    (("joints", 0, "operating_mode"), "position", r"joints\[0\]\.limits_deg: .*outside position mode.*extended_position"),
    (("joints", 0, "max_velocity_dps"), -1, r"joints\[0\]\.max_velocity_dps: must be positive"),
    (("joints", 0, "max_velocity_dps"), KeyError, r"joints\[0\]\.max_velocity_dps: missing"),
    (("joints", 0, "axis"), [0, 1], r"joints\[0\]\.axis: expected a list of 3 finite numbers"),
    (("payload", "boresight"), [0, 0, 0], r"payload\.boresight: must be a non-zero vector"),
    (("joints",), [], r"joints: expected three \[\[joints\]\] tables"),
]


@pytest.mark.parametrize("path, value, match", BAD, ids=[".".join(map(str, b[0])) + "=" + repr(b[1]) for b in BAD])
def test_bad_config_names_file_and_key(tmp_path, project_root, path, value, match):
    file = write(tmp_path, project_root, _set(path, value))
    with pytest.raises(ConfigError, match=match) as info:
        load_rig(file)
    message = str(info.value)
    assert message.startswith(str(file) + ": ")
    assert "\n" not in message


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_rig(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_rig(bad)


def test_jerk_may_be_unlimited(tmp_path, project_root):
    file = write(tmp_path, project_root, _set(("joints", 0, "max_jerk_dps3"), math.inf))
    rig = load_rig(file)
    assert math.isinf(rig.limits.jerk[0])
    assert rig.limits.jerk[1] == pytest.approx(math.radians(48000))


def test_model_path_resolves_from_project_root(tmp_path, project_root):
    rig = load_rig(project_root / "config" / "camera_gimbal.toml")
    assert rig.model_path == project_root / "models" / "camera_gimbal.xml"
    assert rig.with_port("/dev/ttyUSB0").bus.port == "/dev/ttyUSB0"


# ---- servo gains (raw control-table values, e-manual ranges) ----------------------------------

GAIN_ITEMS = {"position_p_gain": "Position P Gain", "position_i_gain": "Position I Gain",
              "position_d_gain": "Position D Gain", "feedforward_1st_gain": "Feedforward 1st Gain",
              "feedforward_2nd_gain": "Feedforward 2nd Gain"}

BAD_GAINS = [
    (("joints", 2, "position_i_gain"), -1, r"joints\[2\]\.position_i_gain: must be 0\.\.16383 \(raw Position I Gain\), got -1"),
    (("joints", 0, "position_p_gain"), 16384, r"joints\[0\]\.position_p_gain: must be 0\.\.16383"),
    (("joints", 1, "position_d_gain"), 1.5, r"joints\[1\]\.position_d_gain: expected an integer, got float"),
    (("joints", 1, "feedforward_1st_gain"), "high", r"joints\[1\]\.feedforward_1st_gain: expected an integer, got str"),
    (("joints", 0, "feedforward_2nd_gain"), True, r"joints\[0\]\.feedforward_2nd_gain: expected an integer, got bool"),
    (("joints", 0, "position_f_gain"), 10, r"joints\[0\]\.position_f_gain: unknown key \(known here: .*position_p_gain"),
]


@pytest.mark.parametrize("path, value, match", BAD_GAINS, ids=[b[0][-1] + "=" + repr(b[1]) for b in BAD_GAINS])
def test_bad_gain_names_file_and_key(tmp_path, project_root, path, value, match):
    file = write(tmp_path, project_root, _set(path, value))
    with pytest.raises(ConfigError, match=match) as info:
        load_rig(file)
    assert str(info.value).startswith(str(file) + ": ") and "\n" not in str(info.value)


def test_gains_default_to_the_factory_values_and_take_the_configs(tmp_path, project_root):
    def strip(data):
        for joint in data["joints"]:
            for key in GAIN_ITEMS:
                joint.pop(key, None)
        data["joints"][1]["position_i_gain"] = 0
        data["joints"][2].update(position_p_gain=16383, position_d_gain=0, feedforward_1st_gain=7)

    rig = load_rig(write(tmp_path, project_root, strip))
    factory = {"Position P Gain": 800, "Position I Gain": 0, "Position D Gain": 0,
               "Feedforward 1st Gain": 0, "Feedforward 2nd Gain": 0}     # XM430-W350, e-manual
    assert rig.joints[0].gains == factory
    assert rig.joints[1].gains == factory
    assert rig.joints[2].gains == {**factory, "Position P Gain": 16383, "Feedforward 1st Gain": 7}


def test_xl430_factory_gains_differ(tmp_path, project_root):
    def xl(data):
        data["joints"][0]["servo_model"] = "XL430-W250"
        for key in GAIN_ITEMS:
            data["joints"][0].pop(key, None)

    rig = load_rig(write(tmp_path, project_root, xl))
    assert rig.joints[0].gains["Position P Gain"] == 640 and rig.joints[0].gains["Position D Gain"] == 4000


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_configs_set_gains_in_range(project_root, name):
    raw = tomllib.loads((project_root / "config" / name).read_text())
    rig = load_rig(project_root / "config" / name)
    for table, joint in zip(raw["joints"], rig.joints):
        for key, item in GAIN_ITEMS.items():
            assert 0 <= joint.gains[item] <= 16383
            if key in table:
                assert joint.gains[item] == table[key]


# ---- ranges: what dynamixel-sdk, the port's clock or the planner cannot use -------------------

def _load_strict(file):
    """load_rig with every warning an error (a bad value is one line, never a numpy warning)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return load_rig(file)


OUT_OF_RANGE = [
    (("bus", "baudrate"), 4_500_000,
     r"bus\.baudrate: 4500000: dynamixel-sdk cannot talk at this speed .*; use one of 9600, .*, 4000000$"),
    (("bus", "timeout_ms"), 1e308, r"bus\.timeout_ms: must be in \[1, 10000\] ms, got 1e\+308$"),
    (("bus", "timeout_ms"), 10_000.5, r"bus\.timeout_ms: must be in \[1, 10000\] ms, got 10000\.5$"),
    (("bus", "timeout_ms"), 1e-300, r"bus\.timeout_ms: must be in \[1, 10000\] ms, got 1e-300$"),
    (("payload", "mount_rpy_deg"), [1e308, 0, 0], r"payload\.mount_rpy_deg: each angle within a turn"),
    (("control", "rate_hz"), 1, r"control\.rate_hz: must be in \[10, 2000\] Hz, got 1$"),
    (("control", "rate_hz"), 0.5, r"control\.rate_hz: must be in \[10, 2000\] Hz, got 0\.5$"),
    (("control", "rate_hz"), 1e-300, r"control\.rate_hz: must be in \[10, 2000\] Hz, got 1e-300$"),
    (("control", "rate_hz"), 9.99, r"control\.rate_hz: must be in \[10, 2000\] Hz, got 9\.99$"),
    (("joints", 0, "max_velocity_dps"), 1e-300, r"joints\[0\]\.max_velocity_dps: must be in \[0\.1, 1e\+06\] deg/s, got 1e-300$"),
    (("joints", 2, "max_velocity_dps"), 0.099, r"joints\[2\]\.max_velocity_dps: must be in \[0\.1, 1e\+06\] deg/s, got 0\.099$"),
    (("joints", 1, "max_velocity_dps"), 1e308, r"joints\[1\]\.max_velocity_dps: must be in \[0\.1, 1e\+06\] deg/s, got 1e\+308$"),
    (("joints", 0, "max_acceleration_dps2"), 1e-300, r"joints\[0\]\.max_acceleration_dps2: must be in \[0\.1, 1e\+08\] deg/s\^2"),
    (("joints", 1, "max_acceleration_dps2"), 1e308, r"joints\[1\]\.max_acceleration_dps2: must be in \[0\.1, 1e\+08\] deg/s\^2"),
    (("joints", 0, "max_jerk_dps3"), 1e-300, r"joints\[0\]\.max_jerk_dps3: must be in \[1, 1e\+10\] deg/s\^3 or inf \(unlimited\), got 1e-300$"),
    (("joints", 2, "max_jerk_dps3"), 1e308, r"joints\[2\]\.max_jerk_dps3: must be in \[1, 1e\+10\] deg/s\^3 or inf"),
    (("joints", 0, "limits_deg"), [-1e308, 1e308], r"joints\[0\]\.limits_deg: \[-1e\+308, 1e\+308\] deg .*needs ticks -inf\.\.inf"),
    (("joints", 0, "axis"), [1e308, 1e308, 0], r"joints\[\*\]\.axis: .*angle between joint 1 and joint 2 axes is 45\.000°"),
]


@pytest.mark.parametrize("path, value, match", OUT_OF_RANGE, ids=[".".join(map(str, b[0])) + "=" + repr(b[1]) for b in OUT_OF_RANGE])
def test_out_of_range_value_is_one_line_naming_file_and_key(tmp_path, project_root, path, value, match):
    file = write(tmp_path, project_root, _set(path, value))
    with pytest.raises(ConfigError, match=match) as info:
        _load_strict(file)
    assert str(info.value).startswith(str(file) + ": ") and "\n" not in str(info.value)


def test_the_ends_of_the_ranges_load_and_the_slowest_rig_plans_finite_moves(tmp_path, project_root):
    def slowest(data):
        data["bus"].update(baudrate=4_000_000, timeout_ms=10_000.0)
        data["control"]["rate_hz"] = 10.0
        for joint in data["joints"]:
            joint.update(max_velocity_dps=0.1, max_acceleration_dps2=0.1, max_jerk_dps3=1.0)

    rig = _load_strict(write(tmp_path, project_root, slowest))
    assert (rig.bus.baudrate, rig.bus.timeout_ms, rig.rate_hz) == (4_000_000, 10_000.0, 10.0)
    np.testing.assert_allclose(np.degrees(rig.limits.velocity), 0.1)
    # the longest joint range there is (extended position mode, 2 x 1,048,575 ticks) at the floors
    span = math.radians(2 * 1_048_575 * 360 / 4096)
    longest = float(rest_to_rest_time(span, rig.limits.velocity[0], rig.limits.acceleration[0], rig.limits.jerk[0]))
    assert 1e6 < longest < 1e7
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        traj, _ = Planner.from_config(rig).move(np.zeros(3), quat_from_euler(np.radians([2.0, 0, 0]), "ZYX"))
    assert np.all(np.isfinite(traj.theta)) and 20.0 < traj.duration < 1e3
    np.testing.assert_allclose(traj.theta[-1], np.radians([2.0, 0, 0]), atol=1e-6)
    # just past each floor: refused, naming the key
    for key, value in (("max_velocity_dps", 0.0999), ("max_acceleration_dps2", 0.0999), ("max_jerk_dps3", 0.999)):
        with pytest.raises(ConfigError, match=rf"joints\[1\]\.{key}: must be in \["):
            _load_strict(write(tmp_path, project_root, _set(("joints", 1, key), value)))


def test_time_path_gives_up_rather_than_overflows(project_root):
    # joint 1 creeps 1e-10 rad (below the timing's activity threshold) under a velocity limit of
    # 1e-300 rad/s: no slow-down can meet it; time_path says so (None), it does not raise
    grid = np.linspace(0.0, 1.0, 41)
    theta, d1 = np.zeros((41, 3)), np.zeros((41, 3))
    theta[:, 0], d1[:, 0] = 1e-10 * grid, 1e-10
    theta[:, 1], d1[:, 1] = grid, 1.0
    limits = Limits(position=np.array([[-1.0, 1.0]] * 3), velocity=np.array([1e-300, 1.0, 1.0]),
                    acceleration=np.ones(3), jerk=np.full(3, 10.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert time_path(HermitePath(grid, theta, d1, np.zeros((41, 3))), limits, 200.0) is None


def test_a_direction_of_huge_or_tiny_components_is_still_a_direction(tmp_path, project_root):
    def edit(data):
        data["payload"]["boresight"] = [1e308, 1e308, 0]
        data["joints"][0]["axis"] = [0, 0, 1e308]
        data["joints"][2]["axis"] = [0, 1e-300, 0]

    rig = _load_strict(write(tmp_path, project_root, edit))
    np.testing.assert_allclose(rig.boresight, [math.sqrt(0.5), math.sqrt(0.5), 0.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(rig.gimbal.axes, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Planner.from_config(rig).boresight, rig.boresight)  # the planner takes it as is


# ---- files that are no config: refused in one line, without reading them whole ---------------

def test_deeply_nested_toml_is_one_line(tmp_path, project_root):
    deep = tmp_path / "deep.toml"
    deep.write_text((project_root / "config" / "camera_gimbal.toml").read_text()
                    + "zz = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(ConfigError, match=r"^.*deep\.toml: not valid TOML \(values nested too deeply") as info:
        load_rig(deep)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("where, match", [
    ("/dev/zero", r"^/dev/zero: not a regular file \(a character device\)"),
    (os.devnull, r"not a regular file \(a character device, which reads as an empty file\)"),
    ("dir", r"dir: not a regular file \(a directory\)"),
    ("fifo", r"fifo\.toml: not a regular file \(a FIFO\)"),
])
def test_a_config_that_is_not_a_regular_file_is_refused_unread(tmp_path, where, match):
    path = Path(where)
    if where == "dir":
        path = tmp_path / "dir"
        path.mkdir()
    elif where == "fifo":
        path = tmp_path / "fifo.toml"
        os.mkfifo(path)                      # opening it would wait for a writer forever
    with pytest.raises(ConfigError, match=match) as info:
        load_rig(path)
    assert "\n" not in str(info.value)


def test_a_config_past_16_mib_or_empty_is_refused(tmp_path, project_root):
    big = tmp_path / "big.toml"
    big.write_text((project_root / "config" / "camera_gimbal.toml").read_text())
    with open(big, "r+b") as f:
        f.truncate(16 * 1024 * 1024 + 1)   # sparse: nothing written past the config
    with pytest.raises(ConfigError, match=r"big\.toml: config file is 16777217 bytes, larger than 16 MiB"):
        load_rig(big)
    empty = tmp_path / "empty.toml"
    empty.write_text("\n  \n")
    with pytest.raises(ConfigError, match=r"empty\.toml: config file is empty$"):
        load_rig(empty)
