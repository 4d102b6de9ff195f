"""`gimbal serve` as a user runs it (a subprocess, the real JSON and MAVLink clients): the endpoint
lines first, Ctrl-C and a bus fault stop it safely with exit 130 / 1 and the recording intact, and
bad options exit 2 before anything reaches a servo. Generous timeouts, no timed assertions."""
from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from controller.cli import main
from controller.config import load_rig
from controller.live.mavlink_link import DEFAULT_COMPID      # (imported first: MAVLink 2 for pymavlink's mavutil)
from controller.recording import read_recording
from pymavlink import mavutil
from sim.backend import start

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")
TIMEOUT_S = 60.0


def free_port(kind=socket.SOCK_STREAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Serve:
    """The installed `gimbal` script running `serve ...`, its output read line by line."""

    def __init__(self, *args):
        env = dict(os.environ, MUJOCO_GL="egl", PYTHONUNBUFFERED="1")
        script = os.path.join(os.path.dirname(sys.executable), "gimbal")
        assert os.path.exists(script), "the `gimbal` console script is not installed (pip install -e .)"
        self.proc = subprocess.Popen([script, *args], cwd=ROOT, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def endpoints(self, count):
        got = {}
        while len(got) < count:
            try:
                line = self.lines.get(timeout=TIMEOUT_S)
            except queue.Empty:
                self.proc.kill()
                raise AssertionError(f"serve printed no endpoints; stderr: {self.proc.stderr.read()}")
            kind, _, value = line.partition(" ")
            got[kind] = value
        return got

    def finish(self):
        code = self.proc.wait(timeout=TIMEOUT_S)
        return code, self.proc.stderr.read()


def json_client(address):
    host, port = address.rsplit(":", 1)
    sock = socket.create_connection((host, int(port)), timeout=TIMEOUT_S)
    return sock, sock.makefile("rwb")


def ask(f, obj):
    f.write((json.dumps(obj) + "\n").encode())
    f.flush()
    while True:
        msg = json.loads(f.readline())
        if "event" not in msg:
            return msg


def wait_status(f, done, what):
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        st = ask(f, {"cmd": "status"})["status"]
        if done(st):
            return st
        time.sleep(0.05)
    raise AssertionError(f"{what} not within {TIMEOUT_S} s")


@pytest.mark.slow
def test_serve_prints_its_endpoints_then_ctrl_c_stops_it_safely_with_130(tmp_path):
    rec = tmp_path / "serve.csv"
    udp = free_port(socket.SOCK_DGRAM)
    serve = Serve("--port", "sim", "serve", "--listen", "127.0.0.1:0", "--mavlink", f"udpin:127.0.0.1:{udp}",
                  "--record", str(rec))
    try:
        ends = serve.endpoints(2)
        assert ends["mavlink"] == f"udpin:127.0.0.1:{udp}" and ends["listen"].startswith("127.0.0.1:")
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{udp}", source_system=255, source_component=190)
        gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=TIMEOUT_S)
        assert hb is not None and hb.type == mavutil.mavlink.MAV_TYPE_GIMBAL and hb.get_srcComponent() == DEFAULT_COMPID
        gcs.close()
        sock, f = json_client(ends["listen"])
        assert ask(f, {"cmd": "point", "hpr": [20, -10, 0], "degrees": True})["ok"]
        wait_status(f, lambda st: st["mode"] == "hold" and not st["moving"] and st["error_deg"] < 0.5, "the point")
        assert ask(f, {"cmd": "rate", "omega": [0, 0, 40], "degrees": True})["ok"]
        wait_status(f, lambda st: st["mode"] == "rate" and st["moving"], "the rate")
        serve.proc.send_signal(signal.SIGINT)                 # Ctrl-C while it turns
        code, err = serve.finish()
        sock.close()
    finally:
        if serve.proc.poll() is None:
            serve.proc.kill()
    assert code == 130, err
    assert err.strip().splitlines()[-1] == "gimbal: stopped by Ctrl-C; stopped safely"
    r = read_recording(rec)
    assert {"hold", "rate", "stop"} <= set(r["phase"]) and r["phase"][-1] == "stop"
    assert len(r["t_s"]) > 20
    cmd = [r[f"cmd_{n}_deg"] for n in ("yaw", "roll", "pitch")]
    assert all(c[-1] == c[-2] for c in cmd)                   # the commanded joints came to rest


@pytest.mark.slow
def test_a_bus_fault_during_serve_stops_safely_tells_the_clients_and_exits_1(tmp_path):
    rec = tmp_path / "fault.csv"
    backend = start(load_rig(CAMERA), clock="wall", physics="ideal")
    try:
        udp = free_port(socket.SOCK_DGRAM)
        serve = Serve("--port", backend.port, "serve", "--listen", "127.0.0.1:0", "--mavlink", f"udpin:127.0.0.1:{udp}",
                      "--record", str(rec))
        try:
            ends = serve.endpoints(2)
            gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{udp}", source_system=255, source_component=190)
            gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=TIMEOUT_S) is not None
            sock, f = json_client(ends["listen"])
            assert ask(f, {"cmd": "subscribe", "rate_hz": 10})["ok"]
            wait_status(f, lambda st: st["ticks"] > 50, "50 ticks")
            assert ask(f, {"cmd": "point", "quat": [0.2588, 0, 0, 0.9659]})["ok"]      # yaw 150 deg: about a second
            wait_status(f, lambda st: st["moving"] and abs(st["theta_cmd_deg"][0]) > 10, "the move")
            backend.emulator.silence(2)                        # mid-move the roll servo falls off the bus
            deadline = time.monotonic() + TIMEOUT_S
            event = None
            while event is None and time.monotonic() < deadline:
                msg = json.loads(f.readline())
                if msg.get("event") == "fault":
                    event = msg
            code, err = serve.finish()
            sock.close()
            comms = mavutil.mavlink.GIMBAL_DEVICE_ERROR_FLAGS_COMMS_ERROR
            told = None
            while told is None:                                 # what the ground station heard, in order
                m = gcs.recv_match(type="GIMBAL_DEVICE_ATTITUDE_STATUS", blocking=True, timeout=1.0)
                if m is None:
                    break
                if m.failure_flags & comms:
                    told = m
            gcs.close()
        finally:
            if serve.proc.poll() is None:
                serve.proc.kill()
    finally:
        backend.close()
    assert event is not None and "servo 2" in event["error"]
    assert told is not None                                     # the MAVLink status said COMMS_ERROR
    assert code == 1, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "servo 2" in lines[0] and lines[0].endswith("stopped safely"), err
    r = read_recording(rec)
    assert len(r["t_s"]) > 50 and (r["t_s"][1:] > r["t_s"][:-1]).all()


