"""What a misbehaving web client (or a bad --web address) does to a command serving the page:
nothing but a line on stderr. The command's stdout stays its own (a client of another version was
announced there), no traceback reaches stderr (garbage frames printed viser's handler's
tracebacks, and every end of `serve --web` once a page had connected printed an EGL_BAD_ACCESS
one), and a host it cannot listen on is one line, exit 2, also with port 0 (it hung for ever)."""
from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest
import viser
import websockets

ROOT = Path(__file__).resolve().parents[2]
CAMERA = ROOT / "config" / "camera_gimbal.toml"
GIMBAL = str(Path(sys.executable).with_name("gimbal"))      # the installed console script

pytestmark = pytest.mark.slow

# the first message a browser's viser client sends: its camera (the server films for clients that have one)
CAMERA_MESSAGE = {"type": "ViewerCameraMessage", "wxyz": [1, 0, 0, 0], "position": [1, 1, 1], "fov": 1.0,
                  "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640, "look_at": [0, 0, 0],
                  "up_direction": [0, 0, 1]}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("clients") / "move.csv"
    out = subprocess.run([GIMBAL, "--config", str(CAMERA), "--clock", "virtual", "--port", "sim",
                          "--json", "point", "--hpr", "60", "-20", "0", "--record", str(path)],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    return path


async def _misbehave(url: str) -> None:
    """A client of no known version, then ones that send what no viser client sends."""
    ws_url = url.replace("http://", "ws://").rstrip("/")
    async with websockets.connect(ws_url, open_timeout=30) as ws:          # no subprotocol
        try:
            await asyncio.wait_for(ws.recv(), timeout=10)
        except (websockets.ConnectionClosed, asyncio.TimeoutError):
            pass
    for frame in (b"\x00garbage", "a text frame", b"\x81\xa4type\xa3Foo", b"\x80"):
        async with websockets.connect(ws_url, subprotocols=[f"viser-v{viser.__version__}"], open_timeout=30,
                                      max_size=None) as ws:
            await ws.send(frame)
            try:
                await asyncio.wait_for(ws.recv(), timeout=1.0)
            except (websockets.ConnectionClosed, asyncio.TimeoutError):
                pass


def _serve_then_interrupt(argv, misbehave=True):
    proc = subprocess.Popen([GIMBAL, *argv], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines, url = [], None
        while url is None:              # `web URL` (serve), or view's JSON line with its "url"
            line = proc.stdout.readline()
            assert line, proc.stderr.read()
            lines.append(line)
            url = line.split()[1] if line.startswith("web ") else json.loads(line).get("url") if line.startswith("{") else None
        if misbehave:
            asyncio.run(_misbehave(url))
        else:              # one well-behaved client, long enough for payload camera frames (4 Hz), then gone
            async def visit():
                async with websockets.connect(url.replace("http://", "ws://").rstrip("/"), open_timeout=30,
                                              subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
                    await ws.send(msgspec.msgpack.encode(CAMERA_MESSAGE))     # as a browser's page does first
                    loop = asyncio.get_running_loop()
                    end = loop.time() + 3.0
                    while loop.time() < end:
                        try:
                            await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - loop.time()))
                        except asyncio.TimeoutError:
                            break
                    proc.send_signal(signal.SIGINT)              # while it is still connected
                    try:
                        while True:
                            await asyncio.wait_for(ws.recv(), timeout=30)
                    except (websockets.ConnectionClosed, asyncio.TimeoutError):
                        pass
            asyncio.run(visit())
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, "".join(lines) + out, err


def test_garbage_from_web_clients_is_a_line_on_stderr_and_stdout_stays_the_commands(recording):
    code, out, err = _serve_then_interrupt(["--config", str(CAMERA), "--json", "view", str(recording), "--web", "0"])
    assert code == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert "Version mismatch" not in out and "Version mismatch" in err        # said, where it belongs
    lines = out.strip().splitlines()
    assert json.loads(lines[0])["url"].startswith("http://127.0.0.1:")
    assert all(isinstance(json.loads(ln), dict) for ln in lines), out                  # JSON lines only
    assert json.loads(lines[-1])["exit_reason"] == "interrupted"


def test_serve_web_ends_without_a_traceback_once_a_page_has_connected():
    code, out, err = _serve_then_interrupt(["--config", str(CAMERA), "--port", "sim", "--json", "serve",
                                            "--listen", "127.0.0.1:0", "--web", "0"], misbehave=False)
    assert code == 130, err
    assert "Traceback" not in err and "EGL" not in err and "Exception ignored" not in err, err
    assert json.loads(out.strip().splitlines()[-1])["exit_reason"] == "interrupted"


@pytest.mark.parametrize("command", [["view", "REC"], ["--port", "sim", "serve", "--listen", "127.0.0.1:0"]],
                         ids=["view", "serve"])
@pytest.mark.parametrize("host", ["300.1.1.1", "nohost.invalid"])
def test_a_host_it_cannot_listen_on_is_one_line_also_with_port_0(recording, command, host):
    argv = [str(recording) if a == "REC" else a for a in command]
    done = subprocess.run([GIMBAL, "--config", str(CAMERA), "--json", *argv, "--web", f"{host}:0"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert lines[0].startswith(f"gimbal: --web {host}:0: cannot listen there")
    assert json.loads(done.stdout.strip().splitlines()[-1])["exit_reason"] == "bad_input"
