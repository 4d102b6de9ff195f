"""`gimbal calibrate` and controller.bringup.calibrate: zeros that fit each joint's mode (a Homing
Offset where they would not), the sign read from a person's turn, torque put back as it was,
refusals for servos that were not set up and for a config that cannot be replaced (before any
servo is written), a bus fault part way that says what was written, a symlinked config, and
stdin closed at a prompt."""
from __future__ import annotations

import io
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.bringup import BringupRefused, measure_sign, plan_zero, positive_direction
from controller.config import load_rig
from controller.dynamixel import DynamixelBus
from sim.clock import WallClock
from sim.desk import Desk
from sim.servo import IdealPlant

from .conftest import FallsSilentAfter, PressesCtrlC

MODES = {"position": 3, "extended_position": 4}


def set_up(desk_bus_obj, cfg):
    """The desk's servos as `gimbal setup` leaves them (test set-up straight into the registers)."""
    for servo, joint in zip(desk_bus_obj.desk.servos, cfg.joints):
        servo.set("ID", joint.servo_id)
        servo.set("Baud Rate", 3)
        servo.set("Operating Mode", MODES[joint.operating_mode])
        servo.set("Return Delay Time", 0)
    return desk_bus_obj


@pytest.fixture(scope="module")
def camera(project_root):
    return load_rig(project_root / "config" / "camera_gimbal.toml")


def _fits(joint, zero):
    ticks = sorted(zero + joint.sign * np.degrees(np.array(joint.limits)) * 4096 / 360)
    low, high = (0, 4095) if joint.operating_mode == "position" else (-1_048_575, 1_048_575)
    return low <= ticks[0] and ticks[1] <= high


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([1, 2]), st.sampled_from([1, -1]), st.integers(0, 4095), st.integers(-1024, 1024))
def test_position_mode_zeros_always_fit_with_an_honoured_offset(camera, k, sign, present, homing):
    joint = replace(camera.joints[k], sign=sign)
    plan = plan_zero(joint, present, homing)
    assert _fits(joint, plan.zero_ticks)
    if _fits(joint, present):
        assert plan.homing_new is None and plan.zero_ticks == present
    else:
        assert abs(plan.homing_new) <= 1024
        assert (plan.zero_ticks - present - (plan.homing_new - homing)) % 4096 == 0


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 4095), st.integers(-5000, 5000))
def test_multi_turn_zeros_move_to_the_middle_of_the_range(project_root, present, homing):
    joint = load_rig(project_root / "config" / "attitude_rig.toml").joints[0]   # +-92000 deg
    plan = plan_zero(joint, present, homing)
    assert _fits(joint, plan.zero_ticks)
    if plan.homing_new is not None:
        assert plan.zero_ticks == 0 and plan.zero_ticks == present - homing + plan.homing_new


def test_a_zero_no_honoured_offset_can_place_is_refused(camera):
    wide = replace(camera.joints[1], limits=(math.radians(-150), math.radians(150)))
    with pytest.raises(BringupRefused, match="turn the horn on its spline"):
        plan_zero(wide, 100, 0)


def test_measure_sign_takes_the_short_way_round(camera):
    roll = camera.joints[1]
    assert measure_sign(roll, 4090, 100) == 1
    assert measure_sign(roll, 100, 4090) == -1
    assert measure_sign(roll, 2000, 2010) is None            # under 2 degrees says nothing
    assert measure_sign(camera.joints[0], 5000, 4800) == -1
    assert positive_direction(camera.joints[0]).startswith("counter-clockwise seen from above")


class Person(io.StringIO):
    """stdin of a person at the rig: at each prompt, does the next thing, then presses Enter."""

    def __init__(self, *actions):
        super().__init__()
        self.actions = list(actions)

    def readline(self, *args):
        if not self.actions:
            return ""
        self.actions.pop(0)()
        return "\n"


def test_calibrate_at_the_zero_pose_then_check_each_sign(rig_copy, factory_desk, gimbal, camera):
    path = rig_copy()
    d = set_up(factory_desk(path, mount_ticks=[3000, 300, 1900], mount_sign=[1, -1, 1], connect=("all",)), camera)
    with DynamixelBus(d.port, 1_000_000, timeout_ms=250) as bus:
        bus.write(1, "Torque Enable", 1)                    # yaw holds before calibration
    person = Person(lambda: None,                             # at the zero pose already
                    lambda: d.desk.turn("yaw", 15),
                    lambda: d.desk.turn("roll", 12),          # mounted reversed: ticks fall
                    lambda: d.desk.turn("pitch", 0.5))        # too little to tell
    run = gimbal("--config", path, "--port", d.port, "calibrate", "--write", stdin=person)
    assert run.code == 0, run.err
    assert "yaw: sign 1 checked" in run.out and "pitch: sign not checked: it turned less than 2 deg" in run.out
    assert "roll: sign MISMATCH" in run.out
    cfg = load_rig(path)
    assert [j.zero_ticks for j in cfg.joints] == [3000, 300 + 1024, 1900]      # roll: an offset was needed
    assert [j.sign for j in cfg.joints] == [1, -1, 1]
    with DynamixelBus(d.port, 1_000_000, timeout_ms=250) as bus:
        assert bus.read(2, "Homing Offset") == 1024
        assert (bus.read(2, "Min Position Limit"), bus.read(2, "Max Position Limit")) == (812, 1836)
        assert [bus.read(i, "Torque Enable") for i in (1, 2, 3)] == [1, 0, 0]   # as they were
    assert not person.actions


