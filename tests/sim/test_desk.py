"""Servos on a desk (sim.desk): factory-new servos mounted in a rig's joints, plugged in and out,
turned by hand; and the command line that serves them with stdin commands."""
from __future__ import annotations

import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS, PacketHandler
from dynamixel_sdk import PortHandler as SDKPortHandler

from controller.config import load_rig
from controller.rotation import angle_between
from sim.clock import WallClock
from sim.desk import Desk, DeskError
from sim.emulator import Emulator

PRESENT, TORQUE, ID, BAUD, MODE = 132, 64, 7, 8, 11


class PortHandler(SDKPortHandler):
    """dynamixel-sdk's PortHandler, waiting ``patience_ms`` for a status packet instead of its
    34 ms: the emulator shares a busy machine's CPU with the test (bytes and SDK code unchanged)."""

    patience_ms = 2000.0

    def setPacketTimeout(self, packet_length):  # noqa: N802 (SDK name)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.patience_ms


@contextmanager
def briefly(port, ms: float = 50.0):
    """For calls that must get no answer: wait ``ms`` only (the next call flushes a late one)."""
    port.patience_ms = ms
    try:
        yield
    finally:
        port.patience_ms = PortHandler.patience_ms


@pytest.fixture
def camera(project_root):
    return load_rig(project_root / "config" / "camera_gimbal.toml")


@pytest.fixture
def desk(camera):
    clock = WallClock()
    d = Desk.factory(camera, clock=clock, mount_ticks=[3000, 300, 1900], mount_sign=[1, -1, 1])
    emu = Emulator([], clock, plant=d.plant, check_baud=True)
    port = PortHandler(emu.start())
    d.bind(emu)
    assert port.openPort() and port.setBaudRate(57600)
    yield d, emu, port, PacketHandler(2.0)
    port.closePort()
    d.close()
    emu.stop()


def test_factory_servos_wait_on_the_desk_at_id_1_and_57600(desk):
    d, emu, port, ph = desk
    assert d.connected() == []
    with briefly(port):
        assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
    assert d.command("connect roll") == "connected: roll"
    assert ph.ping(port, 1)[:2] == (1020, COMM_SUCCESS)
    assert [ph.read1ByteTxRx(port, 1, a)[0] for a in (ID, BAUD, MODE, TORQUE)] == [1, 1, 3, 0]
    assert ph.read4ByteTxRx(port, 1, PRESENT)[0] == 300          # its horn where it was mounted
    assert d.command("connect pitch") == "connected: pitch"
    assert ph.ping(port, 1)[1] == COMM_RX_CORRUPT                # two new servos: both ID 1
    assert d.command("disconnect all") == "disconnected: roll, pitch"
    assert d.command("disconnect all") == "nothing to disconnect"


def test_turning_a_joint_by_hand_moves_its_horn_as_mounted(desk, camera):
    d, emu, port, ph = desk
    d.connect("roll")
    d.turn("roll", 10.0)                        # roll's servo is mounted reversed (mount_sign -1)
    assert ph.read4ByteTxRx(port, 1, PRESENT)[0] == round(300 - 10 * 4096 / 360)
    assert np.degrees(d.joint_angles()) == pytest.approx([0, 10, 0], abs=1e-9)
    assert float(angle_between(d.payload_quat(), camera.gimbal.forward(np.radians([0, 10, 0])))) < 1e-9
    assert ph.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert d.command("turn roll 5").startswith("error: roll: its servo has torque on")
    assert d.command("turn tilt 5").startswith("error: no servo 'tilt'")
    assert d.command("turn roll x").startswith("error: turn roll: 'x' is not a number")
    assert d.command("pose").startswith("pose: joints yaw, roll, pitch at [0.00, 10.00, 0.00] deg")
    assert d.command("fly").startswith("error: cannot do 'fly'")


