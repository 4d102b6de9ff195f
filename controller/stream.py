"""The real-time loop: play joint trajectories on a Rig at a fixed rate, record, stop safely.

``Streamer(rig, trajectory, clock=None, rate_hz=None, recorder=None, stop_event=None)``:

- schedules tick k at t0 + k / rate_hz on a monotonic clock (never t_prev + period, so sleep
  error never accumulates); a tick that starts more than LATE_FRACTION of a period after its slot
  is late, and a tick whose whole slot has passed is skipped (counted) rather than sent in a burst;
- each tick sends the goal theta(t_k + lead_s) (held until the next tick, so sampled at the middle
  of that interval), then reads every joint's feedback (one fast sync read: its status reply also
  confirms the goal was taken in this slot), computes the measured attitude by forward
  kinematics and records it with the target of t_k;
- stops safely on Ctrl-C (SIGINT, or KeyboardInterrupt), ``stop_event`` set, a servo error
  (hardware error / Alert) or a communication fault: each joint decelerates from its commanded
  velocity at its acceleration limit (inside its position limits) and holds, then torque goes off
  if the config says ``torque_off_on_stop``. Feedback is read during the stop until a read
  fails, and not at all after a timeout (a servo that does not answer must not slow the stop
  down); goals keep going out.
- a lost port (controller.dynamixel.PortLost: the adapter unplugged, the simulator ended) cannot
  be commanded: no stop is attempted or pretended (``stopped_within_limits`` is False, the fault
  says the servos keep their last goal), and the run ends at once. The recorder is closed
  (flushed) on every way out, so the recording holds every tick up to the fault.

``trajectory`` is one JointTrajectory (controller.planner) or a list of :class:`Segment`, played
back to back (each one's time starts at 0). Clocks: anything with ``now()`` -> s and
``sleep_until(t_s)``; the default is :class:`MonotonicClock` (time.monotonic_ns). A simulator's
virtual clock makes ``sleep_until`` advance simulated time instantly.
"""
from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from controller.dynamixel import BusError, BusTimeout, PortError, PortUnavailable, ServoError
from controller.rotation import angle_between, quat_apply, slerp

__all__ = ["Streamer", "Segment", "StreamResult", "MonotonicClock", "LogTarget", "LATE_FRACTION", "restore_signal_handlers",
           "EXIT_REASONS", "exit_reason_of", "STOP_MAX_BUS_FAILURES"]

LATE_FRACTION = 0.25          # a tick starting this fraction of a period after its slot is late
STOP_DECEL_FRACTION = 0.95    # safe stops decelerate at this fraction of the acceleration limit
STOP_MAX_BUS_FAILURES = 3     # consecutive failed goals during a stop before giving up
# How a run ends: done; interrupted (Ctrl-C, stop request); servo_error (a servo's error number or
# hardware Alert); timeout (a servo did not answer); bus_error (corrupt replies, a failed transfer);
# port_lost (the port failed while open: unplugged, the simulator ended); port_unavailable (the
# port could not be opened: before anything moved); recording_failed (the recorder, or what watches
# the ticks, failed other than by a refused write: the run stops safely).
EXIT_REASONS = ("done", "interrupted", "servo_error", "timeout", "bus_error", "port_lost", "port_unavailable",
                "recording_failed")


class _RecordingFailed(Exception):
    """The recorder raised (its cause): the run ends as recording_failed, with its safe stop."""


def _failure(exc: _RecordingFailed) -> str:
    cause = exc.__cause__
    return f"the recording failed ({type(cause).__name__}: {' '.join(str(cause).split())[:200]})"


def exit_reason_of(exc: BusError) -> str:
    """The exit reason (one of EXIT_REASONS) of a bus failure."""
    if isinstance(exc, PortError):
        return "port_unavailable" if isinstance(exc, PortUnavailable) else "port_lost"
    if isinstance(exc, ServoError):
        return "servo_error"
    return "timeout" if isinstance(exc, BusTimeout) else "bus_error"


