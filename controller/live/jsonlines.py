"""JSON lines over TCP for a live rig: many clients, one JSON object per line in and out, every
command answered, a bad line answered and never acted on (and never the end of a connection).

Commands (one object per line; "id" is optional on any of them and echoed in the reply):

    {"cmd": "point", "quat": [w, x, y, z]}                       orientation, payload -> base
    {"cmd": "point", "euler": [a, b, c], "seq": "ZYX", "degrees": true}
    {"cmd": "point", "hpr": [h, p, b], "degrees": true}          heading, pitch, bank
    {"cmd": "point", "look_at": [x, y, z]}                       base-frame direction (x fwd, y left, z up)
    {"cmd": "point", "matrix": [[...], [...], [...]]}
    {"cmd": "rate", "omega": [x, y, z], "degrees": true}         payload angular velocity, base frame;
                                                                 repeat within control.command_timeout_s
    {"cmd": "home"}   {"cmd": "stop"}   {"cmd": "retract"}
    {"cmd": "status"}                                            -> {"ok": true, "status": {...}}
    {"cmd": "subscribe", "rate_hz": 20}                          then {"event": "status", "status": {...}}
    {"cmd": "unsubscribe"}                                       lines at rate_hz until the client leaves

Replies: ``{"ok": true, "cmd": ..., ...}`` (a target's reply carries its "target_seq":
the status's "target_seq" reaches it once a goal reflects it) or ``{"ok": false, "error": "<one line naming what was
wrong>"}``. A fault of the rig is pushed to every client as ``{"event": "fault", "error": ...}``.
Angles are radians unless "degrees": true; the status object is controller.live.Status.to_dict().
Blank lines are ignored; a line longer than MAX_LINE_BYTES is refused (and skipped to its end).
Listens on 127.0.0.1:DEFAULT_PORT unless told otherwise.
"""
from __future__ import annotations

import ipaddress
import json
import math
import socket
import socketserver
import threading
import time

from controller.live.controller import RigFault

