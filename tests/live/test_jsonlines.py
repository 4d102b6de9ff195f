"""The JSON-lines server against a RigController on the simulated rig (wall clock), with real TCP
clients on 127.0.0.1: every command, every kind of bad line (answered, never acted on, the
connection kept), two clients at once, subscriptions. Generous timeouts, no timed assertions."""
from __future__ import annotations

import json
import os
import socket
import time

import numpy as np
import pytest

from controller.live import RigController
from controller.live.jsonlines import MAX_LINE_BYTES, JsonLinesServer, parse_listen

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")
TIMEOUT_S = 30.0


@pytest.fixture(scope="module")
def served():
    with RigController.open(CAMERA, port="sim", clock="wall") as controller:
        server = JsonLinesServer(controller, "127.0.0.1", 0)
        host, port = server.start()
        yield controller, server, (host, port)
        server.close()


class Client:
    def __init__(self, address):
        self.sock = socket.create_connection(address, timeout=TIMEOUT_S)
        self.file = self.sock.makefile("rwb")

    def send_raw(self, data: bytes) -> None:
        self.file.write(data)
        self.file.flush()

    def line(self) -> dict:
        raw = self.file.readline()
        assert raw.endswith(b"\n"), raw
        return json.loads(raw)

    def reply(self, data) -> dict:
        """Send one line (an object or raw bytes) and return the next reply (status pushes skipped)."""
        self.send_raw(data if isinstance(data, bytes) else (json.dumps(data) + "\n").encode())
        while True:
            msg = self.line()
            if "event" not in msg:
                return msg

    def close(self) -> None:
        self.file.close()
        self.sock.close()


@pytest.fixture
def client(served):
    c = Client(served[2])
    yield c
    c.close()


def wait_until(controller, done, what):
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        st = controller.status()
        if done(st):
            return st
        time.sleep(0.02)
    raise AssertionError(f"{what}: not within {TIMEOUT_S} s; last status {controller.status().to_dict()}")


def reached(seq):
    return lambda st: st.target_seq >= seq and not st.moving and st.error_deg <= 0.5


def test_parse_listen():
    assert parse_listen("127.0.0.1:9000") == ("127.0.0.1", 9000)
    assert parse_listen(":9000") == ("127.0.0.1", 9000)
    assert parse_listen("9000") == ("127.0.0.1", 9000)
    assert parse_listen("localhost") == ("localhost", 8765)
    for bad in ("host:port", "1.2.3.4:70000", "", "a:b:c", "127.0.0.1:\u00b2"):
        with pytest.raises(ValueError):
            parse_listen(bad)


