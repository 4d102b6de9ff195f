"""`gimbal torque off` releases every servo that answers, whichever do not: on the emulator over a
pty, with one joint's servo silent (unplugged) or of another model, the others lose torque, and the command ends in one line naming what was and was not released
(exit 1). It released none while one servo was silent: a safety command has to release what it can."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from controller.cli import main
from controller.dynamixel import DynamixelBus
from sim.clock import VirtualClock
from sim.emulator import Emulator
from sim.servo import Servo

CAMERA = Path(__file__).resolve().parents[2] / "config" / "camera_gimbal.toml"

NAMES = {1: "yaw", 2: "roll", 3: "pitch"}


def _present(missing: int) -> list:
    """The camera gimbal's servos (XM430-W350 at ids 1..3), but at id `missing` a servo of another
    model (`-missing`: none at all)."""
    servos = [Servo(i) for i in (1, 2, 3) if i != abs(missing)]
    if missing > 0:
        servos.append(Servo(missing, "XL430-W250"))
    return servos


@pytest.mark.parametrize("missing", [3, -3, -1, 2], ids=["pitch of another model", "pitch silent", "yaw silent",
                                                         "roll of another model"])
def test_torque_off_releases_every_servo_that_answers(capsys, missing):
    servos = _present(missing)
    with Emulator(servos, VirtualClock()) as emu:
        with DynamixelBus(emu.port, 1_000_000, timeout_ms=250, retries=2) as bus:
            for s in servos:
                bus.write(s.id, "Torque Enable", 1)
        assert all(s.torque_enabled for s in servos)
        code = main(["--config", str(CAMERA), "--port", emu.port, "--json", "torque", "off"])
        cap = capsys.readouterr()
        released = [s for s in servos if s.id != abs(missing)]
        assert code == 1, cap.err
        assert not any(s.torque_enabled for s in released)         # the others were released
        [line] = cap.err.strip().splitlines()
        assert f"joint '{NAMES[abs(missing)]}' (servo {abs(missing)}" in line, line
        assert f"released servos {', '.join(str(s.id) for s in sorted(released, key=lambda s: s.id))};" in line
        assert json.loads(cap.out.strip().splitlines()[-1])["exit_reason"] == "fault"
        other = [s for s in servos if s.id == abs(missing)]
        assert all(s.torque_enabled for s in other)                # another model's register is not written


def test_torque_off_on_a_whole_rig_releases_all(capsys):
    servos = _present(0)
    with Emulator(servos, VirtualClock()) as emu:
        with DynamixelBus(emu.port, 1_000_000, timeout_ms=250, retries=2) as bus:
            for s in servos:
                bus.write(s.id, "Torque Enable", 1)
        assert main(["--config", str(CAMERA), "--port", emu.port, "torque", "off"]) == 0
        assert capsys.readouterr().out.strip() == "torque off on servos 1, 2, 3"
        assert not any(s.torque_enabled for s in servos)
