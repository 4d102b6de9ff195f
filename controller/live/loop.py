"""The live control loop: the one thread that owns the bus, ticking at the control rate, planning
each new target from the commanded joint state, sending goals, reading feedback, recording and
publishing the rig's Status, and stopping safely on a fault or on close.

Timing follows controller.stream: tick k belongs to the slot t0 + k / rate_hz on the controller's
clock (never t_prev + period); a tick whose whole slot passed is skipped, not sent in a burst. The
goal of tick k is the plan at t_k + lead (half a period: it is held until the next tick) plus the
servos' velocity lead, and the commanded state of tick k is the plan at t_k; a new plan starts at
a slot from the commanded state there (position, velocity, acceleration), so motion stays
continuous whatever arrives. On the wall clock a target that arrives between ticks is planned at
once for the next slot and that slot's goal is sent at once (and again at the slot), so the servos
start on it without waiting for the tick. On the virtual clock the loop runs
only the ticks it is granted (:meth:`LiveLoop.advance`), so a script's targets land on the same
ticks every run (deterministic figures).

Targets come through a :class:`TargetSlot`: the latest one wins (a slot, never a queue).
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from controller.dynamixel import BusError
from controller.live.status import Status
from controller.live.streaming import TargetStream
from controller.planner.online import JointState
from controller.rotation import angle_between, quat_from_rotvec, quat_multiply
from controller.stream import LATE_FRACTION, STOP_MAX_BUS_FAILURES, exit_reason_of

__all__ = ["LiveLoop", "TargetSlot", "Target", "rotate", "payload_rate", "TARGET_KINDS",
           "SETTLE_TOLERANCE_DEG", "SETTLE_SPEED_DPS", "AT_LIMIT_TOLERANCE_RAD", "RETRACT_SETTLE_S", "INTERCEPT_LEAD_S"]

TARGET_KINDS = ("hold", "rate", "home", "retract", "stop")
SETTLE_TOLERANCE_DEG = 0.5       # a hold target is reached when the measured attitude is this close
SETTLE_SPEED_DPS = 2.0           # ... and no joint turns faster than this [deg/s]
AT_LIMIT_TOLERANCE_RAD = math.radians(0.5)   # a joint this close to a stop is "at the limit"
RETRACT_SETTLE_S = 0.3           # retract waits this long at its pose before torque off [s]
SPIN_S = 0.0003                  # the last this much before a slot is spun, not slept (wake-up precision)
INTERCEPT_LEAD_S = 0.03          # a moving target is met at most this far ahead of where it was given
SAME_TARGET_RAD = 1e-9           # a repeated target this close to the held one is a refresh, not a move


@dataclass(frozen=True)
class Target:
    """One target in the slot: kind (TARGET_KINDS); q (4,) for "hold"; omega (3,) rad/s base frame
    (the rate of "rate", the arrival rate of "hold"); seq (1, 2, ...); received_ns (monotonic ns
    of its arrival, for latency figures); received_t (controller clock s, for rate expiry)."""

    kind: str
    q: np.ndarray | None
    omega: np.ndarray | None
    seq: int
    received_ns: int
    received_t: float


class TargetSlot:
    """The latest target: ``put`` replaces it (and wakes the loop), ``newer(seq)`` returns it if it
    is newer than ``seq``. Thread-safe; never grows."""

    def __init__(self, clock):
        self._clock = clock
        self._lock = threading.Lock()
        self._target: Target | None = None
        self._seq = 0
        self.wake = threading.Event()

    def put(self, kind: str, q=None, omega=None, received_ns: int | None = None) -> int:
        if kind not in TARGET_KINDS:
            raise ValueError(f"target kind must be one of {TARGET_KINDS}, got {kind!r}")
        ns = time.monotonic_ns() if received_ns is None else int(received_ns)
        with self._lock:
            self._seq += 1
            self._target = Target(kind, q, omega, self._seq, ns, self._clock.now())
            seq = self._seq
        self.wake.set()
        return seq

    def newer(self, seq: int) -> Target | None:
        with self._lock:
            t = self._target
        return t if t is not None and t.seq > seq else None


def rotate(q, v) -> np.ndarray:
    """The vector v (3,) turned by the unit quaternion q (4,) (one orientation: cheaper per tick
    than the vectorised controller.rotation.quat_apply)."""
    w, u = float(q[0]), np.asarray(q[1:], dtype=float)
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def payload_rate(axes, theta, theta_dot) -> np.ndarray:
    """The payload's angular velocity (3,) [rad/s, base frame] of joint rates theta_dot at theta:
    J(theta) theta_dot, with J's columns the current joint axes (controller.kinematics), per tick."""
    a1, a2, a3 = axes
    half1, half2 = 0.5 * float(theta[0]), 0.5 * float(theta[1])
    q1 = np.concatenate(([math.cos(half1)], math.sin(half1) * a1))
    q2 = np.concatenate(([math.cos(half2)], math.sin(half2) * a2))
    axis2 = rotate(q1, a2)
    axis3 = rotate(q1, rotate(q2, a3))
    return theta_dot[0] * a1 + theta_dot[1] * axis2 + theta_dot[2] * axis3