def test_here_without_write_changes_nothing_and_says_what_it_skipped(rig_copy, factory_desk, gimbal, camera):
    path = rig_copy()
    before = path.read_text()
    d = set_up(factory_desk(path, mount_ticks=[3000, 300, 1900], connect=("all",)), camera)
    run = gimbal("--config", path, "--port", d.port, "--json", "calibrate", "--here")
    assert run.code == 0, run.err
    assert path.read_text() == before
    assert "sign: not checked" in run.err and run.json["sign_checked"] is False
    assert [(c["joint"], c["new"]) for c in run.json["changes"]] == [
        ("yaw", "zero_ticks = 3000"), ("roll", "zero_ticks = 1324"), ("pitch", "zero_ticks = 1900")]
    assert d.desk.servos[1].get("Homing Offset") == 0              # no EEPROM write without --write


def test_calibrate_refuses_servos_that_were_not_set_up(rig_copy, factory_desk, gimbal, camera):
    path = rig_copy()
    d = factory_desk(path, mount_ticks=[3000, 300, 1900])
    d.desk.connect("yaw")
    set_up(d, camera)
    d.desk.servos[0].set("Operating Mode", 3)                    # yaw needs extended position
    run = gimbal("--config", path, "--port", d.port, "calibrate", "--here", "--joint", "yaw")
    assert run.code == 2
    assert "run `gimbal setup --joint yaw` first" in run.err and len(run.err.strip().splitlines()) == 1
    run = gimbal("--config", path, "--port", d.port, "calibrate", "--here", "--joint", "roll")
    assert run.code == 1 and "servo 2 does not answer" in run.err
    run = gimbal("--config", path, "--port", d.port, "calibrate", "--joint", "tilt")
    assert run.code == 2 and "has no such joint (joints: yaw, roll, pitch)" in run.err


def test_a_config_that_cannot_be_replaced_is_refused_before_any_servo_is_written(rig_copy, factory_desk, gimbal,
                                                                                  camera, unwritable_folder):
    path = rig_copy()
    before = path.read_text()
    d = set_up(factory_desk(path, mount_ticks=[3000, 300, 1900], connect=("all",)), camera)
    path = unwritable_folder(path)                      # roll would need a Homing Offset (EEPROM)
    run = gimbal("--config", path, "--port", d.port, "calibrate", "--here", "--write")
    assert run.code == 2, run.err
    assert len(run.errors) == 1 and str(path) in run.errors[0] and "nothing written" in run.errors[0]
    assert "internal error" not in run.err
    roll = d.desk.servos[1]
    assert (roll.get("Homing Offset"), roll.get("Min Position Limit"), roll.get("Max Position Limit")) == (0, 0, 4095)
    assert path.read_text() == before


def test_a_bus_fault_part_way_through_the_writes_says_what_was_written_and_that_the_config_was_not(
        rig_copy, factory_desk, gimbal, camera):
    path = rig_copy()
    before = path.read_text()
    d = set_up(factory_desk(path, mount_ticks=[3000, 300, 1900], connect=("all",)), camera)
    d.desk.servos[2].set("Status Return Level", 1)    # pitch answers pings and reads, never a write
    run = gimbal("--config", path, "--port", d.port, "calibrate", "--here", "--write")
    assert run.code == 1, run.err
    assert len(run.errors) == 1, run.err
    line = run.errors[0]
    assert "servo 3: write Min Position Limit" in line
    for item in ("servo 2 Homing Offset = 1024", "servo 2 Min Position Limit = 812", "servo 2 Max Position Limit = 1836"):
        assert item in line
    assert line.index("servo 2 Max Position Limit") < line.index(f"{path} was not changed")
    assert path.read_text() == before
    roll = d.desk.servos[1]                             # what the line says was written, was
    assert (roll.get("Homing Offset"), roll.get("Min Position Limit"), roll.get("Max Position Limit")) == (1024, 812, 1836)


def test_calibrate_through_a_symlink_edits_its_target_and_keeps_the_link(rig_copy, factory_desk, gimbal, camera):
    real = rig_copy()
    link = real.parent / "my_gimbal.toml"
    link.symlink_to(real.name)
    d = set_up(factory_desk(real, mount_ticks=[3000, 300, 1900], connect=("all",)), camera)
    run = gimbal("--config", link, "--port", d.port, "calibrate", "--here", "--write")
    assert run.code == 0, run.err
    assert link.is_symlink() and link.readlink().name == real.name
    assert [j.zero_ticks for j in load_rig(real).joints] == [3000, 300 + 1024, 1900]


