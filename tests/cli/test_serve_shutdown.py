"""Ctrl-C ends `gimbal serve` by stopping the rig and every command source first: a page whose
client does not answer keeps the web server closing for seconds, and meanwhile the rig went on
taking (and following) JSON-lines commands; now none is taken after the signal, and the command
ends in its one line (exit 130), with nothing else on stderr but that client's rejection."""
from __future__ import annotations

import base64
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

GIMBAL = str(Path(sys.executable).with_name("gimbal"))
CAMERA = str(Path(__file__).resolve().parents[2] / "config" / "camera_gimbal.toml")
REFRESH_S = 0.05          # how often the program below refreshes its rate


def _half_open_websocket(port: int) -> socket.socket:
    """A client that asks for a websocket and then never answers (a frozen or vanished peer)."""
    ws = socket.create_connection(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    ws.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    return ws


def test_ctrl_c_stops_the_rig_and_its_command_sources_before_the_page_closes(tmp_path):
    proc = subprocess.Popen([GIMBAL, "--config", CAMERA, "--port", "sim", "--clock", "wall", "serve",
                             "--listen", "127.0.0.1:0", "--web", "0", "--record", str(tmp_path / "serve.csv")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    ws = conn = None
    try:
        web = listen = None
        while web is None or listen is None:
            line = proc.stdout.readline()
            assert line, proc.stderr.read()
            if m := re.match(r"web http://127\.0\.0\.1:(\d+)/", line):
                web = int(m.group(1))
            if m := re.match(r"listen 127\.0\.0\.1:(\d+)", line):
                listen = int(m.group(1))
        ws = _half_open_websocket(web)
        conn = socket.create_connection(("127.0.0.1", listen))
        lines = conn.makefile("rw")
        signalled = threading.Event()
        taken_after = []

        def refresh():                          # a program turning the rig, refreshing its rate
            try:
                while True:
                    lines.write(json.dumps({"cmd": "rate", "omega": [0, 0, 20], "degrees": True}) + "\n")
                    lines.flush()
                    reply = lines.readline()
                    if not reply:
                        return
                    if json.loads(reply).get("ok") and signalled.is_set():
                        taken_after.append(reply)
                    time.sleep(REFRESH_S)
            except OSError:
                return

        refresher = threading.Thread(target=refresh, daemon=True)
        refresher.start()
        assert not signalled.wait(1.5)                       # turning for a while
        os.kill(proc.pid, signal.SIGINT)
        signalled.set()
        out, err = proc.communicate(timeout=120)
        refresher.join(timeout=30)
    finally:
        for s in (ws, conn):
            if s is not None:
                s.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    # (the page's close takes about 6 s here: every refresh of those seconds was taken, 100 or so;
    # now those that came before the command saw its signal, within a tick or two of its loop)
    assert len(taken_after) < 30, f"{len(taken_after)} rate commands were taken after Ctrl-C"
    lines_err = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert lines_err[-1] == "gimbal: stopped by Ctrl-C; stopped safely", err
    assert "Traceback" not in err and "leaked" not in err, err