def sleep_until(now, t: float) -> None:
    """Wait until ``now()`` >= t [s]: time.sleep for most of the wait, spinning the last ~1 ms
    (the OS wakes late by up to a scheduler tick; spinning keeps the deadline to microseconds)."""
    while True:
        remaining = t - now()
        if remaining <= 0.0:
            return
        if remaining > 0.002:
            time.sleep(remaining - 0.001)


class MonotonicClock:
    """Seconds since creation from time.monotonic_ns (immune to wall-clock jumps).
    ``sleep_until`` sleeps most of the wait and spins the last ~1 ms for precision."""

    def __init__(self) -> None:
        self._t0_ns = time.monotonic_ns()

    def now(self) -> float:
        return (time.monotonic_ns() - self._t0_ns) * 1e-9

    def sleep_until(self, t: float) -> None:
        sleep_until(self.now, t)


class LogTarget:
    """Target attitude of a timed quaternion sequence: ``target(t)`` (...,) s -> (..., 4), by
    slerp between the samples (t (N,) s increasing, q (N, 4)); held outside [t[0], t[-1]]."""

    def __init__(self, t, q):
        self.t = np.asarray(t, dtype=float)
        self.q = np.asarray(q, dtype=float)
        if self.t.ndim != 1 or self.q.shape != self.t.shape + (4,) or len(self.t) == 0:
            raise ValueError(f"LogTarget: expected t (N,) and q (N, 4), got {self.t.shape} and {self.q.shape}")

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        if len(self.t) == 1:
            return np.broadcast_to(self.q[0], t.shape + (4,)).copy()
        tc = np.clip(t, self.t[0], self.t[-1])
        i = np.clip(np.searchsorted(self.t, tc, side="right") - 1, 0, len(self.t) - 2)
        frac = (tc - self.t[i]) / (self.t[i + 1] - self.t[i])
        return slerp(self.q[i], self.q[i + 1], frac)


class ReplayTimeline:
    """Where the log is in a trajectory from Planner.follow(times, quats, start_theta).

    The trajectory is a lead-in of ``lead_s`` s (from start_theta; 0 without one), then the log on
    its own clock: trajectory time lead_s + t plays log time t (from the log's first sample), always,
    gaps included (PlanReport.gaps_bridged: (t_start, t_end, catch_up_s) per gap, log time).
    ``log_time(t)`` maps trajectory time [s] -> log time [s] (NaN in the lead-in); ``target(t)`` is
    the log's attitude there (slerp between its samples, so across a gap too; the trajectory's own
    start attitude in the lead-in); ``label(t)`` is "lead-in", "gap" (strictly inside a gap: the log
    has no attitude there) or "replay".
    """

    def __init__(self, traj_duration: float, log_t, log_q, gaps_bridged=(), start_q=None, lead_s: float | None = None):
        self.log = LogTarget(log_t, log_q)
        self.log_t0 = float(self.log.t[0])
        self.gaps = [(float(a), float(b)) for a, b, *_ in gaps_bridged]
        span = float(self.log.t[-1]) - self.log_t0
        # the plan ends on the last control period inside the log: up to one period short of it
        self.lead_s = max(0.0, float(traj_duration) - span) if lead_s is None else float(lead_s)
        self.start_q = self.log.q[0] if start_q is None else np.asarray(start_q, dtype=float)

    def log_time(self, t):
        local = np.asarray(t, dtype=float) - self.lead_s
        return np.where(local < 0, np.nan, self.log_t0 + local)

    def label(self, t):
        local = np.asarray(t, dtype=float) - self.lead_s
        lab = np.where(local < 0, "lead-in", "replay").astype(object)
        for a, b in self.gaps:
            lab = np.where((local > a - self.log_t0) & (local < b - self.log_t0), "gap", lab)
        return lab

    def target(self, t):
        lt = self.log_time(t)
        q = self.log(np.where(np.isnan(lt), self.log_t0, lt))
        return np.where(np.isnan(lt)[..., None], self.start_q, q)