@pytest.mark.parametrize("stdin", [None, "closed"], ids=["stdin-absent", "stdin-closed-stream"])
def test_stdin_closed_at_a_prompt_is_one_line_exit_2_with_torque_put_back(rig_copy, factory_desk, gimbal, camera,
                                                                          stdin):
    path = rig_copy()
    before = path.read_text()
    d = set_up(factory_desk(path, mount_ticks=[3000, 300, 1900], connect=("all",)), camera)
    with DynamixelBus(d.port, 1_000_000, timeout_ms=250) as bus:
        bus.write(1, "Torque Enable", 1)                    # yaw holds before calibration
    if stdin == "closed":
        stdin = io.StringIO()
        stdin.close()
    run = gimbal("--config", path, "--port", d.port, "calibrate", "--write", stdin=stdin)
    assert run.code == 2, run.err
    assert len(run.errors) == 1 and "stdin closed while waiting for Enter; give --yes" in run.errors[0]
    assert [s.get("Torque Enable") for s in d.desk.servos] == [1, 0, 0]     # as it was found
    assert d.desk.servos[1].get("Homing Offset") == 0 and path.read_text() == before



@pytest.mark.parametrize("flags", [["--here"], ["--here", "--write"], []], ids=["here", "here-write", "sign-check"])
def test_a_config_it_cannot_edit_is_refused_before_torque_goes_off(rig_copy, factory_desk, gimbal, camera, flags):
    # (torque went off on every joint, letting the rig sag, before the text was found not to be
    # editable: exit 2 "bad input", after a servo had been written to and let go)
    path = rig_copy(replace={"zero_ticks = 2048": "zero_ticks = 0x800"})     # yaw's: hex, not a plain integer
    before = path.read_text()
    d = set_up(factory_desk(path, mount_ticks=[3000, 300, 1900], connect=("all",)), camera)
    with DynamixelBus(d.port, 1_000_000, timeout_ms=250) as bus:
        bus.write(1, "Torque Enable", 1)                    # yaw holds the rig up
    writes = [s.revision for s in d.desk.servos]
    run = gimbal("--config", path, "--port", d.port, "calibrate", *flags, stdin="\n" * 4)
    assert run.code == 2, run.err
    assert run.errors == [f"gimbal: {path}: joints[0].zero_ticks is not written as one plain `zero_ticks = <integer>` "
                          "line; edit it by hand"]
    assert [s.revision for s in d.desk.servos] == writes            # nothing written to any servo
    assert [s.get("Torque Enable") for s in d.desk.servos] == [1, 0, 0]
    assert path.read_text() == before



def test_ctrl_c_while_writing_leaves_the_servo_and_the_config_agreeing(rig_copy, desk_bus, gimbal, camera):
    # (Ctrl-C right after roll's Homing Offset was written stopped before the config was: the
    # config's zero_ticks no longer matched the servo, and the line said only "interrupted")
    path = rig_copy()
    s = PressesCtrlC(2, "XM430-W350", initial_ticks=300, item="Homing Offset")    # its zero needs an offset
    for item, value in (("Baud Rate", 3), ("Operating Mode", 3), ("Return Delay Time", 0)):
        s.set(item, value)
    d = desk_bus(Desk(["roll"], [s], IdealPlant([s]), WallClock(), connect=("roll",)))
    s.armed = True
    run = gimbal("--config", path, "--port", d.port, "calibrate", "--joint", "roll", "--here", "--write")
    assert run.code == 130, run.err
    assert not s.armed                                     # pressed as the offset went in
    assert s.get("Homing Offset") == 1024
    assert load_rig(path).joints[1].zero_ticks == 300 + 1024              # the config follows the servo
    assert (s.get("Min Position Limit"), s.get("Max Position Limit")) == (812, 1836)
    assert run.errors == ["gimbal: interrupted (Ctrl-C or SIGTERM)"]



def test_a_write_the_servo_took_but_never_confirmed_is_named_in_the_fault(rig_copy, desk_bus, gimbal):
    # (the Homing Offset reached the servo, its read-back did not come: the line said "nothing was
    # written and verified", and the config's zero_ticks, unchanged, no longer matched the servo)
    path = rig_copy()
    before = path.read_text()
    s = FallsSilentAfter(2, "XM430-W350", initial_ticks=300, item="Homing Offset")
    for item, value in (("Baud Rate", 3), ("Operating Mode", 3), ("Return Delay Time", 0)):
        s.set(item, value)
    d = desk_bus(Desk(["roll"], [s], IdealPlant([s]), WallClock(), connect=("roll",)))
    s.armed = True
    run = gimbal("--config", path, "--port", d.port, "calibrate", "--joint", "roll", "--here", "--write")
    assert run.code == 1 and len(run.errors) == 1, run.err
    assert s.get("Homing Offset") == 1024                              # the servo holds it
    line = run.errors[0]
    assert "sent but not confirmed, so the servo may hold it: servo 2 Homing Offset = 1024" in line
    assert "nothing was written" not in line
    assert f"{path} was not changed: run calibrate --write again before moving the rig" in line
    assert path.read_text() == before
