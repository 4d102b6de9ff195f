"""RigController: a live gimbal in Python. Open a rig (real or simulated), give it orientation or
rate targets while it moves, read its status; one background thread owns the bus.

    from controller.live import RigController
    with RigController.open("config/camera_gimbal.toml", port="sim") as gimbal:
        gimbal.point(look_at=(1, 0, -1))                  # returns at once
        gimbal.point(hpr=(30, -20, 0), degrees=True, wait=True, timeout=5)
        gimbal.rate((0, 0, 0.5))                          # payload angular velocity, rad/s, base frame
        s = gimbal.status()                               # t, q, theta, target, error_deg, margin_deg, moving, faults

Targets land in a latest-target slot that the loop (controller.live.loop) plans from the
commanded joint state at its next tick; a call returns as soon as the target is in the slot
(``wait=True`` blocks until the rig has settled). Malformed values raise ValueError here, in the
caller, and never reach the rig; a target outside the limits is clamped by the planner (pointing
first on a rig with a boresight) and said so in ``status().notes`` / ``clamped``. A rate target
expires ``control.command_timeout_s`` (config, default 0.5 s) after its last refresh. A bus or
servo fault stops the rig safely (as controller.stream.Streamer does) and is raised as RigFault from
the next call; ``status()`` never raises and never waits for the tick.

``clock="virtual"`` (simulated rig only) runs the loop only while the caller waits on it
(:meth:`RigController.sleep`, ``wait=True``): simulated time then advances tick by tick as fast as
the CPU allows and the same script gives the same figures every run.
"""
from __future__ import annotations

import math
import os
import threading
import time
from numbers import Integral, Real
from pathlib import Path

from controller.config import RigConfig, load_rig
from controller.dynamixel import BusError
from controller.live.loop import SETTLE_TOLERANCE_DEG, LiveLoop, TargetSlot
from controller.live.status import Counters, Status, StatusHub, Subscription
from controller.live.targets import angular_velocity, orientation
from controller.planner import Planner
from controller.recording import open_recorder
from controller.rig import RigError
from controller.session import EnableError, Session, read_start
from controller.stream import MonotonicClock

__all__ = ["RigController", "RigFault", "SETTLE_WAIT_S"]

SETTLE_WAIT_S = 5.0        # wait=True without a timeout: the plan's duration plus this [s]
FIRST_STATUS_TIMEOUT_S = 10.0
VIRTUAL_STEP_TICKS = 5     # wait=True on the virtual clock checks the status every this many ticks