@dataclass
class Segment:
    """One trajectory to play: ``trajectory`` (JointTrajectory), ``target`` (t_s -> (..., 4)
    quaternions, the attitude it should achieve, in the segment's own time; None = the forward
    kinematics of the trajectory itself), ``label`` (recorded as the phase: a string, or a
    function of the segment's time (n,) s -> (n,) labels) and ``departure`` (None, or a function
    of the segment's time (n,) s -> (n,) causes of the departures the plan announced there, ""
    where the target is to be followed; see controller.planner.departures)."""

    trajectory: object
    target: Callable | None = None
    label: object = "run"
    departure: Callable | None = None


@dataclass
class StreamResult:
    """What a run did. Per-tick arrays (one row per tick that read feedback):
    t (s, from the first tick), phase (labels; "stop" while stopping), cmd_theta (rad, the goal
    sent at that tick; NaN if none), meas_theta (rad), target_q, meas_q, error (rad, target vs
    measured attitude), pointing_error (rad; NaN without a boresight), margin (rad, singularity
    margin of the measured joints), late (bool), departure (the cause of the departure the plan
    announced at that tick, "" where the target was to be followed).
    Scalars: exit_reason (EXIT_REASONS), fault (message or ""), ticks, late_ticks, skipped_ticks,
    p99_tick_s / max_tick_s (time spent in a tick's work, on the monotonic clock),
    stop_ticks, stopped_within_limits (the safe stop was sent and stayed inside the limits; False
    when the port was lost, as no stop could be sent), torque_off, recording_error (the one line
    of a recording that stopped part way, controller.recording.TickRecorder.error; None).
    """

    exit_reason: str = "done"
    fault: str = ""
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    phase: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    cmd_theta: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    meas_theta: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    target_q: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    meas_q: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pointing_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    margin: np.ndarray = field(default_factory=lambda: np.zeros(0))
    late: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    departure: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    ticks: int = 0
    late_ticks: int = 0
    skipped_ticks: int = 0
    p99_tick_s: float = 0.0
    max_tick_s: float = 0.0
    stop_ticks: int = 0
    stopped_within_limits: bool = True
    torque_off: bool = False
    goals_sent: int = 0
    recording_error: str | None = None

    def mask(self, phases: Sequence[str] | None = None) -> np.ndarray:
        """Ticks whose phase is one of ``phases`` (all ticks if None)."""
        if phases is None:
            return np.ones(len(self.t), dtype=bool)
        return np.isin(self.phase.astype(str), list(phases))


class _Interrupt:
    """SIGINT and SIGTERM set an event while the loop runs (main thread only: the run then stops
    safely, as on Ctrl-C, where SIGTERM once killed it mid-move); restores the old handlers."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, event: threading.Event):
        self.event = event
        self.signalled = False
        self._old = {}

    def _on_signal(self, signum, frame):
        self.signalled = True
        self.event.set()

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                try:
                    self._old[s] = signal.signal(s, self._on_signal)
                except ValueError:
                    pass
        return self

    def __exit__(self, *exc):
        restore_signal_handlers(self._old, stopped=self.signalled)
        self._old = {}
        return False


def restore_signal_handlers(old: dict, stopped: bool) -> None:
    """Put back the signal handlers `old` {signum: handler}. Where a signal stopped the run
    (`stopped`), each that has a ``hold()`` (the `gimbal` command's,
    controller.cli.entry) is told a stop is under way, so that it ignores the next ones while the
    run's figures and outputs are written."""
    for signum, handler in old.items():
        signal.signal(signum, handler)
        if stopped and callable(getattr(handler, "hold", None)):
            handler.hold()