__all__ = ["JsonLinesServer", "DEFAULT_HOST", "DEFAULT_PORT", "MAX_LINE_BYTES", "COMMANDS", "parse_listen"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
MAX_LINE_BYTES = 65536
DEFAULT_SUBSCRIBE_HZ = 10.0
MIN_SUBSCRIBE_HZ = 0.01  # one status a 100 s: slower is a timer no thread wait can hold
# command -> the keys it accepts (besides "cmd" and "id")
COMMANDS = {
    "point": ("quat", "euler", "seq", "hpr", "look_at", "matrix", "degrees"),
    "rate": ("omega", "degrees"),
    "home": (), "stop": (), "retract": (), "status": (),
    "subscribe": ("rate_hz",), "unsubscribe": (),
}


def parse_listen(text: str) -> tuple[str, int]:
    """"HOST:PORT", ":PORT", "PORT" or "HOST" -> (host, port); ValueError naming what is wrong.
    Missing parts default to DEFAULT_HOST and DEFAULT_PORT; port 0 picks a free port."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError("--listen: expected HOST:PORT, e.g. 127.0.0.1:8765")
    text = text.strip()
    if _digits(text):
        host, port_s = DEFAULT_HOST, text
    elif text.startswith("[") and "]" in text:             # [::1]:8765
        host, _, rest = text[1:].partition("]")
        port_s = rest[1:] if rest.startswith(":") else str(DEFAULT_PORT)
    elif text.count(":") == 1:
        host, port_s = text.split(":")
        host = host or DEFAULT_HOST
    else:
        host, port_s = text, str(DEFAULT_PORT)
        if ":" in host:
            try:
                ipaddress.IPv6Address(host)
            except ValueError:
                raise ValueError(f"--listen {text}: expected HOST:PORT (an IPv6 address goes in brackets: [::1]:8765)") from None
    if not _digits(port_s) or not 0 <= int(port_s) <= 65535:
        raise ValueError(f"--listen {text}: the port must be a number 0..65535, got {port_s!r}")
    return host, int(port_s)


def _digits(text: str) -> bool:
    """True for a non-empty run of ASCII digits (str.isdigit also takes '²', which int() refuses)."""
    return text.isascii() and text.isdigit()


class _Connection:
    """One client: answers its lines on the handler thread; a subscription pushes status lines
    from a thread of its own (one write lock keeps lines whole)."""

    def __init__(self, server: "JsonLinesServer", sock: socket.socket, rfile, wfile):
        self.server, self.sock, self.rfile, self.wfile = server, sock, rfile, wfile
        self.write_lock = threading.Lock()
        self.open = True
        self.sub = None
        self.sub_thread = None
        self.sub_period = 0.0
        self._sub_stop = threading.Event()

    def send(self, obj: dict) -> bool:
        try:
            text = json.dumps(obj, allow_nan=False)
        except (TypeError, ValueError) as exc:       # a defect must not end the connection: say so
            self.server.controller.counters.add("json_internal_errors")
            text = json.dumps({"ok": False, "error": f"internal error: the reply is not JSON ({exc})"})
        data = (text + "\n").encode()
        with self.write_lock:
            if not self.open:
                return False
            try:
                self.wfile.write(data)
                self.wfile.flush()
                return True
            except OSError:
                self.open = False
                return False

    def serve(self) -> None:
        while self.open:
            try:
                raw = self.rfile.readline(MAX_LINE_BYTES + 1)
            except OSError:
                break
            if not raw:
                break
            received_ns = time.monotonic_ns()
            if len(raw) > MAX_LINE_BYTES and not raw.endswith(b"\n"):
                self._skip_to_end_of_line()
                self.server.controller.counters.add("json_bad_lines")
                self.send({"ok": False, "error": f"line longer than {MAX_LINE_BYTES} bytes; ignored"})
                continue
            reply = self.server.answer(raw, received_ns, self)
            if reply is not None:
                self.send(reply)
        self.close()

    def _skip_to_end_of_line(self) -> None:
        while True:
            chunk = self.rfile.readline(MAX_LINE_BYTES)
            if not chunk or chunk.endswith(b"\n"):
                return

    def subscribe(self, rate_hz: float) -> None:
        self.unsubscribe()
        self.sub = self.server.controller.subscribe(maxsize=1)
        self.sub_period = 1.0 / rate_hz
        self._sub_stop = threading.Event()
        self.sub_thread = threading.Thread(target=self._push, args=(self.sub, self._sub_stop), daemon=True,
                                           name="gimbal-json-subscribe")
        self.sub_thread.start()

    def unsubscribe(self) -> None:
        if self.sub is not None:
            self._sub_stop.set()
            self.sub.close()
            self.sub = None

    def _push(self, sub, stop: threading.Event) -> None:
        next_t = time.monotonic()
        while self.open and not stop.is_set():
            st = sub.latest(timeout=max(self.sub_period, 0.05))
            if st is None:
                if sub.closed:
                    return
                continue
            if stop.is_set() or not self.send({"event": "status", "status": st.to_dict()}):
                return
            next_t += self.sub_period
            delay = next_t - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            else:
                next_t = time.monotonic()

    def close(self) -> None:
        self.unsubscribe()
        with self.write_lock:
            self.open = False
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.server.forget(self)


class _Handler(socketserver.StreamRequestHandler):
    def handle(self) -> None:
        conn = _Connection(self.server.owner, self.connection, self.rfile, self.wfile)
        self.server.owner.remember(conn)
        conn.serve()


class _TCPServer(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True


class JsonLinesServer:
    """The JSON-lines server of ``controller`` (a RigController) on ``host``:``port`` (TCP).
    :meth:`bind` takes the address (port 0 picks a free one) and returns (host, port) as bound, so a
    bad address fails before the rig is opened; :meth:`start` serves on a background thread (binding
    first if needed; ``controller`` may be given there); :meth:`close` drops every client and stops."""

    def __init__(self, controller=None, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT):
        self.controller = controller
        self.host, self.port = host, int(port)
        self._server: _TCPServer | None = None
        self._thread: threading.Thread | None = None
        self._conns: set[_Connection] = set()
        self._lock = threading.Lock()

    def bind(self) -> tuple[str, int]:
        """Listen on the address; OSError naming it when it cannot be bound."""
        if self._server is None:
            try:
                server = _TCPServer((self.host, self.port), _Handler)
            except (OSError, OverflowError) as exc:
                reason = getattr(exc, "strerror", None) or exc
                raise OSError(f"--listen {self.host}:{self.port}: cannot listen ({reason})") from None
            server.owner = self
            self._server = server
            self.host, self.port = server.server_address[:2]
        return self.host, self.port

    def start(self, controller=None) -> tuple[str, int]:
        """Serve (binding first if needed); returns (host, port)."""
        if controller is not None:
            self.controller = controller
        if self.controller is None:
            raise ValueError("JsonLinesServer.start: no controller to serve")
        self.bind()
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.1},
                                        daemon=True, name="gimbal-json-server")
        self._thread.start()
        return self.host, self.port

    @property
    def clients(self) -> int:
        with self._lock:
            return len(self._conns)

    def remember(self, conn: _Connection) -> None:
        with self._lock:
            self._conns.add(conn)

    def forget(self, conn: _Connection) -> None:
        with self._lock:
            self._conns.discard(conn)

    def broadcast(self, obj: dict) -> None:
        """Send one object to every client (e.g. {"event": "fault", "error": ...})."""
        with self._lock:
            conns = list(self._conns)
        for c in conns:
            c.send(obj)

    def close(self) -> None:
        if self._server is not None:
            if self._thread is not None:
                self._server.shutdown()
            self._server.server_close()
            self._server = None
        with self._lock:
            conns = list(self._conns)
        for c in conns:
            c.close()

    # ---- one line --------------------------------------------------------------------------------
    def answer(self, raw: bytes, received_ns: int, conn: _Connection) -> dict | None:
        """The reply to one line (None for a blank line). Never raises."""
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            return self._bad(f"line is not UTF-8 text (byte {exc.start})")
        if not text.strip():
            return None
        try:
            msg = json.loads(text)
        except (ValueError, RecursionError) as exc:     # ValueError also: an integer too long to read
            if isinstance(exc, json.JSONDecodeError):
                reason = f"{exc.msg} at column {exc.colno}"
            else:
                reason = "nested too deeply" if isinstance(exc, RecursionError) else str(exc).split(";")[0]
            return self._bad(f"not JSON ({reason})")
        if not isinstance(msg, dict):
            return self._bad(f"expected a JSON object, got {type(msg).__name__}")
        ident = msg.get("id")
        if ident is not None and (not isinstance(ident, (str, int, float, bool)) or
                                  isinstance(ident, float) and not math.isfinite(ident)):
            return self._bad("id: expected a string or a finite number")
        cmd = msg.get("cmd")
        if not isinstance(cmd, str) or cmd not in COMMANDS:
            known = ", ".join(COMMANDS)
            what = "missing \"cmd\"" if cmd is None else f"unknown cmd {cmd!r}"
            return self._bad(f"{what} (one of {known})", ident)
        unknown = sorted(set(msg) - {"cmd", "id"} - set(COMMANDS[cmd]))
        if unknown:
            allowed = ", ".join(COMMANDS[cmd]) or "none"
            return self._bad(f"{cmd}: unknown key {unknown[0]!r} (allowed: {allowed})", ident, cmd)
        try:
            result = self._run(cmd, msg, received_ns, conn)
        except ValueError as exc:
            return self._bad(f"{cmd}: {exc}" if not str(exc).startswith(cmd) else str(exc), ident, cmd)
        except RigFault as exc:
            return _reply(False, ident, cmd, error=f"rig fault: {exc.reason}")
        except Exception as exc:            # a defect must not end the connection: say so, serve on
            self.controller.counters.add("json_internal_errors")
            return _reply(False, ident, cmd, error=f"internal error: {type(exc).__name__}: {exc}")
        return _reply(True, ident, cmd, **result)

    def _bad(self, error: str, ident=None, cmd=None) -> dict:
        self.controller.counters.add("json_bad_lines")
        return _reply(False, ident, cmd, error=" ".join(error.split()))

    def _run(self, cmd: str, msg: dict, received_ns: int, conn: _Connection) -> dict:
        c = self.controller
        degrees = msg.get("degrees", False)
        if cmd == "point":
            forms = {k: msg[k] for k in ("quat", "euler", "hpr", "look_at", "matrix") if k in msg}
            return {"target_seq": c.point(**forms, seq=msg.get("seq"), degrees=degrees, received_ns=received_ns)}
        if cmd == "rate":
            if "omega" not in msg:
                raise ValueError("needs omega [x, y, z]")
            return {"target_seq": c.rate(msg["omega"], degrees=degrees, received_ns=received_ns)}
        if cmd in ("home", "stop", "retract"):
            return {"target_seq": getattr(c, cmd)()}
        if cmd == "status":
            return {"status": c.status().to_dict()}
        if cmd == "subscribe":
            rate = msg.get("rate_hz", DEFAULT_SUBSCRIBE_HZ)
            top = float(c.config.rate_hz)
            if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not MIN_SUBSCRIBE_HZ <= rate <= top:
                raise ValueError(f"rate_hz must be a number in [{MIN_SUBSCRIBE_HZ:g}, {top:g}] (the control rate), "
                                 f"got {rate!r}")
            conn.subscribe(float(rate))
            return {"rate_hz": float(rate)}
        conn.unsubscribe()
        return {}


def _reply(ok: bool, ident, cmd, **fields) -> dict:
    out = {"ok": ok}
    if cmd is not None:
        out["cmd"] = cmd
    if ident is not None:
        out["id"] = ident
    out.update(fields)
    return out
