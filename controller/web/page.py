"""The browser page of a rig: a viser server on 127.0.0.1 (by default) showing the rig in 3D from
its MJCF model, with the status read-outs beside it; what feeds it (a live controller, a replay,
a recording) and what it steers are the other modules' business.

Why viser: it is a maintained web viewer made for robotics (nested frames, meshes, transform
gizmos, GUI controls and plots) whose three.js client ships inside the Python package, so the page
needs no build step, no CDN and no JavaScript of ours, and its websocket API is plain Python that
any thread may call; it runs in headless Chromium here (software WebGL), which the tests use.

    page = RigPage(cfg, host="127.0.0.1", port=8080, title="camera-gimbal")
    page.show(sample)          # a controller.web.panels.Sample; cheap, call at 20-50 Hz
    print(page.url); page.close()

The page shows whether it is connected (viser's cloud icon in the panel's title turns into a red
spinner and the panel dims when the server goes away) and reconnects by itself when a server
comes back on the same port, rebuilding the scene from the new server's state.
"""
from __future__ import annotations

import logging
import sys
import threading

import numpy as np

from controller.web.draw import RigDrawing
from controller.web.panels import Sample, StatusPanel
from controller.web.scene import RigModel

__all__ = ["RigPage", "parse_address", "check_free", "quiet_server_logs", "WebError", "DEFAULT_HOST", "DEFAULT_PORT"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080


class WebError(ValueError):
    """The page cannot be served as asked (a bad address, a port in use): bad input."""


def parse_address(text: str, default_port: int = DEFAULT_PORT) -> tuple[str, int]:
    """"[HOST:]PORT" (or "HOST:" / "") -> (host, port); the host defaults to 127.0.0.1 (loopback:
    a page that steers a rig is for this machine unless the user names another address).
    WebError naming the text when it is not an address."""
    text = str(text).strip()
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = "", text
    host = host.strip("[]") or DEFAULT_HOST
    if not port_text:
        return host, default_port
    try:
        port = int(port_text)
    except ValueError:
        raise WebError(f"--web {text}: expected [HOST:]PORT, e.g. 8080 or 127.0.0.1:8080") from None
    if not 0 <= port <= 65535:
        raise WebError(f"--web {text}: port {port} is not in 0..65535")
    return host, port


def check_free(host: str, port: int) -> None:
    """WebError naming the address when nothing can listen on host:port (in use, not ours, a host
    that is not one of this machine's); port 0 (any free port) checks the host alone (with a bad
    host and port 0 the page's server retried for ever, the rig already open, deaf to Ctrl-C)."""
    import socket

    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise WebError(f"--web {host}:{port}: cannot listen there ({exc.strerror or exc})") from None


class _OneLine(logging.Handler):
    """A web server's log record as one line on stderr, its exception's type and text without the
    traceback (a client's garbage message printed a traceback of viser's handler for each)."""

    def emit(self, record) -> None:
        try:
            text = record.getMessage().splitlines()[0] if record.getMessage() else record.name
            exc = record.exc_info[1] if record.exc_info else None
            if exc is not None:
                text += f": {type(exc).__name__}: {' '.join(str(exc).split())}"[:300]
            sys.stderr.write(f"web page: {text}\n")
        except Exception:                  # (a log line must never end the server)
            pass


_QUIET = []


def quiet_server_logs() -> None:
    """Once per process: what the page's server (viser, over websockets and asyncio) logs of a
    misbehaving client is one line on stderr, never a traceback; and its console messages (a client
    of another version refused) go to stderr, not into the command's output on stdout."""
    if _QUIET:
        return
    _QUIET.append(True)
    handler = _OneLine(logging.WARNING)
    for name in ("websockets", "asyncio", "viser"):
        log = logging.getLogger(name)
        log.addHandler(handler)
        log.propagate = False
    import rich
    rich.reconfigure(stderr=True)


class RigPage:
    """A running page for the rig `cfg` (a RigConfig). `port` 0 takes a free port (see `port`);
    a port in use is refused (WebError), never silently moved."""

    def __init__(self, cfg, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, title: str | None = None):
        import contextlib
        import sys

        import viser

        self.cfg = cfg
        self.model = RigModel.from_config(cfg)
        check_free(host, port)
        quiet_server_logs()
        with contextlib.redirect_stdout(sys.stderr):      # viser's banner: stdout is the command's output
            self.server = viser.ViserServer(host=host, port=port, label=title or cfg.name, verbose=False)
        self.host, self.port = host, int(self.server.get_port())
        if port and self.port != port:
            self.server.stop()
            raise WebError(f"--web {host}:{port}: the port is in use")
        self.server.scene.set_up_direction("+z")
        self._frame_camera()
        self._lock = threading.Lock()
        self.drawing = RigDrawing(self.server.scene, self.model, boresight=cfg.boresight)
        self.server.gui.add_markdown(f"### {cfg.name}")
        self.panel = StatusPanel(self.server.gui, cfg)
        self.last: Sample | None = None
        self.show(Sample(t=0.0, theta=np.zeros(3)))

    def _frame_camera(self) -> None:
        """Start the view close to the rig: looking at the payload from the front-right, above."""
        pos, _ = self.model.payload_pose(np.zeros(3))
        centre = np.array([0.0, 0.0, pos[2] * 0.85])
        reach = max(0.2, 1.05 * float(pos[2]))
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.position = tuple(centre + reach * np.array([0.8, -0.75, 0.45]))

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def show(self, sample: Sample) -> None:
        """Draw the rig and the read-outs for `sample` (thread-safe; one message batch)."""
        theta = np.asarray(sample.theta, dtype=float)
        if not np.all(np.isfinite(theta)):
            return
        with self._lock, self.server.atomic():
            self.drawing.show(theta, sample.target_q)
            self.panel.show(sample)
            self.last = sample

    @property
    def clients(self) -> int:
        return len(self.server.get_clients())

    def close(self) -> None:
        import contextlib
        import sys

        with contextlib.redirect_stdout(sys.stderr):      # viser's "Server stopped": after the command's last line
            self.server.stop()
