"""What a live rig reports: the Status snapshot each tick publishes (an immutable copy, so readers
never hold up the tick), its JSON form, and the per-subscriber bounded queues that carry it to the
JSON-lines clients, the MAVLink status and any other viewer.

Angles inside Status are radians and unit quaternions (w, x, y, z), payload -> base, except the
fields whose name says degrees; :meth:`Status.to_dict` gives degrees for people and scripts.
"""
from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field
from numbers import Integral

import numpy as np

__all__ = ["Status", "Subscription", "StatusHub", "Counters", "MODES", "ARRAY_FIELDS"]

# What the rig is doing: holding an orientation, following a rate, moving home, retracted or on its
# way there, stopped on request, or stopped by a fault (see controller.live.controller).
MODES = ("hold", "rate", "home", "retract", "stopped", "fault")
# The Status fields that are arrays (read-only copies, see Status).
ARRAY_FIELDS = ("q", "theta", "theta_cmd", "omega", "target", "requested", "rate")


@dataclass(frozen=True)
class Status:
    """One tick of a live rig.

    t: s since the controller opened (its clock: wall or virtual); mode: one of MODES;
    q (4,): measured attitude; theta (3,): measured joints [rad]; theta_cmd (3,): commanded joints
    [rad]; omega (3,): measured payload angular velocity [rad/s, base frame];
    target (4,) or None: the orientation being held (after clamping into the limits);
    requested (4,) or None: the orientation asked for; rate (3,) or None: the rate target [rad/s];
    error_deg: measured attitude vs target (NaN without an orientation target);
    pointing_error_deg: the boresight's error (NaN without boresight or target);
    margin_deg: singularity margin of the measured joints; moving: a plan is still running or a
    joint still turns; clamped: the target was outside what the limits allow; notes: one-line
    reasons (clamping, expiry); at_limit (3,) bool: a joint held at a position limit by a clamped
    target, or by a rate target turning it into that limit; hardware_errors: per joint, the servo's hardware error names; faults: one-line fault
    reasons (a fault ends the control); torque: torque is on; counters: bad or ignored messages
    per kind ({"json_bad_lines": 2, ...}); ticks / late_ticks / skipped_ticks of the loop;
    target_seq: the last target reflected in a goal (1, 2, ...; 0 before the first) and
    target_latency_s: from that target's arrival to its first goal write (monotonic clock);
    fault_kind: what stopped the rig (controller.stream.EXIT_REASONS' "servo_error", "timeout",
    "bus_error", "port_lost", or "internal"; "" if nothing did).
    Its arrays (ARRAY_FIELDS) are read-only copies: one snapshot is shared by every reader.
    """

    t: float
    mode: str
    q: np.ndarray
    theta: np.ndarray
    theta_cmd: np.ndarray
    omega: np.ndarray
    target: np.ndarray | None
    requested: np.ndarray | None
    rate: np.ndarray | None
    error_deg: float
    pointing_error_deg: float
    margin_deg: float
    moving: bool
    clamped: bool
    notes: tuple[str, ...]
    at_limit: tuple[bool, bool, bool]
    hardware_errors: tuple[tuple[str, ...], ...]
    faults: tuple[str, ...]
    torque: bool
    counters: dict = field(default_factory=dict)
    ticks: int = 0
    late_ticks: int = 0
    skipped_ticks: int = 0
    target_seq: int = 0
    target_latency_s: float = math.nan
    fault_kind: str = ""

    def __post_init__(self):
        # Read-only copies: a snapshot is shared by every reader, and must not share its arrays with
        # the loop (the held target, the rate): a reader changing one in place changes neither.
        for name in ARRAY_FIELDS:
            v = getattr(self, name)
            if v is not None:
                a = np.array(v, dtype=float)
                a.flags.writeable = False
                object.__setattr__(self, name, a)

    def to_dict(self) -> dict:
        """JSON-ready: quaternions as lists, joint angles and rates in degrees, NaN as null."""
        def vec(v, deg=False):
            if v is None:
                return None
            with np.errstate(over="ignore"):         # a rate past the largest float in degrees: null
                a = np.degrees(v) if deg else np.asarray(v)
            return [_num(x) for x in a.tolist()]
        return {
            "t": round(self.t, 6), "mode": self.mode, "q": vec(self.q), "theta_deg": vec(self.theta, True),
            "theta_cmd_deg": vec(self.theta_cmd, True), "omega_dps": vec(self.omega, True),
            "target": vec(self.target), "requested": vec(self.requested), "rate_dps": vec(self.rate, True),
            "error_deg": _num(self.error_deg), "pointing_error_deg": _num(self.pointing_error_deg),
            "margin_deg": _num(self.margin_deg), "moving": self.moving, "clamped": self.clamped,
            "notes": list(self.notes), "at_limit": list(self.at_limit), "fault_kind": self.fault_kind,
            "hardware_errors": [list(e) for e in self.hardware_errors], "faults": list(self.faults),
            "torque": self.torque, "counters": dict(self.counters), "ticks": self.ticks,
            "late_ticks": self.late_ticks, "skipped_ticks": self.skipped_ticks, "target_seq": self.target_seq,
        }