class RigFault(RigError):
    """The live rig stopped on a fault (bus or servo) after a safe stop; ``reason`` is the one-line
    cause. Every call after the fault raises it (``status()`` reports it instead)."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


class RigController:
    """A live rig; create it with :meth:`open` and close it (or use it as a context manager)."""

    def __init__(self, session: Session, cfg: RigConfig, start_theta, *, clock: str, recorder=None, on_plan=None):
        self.session = session
        self.config = cfg
        self.clock_kind = clock
        self.counters = Counters()
        self._hub = StatusHub()
        self._clock = session.clock if session.clock is not None else MonotonicClock()
        self._slot = TargetSlot(self._clock)
        online = Planner.from_config(cfg).online()
        self._loop = LiveLoop(session.rig, cfg, self._clock, online, self._slot, self._hub,
                              virtual=clock == "virtual", recorder=recorder, on_plan=on_plan,
                              counters=self.counters, start_theta=start_theta)
        self._thread = threading.Thread(target=self._loop.run, name="gimbal-live", daemon=True)
        self._closed = False
        self._close_lock = threading.Lock()
        self._tick_carry = 0.0         # virtual clock: the part of a tick that sleeps asked for, not yet run
        self._thread.start()
        try:
            if clock == "virtual":
                self._loop.advance(1)
            else:
                deadline = time.monotonic() + FIRST_STATUS_TIMEOUT_S
                while self._hub.latest() is None and not self._loop.finished.is_set() and time.monotonic() < deadline:
                    time.sleep(0.002)
        except BaseException:          # Ctrl-C while the loop starts: stop it before open() closes the bus
            self._closed = True
            self._loop.request_close()
            self._thread.join(timeout=30.0)
            raise

    @classmethod
    def open(cls, config, port: str | None = None, clock: str = "wall", record=None, *, on_plan=None) -> "RigController":
        """Open the rig of ``config`` (a path to a rig TOML file, or a RigConfig) on ``port`` (a
        serial device or "sim"; default the config's), read where the joints are, turn torque on
        (the servos hold there) and start ticking at ``control.rate_hz``.

        ``clock``: "wall" (real time) or "virtual" (simulated rig only; see the module docstring).
        ``record``: a .csv or .mcap path for the recording (the columns of controller.recording, as `gimbal
        replay` writes). ``on_plan(t_s, plan)``: called on the loop thread with every plan it
        adopts (its start time [s since open] and the plan), e.g. to check limits.

        Raises ConfigError (bad config), ValueError (bad arguments), SessionError (no simulator),
        OSError (recording), RigError / BusError (servos missing or failing): nothing has moved.
        """
        if isinstance(config, (str, Path)):
            cfg = load_rig(config)
        elif isinstance(config, RigConfig):
            cfg = config
        else:
            raise ValueError(f"RigController.open: config must be a path or a RigConfig, got {type(config).__name__}")
        if port is not None:
            if not isinstance(port, str) or not port.strip():
                raise ValueError(f"RigController.open: port must be a device path or 'sim', got {port!r}")
            cfg = cfg.with_port(port)
        if clock not in ("wall", "virtual"):
            raise ValueError(f"RigController.open: clock must be 'wall' or 'virtual', got {clock!r}")
        if clock == "virtual" and cfg.bus.port != "sim":
            raise ValueError("RigController.open: the virtual clock needs the simulated rig (port 'sim')")
        if on_plan is not None and not callable(on_plan):
            raise ValueError("RigController.open: on_plan must be callable")
        if record is not None and not isinstance(record, (str, os.PathLike)):
            raise ValueError(f"RigController.open: record must be a path (.csv or .mcap), got {type(record).__name__}")
        recorder = open_recorder(record, cfg) if record else None
        session = None
        try:
            session = Session(cfg, clock=clock)
            rig = session.open_rig()
            start = read_start(rig)
            try:
                rig.enable()
            except BusError as exc:
                raise EnableError(f"configuring the servos: {exc}", exc) from None
            return cls(session, session.cfg, start, clock=clock, recorder=recorder, on_plan=on_plan)
        except BaseException:
            if recorder is not None:
                recorder.close()
            if session is not None:
                session.close()
            raise

    # ---- targets -------------------------------------------------------------------------------
    def point(self, quat=None, *, euler=None, seq=None, hpr=None, look_at=None, matrix=None,
              degrees: bool = False, omega=None, wait: bool = False, timeout: float | None = None,
              received_ns: int | None = None) -> Status | int:
        """Hold an orientation given as exactly one of ``quat`` (w, x, y, z, payload -> base),
        ``euler`` with ``seq`` (scipy naming), ``hpr``, ``look_at`` (base-frame direction) or
        ``matrix`` (3, 3); ``degrees`` for euler and hpr. ``omega`` (3,) rad/s, base frame: arrive
        turning at this payload angular velocity (a moving target; default at rest).
        Returns the target's sequence number (``status().target_seq`` reaches it once a goal
        reflects it); ``wait=True`` blocks until the rig has settled (see :meth:`wait`) and returns
        its Status instead. ``received_ns``: when the target arrived (time.monotonic_ns), for
        latency figures. ValueError for a malformed target (nothing moves); RigFault after a fault."""
        q = orientation(quat=quat, euler=euler, seq=seq, hpr=hpr, look_at=look_at, matrix=matrix, degrees=degrees)
        w = None if omega is None else angular_velocity(omega)
        ns = _received_ns(received_ns)
        timeout = _wait_args(wait, timeout, "point")      # (before the target: bad input moves nothing)
        self._check()
        seq_no = self._slot.put("hold", q, w, ns)
        return self._wait_if(wait, seq_no, timeout, "point")

    def rate(self, omega, degrees: bool = False, *, received_ns: int | None = None) -> int:
        """Turn the payload at angular velocity ``omega`` (3,) [rad/s, or deg/s if ``degrees``], in
        the base frame (x forward, y left, z up), as far as the joints allow. Repeat it at least
        every ``control.command_timeout_s`` or the rig stops. Returns the target's sequence number;
        ValueError / RigFault as point."""
        w = angular_velocity(omega, degrees)
        ns = _received_ns(received_ns)
        self._check()
        return self._slot.put("rate", omega=w, received_ns=ns)

    def home(self, *, wait: bool = False, timeout: float | None = None) -> Status | int:
        """Move every joint to 0 (inside its limits) and hold there. Returns as point."""
        timeout = _wait_args(wait, timeout, "home")
        self._check()
        return self._wait_if(wait, self._slot.put("home"), timeout, "home")

    def retract(self, *, wait: bool = False, timeout: float | None = None) -> Status | int:
        """Park at the config's ``control.retract_pose_deg`` (or stop where it is) and turn torque
        off; the next target turns it on again (the servos first hold where they hang). Returns as
        point."""
        timeout = _wait_args(wait, timeout, "retract")
        self._check()
        return self._wait_if(wait, self._slot.put("retract"), timeout, "retract")

    def stop(self, *, wait: bool = False, timeout: float | None = None) -> Status | int:
        """Stop moving (jerk-limited, inside the limits) and hold where it stops. Returns as point."""
        timeout = _wait_args(wait, timeout, "stop")
        self._check()
        return self._wait_if(wait, self._slot.put("stop"), timeout, "stop")

    # ---- status and time -----------------------------------------------------------------------
    def status(self) -> Status:
        """The latest Status (a copy made by the last tick; never waits for the loop, never raises)."""
        latest = self._hub.latest()
        if latest is None:                      # the loop ended before its first tick
            raise RigFault(self._loop.fault or "the control loop did not start")
        return latest

    @property
    def target_seq(self) -> int:
        """The sequence number of the latest target given (1, 2, ...; 0 before the first); a
        Status reflects it once ``status().target_seq`` has reached it."""
        return self._slot_seq()

    @property
    def fault(self) -> str | None:
        """The one-line reason of the fault that stopped the rig, or None."""
        return self._loop.fault

    @property
    def recording_error(self) -> str | None:
        """The one line of a recording that stopped part way (a full disk: the rig went on, the
        file holds the ticks before; controller.recording.TickRecorder.error), or None."""
        return getattr(self._loop.recorder, "error", None)

    @property
    def stopped_safely(self) -> bool:
        """False when a safe stop could not send its goals (the bus took none: the servos keep
        their last goal), True otherwise."""
        return self._loop.stopped_safely

    @property
    def fault_kind(self) -> str:
        """What stopped the rig (see Status.fault_kind), "" while nothing has."""
        return self._loop.fault_kind

    def wait_stopped(self, timeout: float | None = None) -> bool:
        """Block until the control loop has ended (a fault's safe stop done, or closed); True if it
        has within ``timeout`` [s of wall time]."""
        limit = None if timeout is None else min(_seconds(timeout, "wait_stopped: timeout"), threading.TIMEOUT_MAX)
        return self._loop.finished.wait(limit)

    def subscribe(self, maxsize: int = 8) -> Subscription:
        """A bounded queue of every tick's Status (oldest dropped when full: the loop never waits
        for a reader). Close it when done."""
        return self._hub.subscribe(maxsize)

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass on the controller's clock: on the virtual clock the loop runs that
        many ticks (deterministically; what is left of a tick carries over to the next sleep, so many
        short sleeps add up), on the wall clock this sleeps. RigFault if the rig stopped on a fault
        or was closed (before or meanwhile: the sleep then ends at once)."""
        s = _seconds(seconds, "sleep")
        self._check()
        if self.clock_kind == "virtual":
            due = self._tick_carry + s * self._loop.rate_hz
            ticks = math.floor(due + 1e-9)
            self._tick_carry = max(0.0, due - ticks)
            self._loop.advance(ticks)
        else:
            self._loop.finished.wait(min(s, threading.TIMEOUT_MAX))   # a fault or a close ends the loop, and the sleep
        self._check()

    def wait(self, timeout: float | None = None) -> Status:
        """Block until the latest target is reached: its plan has ended, no joint turns faster than
        2 deg/s and (holding an orientation) the attitude error is within 0.5 deg; for retract,
        until torque is off. ``timeout`` [s on the controller's clock] defaults to the plan's
        duration plus SETTLE_WAIT_S. TimeoutError when it is not reached; RigFault on a fault."""
        return self._wait(self._slot_seq(), timeout, "wait")

    # ---- life cycle ----------------------------------------------------------------------------
    def close(self) -> Status | None:
        """Stop safely (decelerate inside the limits; torque off if the config says
        torque_off_on_stop), end the loop, close the recording and the bus. Safe to call twice and
        from any thread (a second caller returns once the first has closed); a close cut short (a
        Ctrl-C while it waits for the safe stop) is finished by the next."""
        self._closed = True
        self._loop.request_close()
        if threading.current_thread() is self._thread:     # from on_plan: the loop ends after this tick
            return self._hub.latest()
        with self._close_lock:
            self._thread.join(timeout=30.0)
            try:
                self.session.close()
            finally:
                self._hub.close_all()
            if not self._thread.is_alive():
                self._loop.release()
        return self._hub.latest()

    def __enter__(self) -> "RigController":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- helpers -------------------------------------------------------------------------------
    def _check(self) -> None:
        if self._loop.fault:
            raise RigFault(self._loop.fault)
        if self._closed or self._loop.finished.is_set():
            raise RigFault("the rig controller is closed")

    def _slot_seq(self) -> int:
        target = self._slot.newer(0)
        return target.seq if target is not None else 0

    def _wait_if(self, wait: bool, seq: int, timeout, what: str):
        return self._wait(seq, timeout, what) if wait else seq

    def _reached(self, st: Status, seq: int) -> bool:
        if st.target_seq < seq:
            return False
        if st.mode == "retract":
            return not st.torque
        if st.moving:
            return False
        return st.mode not in ("hold", "home") or st.error_deg <= SETTLE_TOLERANCE_DEG

    def _wait(self, seq: int, timeout, what: str) -> Status:
        if timeout is not None:
            timeout = _seconds(timeout, f"{what}: timeout")
        start = self._clock.now()
        virtual = self.clock_kind == "virtual"
        while True:
            st = self._hub.latest()
            self._check()                   # closed meanwhile: its final status is a stop, not the target
            if st is not None and self._reached(st, seq):
                return st
            limit = timeout
            if limit is None:
                limit = (self._loop.plan.duration if math.isfinite(self._loop.plan.duration) else 0.0) + SETTLE_WAIT_S
            if self._clock.now() - start >= limit:
                err = f"error {st.error_deg:.2f} deg, " if st is not None else ""
                raise TimeoutError(f"{what}: not reached within {limit:g} s ({err}moving: {bool(st and st.moving)})")
            if virtual:
                self._loop.advance(VIRTUAL_STEP_TICKS)
            else:
                time.sleep(0.005)


def _seconds(value, name: str) -> float:
    """A duration: a finite real number >= 0 (not a bool or a string); ValueError naming `name`."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name}: expected a finite number of seconds >= 0, got {type(value).__name__} {value!r}")
    s = float(value)
    if not (math.isfinite(s) and s >= 0):
        raise ValueError(f"{name}: expected a finite number of seconds >= 0, got {value!r}")
    return s


def _received_ns(value) -> int | None:
    """``received_ns``: None or a time.monotonic_ns() reading (an integer >= 0); ValueError otherwise."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, Real) or not (value >= 0 and (isinstance(value, Integral)
                                                                                   or math.isfinite(value))):
        raise ValueError(f"received_ns: expected a time.monotonic_ns() reading (an integer >= 0), got {value!r}")
    return int(value)


def _wait_args(wait, timeout, what: str) -> float | None:
    """``wait`` (a bool) and ``timeout`` (None or seconds) of a target call, checked before the
    target is given; the timeout as a float."""
    if not isinstance(wait, bool):
        raise ValueError(f"{what}: wait must be true or false, got {wait!r}")
    return None if timeout is None else _seconds(timeout, f"{what}: timeout")
