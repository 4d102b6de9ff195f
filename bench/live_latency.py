"""Command-to-motion latency of live control on the wall clock: from a target's arrival (a JSON
line read by the server, a MAVLink GIMBAL_DEVICE_SET_ATTITUDE parsed by the device) to the first
goal write that reflects it, p50/p99 over N targets each.

The camera gimbal runs on the emulator in its own process (MuJoCo physics, as `python -m
sim.emulator`), like a real bus; the controller, the JSON server and the MAVLink device run here.
Targets are distinct (a small random walk) and come about every 20 ms (jittered), so each is
reflected before the next. Goal: p99 <= one control tick + 1 ms. The baseline printed beside it is
the wait for the next tick alone (a target arriving uniformly within a tick waits up to a tick):
what a loop that sent goals only at its ticks would cost at the least; the live loop sends the goal
of a target planned between ticks at once.
Usage: .venv/bin/python bench/live_latency.py [--targets N]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from controller.config import load_rig  # noqa: E402
from controller.live import RigController  # noqa: E402
from controller.live.jsonlines import JsonLinesServer  # noqa: E402
from controller.live.mavlink import MavlinkGimbal  # noqa: E402
from controller.live.mavlink_link import open_connection  # noqa: E402
from pymavlink import mavutil  # noqa: E402  (after controller.live.mavlink: MAVLink 2)

CAMERA = ROOT / "config" / "camera_gimbal.toml"


def start_emulator():
    proc = subprocess.Popen([sys.executable, "-m", "sim.emulator", "--config", str(CAMERA), "--physics", "mujoco"],
                            cwd=ROOT, stdout=subprocess.PIPE, text=True)
    return proc, proc.stdout.readline().strip()


def collect(controller, send, n: int, rng) -> np.ndarray:
    """Send n targets with send(k, yaw_deg, pitch_deg); the latency [s] of each one reflected."""
    sub = controller.subscribe(maxsize=100_000)
    seq0 = controller.target_seq
    yaw, pitch = 0.0, 20.0
    for k in range(n):
        yaw = float(np.clip(yaw + rng.uniform(-2, 2), -40, 40))
        pitch = float(np.clip(pitch + rng.uniform(-2, 2), 0, 40))
        send(k, yaw, pitch)
        time.sleep(rng.uniform(0.015, 0.025))
    time.sleep(0.2)
    sub.close()
    latency = {}
    while (st := sub.get(timeout=0)) is not None:
        if st.target_seq > seq0 and st.target_seq not in latency:
            latency[st.target_seq] = st.target_latency_s
    return np.array(list(latency.values()))


def line(name: str, lat: np.ndarray, goal_s: float, n: int) -> str:
    p50, p99 = np.percentile(lat, [50, 99]) * 1e3
    return (f"  {name:<11} p50 {p50:5.2f} ms  p99 {p99:5.2f} ms  ({len(lat)} of {n} targets reflected)  "
            f"p99 / goal {p99 / (goal_s * 1e3):.2f}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=1000)
    args = parser.parse_args()
    rng = np.random.default_rng(3)
    emulator, pty = start_emulator()
    # The emulated servos share this machine's CPU: a late status packet is a busy moment, not a
    # lost servo (as controller.session allows the in-process simulated rig).
    cfg = load_rig(CAMERA)
    cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, timeout_ms=250.0))
    try:
        with RigController.open(cfg, port=pty, clock="wall") as controller:
            period = 1.0 / controller.config.rate_hz
            goal = period + 1e-3
            server = JsonLinesServer(controller, "127.0.0.1", 0)
            host, port = server.start()
            sock = socket.create_connection((host, port))

            def send_json(k, yaw, pitch):
                sock.sendall((json.dumps({"cmd": "point", "euler": [yaw, pitch, 0], "seq": "ZYX", "degrees": True})
                              + "\n").encode())
            json_lat = collect(controller, send_json, args.targets, rng)
            sock.close()
            server.close()

            udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            udp.bind(("127.0.0.1", 0))
            udp_port = udp.getsockname()[1]
            udp.close()
            device = MavlinkGimbal(controller, open_connection(f"udpin:127.0.0.1:{udp_port}"))
            device.start()
            gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{udp_port}", source_system=255, source_component=190)
            M = mavutil.mavlink
            flags = M.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | M.GIMBAL_DEVICE_FLAGS_PITCH_LOCK | M.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME

            def send_mavlink(k, yaw, pitch):             # MAVLink: yaw + right, pitch + up (so -pitch looks down)
                from pymavlink.quaternion import Quaternion
                q = Quaternion([0.0, math.radians(-pitch), math.radians(-yaw)]).q
                gcs.mav.gimbal_device_set_attitude_send(1, 154, flags, q, math.nan, math.nan, math.nan)
            mav_lat = collect(controller, send_mavlink, args.targets, rng)
            gcs.close()
            device.close()
            st = controller.status()
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
    wait = rng.uniform(0, period, 100_000)
    print(f"live latency: camera gimbal on the emulator (own process, MuJoCo), {1 / period:g} Hz "
          f"(tick {period * 1e3:.2f} ms); goal p99 <= one tick + 1 ms = {goal * 1e3:.2f} ms")
    print(line("JSON lines", json_lat, goal, args.targets))
    print(line("MAVLink", mav_lat, goal, args.targets))
    print(f"  baseline    p50 {np.percentile(wait, 50) * 1e3:5.2f} ms  p99 {np.percentile(wait, 99) * 1e3:5.2f} ms  "
          f"(the wait for the next tick alone)")
    print(f"  loop: {st.ticks} ticks, {st.late_ticks} late, {st.skipped_ticks} skipped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