def _untouched(backend):
    return backend.emulator.packets_served == 0 and all(not s.torque_enabled for s in backend.servos)


@pytest.fixture
def emulated():
    backend = start(load_rig(CAMERA), clock="wall", physics="ideal")
    yield backend
    backend.close()


def _busy_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    return s


@pytest.mark.parametrize("args, needle", [
    (["--listen", "nowhere:port"], "--listen"),
    (["--listen", "127.0.0.1:70000"], "--listen"),
    (["--mavlink", "bogus"], "--mavlink bogus"),
    (["--mavlink", "udpin:127.0.0.1:notaport"], "--mavlink"),
    (["--mavlink", "/dev/nonexistent-gimbal-port,115200"], "cannot open"),
    (["--mavlink", "udpin:127.0.0.1:14999", "--sysid", "0"], "--sysid"),
    (["--mavlink", "udpin:127.0.0.1:14999", "--compid", "300"], "--compid"),
    (["--sysid", "300"], "--sysid"),                       # checked without --mavlink too
    (["--status-rate", "0"], "--status-rate"),
    (["--clock", "virtual"], "wall clock"),
    (["--record", "/proc/self/nope/rec.csv"], "--record"),
    (["--record", "out/serve.txt"], ".csv or .mcap"),
    (["--listen", "127.0.0.1:{busy}"], "cannot listen"),
    (["--listen", "127.0.0.1:\u00b2"], "--listen"),                  # a digit int() does not read
    (["--mavlink", "udpin:127.0.0.1:\u00b2"], "--mavlink"),
    (["--mavlink", "/dev/ttyS0,\u00b2"], "baud rate"),
    (["--listen", "127.0.0.1:{free}", "--web", "127.0.0.1:{free}"], "--web 127.0.0.1:"),   # one port for both
])
def test_bad_options_exit_2_before_anything_reaches_a_servo(emulated, capsys, args, needle):
    busy = _busy_port()
    free = _busy_port()
    free_port = free.getsockname()[1]
    free.close()
    try:
        args = [a.replace("{busy}", str(busy.getsockname()[1])).replace("{free}", str(free_port)) for a in args]
        code = main(["--port", emulated.port, "serve", *args])
    finally:
        busy.close()
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and needle in lines[0], err
    assert _untouched(emulated)


@pytest.mark.parametrize("fault, reason, safe", [("unplug@1", "port_lost", False), ("overload:2@1", "servo_error", True)])
def test_a_simulated_fault_ends_serve_with_its_reason(fault, reason, safe, capsys):
    code = main(["--sim-fault", fault, "--json", "serve", "--listen", "127.0.0.1:0"])
    cap = capsys.readouterr()
    assert code == 1
    out = cap.out.strip().splitlines()
    assert out[0].startswith("listen 127.0.0.1:")
    last = json.loads(out[-1])
    assert last["exit_reason"] == reason and last["stopped_safely"] is safe and last["fault"]
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("gimbal: ")
    assert ("no safe stop could be sent" in lines[0]) is not safe
