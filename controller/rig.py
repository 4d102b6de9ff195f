"""A gimbal rig on a Dynamixel bus: joint radians <-> servo ticks, configuration, safety clamps.

``Rig(rig_config)`` opens the config's bus (controller.dynamixel.DynamixelBus), pings every
joint's servo and checks its model against the config (ModelMismatch names the id). Nothing is
written to a servo until :meth:`Rig.enable`, which configures each one (operating mode, return
delay 0, profile, position limits; then the position controller's gains, RAM items that a power
cycle resets, from the config's ``position_p_gain`` .. ``feedforward_2nd_gain`` or the model's
factory values) and turns torque on; so a caller can read where the joints are, plan, and only
then commit to moving (``Rig(cfg, enable=True)`` does both at once).

Joint angle theta [rad] <-> servo position [ticks]: ticks = zero_ticks + sign * theta * 4096 / 2 pi
(config ``sign``, ``zero_ticks``). :meth:`Rig.move` REFUSES any goal outside the config's position
limits, or not finite, whatever asked for it: it raises GoalOutsideLimits and sends nothing.
:meth:`Rig.read` returns every joint's feedback (position, velocity, current, hardware error) from
one (fast) sync read.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.dynamixel import (
    BusError, BusTimeout, DynamixelBus, ModelMismatch, PortError, ServoError)
from controller.dynamixel.control_table import UnknownItem, decode_hardware_error
from controller.dynamixel.control_table import ModelTable

voltage_to_v = ModelTable.voltage_to_v

__all__ = [
    "Rig", "release_torque", "Feedback", "GoalOutsideLimits", "RigError", "ServoMissing", "ModelMismatch",
    "BusError", "ServoError", "BusTimeout", "LIMIT_TOLERANCE_RAD", "IMPLAUSIBLE_BEYOND_LIMITS_RAD",
]

# Goals may sit this far outside a limit (planner rounding) and still pass [rad] (~0.00006 deg).
LIMIT_TOLERANCE_RAD = 1e-6
# Hardware profile cap as a multiple of the config's joint limits: a second line of defence
# behind the planner that never slows a trajectory that already respects the limits.
PROFILE_HEADROOM = 1.5
# A joint read this far beyond its limits while it is driven [rad] is a reading no servo holding
# a goal inside them gives (a corrupt Present Position, or a horn that slipped): a fault, so the
# run stops safely instead of streaming on against it.
IMPLAUSIBLE_BEYOND_LIMITS_RAD = math.radians(30.0)


# Datasheet no-load speed [rev/min] at the rated supply [V] (ROBOTIS e-manual, specifications).
# A position-controlled servo drives PWM = P-gain x position error, and at speed w it needs about
# w / w_no_load of full PWM just to match back-EMF: it trails a moving goal by a time
# lag = 885 x 128 / (P x w_no_load [ticks/s]) (about 45 ms for an XM430-W350 at P = 800, 12 V).
NO_LOAD_SPEED_RPM = {
    "XM430-W350": (46.0, 12.0), "XM430-W210": (77.0, 12.0), "XL430-W250": (57.0, 11.1),
    "XM540-W270": (30.0, 12.0), "XM540-W150": (53.0, 12.0), "XH430-W350": (30.0, 12.0),
    "XH430-W210": (52.0, 12.0),
}
PWM_FULL_SCALE = 885          # raw PWM of 100 % duty (e-manual, PWM Limit)
P_GAIN_DIVISOR = 128.0        # e-manual [PID]: KPP = Position P Gain / 128


class RigError(RuntimeError):
    """A rig that cannot be used as configured (message names the servo id and joint)."""


class ServoMissing(RigError):
    """A servo the config names did not answer a ping."""

    def __init__(self, servo_id: int, joint: str, port: str, cause: str):
        self.servo_id = servo_id
        super().__init__(f"servo {servo_id} (joint {joint!r}) does not answer on {port}: {cause}; "
                         "check power, cabling, baud rate and id")


class GoalOutsideLimits(ValueError):
    """A joint goal outside the position limits (or not finite); nothing was sent."""


@dataclass(frozen=True)
class Feedback:
    """One read of every joint, outer first.

    theta: (3,) joint angles [rad]; velocity: (3,) [rad/s]; current_ma: (3,) [mA] (NaN where
    the model senses no current); hardware_error: (3,) Hardware Error Status bytes (0 = fine).
    """

    theta: np.ndarray
    velocity: np.ndarray
    current_ma: np.ndarray
    hardware_error: np.ndarray

    def hardware_errors(self) -> dict[int, tuple[str, ...]]:
        """{joint index: decoded hardware error names} of the joints reporting one."""
        return {k: decode_hardware_error(int(v)) for k, v in enumerate(self.hardware_error) if v}


class Rig:
    """The rig of ``rig_config`` (controller.config.RigConfig) on ``bus`` (a DynamixelBus; opened
    from the config's bus section if None, and then also closed by :meth:`close`).

    ``enable=True`` configures the servos and turns torque on right away (see :meth:`enable`).
    ``profile``: "none" (default, for streaming: each goal is followed as sent, the trajectory
    carries the limits) or "limits" (each servo's own profile generator capped at
    PROFILE_HEADROOM x the joint's velocity and acceleration limits; it lags streamed goals, as
    it plans every goal to a stop, so use it only for goals sent once).
    """

    def __init__(self, rig_config, bus: DynamixelBus | None = None, *, enable: bool = False,
                 profile: str = "none"):
        if profile not in ("limits", "none"):
            raise ValueError(f"Rig: profile must be 'limits' or 'none', got {profile!r}")
        self.config = rig_config
        self.joints = tuple(rig_config.joints)
        self.ids = tuple(j.servo_id for j in self.joints)
        self.gimbal = rig_config.gimbal
        self.limits = rig_config.limits
        self.profile = profile
        self.enabled = False
        self.velocity_lead_s = np.zeros(3)
        self.goals_sent = 0
        self._last_goal: np.ndarray | None = None
        self._own_bus = bus is None
        if bus is None:
            b = rig_config.bus
            bus = DynamixelBus(b.port, b.baudrate, timeout_ms=b.timeout_ms, retries=b.retries)
        self.bus = bus
        try:
            self._identify()
        except BaseException:
            self.close()
            raise

    # ---- set-up -------------------------------------------------------------------------------
    def _identify(self) -> None:
        for joint in self.joints:
            try:
                self.bus.expect_model(joint.servo_id, joint.servo_model)
            except ModelMismatch as exc:
                raise ModelMismatch(joint.servo_id, f"joint {joint.name!r}: {exc.cause} "
                                                    f"(config {self.config.path})") from None
            except PortError:
                raise             # the port failed, not this servo: say so (PortLost / PortUnavailable)
            except (BusTimeout, BusError) as exc:
                if isinstance(exc, ServoError):
                    continue      # it answered (with an error byte): present; enable() deals with it
                raise ServoMissing(joint.servo_id, joint.name, self.bus.port_name, exc.cause) from None
        items = ["Present Position", "Present Velocity", "Hardware Error Status"]
        self._has_current = all(self.bus.model(i).has("Present Current") for i in self.ids)
        if self._has_current:
            items.insert(2, "Present Current")
        self._feedback_items = tuple(items)
        self._feedback_ready = False
        self.velocity_lead_s = self._velocity_lead()

    def enable(self) -> None:
        """Configure every servo (operating mode, return delay 0, profile, position limits in
        position mode, position PID and feed-forward gains) and turn torque on; the servos then
        hold where they are."""
        if self.enabled:
            return
        for i in self.ids:  # a servo already in an Alert (its hardware error) is refused before anything is written
            self.bus.read(i, "Present Position")
        for joint in self.joints:
            model = self.bus.model(joint.servo_id)
            if self.profile == "limits":
                vel = model.rad_s_to_velocity(PROFILE_HEADROOM * joint.max_velocity)
                acc = model.rad_s2_to_acceleration(PROFILE_HEADROOM * joint.max_acceleration)
                vel, acc = max(vel, 1), max(acc, 1)
                limit = self.bus.read(joint.servo_id, "Velocity Limit", allow_alert=True)
                vel = min(vel, limit) if limit > 0 else vel
            else:
                vel = acc = 0
            ticks = None
            if joint.operating_mode == "position":
                lo, hi = sorted(joint.ticks_from_rad(np.array(joint.limits)))
                ticks = (max(0, math.floor(lo)), min(4095, math.ceil(hi)))
            self.bus.configure_joint(
                joint.servo_id, operating_mode=joint.operating_mode, profile_velocity=vel,
                profile_acceleration=acc, position_limits=ticks, return_delay_time=0)
            self._write_gains(joint)
        self._configure_feedback()
        self.bus.torque(self.ids, True)
        self.enabled = True

    def _write_gains(self, joint) -> None:
        """The joint's position PID / feed-forward gains (config.JointConfig.gains: RAM items, so
        written with torque on or off, at every enable), each only where the register differs."""
        for item, value in joint.gains.items():
            if self.bus.read(joint.servo_id, item, allow_alert=True) != value:
                self.bus.write(joint.servo_id, item, int(value))

    def _velocity_lead(self) -> np.ndarray:
        """Each joint's tracking lag behind a goal moving at constant speed [s] (see
        NO_LOAD_SPEED_RPM), from the Position P Gain that :meth:`enable` sets (the config's, else
        the register's) and the supply voltage; 0 for models without a datasheet figure. Adding
        lag x velocity to a goal cancels the lag. (The I term does not change it: with the lead,
        the error it would integrate is gone; the D term acts on the change of error only.)"""
        lead = np.zeros(3)
        for k, joint in enumerate(self.joints):
            spec = NO_LOAD_SPEED_RPM.get(self.bus.info(joint.servo_id).model_name)
            if spec is None:
                continue
            rpm, rated_v = spec
            gain = joint.gains.get("Position P Gain")
            if gain is None:
                gain = self.bus.read(joint.servo_id, "Position P Gain", allow_alert=True)
            volts = voltage_to_v(self.bus.read(joint.servo_id, "Present Input Voltage", allow_alert=True))
            if gain <= 0 or volts <= 0:
                continue
            no_load_ticks_s = rpm / 60.0 * 4096 * volts / rated_v
            lead[k] = PWM_FULL_SCALE * P_GAIN_DIVISOR / (gain * no_load_ticks_s)
        return lead

    def _configure_feedback(self) -> None:
        if not self._feedback_ready:
            self.bus.configure_feedback(self.ids, self._feedback_items)
            self._feedback_ready = True

    # ---- joints <-> ticks ---------------------------------------------------------------------
    def ticks_from_theta(self, theta) -> np.ndarray:
        """Servo goal positions (3,) int [ticks] for joint angles theta (3,) [rad]."""
        theta = np.asarray(theta, dtype=float)
        return np.array([int(round(float(j.ticks_from_rad(theta[k])))) for k, j in enumerate(self.joints)])

    def theta_from_ticks(self, ticks) -> np.ndarray:
        """Joint angles (3,) [rad] for servo positions (3,) [ticks]."""
        return np.array([float(j.rad_from_ticks(t)) for j, t in zip(self.joints, ticks)])

    def check_goal(self, theta) -> np.ndarray:
        """theta as a (3,) float array; GoalOutsideLimits naming the joint if any is outside its
        position limits (by more than LIMIT_TOLERANCE_RAD) or not finite."""
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (3,):
            raise GoalOutsideLimits(f"goal must be 3 joint angles [rad], got shape {theta.shape}")
        for k, joint in enumerate(self.joints):
            value = theta[k]
            low, high = joint.limits
            if not math.isfinite(value):
                raise GoalOutsideLimits(f"joint {joint.name!r} (servo {joint.servo_id}): goal {value} "
                                        "is not a finite angle; nothing sent")
            if value < low - LIMIT_TOLERANCE_RAD or value > high + LIMIT_TOLERANCE_RAD:
                raise GoalOutsideLimits(
                    f"joint {joint.name!r} (servo {joint.servo_id}): goal {math.degrees(value):.3f} deg "
                    f"is outside its limits [{math.degrees(low):g}, {math.degrees(high):g}] deg; nothing sent")
        return np.clip(theta, self.limits.low, self.limits.high)

    # ---- motion and feedback ------------------------------------------------------------------
    def move(self, theta) -> None:
        """Send joint goals theta (3,) [rad] in one sync write. Refused (GoalOutsideLimits, nothing
        sent) outside the limits; RigError if torque is not enabled yet."""
        theta = self.check_goal(theta)
        if not self.enabled:
            raise RigError("Rig.move: call enable() first (torque is off)")
        ticks = self.ticks_from_theta(theta)
        self.bus.sync_write("Goal Position", {i: int(t) for i, t in zip(self.ids, ticks)})
        self.goals_sent += 1
        self._last_goal = theta

    @property
    def last_goal(self) -> np.ndarray | None:
        """The last goal sent (3,) [rad], None before the first."""
        return None if self._last_goal is None else self._last_goal.copy()

    def read(self, *, allow_alert: bool = False) -> Feedback:
        """Every joint's feedback in one fast sync read. A servo reporting a hardware error raises
        ServoError (its ``values`` hold the full read) unless ``allow_alert``."""
        self._configure_feedback()
        raw = self.bus.read_feedback(self.ids, fast=True, allow_alert=allow_alert)
        fb = self._decode(raw)
        if self.enabled:
            for k, (joint, i) in enumerate(zip(self.joints, self.ids)):
                lo, hi = joint.limits
                beyond = max(lo - fb.theta[k], fb.theta[k] - hi)
                if not beyond <= IMPLAUSIBLE_BEYOND_LIMITS_RAD:       # (NaN too)
                    raise BusError(i, f"feedback read: joint {joint.name!r} reads {math.degrees(fb.theta[k]):.2f} deg, "
                                      f"{math.degrees(beyond):.0f} deg beyond its limits [{math.degrees(lo):g}, "
                                      f"{math.degrees(hi):g}] deg while driven inside them: a corrupt reading or a "
                                      "slipped horn")
        return fb

    def _decode(self, raw) -> Feedback:
        theta = np.empty(3)
        vel = np.empty(3)
        cur = np.full(3, np.nan)
        hw = np.zeros(3, dtype=int)
        for k, (joint, i) in enumerate(zip(self.joints, self.ids)):
            v = raw[i]
            model = self.bus.model(i)
            theta[k] = float(joint.rad_from_ticks(v["Present Position"]))
            vel[k] = joint.sign * model.velocity_to_rad_s(v["Present Velocity"])
            if self._has_current:
                try:
                    cur[k] = model.current_to_ma(v["Present Current"])
                except UnknownItem:
                    pass
            hw[k] = v.get("Hardware Error Status", 0)
        return Feedback(theta, vel, cur, hw)

    def feedback_from_error(self, exc: ServoError) -> Feedback | None:
        """The feedback a failed read did obtain (all joints), or None."""
        values = getattr(exc, "values", None) or {}
        if all(i in values and isinstance(values[i], dict) for i in self.ids):
            return self._decode(values)
        return None

    def positions(self) -> np.ndarray:
        """Present joint angles (3,) [rad], read one servo at a time (no configuration needed)."""
        ticks = [self.bus.read(i, "Present Position", allow_alert=True) for i in self.ids]
        return self.theta_from_ticks(ticks)

    def torque(self, on: bool) -> None:
        """Torque on (configuring the servos first) or off on every joint."""
        if on:
            self.enable()
        else:
            self.bus.torque(self.ids, False)
            self.enabled = False

    def status(self) -> list[dict]:
        """One row per joint: id, joint, model, firmware, position_deg, temperature_c, voltage_v,
        torque, errors (decoded hardware error names)."""
        rows = []
        for joint in self.joints:
            i = joint.servo_id
            info = self.bus.info(i)
            ticks = self.bus.read(i, "Present Position", allow_alert=True)
            rows.append({
                "id": i, "joint": joint.name, "model": info.model_name, "firmware": info.firmware,
                "position_deg": math.degrees(float(joint.rad_from_ticks(ticks))),
                "temperature_c": float(self.bus.read(i, "Present Temperature", allow_alert=True)),
                "voltage_v": voltage_to_v(self.bus.read(i, "Present Input Voltage", allow_alert=True)),
                "torque": bool(self.bus.read(i, "Torque Enable", allow_alert=True)),
                "errors": list(decode_hardware_error(self.bus.read(i, "Hardware Error Status"))),
            })
        return rows

    # ---- life cycle ---------------------------------------------------------------------------
    def close(self) -> None:
        """Close the bus if this Rig opened it (servos keep their state: holding or free).
        Safe to call more than once."""
        bus = getattr(self, "bus", None)
        if bus is not None and self._own_bus:
            try:
                bus.close()
            except Exception:
                pass
        self.bus = None if self._own_bus else bus

    def __enter__(self) -> "Rig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def release_torque(rig_config, bus: DynamixelBus | None = None) -> dict:
    """Torque off on each joint's servo of ``rig_config``, one at a time, as far as each answers:
    {joint name: None where it was released, else the one-line reason it was not (silent, another
    model, the write refused)}. A servo that cannot be released never stops the others from
    being released (`gimbal torque off` is what a user does when something is wrong; it once
    released none while one servo was silent). A port that fails (PortError) is raised: nothing
    more can be sent. ``bus``: as for Rig (opened from the config and closed here if None)."""
    own = bus is None
    if own:
        b = rig_config.bus
        bus = DynamixelBus(b.port, b.baudrate, timeout_ms=b.timeout_ms, retries=b.retries)
    out: dict = {}
    try:
        for joint in rig_config.joints:
            try:
                try:
                    bus.expect_model(joint.servo_id, joint.servo_model)
                except ServoError:
                    pass        # it answered, with an error byte: present (the write says whether it lands)
                try:
                    bus.write(joint.servo_id, "Torque Enable", 0)
                except ServoError as exc:
                    if exc.error_number:
                        raise   # (the Alert bit alone, a hardware error it reports, does not refuse a write)
                out[joint.name] = None
            except PortError:
                raise
            except BusError as exc:           # silent, garbled, refused, or another model (ModelMismatch)
                out[joint.name] = str(exc)
    finally:
        if own:
            bus.close()
    return out