def test_every_command(served, client):
    controller, _, _ = served
    for form in ({"quat": [0.9659, 0, 0.2588, 0]}, {"euler": [20, 10, 0], "seq": "ZYX", "degrees": True},
                 {"hpr": [0.3, -0.2, 0]}, {"look_at": [1, -1, -1]}, {"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}):
        r = client.reply({"cmd": "point", "id": "p", **form})
        assert r == {"ok": True, "cmd": "point", "id": "p", "target_seq": controller.target_seq}
        st = wait_until(controller, reached(r["target_seq"]), f"point {form}")
        assert st.mode == "hold"
    r = client.reply({"cmd": "status", "id": 7})
    assert r["ok"] and r["id"] == 7 and r["status"]["mode"] == "hold" and len(r["status"]["q"]) == 4
    r = client.reply({"cmd": "rate", "omega": [0, 0, 20], "degrees": True})
    assert r["ok"] and r["cmd"] == "rate" and isinstance(r["target_seq"], int)
    wait_until(controller, lambda st: st.mode == "rate" and st.moving, "rate")
    assert client.reply({"cmd": "stop"})["ok"]
    wait_until(controller, lambda st: st.mode == "stopped" and not st.moving, "stop")
    assert client.reply({"cmd": "retract"})["ok"]
    wait_until(controller, lambda st: st.mode == "retract" and not st.torque, "retract")
    assert client.reply({"cmd": "home"})["ok"]
    st = wait_until(controller, lambda st: st.mode == "home" and not st.moving and st.torque, "home")
    assert np.degrees(st.theta) == pytest.approx([0, 0, 0], abs=0.5)
    r = client.reply({"cmd": "subscribe", "rate_hz": 50})
    assert r == {"ok": True, "cmd": "subscribe", "rate_hz": 50.0}
    pushed = [client.line() for _ in range(5)]
    assert all(p["event"] == "status" for p in pushed)
    times = [p["status"]["t"] for p in pushed]
    assert times == sorted(times) and len(set(times)) == 5
    assert client.reply({"cmd": "unsubscribe"}) == {"ok": True, "cmd": "unsubscribe"}


BAD_LINES = [
    (b"\xff\xfe{}\n", "UTF-8"),
    (b"{not json\n", "not JSON"),
    (b"[1, 2, 3]\n", "JSON object"),
    (b'"point"\n', "JSON object"),
    (b'{"quat": [1, 0, 0, 0]}\n', "missing \"cmd\""),
    (b'{"cmd": "fly"}\n', "unknown cmd"),
    (b'{"cmd": 3}\n', "unknown cmd"),
    (b'{"cmd": "point", "quat": [1, 0, 0, 0], "speed": 2}\n', "unknown key 'speed'"),
    (b'{"cmd": "point", "quat": [0, 0, 0, 0]}\n', "zero quaternion"),
    (b'{"cmd": "point", "quat": [NaN, 0, 0, 1]}\n', "finite"),
    (b'{"cmd": "point", "quat": [1, 0, 0]}\n', "quat"),
    (b'{"cmd": "point", "hpr": ["a", 0, 0]}\n', "numbers"),
    (b'{"cmd": "point", "euler": [1, 2, 3]}\n', "seq"),
    (b'{"cmd": "point", "hpr": [1e308, 0, 0], "degrees": true}\n', "hpr: angles of at most 1000000 deg"),
    (b'{"cmd": "point", "euler": [0, 1e20, 0], "seq": "ZYX"}\n', "euler: angles of at most"),
    (b'{"cmd": "point", "hpr": [1, 2, 3], "look_at": [1, 0, 0]}\n', "exactly one"),
    (b'{"cmd": "point", "hpr": [1, 2, 3], "degrees": "yes"}\n', "degrees"),
    (b'{"cmd": "point", "look_at": [0, 0, 0]}\n', "non-zero"),
    (b'{"cmd": "rate"}\n', "omega"),
    (b'{"cmd": "rate", "omega": [0, 0, 1e999]}\n', "finite"),
    (b'{"cmd": "rate", "omega": {"z": 1}}\n', "omega"),
    (b'{"cmd": "rate", "omega": [0, 0, 1e308]}\n', "omega: at most 1000 rad/s"),
    (b'{"cmd": "rate", "omega": [0, 60000, 0], "degrees": true}\n', "omega: at most 57296 deg/s"),
    (b'{"cmd": "status", "id": [1]}\n', "id"),
    (b'{"cmd": "point", "hpr": [90, 0, 0], "degrees": true, "id": NaN}\n', "id: expected a string or a finite"),
    (b'{"cmd": "home", "id": 1e999}\n', "id: expected a string or a finite"),
    (b'{"cmd": "point", "quat": [1' + b"0" * 400 + b', 0, 0, 0]}\n', "too large for a float"),
    (b'{"cmd": "point", "quat": [1' + b"0" * 5000 + b', 0, 0, 0]}\n', "not JSON"),
    (b'{"cmd": "subscribe", "rate_hz": 1e-12}\n', "rate_hz"),
    (b'{"cmd": "subscribe", "rate_hz": 0}\n', "rate_hz"),
    (b'{"cmd": "subscribe", "rate_hz": "fast"}\n', "rate_hz"),
    (b"[" * 100_000 + b"\n", "longer than"),
    (b'{"cmd": "point", "look_at": [1, 0, 0], "pad": "' + b"x" * (2 * MAX_LINE_BYTES) + b'"}\n', "longer than"),
]


def test_every_kind_of_bad_line_is_answered_never_acted_on_and_keeps_the_connection(served, client):
    controller, _, _ = served
    assert client.reply({"cmd": "point", "look_at": [1, 0.3, -0.2]})["ok"]
    before = wait_until(controller, reached(controller.target_seq), "first point")
    counted = before.counters.get("json_bad_lines", 0)
    client.send_raw(b"\n   \n")                      # blank lines: ignored, no reply
    for line, needle in BAD_LINES:
        r = client.reply(line)
        assert r["ok"] is False and needle in r["error"], (line[:60], r)
        assert "\n" not in r["error"]
    assert client.reply({"cmd": "status"})["ok"]       # the same connection still works
    time.sleep(0.2)
    after = controller.status()
    assert after.target_seq == before.target_seq        # nothing was acted on
    assert np.allclose(after.theta_cmd, before.theta_cmd)
    assert after.counters["json_bad_lines"] == counted + len(BAD_LINES)


def test_two_clients_at_once(served):
    controller, server, address = served
    a, b = Client(address), Client(address)
    try:
        assert a.reply({"cmd": "subscribe", "rate_hz": 20})["ok"]
        assert b.reply({"cmd": "point", "quat": [0.9962, 0, 0, 0.0872], "id": "b"})["id"] == "b"
        assert a.reply({"cmd": "status", "id": "a"})["id"] == "a"
        assert b.reply({"cmd": "point", "euler": [-15, 0, 0], "seq": "ZYX", "degrees": True})["ok"]
        st = wait_until(controller, reached(controller.target_seq), "the latest target")
        assert np.degrees(st.theta[0]) == pytest.approx(-15.0, abs=0.5)      # the latest target won
        seen = [a.line() for _ in range(3)]                                   # a's pushes kept coming
        assert all(m.get("event") == "status" for m in seen)
        assert server.clients >= 2
    finally:
        a.close()
        b.close()
    deadline = time.monotonic() + TIMEOUT_S
    while server.clients and time.monotonic() < deadline:
        time.sleep(0.02)
    assert server.clients == 0                                                # both left, both forgotten