def test_bad_desks_are_refused(camera):
    clock = WallClock()
    with pytest.raises(DeskError, match="one value per joint"):
        Desk.factory(camera, clock=clock, mount_ticks=[1, 2])
    with pytest.raises(DeskError, match="1 or -1"):
        Desk.factory(camera, clock=clock, mount_sign=[1, 2, 1])
    with pytest.raises(DeskError, match="not a Dynamixel baud rate"):
        Desk.single("XM430-W350", 1, 12345, clock=clock)
    with pytest.raises(DeskError, match="no emulated behaviour"):
        Desk.single("XM540-W270", 1, 57600, clock=clock)


def _serve(project_root, *args):
    return subprocess.Popen([sys.executable, "-m", "sim.emulator", *args], cwd=project_root, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_command_line_desk_plugs_servos_in_from_stdin(project_root):
    proc = _serve(project_root, "--config", "config/camera_gimbal.toml", "--factory", "--mount-ticks", "10", "20", "30")
    try:
        port = PortHandler(proc.stdout.readline().strip())
        assert port.openPort() and port.setBaudRate(57600)
        ph = PacketHandler(2.0)
        with briefly(port):
            assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
        proc.stdin.write("connect pitch\n")
        proc.stdin.flush()
        assert proc.stdout.readline().strip() == "connected: pitch"
        assert ph.read4ByteTxRx(port, 1, PRESENT) == (30, COMM_SUCCESS, 0)
        port.closePort()
    finally:
        proc.terminate()
        assert proc.wait(timeout=20) == 0


def test_command_line_serves_one_servo_alone(project_root):
    proc = _serve(project_root, "--servo", "XL430-W250", "--id", "7", "--baudrate", "115200")
    try:
        port = PortHandler(proc.stdout.readline().strip())
        assert port.openPort() and port.setBaudRate(115200)
        assert PacketHandler(2.0).ping(port, 7)[:2] == (1060, COMM_SUCCESS)
        port.closePort()
    finally:
        proc.terminate()
        assert proc.wait(timeout=20) == 0


@pytest.mark.parametrize("args, message", [
    (["--servo", "XM430-W350"], "--servo needs --baudrate"),
    (["--config", "config/camera_gimbal.toml", "--factory", "--baudrate", "1000000"], "--factory servos are at 57600"),
    (["--factory"], "--config is required"),
    (["--config", "config/camera_gimbal.toml", "--factory", "--fault", "crc:0.1"], "--fault serves a configured rig"),
])
def test_command_line_refuses_bad_desks(project_root, args, message):
    proc = subprocess.run([sys.executable, "-m", "sim.emulator", *args], cwd=project_root, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and message in proc.stderr and proc.stdout == ""


def test_gimbal_sim_serves_a_desk_and_refuses_bad_desk_options(project_root, tmp_path):
    link = tmp_path / "desk"
    gimbal = Path(sys.executable).with_name("gimbal")          # the console script beside this Python
    assert gimbal.exists(), f"no gimbal console script at {gimbal} (make venv)"
    proc = subprocess.Popen([gimbal, "sim", "--servo", "XL430-W250", "--id", "7",
                             "--baudrate", "115200", "--physics", "ideal", "--link", str(link)], cwd=project_root,
                            text=True, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        path = proc.stdout.readline().strip()
        assert link.is_symlink() and str(link.resolve()) == path
        port = PortHandler(str(link))
        assert port.openPort() and port.setBaudRate(115200)
        assert PacketHandler(2.0).ping(port, 7)[:2] == (1060, COMM_SUCCESS)
        port.closePort()
        proc.stdin.write("status\n")
        proc.stdin.flush()
        assert proc.stdout.readline().startswith("servo: XL430-W250 connected, id 7, 115200 bit/s")
    finally:
        proc.terminate()
        assert proc.wait(timeout=20) == 0
    assert not link.exists()
    bad = subprocess.run([gimbal, "sim", "--servo", "XM430-W350"],
                         cwd=project_root, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.strip() == "gimbal: sim: --servo needs --baudrate (its line speed, e.g. 57600)"
    bad = subprocess.run([gimbal, "sim", "--factory", "--fault", "crc:0.1"], cwd=project_root, capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "--fault serves the configured rig" in bad.stderr
