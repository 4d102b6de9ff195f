"""`gimbal scan --all` and controller.bringup.scan on a desk of servos at several speeds, ids and
protocols: each found where it is, shared ids flagged, 4.5 Mbit/s reported as out of the SDK's
reach, bad options refused."""
from __future__ import annotations

import json

import pytest

from controller.bringup import parse_bauds, parse_ids
from sim.clock import WallClock
from sim.desk import Desk
from sim.servo import IdealPlant, Servo


def servo(servo_id, baud_register, model="XM430-W350", protocol=2):
    s = Servo(servo_id, model)
    s.set("Baud Rate", baud_register)
    s.set("Protocol Type", protocol)
    return s


@pytest.fixture
def mixed_desk(desk_bus):
    servos = [servo(3, 1), servo(5, 3, "XL430-W250"), servo(9, 2, protocol=1), servo(1, 4), servo(1, 4)]
    names = ["a", "b", "old", "twin1", "twin2"]
    return desk_bus(Desk(names, servos, IdealPlant(servos), WallClock(), connect=("all",)))


def test_scan_all_finds_every_servo_where_it_is(rig_copy, mixed_desk, gimbal):
    run = gimbal("--config", rig_copy(), "--port", mixed_desk.port, "--json", "scan", "--all",
                 "--bauds", "57600,115200,1M,2M,4.5M", "--ids", "1,3,5,9")
    assert run.code == 0, run.err
    data = run.json
    found = sorted((s["id"], s["model_name"], s["baudrate"], s["protocol"], s["firmware"]) for s in data["servos"])
    assert found == [(3, "XM430-W350", 57600, 2, 52), (5, "XL430-W250", 1_000_000, 2, 52),
                     (9, "XM430-W350", 115200, 1, 52)]
    assert [(d["id"], d["baudrate"], d["protocol"]) for d in data["duplicates"]] == [(1, 2_000_000, 2)]
    assert list(data["skipped"]) == ["4500000"] and "dynamixel-sdk cannot set" in data["skipped"]["4500000"]


def test_scan_all_says_what_it_found_and_skipped(rig_copy, mixed_desk, gimbal):
    run = gimbal("--config", rig_copy(), "--port", mixed_desk.port, "scan", "--all", "--bauds", "2M,4.5M,57600", "--protocol", "2",
                 "--ids", "0-3")
    assert run.code == 0, run.err
    lines = run.out.splitlines()
    assert any(line.split() == ["3", "XM430-W350", "1020", "52", "57600", "2.0"] for line in lines)
    assert any(line.startswith("duplicate: id 1 at 2000000 bit/s (Protocol 2.0)") for line in lines)
    assert any(line.startswith("skipped 4500000 bit/s: dynamixel-sdk cannot set") for line in lines)


def test_plain_scan_still_asks_the_configs_baud_rate_only(rig_copy, mixed_desk, gimbal):
    run = gimbal("--config", rig_copy(), "--port", mixed_desk.port, "--json", "scan")      # at 1 Mbit/s
    assert run.code == 0, run.err
    assert [(s["id"], s["model"]) for s in run.json["servos"]] == [(5, "XL430-W250")]


@pytest.mark.parametrize("argv, message", [
    (["scan", "--all", "--bauds", "12345"], "12345 is not a Dynamixel baud rate"),
    (["scan", "--all", "--bauds", "fast"], "'fast' is not a number"),
    (["scan", "--all", "--ids", "9-3"], "--ids: '9-3' must be ids within"),
    (["scan", "--bauds", "57600"], "go with --all"),
])
def test_bad_scan_options_are_one_line_and_exit_2(gimbal, argv, message):
    run = gimbal("--port", "/dev/null", *argv)
    assert run.code == 2 and message in run.err and len(run.err.strip().splitlines()) == 1


def test_a_port_that_cannot_be_opened_has_its_exit_reason_under_json(gimbal):
    # (the bring-up commands said "fault" where every other command says port_unavailable)
    run = gimbal("--port", "/dev/ttyUSB_not_there", "--json", "scan", "--all", "--protocol", "2", "--bauds", "57600")
    assert run.code == 1 and json.loads(run.out.splitlines()[-1])["exit_reason"] == "port_unavailable", run.out


def test_parse_bauds_and_ids():
    assert parse_bauds("57600, 1M,4.5M,1000000") == (57600, 1_000_000, 4_500_000)
    assert parse_bauds("9.6k,115200") == (9600, 115200)
    assert parse_ids("0-3,7,2") == (0, 1, 2, 3, 7)
    with pytest.raises(ValueError, match="at least one"):
        parse_bauds(",")
    with pytest.raises(ValueError, match="within 0..252"):
        parse_ids("250-253")


@pytest.mark.parametrize("command", [["scan", "--all"], ["setup", "--yes"]])
@pytest.mark.parametrize("word", ["inf", "1e400", "-inf", "infM"])
def test_a_baud_rate_of_infinity_is_bad_input_not_an_internal_error(gimbal, command, word):
    # (float("inf") and float("1e400") parsed, then int() of them raised OverflowError: exit 1,
    # "internal error")
    run = gimbal("--port", "/dev/null", *command, "--bauds", f"57600,{word}")
    assert run.code == 2, run.err
    assert run.errors == [f"gimbal: --bauds: {word.rstrip('M')!r} is not a number of bit/s"]
    with pytest.raises(ValueError, match="is not a number of bit/s"):
        parse_bauds(word)
