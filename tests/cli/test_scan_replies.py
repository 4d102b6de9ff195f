"""`gimbal scan` says which of the config's servos it did not hear and how: no reply, or a reply
that arrived corrupt (noise on the line, another speed), a fault (exit 1) naming them. With every
reply corrupt it said "no servo answered" and exited 0; a servo whose reply was corrupt was left
out of the list without a word."""
from __future__ import annotations

import json
from pathlib import Path

from controller.cli import main

CAMERA = Path(__file__).resolve().parents[2] / "config" / "camera_gimbal.toml"


def _scan(capsys, *faults):
    argv = ["--config", str(CAMERA), "--port", "sim", "--clock", "virtual"]
    for fault in faults:
        argv += ["--sim-fault", fault]
    code = main([*argv, "--json", "scan"])
    cap = capsys.readouterr()
    return code, json.loads(cap.out.strip().splitlines()[-1]), cap.err


def test_corrupt_replies_are_a_fault_naming_the_servos(capsys):
    code, data, err = _scan(capsys, "crc:1")
    assert code == 1
    assert data["servos"] == [] and data["exit_reason"] == "fault"
    assert [(u["id"], u["reply"]) for u in data["not_answering"]] == [(1, "corrupt"), (2, "corrupt"), (3, "corrupt")]
    [line] = err.strip().splitlines()
    assert line.startswith("gimbal: corrupt replies from servo(s) 1, 2, 3 at 1000000 bit/s")


def test_a_silent_servo_is_named_and_the_others_listed(capsys):
    code, data, err = _scan(capsys, "silent:2")
    assert code == 0, err
    assert [s["id"] for s in data["servos"]] == [1, 3]
    assert data["not_answering"] == [{"id": 2, "joint": "roll", "reply": "none"}]


def test_a_whole_rig_answers(capsys):
    code, data, err = _scan(capsys)
    assert code == 0, err
    assert [s["id"] for s in data["servos"]] == [1, 2, 3] and data["not_answering"] == []