def _num(x):
    x = float(x)
    return None if not math.isfinite(x) else round(x, 9)


class Subscription:
    """A bounded queue of Status snapshots for one reader: the tick never waits for it (when full,
    the oldest snapshot is dropped and counted in ``dropped``). ``get(timeout)`` returns the next
    one, or None on timeout or once closed."""

    def __init__(self, hub: "StatusHub", maxsize: int):
        self._hub = hub
        self._items: deque = deque(maxlen=maxsize)
        self._cond = threading.Condition()
        self.closed = False
        self.dropped = 0

    def put(self, status: Status) -> None:
        with self._cond:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(status)
            self._cond.notify()

    def get(self, timeout: float | None = None) -> Status | None:
        with self._cond:
            if not self._items and not self.closed:
                self._cond.wait(timeout)
            return self._items.popleft() if self._items else None

    def latest(self, timeout: float | None = None) -> Status | None:
        """The newest snapshot, dropping older ones (waits up to `timeout` s if none)."""
        with self._cond:
            if not self._items and not self.closed:
                self._cond.wait(timeout)
            if not self._items:
                return None
            last = self._items[-1]
            self._items.clear()
            return last

    def close(self) -> None:
        """Stop receiving (a waiting ``get`` returns None)."""
        self._hub.remove(self)
        self.end()

    def end(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def __enter__(self) -> "Subscription":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class StatusHub:
    """The latest Status and its subscribers. ``publish`` (the tick) stores and fans out copies;
    ``latest()`` and subscribers read them from any thread."""

    def __init__(self):
        self._lock = threading.Lock()
        self._latest: Status | None = None
        self._subs: list[Subscription] = []
        self._closed = False

    def publish(self, status: Status) -> None:
        with self._lock:
            self._latest = status
            subs = list(self._subs)
        for s in subs:
            s.put(status)

    def latest(self) -> Status | None:
        with self._lock:
            return self._latest

    def subscribe(self, maxsize: int = 8) -> Subscription:
        """A new Subscription holding the latest Status; once the hub is closed (the rig controller
        closed), one that is already ended: it gives the final Status, then None (never waits)."""
        if isinstance(maxsize, bool) or not (isinstance(maxsize, Integral) and maxsize >= 1):
            raise ValueError(f"subscribe: maxsize must be a positive integer, got {maxsize!r}")
        sub = Subscription(self, int(maxsize))
        with self._lock:
            closed = self._closed
            if not closed:
                self._subs.append(sub)
            latest = self._latest
        if latest is not None:
            sub.put(latest)
        if closed:
            sub.end()
        return sub

    def remove(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def close_all(self) -> None:
        """End every subscription, and every one made from now on."""
        with self._lock:
            self._closed = True
            subs, self._subs = list(self._subs), []
        for s in subs:
            s.end()


class Counters:
    """Thread-safe counts of bad or ignored messages by kind ("json_bad_lines", "mavlink_bad_data",
    ...), shown in every Status."""

    def __init__(self):
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + n

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)
