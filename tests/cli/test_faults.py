"""Every bus fault through the `gimbal` command: each fault SPEC on the simulated rig (--port sim
--clock virtual, deterministic), and a real `gimbal sim` process on a pty that is unplugged or ended
mid-run (--port /dev/pts/N, wall clock): exit 1, one line naming the servo or the port, the
recording readable up to the fault, and a stop within the limits wherever the bus still answered.
Also the README's "Test your program against a failing bus" commands, and bad SPECs (exit 2)."""
from __future__ import annotations

import json
import os
import re
import select
import shlex
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import sim.emulator
from controller.cli import main
from controller.config import load_rig
from controller.dynamixel import BusCRCError, DynamixelBus
from controller.recording import read_recording

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")
FAULT_AT_S = 0.4
# the `gimbal` command as a process (what the console script runs)
GIMBAL = [sys.executable, "-c", "import sys; from controller.cli import main; sys.exit(main())"]


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def _one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# spec, exit_reason, what the one line names
SPECS = [
    ("silent:2@0.4", "timeout", r"^gimbal: servo 2: fast feedback read: no status packet within \d+ ms; stopped safely"),
    ("crc:0.5@0.4", "bus_error", r"^gimbal: servo [123]: .*corrupt or incomplete status packet \(CRC mismatch\); stopped"),
    ("drop:0.9@0.4", "timeout", r"^gimbal: servo [123]: .*no status packet within \d+ ms; stopped safely"),
    ("late:1:1500@0.4", "timeout", r"^gimbal: servo [123]: .*no status packet within \d+ ms; stopped safely"),
    ("overload:2@0.4", "servo_error", r"^gimbal: servo 2: fast feedback read: Alert: hardware error overload; "),
    ("overheat:3@0.4", "servo_error", r"^gimbal: servo 3: fast feedback read: Alert: hardware error overheating; "),
    ("voltage:7.5@0.4", "servo_error", r"^gimbal: servo 1: fast feedback read: Alert: hardware error input_voltage; "),
    ("unplug@0.4", "port_lost", r"^gimbal: port /dev/pts/\d+ lost while \w+.*; no safe stop could be sent"),
]


@pytest.mark.parametrize("spec, reason, line", SPECS, ids=[s[0] for s in SPECS])
def test_each_fault_spec_ends_the_run_safely(spec, reason, line, tmp_path, capsys):
    rec = tmp_path / "rec.csv"
    code = main(["--config", CAMERA, "--port", "sim", "--clock", "virtual", "--sim-fault", spec, "--json",
                 "point", "--euler", "120", "0", "0", "--seq", "ZYX", "--record", str(rec)])
    cap = capsys.readouterr()
    message = _one_line(cap.err)
    print(f"{spec}: {message}")
    s = _last_json(cap.out)
    print(f"{spec}: exit_reason {s['exit_reason']}, stopped_within_limits {s['stopped_within_limits']}")
    assert code == 1 and s["exit_reason"] == reason
    assert re.search(line, message), message
    assert s["fault"] and s["fault"] in message
    # the bus still answered (every fault but a lost port): the others stopped inside the limits
    assert s["stopped_within_limits"] is (reason != "port_lost")
    assert s["limit_violations"] == 0
    data = read_recording(rec)
    assert len(data["t_s"]) == s["ticks"]
    moving = data["phase"] == "point"
    t = data["t_s"][moving]
    # every tick of the move up to the fault, none missing; none after it (a random fault: soon after)
    np.testing.assert_allclose(t, np.arange(len(t)) * 0.005, atol=2e-6)
    random_fault = spec.split(":")[0] in ("crc", "drop", "late")
    assert FAULT_AT_S - 0.03 <= t[-1] <= FAULT_AT_S + (0.3 if random_fault else 1e-9)
    stop = data["phase"] == "stop"
    if reason == "servo_error":           # the servos answered during the stop: it is recorded
        assert stop.sum() > 5 and np.all(data["t_s"][stop] > t[-1])
    if reason == "port_lost":
        assert not stop.any() and s["stop_ticks"] == 0