class LiveLoop:
    """The tick loop of a RigController (see the module docstring). Built by RigController, which
    starts :meth:`run` on its own thread; everything here runs on that thread except
    :meth:`advance`, :meth:`request_close` and :meth:`wait_ticks`, which other threads call."""

    def __init__(self, rig, cfg, clock, online, slot: TargetSlot, hub, *, virtual: bool, recorder=None,
                 on_plan=None, counters=None, start_theta=None):
        self.rig, self.cfg, self.clock, self.online, self.slot, self.hub = rig, cfg, clock, online, slot, hub
        self.gimbal, self.limits = cfg.gimbal, cfg.limits
        self.rate_hz = float(cfg.rate_hz)
        self.period = 1.0 / self.rate_hz
        self.lead_s = 0.5 * self.period
        self.feedforward_s = np.asarray(getattr(rig, "velocity_lead_s", np.zeros(3)), dtype=float)
        self.boresight = cfg.boresight
        self.virtual = virtual
        self.recorder = recorder
        self.on_plan = on_plan
        self.counters = counters
        self.fault: str | None = None
        self.fault_kind = ""
        self.stopped_safely = True        # False once a safe stop could not send its goals
        self.finished = threading.Event()
        self.k = 0
        self.ticks = self.late_ticks = self.skipped_ticks = 0
        self._gate = threading.Condition()
        self._allowed_k = 0 if virtual else math.inf
        self._closing = False
        theta0 = np.clip(np.asarray(start_theta, dtype=float), self.limits.low, self.limits.high)
        self._t0 = clock.now()
        self.mode = "hold"
        self.requested = None
        self._hold_omega = None          # the arrival rate a hold target came with (None: at rest)
        self._hold_estimated = False     # ... or the rate estimated from a stream of targets
        self._hold_expires = math.inf    # a moving hold target comes to rest after this [s]
        self._moving_target = None       # (q, omega, t) of a moving hold target: where it is at t
        self._stream = TargetStream()
        self.rate = None
        self._rate_t = 0.0
        self.notes: tuple[str, ...] = ()
        self.torque_on = True
        self._retract_end: float | None = None
        self._seen_seq = 0
        self._pending: tuple[int, int] | None = None     # (seq, received_ns) not yet in a goal
        self.target_seq = 0
        self.target_latency_s = math.nan
        self._set_plan(online.to_joints(JointState(theta0, np.zeros(3), np.zeros(3)), theta0), self._t0)
        self.last_status: Status | None = None

    # ---- other threads -----------------------------------------------------------------------
    def advance(self, ticks: int) -> None:
        """Virtual clock: let the loop run `ticks` more ticks and wait until it has."""
        with self._gate:
            self._allowed_k = max(self._allowed_k, self.k) + int(ticks)
            target = self._allowed_k
            self._gate.notify_all()
            while self.k < target and not self.finished.is_set():
                self._gate.wait(0.5)

    def release(self) -> None:
        """Once the thread has ended: let go of the planner and its last plan (their ruckig objects),
        which a library thread still holding this loop (a web server waiting on a client that does
        not answer) would keep to Python's last steps, where nanobind prints them as leaks."""
        self.online = self.plan = None

    def request_close(self) -> None:
        with self._gate:
            self._closing = True
            self._allowed_k = math.inf
            self._gate.notify_all()
        self.slot.wake.set()

    # ---- the thread ----------------------------------------------------------------------------
    def run(self) -> None:
        """Tick until closed or a fault; then stop safely. Never raises."""
        try:
            self._loop()
        except Exception as exc:          # a defect must still stop the rig safely, in one line
            try:
                self._fault(f"internal error in the control loop: {type(exc).__name__}: {exc}", self.k, "internal")
            except Exception:
                self.fault = self.fault or f"internal error in the control loop: {type(exc).__name__}: {exc}"
        finally:
            if self.recorder is not None:
                self.recorder.close()
            self.finished.set()
            self.hub.close_all()          # no status comes after the last: every subscription ends with it
            with self._gate:
                self._gate.notify_all()

    def _loop(self) -> None:
        t0 = self._t0
        while True:
            with self._gate:
                while self.k >= self._allowed_k and not self._closing:
                    self._gate.wait()
                closing = self._closing
            if closing:
                self._stop_and_hold(self.k, "stopped")
                return
            slot_t = t0 + self.k * self.period
            self._wait_for(slot_t)
            behind = self.clock.now() - slot_t
            if behind >= self.period and not self.virtual:
                skip = int(math.floor(behind / self.period))
                self.skipped_ticks += skip
                self.k += skip
                slot_t = t0 + self.k * self.period
                behind -= skip * self.period
            late = behind > LATE_FRACTION * self.period
            if not self._tick(slot_t, late):
                return
            with self._gate:
                self.k += 1
                self._gate.notify_all()

    def _wait_for(self, slot_t: float) -> None:
        """Until the slot; on the wall clock, plan any target that arrives meanwhile for this slot."""
        if self.virtual:
            self.clock.sleep_until(slot_t)
            return
        while True:
            if self.slot.newer(self._seen_seq) is not None:
                self._adopt(slot_t)
                self._write_ahead(slot_t)
            remaining = slot_t - self.clock.now()
            if remaining <= 0.0:
                return
            if remaining > SPIN_S:
                self.slot.wake.wait(remaining - SPIN_S)
                self.slot.wake.clear()

    # ---- one tick ------------------------------------------------------------------------------
    def _tick(self, ts: float, late: bool) -> bool:
        """One slot: adopt, sample, write, read, record, publish. False after a fault."""
        self._adopt(ts)
        state = self._state(ts)
        if self.mode == "rate" and self.plan_t0 != ts:      # (not just planned for this slot)
            state = self._follow_rate(ts, state)
        elif self.mode == "hold" and ts > self._hold_expires:
            state = self._end_moving_hold(ts, state)
        if self._retract_end is not None and self.torque_on and ts >= self._retract_end:
            if not self._torque_off():
                return False
        if self.torque_on:
            goal = self._goal(ts)
            try:
                self.rig.move(goal)
            except BusError as exc:
                self._fault(str(exc), self.k, exit_reason_of(exc))
                return False
            self._reflected()
        try:
            fb = self.rig.read()
        except BusError as exc:
            self._fault(str(exc), self.k, exit_reason_of(exc))
            return False
        self.ticks += 1
        self.late_ticks += int(late)
        self._report(ts, self.mode, state.theta, fb, late)
        return True

    def _write_ahead(self, slot_t: float) -> None:
        """A target planned between ticks (wall clock): send the coming slot's goal now, so the
        servos start on it up to a tick sooner (the slot sends the same goal again). A failed
        write is left to the slot's own write, which stops safely if the bus is gone."""
        if self._pending is None or not self.torque_on:
            return
        try:
            self.rig.move(self._goal(slot_t))
        except BusError:
            return
        self._reflected()

    def _reflected(self) -> None:
        """A goal reflecting the pending target went out: its sequence number and latency."""
        if self._pending is not None:
            seq, ns = self._pending
            self.target_seq, self.target_latency_s = max(self.target_seq, seq), (time.monotonic_ns() - ns) * 1e-9
            self._pending = None

    def _state(self, ts: float) -> JointState:
        th, thd, thdd = self.plan.sample(ts - self.plan_t0)
        return JointState(np.asarray(th, dtype=float), np.asarray(thd, dtype=float), np.asarray(thdd, dtype=float))

    def _goal(self, ts: float) -> np.ndarray:
        th, thd, _ = self.plan.sample(ts + self.lead_s - self.plan_t0)
        return np.clip(th + self.feedforward_s * thd, self.limits.low, self.limits.high)

    def _set_plan(self, plan, ts: float) -> None:
        self.plan, self.plan_t0 = plan, ts
        if self.on_plan is not None:
            self.on_plan(ts - self._t0, plan)

    # ---- targets -------------------------------------------------------------------------------
    def _adopt(self, ts: float) -> None:
        """Take the slot's target if it is new, and plan it from the commanded state at ts."""
        target = self.slot.newer(self._seen_seq)
        if target is None:
            return
        self._seen_seq = target.seq
        if target.kind == "rate":
            self._rate_t = target.received_t
        omega, expires, estimated = target.omega, math.inf, False
        if target.kind == "hold" and target.omega is None:
            omega, expires = self._stream.update(target.q, target.received_t)
            estimated = omega is not None
        elif target.kind == "hold":
            self._stream.reset()
            expires = target.received_t + self.cfg.command_timeout_s
        else:
            self._stream.reset()
        if self._is_refresh(target, estimated) or (not self.torque_on and target.kind in ("retract", "stop")):
            if self._pending is not None:   # in force already (or limp: nothing to stop)
                self._pending = (target.seq, self._pending[1])
            else:
                self.target_seq = target.seq
            return
        if not self.torque_on and not self._torque_back_on(ts):
            return
        state = self._state(ts)
        notes: list[str] = []
        try:
            if target.kind == "hold":
                plan = self._intercept(state, target, omega, ts)
            elif target.kind == "rate":
                plan = self.online.to_rate(state, target.omega)
            elif target.kind == "home":
                plan = self.online.to_joints(state, np.zeros(3))
            elif target.kind == "retract" and self.cfg.retract_pose is not None:
                plan = self.online.to_joints(state, self.cfg.retract_pose)
            else:                          # stop, or retract where it stops
                plan = self.online.to_rate(state, np.zeros(3))
        except Exception as exc:           # keep the current plan: a bad plan must never move the rig
            self._count("plan_errors")
            self.target_seq = target.seq
            self.notes = (f"{target.kind}: could not plan ({type(exc).__name__}: {exc}); holding the previous plan",)
            return
        self.mode = {"hold": "hold", "rate": "rate", "home": "home", "retract": "retract", "stop": "stopped"}[target.kind]
        self.requested = target.q if target.kind == "hold" else None
        self._hold_omega = target.omega if target.kind == "hold" else None
        self._hold_estimated = estimated
        self._hold_expires = expires
        moves = target.kind == "hold" and omega is not None and bool(np.any(omega))
        self._moving_target = (target.q, np.asarray(omega, dtype=float), target.received_t) if moves else None
        self.rate = target.omega if target.kind == "rate" else None
        self._retract_end = ts + plan.duration + RETRACT_SETTLE_S if target.kind == "retract" else None
        notes += list(plan.notes)
        self.notes = tuple(notes)
        self._set_plan(plan, ts)
        self._pending = (target.seq, target.received_ns)

    def _is_refresh(self, target: Target, estimated: bool) -> bool:
        """A repeat of the target in force (managers resend theirs at 5-50 Hz): not a new move.
        (A repeat of a streamed target is the stream stopping: planned, to rest.)"""
        if target.kind == "hold" and self.mode == "hold" and self.requested is not None and not estimated \
                and not self._hold_estimated:
            same_q = float(angle_between(self.requested, target.q)) < SAME_TARGET_RAD
            w0, w1 = self._hold_omega, target.omega
            same_w = (w0 is None and w1 is None) or (w0 is not None and w1 is not None and np.allclose(w0, w1, atol=1e-12))
            return bool(same_q and same_w)
        return target.kind in ("home", "retract") and target.kind == self.mode and self.torque_on

    def _intercept(self, state: JointState, target: Target, omega, ts: float):
        """The plan to an orientation target; a moving one (its own rate, or a stream's) is met
        where it will be when the plan arrives (planned once more with the first plan's duration,
        up to INTERCEPT_LEAD_S: a straight-line guess of a target's path only holds that long),
        arriving with its rate, so a moving target is tracked rather than chased."""
        plan = self.online.to_orientation(state, target.q, omega=omega)
        if omega is None or not np.any(omega):
            return plan
        lead = min(plan.duration, INTERCEPT_LEAD_S) + max(0.0, ts - target.received_t)
        if not (math.isfinite(lead) and lead > 0.0):
            return plan
        return self.online.to_orientation(state, quat_multiply(quat_from_rotvec(omega * lead), target.q), omega=omega)

    def _end_moving_hold(self, ts: float, state: JointState) -> JointState:
        """A hold target that moved (its own rate, or a stream's) was not followed by another in
        time: come to rest at it."""
        try:
            plan = self.online.to_orientation(state, self.requested)
        except Exception as exc:
            self._count("plan_errors")
            plan = self.online.to_rate(state, np.zeros(3))
            self.notes = (f"hold: could not plan ({type(exc).__name__}: {exc}); stopping",)
        else:
            why = "target stream ended" if self._hold_estimated else "moving target not refreshed"
            self.notes = tuple(plan.notes) + (f"{why}: at rest at the last target",)
        self._hold_expires, self._hold_estimated, self._hold_omega = math.inf, False, None
        self._moving_target = None
        self._set_plan(plan, ts)
        return self._state(ts)

    def _follow_rate(self, ts: float, state: JointState) -> JointState:
        """Rate mode: re-plan from the commanded state each tick (the joint rates a payload rate
        needs change with the joints); stop when the command was not refreshed in time."""
        if ts - self._rate_t > self.cfg.command_timeout_s:
            plan = self.online.to_rate(state, np.zeros(3))
            self.mode, self.rate = "hold", None
            self.requested = None
            self.notes = (f"rate command expired: no refresh for {self.cfg.command_timeout_s:g} s; stopped",)
            self._set_plan(plan, ts)
            return self._state(ts)
        try:
            plan = self.online.to_rate(state, self.rate)
        except Exception as exc:
            self._count("plan_errors")
            self.notes = (f"rate: could not plan ({type(exc).__name__}: {exc})",)
            return state
        self.notes = tuple(plan.notes)
        self._set_plan(plan, ts)
        return self._state(ts)

    # ---- torque --------------------------------------------------------------------------------
    def _torque_off(self) -> bool:
        try:
            self.rig.torque(False)
        except BusError as exc:
            self._fault(str(exc), self.k, exit_reason_of(exc))
            return False
        self.torque_on = False
        self._retract_end = None
        return True

    def _torque_back_on(self, ts: float) -> bool:
        """Torque on again after a retract: the servos hold where they hang, and the commanded state
        starts there at rest."""
        try:
            fb = self.rig.read(allow_alert=True)
            self.rig.torque(True)
        except BusError as exc:
            self._fault(str(exc), self.k, exit_reason_of(exc))
            return False
        here = np.clip(fb.theta, self.limits.low, self.limits.high)
        self._set_plan(self.online.to_joints(JointState(here, np.zeros(3), np.zeros(3)), here), ts)
        self.torque_on = True
        return True

    # ---- status and recording ------------------------------------------------------------------
    def target_of(self, cmd_theta, ts: float) -> np.ndarray:
        """The orientation being held: the plan's target; a moving target where it is now (until
        it expires); in rate mode the commanded attitude."""
        q = self.plan.target_q
        if self.mode == "rate":
            return self.gimbal.forward(cmd_theta)
        moving = self._moving_target
        if self.mode == "hold" and moving is not None and not self.plan.clamped:
            q0, omega, t0 = moving
            return quat_multiply(quat_from_rotvec(omega * (ts - t0)), q0)
        return np.asarray(q, dtype=float)

    def _report(self, ts: float, phase: str, cmd_theta, fb, late: bool) -> None:
        meas_q = self.gimbal.forward(fb.theta)
        target_q = self.target_of(cmd_theta, ts)
        err = 2.0 * math.acos(min(1.0, abs(float(np.dot(target_q, meas_q)))))
        point = math.nan
        if self.boresight is not None:
            a, b = rotate(target_q, self.boresight), rotate(meas_q, self.boresight)
            point = math.acos(max(-1.0, min(1.0, float(np.dot(a, b)))))
        margin = float(self.gimbal.singularity_margin(fb.theta))
        clamped = self.plan.clamped
        if self.recorder is not None:        # a clamped target: the "stop" departure of controller.planner.departures
            self.recorder.write(t=ts - self._t0, phase=phase, late=late, cmd_theta=cmd_theta, meas_theta=fb.theta,
                                meas_velocity=fb.velocity, current_ma=fb.current_ma, hw_error=fb.hardware_error,
                                target_q=target_q, meas_q=meas_q, error_rad=err, pointing_error_rad=point,
                                margin_rad=margin, departure="stop" if clamped else "")
        elapsed = ts - self.plan_t0
        running = self.mode == "rate" or elapsed < self.plan.duration
        speed = float(np.max(np.abs(fb.velocity))) if np.all(np.isfinite(fb.velocity)) else 0.0
        moving = bool(running or math.degrees(speed) > SETTLE_SPEED_DPS)
        low, high = self.limits.low, self.limits.high
        at_low, at_high = fb.theta <= low + AT_LIMIT_TOLERANCE_RAD, fb.theta >= high - AT_LIMIT_TOLERANCE_RAD
        if self.mode == "rate":             # held at a stop the rate target turns the joint into
            pushed = self.plan.target_theta_dot
            at_limit = tuple(bool((at_low[j] and pushed[j] < 0.0) or (at_high[j] and pushed[j] > 0.0)) for j in range(3))
        else:
            at_limit = tuple(bool(clamped and (at_low[j] or at_high[j])) for j in range(3))
        errors = fb.hardware_errors()
        hw = tuple(tuple(errors.get(j, ())) for j in range(3))
        status = Status(
            t=ts - self._t0, mode=phase, q=meas_q, theta=np.array(fb.theta, dtype=float),
            theta_cmd=np.array(cmd_theta, dtype=float), omega=payload_rate(self.gimbal.axes, fb.theta, fb.velocity),
            target=None if self.mode == "rate" else target_q, requested=self.requested, rate=self.rate,
            error_deg=math.degrees(err), pointing_error_deg=math.degrees(point), margin_deg=math.degrees(margin),
            moving=moving, clamped=clamped, notes=self.notes, at_limit=at_limit, hardware_errors=hw,
            faults=(self.fault,) if self.fault else (), torque=self.torque_on,
            counters=self.counters.snapshot() if self.counters is not None else {},
            ticks=self.ticks, late_ticks=self.late_ticks, skipped_ticks=self.skipped_ticks,
            target_seq=self.target_seq, target_latency_s=self.target_latency_s, fault_kind=self.fault_kind)
        self.last_status = status
        self.hub.publish(status)

    def _count(self, name: str) -> None:
        if self.counters is not None:
            self.counters.add(name)

    # ---- stopping ------------------------------------------------------------------------------
    def _fault(self, reason: str, k: int, kind: str) -> None:
        """A bus or servo fault at tick k (``kind``: controller.stream.exit_reason_of, or "internal"):
        decelerate inside the limits, hold or torque off per the config, and end the loop in mode
        "fault" with the one-line reason."""
        self.fault = " ".join(str(reason).split()) or "fault"
        self.fault_kind = kind
        self.mode = "fault"
        self._stop_and_hold(k, "fault")

    def _stop_and_hold(self, k: int, final_mode: str) -> None:
        """Brake from the commanded state of slot k to rest (the online planner's jerk-limited stop,
        inside the limits), sending its goals tick by tick even when feedback fails, then torque off
        if the config says so; publish the final status."""
        fb = None
        if self.torque_on:
            slot0 = self._t0 + k * self.period
            state = self._state(slot0)
            try:
                self._set_plan(self.online.to_rate(state, np.zeros(3)), slot0)
                ticks = int(math.ceil(self.plan.duration * self.rate_hz)) + 2   # ending with two at rest
            except Exception:               # a defect: the servos hold the last goal sent (within a tick of here)
                self._count("plan_errors")
                ticks = 0
            failures = 0
            reading = True
            for j in range(ticks):
                slot_t = slot0 + j * self.period
                if self.clock.now() < slot_t:
                    self.clock.sleep_until(slot_t)
                try:
                    self.rig.move(self._goal(slot_t))
                    failures = 0
                except BusError:
                    failures += 1
                    if failures >= STOP_MAX_BUS_FAILURES:
                        break
                if reading:
                    try:
                        fb = self.rig.read(allow_alert=True)
                        self._report(slot_t, "stop", self._state(slot_t).theta, fb, False)
                    except BusError:
                        reading = False    # keep braking without feedback (each failed read costs a timeout)
            self.stopped_safely = failures == 0    # else the bus took no last goal: the servos keep their last
            if self.cfg.torque_off_on_stop:
                try:
                    self.rig.torque(False)
                    self.torque_on = False
                except BusError:
                    pass
        self.mode = final_mode
        if self.last_status is not None:
            final = self.last_status
            self.last_status = Status(**{**final.__dict__, "mode": final_mode, "moving": False,
                                         "faults": (self.fault,) if self.fault else (), "torque": self.torque_on,
                                         "fault_kind": self.fault_kind})
            self.hub.publish(self.last_status)