class Streamer:
    """Plays ``trajectory`` on ``rig`` (controller.rig.Rig, torque enabled) at ``rate_hz``
    (default: the rig config's). ``recorder``: a controller.recording.Recorder or None.
    ``stop_event``: a threading.Event that stops the run safely when set (like Ctrl-C).
    ``lead_s``: how far ahead of each tick the goal is sampled (default half a period: the goal
    sent at tick k is held until tick k+1, so its value is the trajectory's at the middle of that
    interval). ``settle_s``: extra ticks holding the
    final goal, so the last measurements see the end. ``progress``: called as progress(k, total)
    about every 1 % of the ticks. ``on_tick(t_s)``: called after each tick's work (e.g. a
    simulator's video hook). ``feedforward_s`` (3,) [s]: velocity feedforward added to each goal
    (goal = theta + feedforward_s x theta_dot, inside the limits) to cancel the servos' tracking
    lag; default the rig's ``velocity_lead_s`` (controller.rig), 0 to turn it off.
    """

    def __init__(self, rig, trajectory, clock=None, rate_hz: float | None = None, recorder=None,
                 stop_event: threading.Event | None = None, *, lead_s: float | None = None,
                 settle_s: float = 0.05, progress: Callable[[int, int], None] | None = None,
                 on_tick: Callable[[float], None] | None = None, feedforward_s=None):
        self.rig = rig
        self.config = rig.config
        self.gimbal = rig.gimbal
        self.limits = rig.limits
        self.rate_hz = float(rate_hz if rate_hz is not None else self.config.rate_hz)
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"Streamer: rate_hz must be a positive number of Hz, got {rate_hz!r}")
        self.period = 1.0 / self.rate_hz
        self.lead_s = 0.5 * self.period if lead_s is None else float(lead_s)
        self.settle_s = max(0.0, float(settle_s))
        self.clock = clock if clock is not None else MonotonicClock()
        self.recorder = recorder
        self.stop_event = stop_event if stop_event is not None else threading.Event()
        self.progress = progress
        self.on_tick = on_tick
        if feedforward_s is None:
            feedforward_s = getattr(rig, "velocity_lead_s", np.zeros(3))
        self.feedforward_s = np.broadcast_to(np.asarray(feedforward_s, dtype=float), (3,)).copy()
        if isinstance(trajectory, Segment):
            segments = [trajectory]
        elif isinstance(trajectory, (list, tuple)):
            segments = [s if isinstance(s, Segment) else Segment(s) for s in trajectory]
        else:
            segments = [Segment(trajectory)]
        if not segments:
            raise ValueError("Streamer: no trajectory to play")
        self.segments = segments
        self._boresight = getattr(self.config, "boresight", None)
        self._plan_ticks()

    # ---- the schedule -------------------------------------------------------------------------
    def _plan_ticks(self) -> None:
        """Sample every tick's desired joints, goal and target up front (vectorised); refuse the
        whole run (GoalOutsideLimits, nothing sent) if any goal is outside the limits."""
        offsets = np.cumsum([0.0] + [float(s.trajectory.duration) for s in self.segments])
        total = float(offsets[-1])
        n = int(math.floor(total * self.rate_hz + 1e-9)) + 1 + int(round(self.settle_s * self.rate_hz))
        t_tick = np.arange(n) * self.period
        want, want_dot = self._sample(t_tick, offsets)
        ahead, ahead_dot = self._sample(t_tick + self.lead_s, offsets)
        for k in range(n):
            self.rig.check_goal(ahead[k])
        target = np.empty((n, 4))
        label = np.empty(n, dtype=object)
        departure = np.full(n, "", dtype=object)
        for k, seg in enumerate(self.segments):
            last = k == len(self.segments) - 1
            lo, hi = offsets[k], offsets[k + 1]
            mine = (t_tick >= lo) & ((t_tick < hi) | last)
            local = t_tick[mine] - lo
            if seg.target is not None:
                target[mine] = seg.target(local)
            else:
                target[mine] = self.gimbal.forward(want[mine])
            label[mine] = seg.label(local) if callable(seg.label) else seg.label
            if seg.departure is not None:  # settling after the end: the plan holds its last state, and its departure
                departure[mine] = seg.departure(np.minimum(local, hi - lo))
        self._t_tick, self._want, self._want_dot, self._target, self._label = t_tick, want, want_dot, target, label
        self._departure = departure
        self._goal = self._with_feedforward(ahead, ahead_dot)
        self.total_s = total

    def _sample(self, t, offsets):
        """(theta, theta_dot) (n, 3) of the segments played back to back at times t (n,) s."""
        theta = np.empty((len(t), 3))
        theta_dot = np.zeros((len(t), 3))
        for k, seg in enumerate(self.segments):
            last = k == len(self.segments) - 1
            lo, hi = offsets[k], offsets[k + 1]
            mine = (t >= lo) & ((t < hi) | last)
            if k == 0:
                mine |= t < lo
            if np.any(mine):
                th, th_dot, _ = seg.trajectory.sample(t[mine] - lo)
                theta[mine], theta_dot[mine] = th, th_dot
        return theta, theta_dot

    def _with_feedforward(self, theta, theta_dot):
        """Goals: theta plus each joint's servo lag [s] x theta_dot, kept inside the limits."""
        return np.clip(theta + self.feedforward_s * theta_dot, self.limits.low, self.limits.high)

    @property
    def ticks_planned(self) -> int:
        return len(self._t_tick)

    # ---- the loop -----------------------------------------------------------------------------
    def run(self) -> StreamResult:
        """Play every segment; returns a StreamResult (never raises for a fault or Ctrl-C: the
        result's exit_reason and fault say what stopped it, after the safe stop)."""
        res = StreamResult()
        rows: dict[str, list] = {k: [] for k in ("t", "phase", "cmd", "meas", "tq", "mq", "late", "departure")}
        work_ns: list[int] = []
        self._failed_recorder = None
        try:
            self._play(res, rows, work_ns)
        finally:
            for recorder in (self.recorder, self._failed_recorder):
                if recorder is not None:
                    recorder.close()          # flushed up to the last tick, whatever ended the run
        return res

    def _fault(self, res: StreamResult, exc: BusError) -> None:
        res.exit_reason, res.fault = exit_reason_of(exc), str(exc)
        self._port_lost = isinstance(exc, PortError)

    def _play(self, res: StreamResult, rows, work_ns) -> None:
        n = self.ticks_planned
        clock = self.clock
        step = max(1, n // 100)
        last_cmd = None
        last_cmd_dot = np.zeros(3)
        self._port_lost = False
        with _Interrupt(self.stop_event):
            t0 = clock.now()
            k = 0
            next_k = 0               # the first slot the safe stop may use
            k_cmd = 0
            try:
                while k < n:
                    if self.stop_event.is_set():
                        next_k = k
                        res.exit_reason = "interrupted"
                        res.fault = "stopped by Ctrl-C (or a stop request)"
                        break
                    slot = t0 + k * self.period
                    if clock.now() < slot:
                        clock.sleep_until(slot)
                    start = clock.now()
                    behind = start - slot
                    if behind >= self.period:                 # the whole slot passed: skip ahead
                        skip = int(math.floor(behind / self.period))
                        skip = min(skip, n - 1 - k)
                        res.skipped_ticks += skip
                        k += skip
                        behind -= skip * self.period
                    late = behind > LATE_FRACTION * self.period
                    next_k = k + 1
                    w0 = time.monotonic_ns()
                    # Goal first, then feedback: the status reply to the read also tells that the
                    # goal before it was taken in this slot (a simulated bus then steps the goal at
                    # this slot's time, never the next one's).
                    try:
                        self.rig.move(self._goal[k])
                    except BusError as exc:
                        self._fault(res, exc)
                        break
                    k_cmd = k + 1            # the servos now head for the desired state at slot k_cmd
                    last_cmd = self._want[min(k_cmd, n - 1)]
                    last_cmd_dot = self._want_dot[min(k_cmd, n - 1)]
                    try:
                        fb = self.rig.read()
                    except BusError as exc:
                        self._fault(res, exc)
                        fb = self.rig.feedback_from_error(exc) if isinstance(exc, ServoError) else None
                        if fb is not None:
                            self._row(rows, self._t_tick[k], "stop", self._want[k], fb.theta, k, late, fb)
                        break
                    self._row(rows, self._t_tick[k], self._label[k], self._want[k], fb.theta, k, late, fb)
                    work_ns.append(time.monotonic_ns() - w0)
                    res.late_ticks += int(late)
                    if self.on_tick is not None:
                        self.on_tick(self._t_tick[k])
                    k += 1
                    if self.progress is not None and k % step == 0:
                        self.progress(k, n)
            except KeyboardInterrupt:
                res.exit_reason, res.fault = "interrupted", "stopped by Ctrl-C"
                next_k = k + 1
            except _RecordingFailed as exc:
                # (an error of the recorder's, not the bus's, once ended the run without its safe stop)
                next_k = k + 1
                if res.exit_reason == "done":           # (else a bus fault came first: its reason stays)
                    res.exit_reason, res.fault = "recording_failed", _failure(exc)
            if res.exit_reason != "done":
                self._safe_stop(res, rows, t0, next_k, next_k - k_cmd, last_cmd, last_cmd_dot)
        if self.progress is not None and res.exit_reason == "done":
            self.progress(n, n)
        self._finish(res, rows, work_ns)

    def _row(self, rows, t, phase, cmd, meas_theta, k, late, fb=None) -> None:
        """Store one tick and write it to the recorder."""
        mq = self.gimbal.forward(meas_theta)
        tq = self._target[min(k, len(self._target) - 1)]
        departure = self._departure[min(k, len(self._departure) - 1)]
        cmd = np.full(3, np.nan) if cmd is None else cmd
        rows["t"].append(t)
        rows["phase"].append(phase)
        rows["cmd"].append(cmd)
        rows["meas"].append(meas_theta)
        rows["tq"].append(tq)
        rows["mq"].append(mq)
        rows["late"].append(bool(late))
        rows["departure"].append(departure)
        if self.recorder is not None:
            err = float(angle_between(tq, mq))
            point = self._pointing(tq, mq)
            try:
                self.recorder.write(
                    t=t, phase=phase, departure=departure, late=late, cmd_theta=cmd, meas_theta=meas_theta,
                    meas_velocity=fb.velocity if fb is not None else np.full(3, np.nan),
                    current_ma=fb.current_ma if fb is not None else np.full(3, np.nan),
                    hw_error=fb.hardware_error if fb is not None else np.zeros(3, dtype=int),
                    target_q=tq, meas_q=mq, error_rad=err, pointing_error_rad=float(point),
                    margin_rad=float(self.gimbal.singularity_margin(meas_theta)))
            except Exception as exc:          # (a refused write it takes itself: controller.recording)
                self._failed_recorder, self.recorder = self.recorder, None     # no more rows, closed at the end
                raise _RecordingFailed() from exc

    def _pointing(self, tq, mq):
        if self._boresight is None:
            return np.full(np.shape(tq)[:-1], np.nan)
        a = quat_apply(tq, self._boresight)
        b = quat_apply(mq, self._boresight)
        return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))

    # ---- the safe stop ------------------------------------------------------------------------
    def stop_ramp(self, theta0, theta_dot0) -> tuple[np.ndarray, np.ndarray]:
        """(theta (M, 3) [rad], theta_dot (M, 3) [rad/s]), one row per period, that bring each
        joint from theta0 moving at theta_dot0 [rad/s] to rest at STOP_DECEL_FRACTION of its
        acceleration limit, clipped to the position limits; the last row is where it holds."""
        theta0 = np.asarray(theta0, dtype=float)
        v0 = np.asarray(theta_dot0, dtype=float)
        a = STOP_DECEL_FRACTION * self.limits.acceleration
        t_stop = np.abs(v0) / a
        m = int(math.ceil(float(np.max(t_stop)) * self.rate_hz)) + 1
        tau = np.minimum((np.arange(1, m + 1) * self.period)[:, None], t_stop[None, :])
        ramp = theta0 + v0 * tau - 0.5 * np.sign(v0) * a * tau ** 2
        ramp_dot = v0 - np.sign(v0) * a * tau
        inside = np.clip(ramp, self.limits.low, self.limits.high)
        ramp_dot = np.where(inside == ramp, ramp_dot, 0.0)
        return inside, ramp_dot

    def _safe_stop(self, res, rows, t0, k, offset, last_cmd, last_cmd_dot) -> None:
        """Decelerate from the last goal (last_cmd, last_cmd_dot), the desired state ``offset``
        slots before slot k, in slots k, k+1, ...; then hold. Nothing is tried on a lost port."""
        if self._port_lost:
            # Nothing reaches the servos any more: they keep their last goal (inside the limits,
            # as every goal sent was) or stop by their Bus Watchdog. Claim no stop.
            res.stopped_within_limits = False
            return
        if last_cmd is None:                 # nothing was sent: the servos hold where they were
            res.stopped_within_limits = True
        else:
            ramp, ramp_dot = self.stop_ramp(last_cmd, last_cmd_dot)
            ramp = np.vstack((last_cmd, ramp))             # ramp[i]: state i slots after last_cmd's
            ramp_dot = np.vstack((last_cmd_dot, ramp_dot))
            goals = self._with_feedforward(ramp, ramp_dot)
            failures = 0
            ok = True
            # feedback until a read fails; none after a timeout (that servo would only time out again)
            reading = res.exit_reason != "timeout"
            for j in range(max(1, len(ramp) - offset)):
                i_goal = min(offset + j + 1, len(ramp) - 1)   # each goal is for the next slot
                goal = goals[i_goal]
                slot = t0 + (k + j) * self.period
                if self.clock.now() < slot:
                    self.clock.sleep_until(slot)
                if reading:
                    try:
                        fb = self.rig.read(allow_alert=True)
                        want = ramp[min(offset + j, len(ramp) - 1)]   # the desired joints at this slot
                        try:
                            self._row(rows, slot - t0, "stop", want, fb.theta, k + j, False, fb)
                        except _RecordingFailed as exc:             # the stop goes on, unrecorded
                            res.fault = f"{res.fault}; then {_failure(exc)}"
                    except PortError as exc:
                        ok = self._lost_in_stop(res, exc)
                        break
                    except BusError:
                        # keep decelerating on time without feedback: a servo that does not
                        # answer would cost every later slot its timeouts
                        reading = False
                try:
                    self.rig.move(goal)
                    failures = 0
                except PortError as exc:
                    ok = self._lost_in_stop(res, exc)
                    break
                except BusError:
                    failures += 1
                    if failures >= STOP_MAX_BUS_FAILURES:
                        ok = False
                        break
                res.stop_ticks += 1
            res.stopped_within_limits = ok and bool(np.all(self.limits.contains(ramp, tol=1e-9)))
        if self.config.torque_off_on_stop and not self._port_lost:
            try:
                self.rig.torque(False)
                res.torque_off = True
            except BusError:
                res.torque_off = False

    def _lost_in_stop(self, res: StreamResult, exc: PortError) -> bool:
        """The port failed during the safe stop: the run ends as port_lost (the first fault kept)."""
        self._port_lost = True
        res.exit_reason, res.fault = "port_lost", f"{res.fault}; then {exc}"
        return False

    def _finish(self, res, rows, work_ns) -> None:
        res.t = np.array(rows["t"], dtype=float)
        res.phase = np.array(rows["phase"], dtype=object)
        res.cmd_theta = np.array(rows["cmd"], dtype=float).reshape(-1, 3)
        res.meas_theta = np.array(rows["meas"], dtype=float).reshape(-1, 3)
        res.target_q = np.array(rows["tq"], dtype=float).reshape(-1, 4)
        res.meas_q = np.array(rows["mq"], dtype=float).reshape(-1, 4)
        res.late = np.array(rows["late"], dtype=bool)
        res.departure = np.array(rows["departure"], dtype=object)
        if len(res.t):
            res.error = angle_between(res.target_q, res.meas_q)
            res.pointing_error = self._pointing(res.target_q, res.meas_q)
            res.margin = self.gimbal.singularity_margin(res.meas_theta)
        res.ticks = len(res.t)
        if work_ns:
            w = np.array(work_ns, dtype=float) * 1e-9
            res.p99_tick_s = float(np.percentile(w, 99))
            res.max_tick_s = float(w.max())
        res.goals_sent = int(getattr(self.rig, "goals_sent", 0))
        if self.recorder is not None:
            self.recorder.close()
