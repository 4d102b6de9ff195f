"""The README's "Live control" section runs as written: the `gimbal serve` command serves its
endpoints (a real JSON client and a real MAVLink client talk to it) and stops on Ctrl-C with 130;
the Python example runs and reaches its target."""
from __future__ import annotations

import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys

import pytest

from controller.live.mavlink_link import DEFAULT_COMPID      # (first: MAVLink 2 for pymavlink's mavutil)
from pymavlink import mavutil

TIMEOUT_S = 60.0


def _section(project_root) -> str:
    text = (project_root / "README.md").read_text()
    return text.split("## Live control", 1)[1].split("\n## ", 1)[0]


def _free(kind) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.slow
def test_the_readme_serve_command_serves_and_stops_on_ctrl_c(project_root, tmp_path):
    block = re.search(r"```sh\n(.*?)```", _section(project_root), re.S).group(1)
    argv = shlex.split(block.strip())
    assert argv[:2] == [".venv/bin/gimbal", "serve"] and "--mavlink" in argv and "--listen" in argv
    # The documented ports, moved to free ones so parallel runs cannot collide; the rest as written.
    udp, tcp = _free(socket.SOCK_DGRAM), _free(socket.SOCK_STREAM)
    argv = [a.replace(":14560", f":{udp}").replace(":8765", f":{tcp}") for a in argv]
    argv = [a.replace("out/serve.csv", str(tmp_path / "serve.csv")) for a in argv]
    argv[0] = os.path.join(os.path.dirname(sys.executable), "gimbal")
    proc = subprocess.Popen(argv, cwd=project_root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, MUJOCO_GL="egl"))
    try:
        lines = [proc.stdout.readline().strip() for _ in range(2)]
        assert lines == [f"mavlink udpin:127.0.0.1:{udp}", f"listen 127.0.0.1:{tcp}"], proc.stderr.read()
        with socket.create_connection(("127.0.0.1", tcp), timeout=TIMEOUT_S) as sock:
            f = sock.makefile("rwb")
            f.write(b'{"cmd": "point", "hpr": [30, -20, 0], "degrees": true}\n{"cmd": "status"}\n')
            f.flush()
            reply = json.loads(f.readline())
            assert reply["ok"] and reply["cmd"] == "point" and reply["target_seq"] >= 1
            assert json.loads(f.readline())["status"]["mode"] == "hold"
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{udp}", source_system=255, source_component=190)
        gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=TIMEOUT_S)
        gcs.close()
        assert hb is not None and hb.get_srcComponent() == DEFAULT_COMPID
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=TIMEOUT_S) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
    assert (tmp_path / "serve.csv").stat().st_size > 0


@pytest.mark.slow
def test_the_readme_python_example_runs(project_root, monkeypatch, capsys):
    code = re.search(r"```python\n(.*?)```", _section(project_root), re.S).group(1)
    assert len(code.strip().splitlines()) == 5
    monkeypatch.chdir(project_root)
    exec(compile(code, "README.md (Live control)", "exec"), {})
    out = capsys.readouterr().out.strip()
    mode, error = re.fullmatch(r"(\w+): ([0-9.]+) deg from the target", out).groups()
    assert mode == "hold" and float(error) <= 0.5