@pytest.fixture
def patient_camera(tmp_path):
    """The camera gimbal's config with 250 ms for a status packet instead of a U2D2's 20 ms: the
    wall-clock simulator process shares a busy machine's CPU with the replay (as --port sim allows)."""
    text = open(CAMERA).read()
    text = text.replace('model = "models/camera_gimbal.xml"', f'model = "{os.path.join(ROOT, "models", "camera_gimbal.xml")}"')
    assert "timeout_ms = 20 " in text
    path = tmp_path / "camera_gimbal.toml"
    path.write_text(text.replace("timeout_ms = 20 ", "timeout_ms = 250", 1))
    return str(path)


def _start_sim(*extra):
    """A real `gimbal sim` (ideal physics) process and the pty it serves."""
    proc = subprocess.Popen([*GIMBAL, "--config", CAMERA, "sim",
                             "--physics", "ideal", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    ready, _, _ = select.select([proc.stdout], [], [], 120)
    port = proc.stdout.readline().strip() if ready else ""
    if not port.startswith("/dev/"):
        proc.kill()
        raise AssertionError(f"gimbal sim did not start: {port!r} {proc.stderr.read()}")
    return proc, port


def _stop(proc) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=30)


@pytest.mark.slow
def test_ended_simulator_mid_replay(shared_logs, tmp_path, capsys, patient_camera):
    """The issue's run: `gimbal sim`, a replay on its pty, the simulator ended mid-replay."""
    proc, port = _start_sim()
    rec = tmp_path / "rec.csv"

    def end_the_simulator_when_recording():
        for _ in range(24000):
            if rec.exists() and len(rec.read_text().splitlines()) > 300:
                proc.send_signal(signal.SIGTERM)
                return
            time.sleep(0.005)

    watcher = threading.Thread(target=end_the_simulator_when_recording, daemon=True)
    watcher.start()
    try:
        code = main(["--config", patient_camera, "--port", port, "--json", "replay",
                     str(shared_logs / "px4" / "pyulog_sample.ulg"), "--end", "40", "--record", str(rec)])
        watcher.join(timeout=10)
        assert proc.wait(timeout=30) == 130               # ended by SIGTERM
    finally:
        _stop(proc)
    cap = capsys.readouterr()
    message = _one_line(cap.err)
    print(message)
    s = _last_json(cap.out)
    assert code == 1 and s["exit_reason"] == "port_lost", cap.err
    assert message.startswith(f"gimbal: port {port} lost while ") and "unplugged, powered off" in message
    assert message.endswith("no safe stop could be sent: the servos keep their last goal")
    assert not s["stopped_within_limits"] and s["stop_ticks"] == 0 and s["limit_violations"] == 0
    data = read_recording(rec)
    assert len(data["t_s"]) == s["ticks"] > 300         # every tick up to the end, flushed
    assert "stop" not in set(data["phase"]) and data["t_s"][-1] < 40


@pytest.mark.slow
def test_unplug_fault_of_gimbal_sim(tmp_path, capsys, patient_camera):
    proc, port = _start_sim("--fault", "unplug@4")
    rec = tmp_path / "rec.csv"
    try:
        code = main(["--config", patient_camera, "--port", port, "--json", "point", "--euler", "90", "0", "0", "--seq", "ZYX",
                     "--duration", "10", "--record", str(rec)])
        assert proc.wait(timeout=30) == 0                 # the simulator leaves with its pty
        sim_err = proc.stderr.read()
    finally:
        _stop(proc)
    cap = capsys.readouterr()
    message = _one_line(cap.err)
    print(message)
    s = _last_json(cap.out)
    assert code == 1 and s["exit_reason"] == "port_lost"
    assert message.startswith(f"gimbal: port {port} lost while ")
    assert f"{port} closed (unplug fault)" in sim_err
    data = read_recording(rec)
    assert len(data["t_s"]) == s["ticks"] > 0
    assert set(data["phase"]) == {"point"} and data["t_s"][-1] < 10.0


def test_python_m_sim_emulator_takes_faults():
    proc = subprocess.Popen([sys.executable, "-m", "sim.emulator", "--config", CAMERA, "--fault", "crc:1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 120)
        port = proc.stdout.readline().strip() if ready else ""
        assert port.startswith("/dev/"), proc.stderr.read()
        with DynamixelBus(port, 1_000_000, timeout_ms=1000, retries=1) as bus:
            with pytest.raises(BusCRCError, match="servo 1: ping: corrupt or incomplete status packet"):
                bus.ping(1)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        _stop(proc)


def test_bad_specs_are_one_line_exit_2(capsys):
    assert sim.emulator.main(["--config", CAMERA, "--fault", "late:x:10"]) == 2
    assert _one_line(capsys.readouterr().err) == (
        "sim.emulator: --fault: bad fault spec 'late:x:10': P must be a fraction 0..1, got 'x'")
    assert main(["--config", CAMERA, "--json", "sim", "--fault", "bogus@1"]) == 2
    cap = capsys.readouterr()
    assert _one_line(cap.err).startswith("gimbal: sim --fault: bad fault spec 'bogus@1': unknown kind 'bogus'")
    assert _last_json(cap.out)["exit_reason"] == "bad_input"
    assert main(["--config", CAMERA, "--port", "sim", "--sim-fault", "silent:9@1", "point", "--euler", "10", "0", "0",
                 "--seq", "ZYX"]) == 2
    assert "fault 'silent:9@1': no servo 9 on this bus (ids 1, 2, 3)" in _one_line(capsys.readouterr().err)
    assert main(["--config", CAMERA, "--port", "/dev/ttyUSB_none", "--sim-fault", "silent:2@1", "status"]) == 2
    assert "injected by the simulated rig only (--port sim)" in _one_line(capsys.readouterr().err)


def test_a_port_that_cannot_be_opened_is_one_line_exit_1(capsys):
    assert main(["--config", CAMERA, "--port", "/dev/ttyUSB_none", "--json", "status"]) == 1
    cap = capsys.readouterr()
    assert _one_line(cap.err) == ("gimbal: cannot open port /dev/ttyUSB_none: [Errno 2] No such file or directory "
                                  "(no such device: is the adapter plugged in, and is that its name? "
                                  "(ls /dev/serial/by-id/))")
    s = _last_json(cap.out)
    assert s["exit_reason"] == "port_unavailable" and "/dev/ttyUSB_none" in s["fault"]


def _readme_commands(project_root):
    text = (project_root / "README.md").read_text()
    section = text.split("## Test your program against a failing bus", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [shlex.split(line, comments=True) for line in block.splitlines() if line.strip()]


@pytest.mark.slow
def test_readme_failing_bus_commands(project_root, monkeypatch, capsys):
    commands = _readme_commands(project_root)
    served = [c for c in commands if c[1] == "sim"]
    in_process = [c for c in commands if c[1] != "sim"]
    assert len(served) == 1 and len(in_process) == 1
    monkeypatch.chdir(project_root)
    # `gimbal sim --fault overload:2@2 --fault crc:0.01`: a program on its pty meets the overload
    proc = subprocess.Popen([*GIMBAL, *served[0][1:]], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=project_root)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 120)
        port = proc.stdout.readline().strip() if ready else ""
        assert port.startswith("/dev/"), proc.stderr.read()
        with DynamixelBus(port, 1_000_000, timeout_ms=200, retries=3) as bus:
            assert [s.id for s in bus.scan([1, 2, 3])] == [1, 2, 3]       # the first packets: T starts
            for _ in range(600):                                            # up to 60 s on a busy machine
                if bus.read(2, "Hardware Error Status", allow_alert=True):
                    break
                time.sleep(0.1)
            assert bus.hardware_errors(2) == ("overload",)
            assert bus.read(2, "Torque Enable", allow_alert=True) == 0
            assert bus.hardware_errors(1) == ()
    finally:
        _stop(proc)
    # the in-process run: exit 1, the README's exit line, the recording up to the fault
    code = main(in_process[0][1:])
    cap = capsys.readouterr()
    assert code == 1
    message = _one_line(cap.err)
    assert f"\n{message}\n" in (project_root / "README.md").read_text()
    assert _last_json(cap.out)["exit_reason"] == "servo_error"
    rig = load_rig(CAMERA)
    data = read_recording(project_root / "out" / "overload.csv")
    assert len(data["t_s"]) > 50 and data["t_s"][data["phase"] == "point"][-1] <= 0.5 + 1e-9
    assert rig.limits.contains(np.radians(np.column_stack(
        [data[f"meas_{n}_deg"] for n in rig.joint_names])), tol=np.radians(0.5)).all()
