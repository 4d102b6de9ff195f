"""A live rig as a MAVLink Gimbal Protocol v2 gimbal device (and its own minimal gimbal manager,
for a ground station without an autopilot), over any pymavlink connection: UDP, TCP or serial.

    conn = open_connection("udpin:127.0.0.1:14560")   # controller.live.mavlink_link; component 154 of system 1
    gimbal = MavlinkGimbal(controller, conn)
    gimbal.start() ... gimbal.close()

What it does (MAVLink 2; message names as in the common message set):

- HEARTBEAT at 1 Hz: type MAV_TYPE_GIMBAL, autopilot MAV_AUTOPILOT_INVALID, system_status ACTIVE,
  STANDBY while retracted (torque off), CRITICAL after a fault or with a servo hardware error.
- MAV_CMD_REQUEST_MESSAGE -> COMMAND_ACK, then the message: GIMBAL_DEVICE_INFORMATION (the rig's
  angle limits and capability flags), GIMBAL_DEVICE_ATTITUDE_STATUS, and with the manager on
  GIMBAL_MANAGER_INFORMATION and GIMBAL_MANAGER_STATUS; MAV_CMD_SET_MESSAGE_INTERVAL for the two
  statuses. Every command addressed to this component is acknowledged (UNSUPPORTED when unknown);
  a broadcast command (target component 0) only when this component acts on it, so it never
  answers for the other components of the system.
- GIMBAL_DEVICE_SET_ATTITUDE: RETRACT (parks, torque off) beats NEUTRAL (home) beats the rest; a
  quaternion (all four finite; any NaN = not given) is an attitude to hold, rates alone a rate to
  follow (NaN axes = 0); an attitude with rates: the attitude wins, reached as fast as the limits
  allow. Frames per controller.live.mavlink_frames. A repeat of the same setpoint is a refresh.
- AUTOPILOT_STATE_FOR_GIMBAL_DEVICE: the vehicle's attitude; attitude setpoints relative to the
  earth or the horizon are re-planned from each update, with the rate at which the target turns
  against the base, so the camera holds its earth-frame attitude while the vehicle turns (within
  the joints). Once one has arrived it must stay fresh (VEHICLE_STALE_S): earth-frame setpoints are
  refused while it is stale.
- GIMBAL_DEVICE_ATTITUDE_STATUS at status_rate_hz (default 10 Hz) to everyone: the measured
  attitude in the vehicle frame with YAW_IN_VEHICLE_FRAME and delta_yaw = the vehicle heading (NaN
  without fresh vehicle state), the measured angular velocity, failure_flags from servo hardware
  errors, a fault (comms / software) and joints held at a limit, NO_MANAGER until a first setpoint;
  flags are the ones in effect (YAW_LOCK for a locked yaw in either frame).
- Manager (on unless manager=False): GIMBAL_MANAGER_SET_ATTITUDE, GIMBAL_MANAGER_SET_PITCHYAW,
  GIMBAL_MANAGER_SET_MANUAL_CONTROL (unitless -1..1: the rig's angle range, its rate limits) and
  MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW (degrees) for gimbal_device_id 0 or this component. RETRACT /
  NEUTRAL act whatever the angles; a NaN angle keeps that axis's demand (the last target, or where
  the camera is without one); an angle on one axis with a rate on the other is refused (FAILED,
  counted); rates must be repeated within control.command_timeout_s. MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE
  sets who is in primary control (then others are refused: DENIED, or ignored and counted). Both
  commands naming another gimbal_device_id (param7) are answered FAILED when addressed to this
  component (silent when broadcast) and change nothing. GIMBAL_MANAGER_STATUS at 5 Hz.
  Manager and device are one component: the manager messages name this component as their
  gimbal_device_id and the device messages carry gimbal_device_id 0, as for a separate device.

Who commands: any sender's GIMBAL_DEVICE_SET_ATTITUDE addressed to this component is taken (a
device has one manager in practice: the autopilot, or this component's own manager); NO_MANAGER is
reported until the first setpoint (device or manager message) or a configured primary control.
YAW_LOCK with YAW_IN_VEHICLE_FRAME (lock is the behaviour, the frame how the number is written):
the yaw is turned into the earth frame with the heading at its arrival and held there.

Accepted addressing: target_system 0 or ours, target_component 0 or ours (ArduPilot addresses the
gimbal, PX4 and MAVSDK broadcast). Everything else is ignored. Counted in the rig's status
(``counters``): mavlink_bad_data (bad CRC, bad frames), mavlink_unknown (unknown message ids),
mavlink_other_target, mavlink_malformed (NaN/inf/zero where a value is needed, bad quaternions),
mavlink_unsupported (well-formed but not carried out: an angle on one axis with a rate on the other),
mavlink_not_in_control, mavlink_earth_frame_stale, mavlink_send_errors, mavlink_internal_errors.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np

from controller.live import mavlink_frames as fr
from controller.live.controller import RigFault
from controller.live.targets import MAX_ANGLE_DEG
from controller.live.mavlink_link import DEFAULT_STATUS_RATE_HZ, M, check_status_rate, quat_field, rate_fields
from controller.rotation import (euler_from_quat, matrix_from_quat, quat_conjugate, quat_from_euler, quat_multiply,
                                 rotvec_from_quat)

__all__ = ["MavlinkGimbal", "Unsupported", "VEHICLE_STALE_S", "HEARTBEAT_HZ", "MANAGER_STATUS_HZ"]

HEARTBEAT_HZ = 1.0
MANAGER_STATUS_HZ = 5.0
VEHICLE_STALE_S = 1.0          # AUTOPILOT_STATE_FOR_GIMBAL_DEVICE older than this is stale
FIRMWARE_VERSION = (0, 1, 0)   # major, minor, patch of this package (GIMBAL_DEVICE_INFORMATION)
MAX_ANGLE_RAD = math.radians(MAX_ANGLE_DEG)  # (controller.live.targets)


class Unsupported(ValueError):
    """A well-formed setpoint the device does not carry out (one line why): counted
    mavlink_unsupported, and a command asking for it is answered MAV_RESULT_FAILED (as ArduPilot)."""


class MavlinkGimbal:
    """The MAVLink side of a RigController on an open pymavlink connection ``conn`` (see
    controller.live.mavlink_link.open_connection, whose sysid/compid it speaks as; see the module docstring).
    ``start()`` serves on a thread; ``close()`` stops it and closes the connection."""

    def __init__(self, controller, conn, status_rate_hz: float = DEFAULT_STATUS_RATE_HZ, manager: bool = True):
        rate = check_status_rate(status_rate_hz)
        self.controller, self.conn, self.manager = controller, conn, manager
        self.sysid, self.compid = conn.mav.srcSystem, conn.mav.srcComponent
        self.cfg = controller.config
        self.axes = fr.joint_axes(self.cfg)
        self.limits = fr.device_limits(self.cfg)
        self.caps = fr.cap_flags(self.cfg)
        self.manual = fr.manual_ranges(self.cfg)
        self.periods = {"status": 1.0 / rate, "manager": 1.0 / MANAGER_STATUS_HZ, "heartbeat": 1.0 / HEARTBEAT_HZ}
        self._thread = None
        self._stop = threading.Event()
        self._t_boot = time.monotonic()
        self.vehicle_q = None              # earth <- body (NED), last good AUTOPILOT_STATE
        self.vehicle_omega = np.zeros(3)   # body frame (FRD) rad/s, from successive attitudes
        self._vehicle_t = -math.inf        # monotonic s of its arrival
        self._vehicle_boot_us = None
        self.setpoint = None               # (q_mav, flags) of the attitude being held, or None
        self._my_seq = -1
        self.flags = M.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | M.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
        self._vehicle_ok = False
        self._due = {k: 0.0 for k in self.periods}
        self.no_manager = True
        self.primary = (0, 0)
        self.secondary = (0, 0)

    # ---- life cycle ----------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._serve, name="gimbal-mavlink", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                pass
            self.conn = None

    def report_now(self) -> None:
        """Ask the serving thread to send a status and a heartbeat at once (e.g. after a fault)."""
        self._due = {k: 0.0 for k in self.periods}

    # ---- the thread ----------------------------------------------------------------------------
    def _serve(self) -> None:
        now = time.monotonic()
        self._due = {k: now for k in self.periods}
        while not self._stop.is_set():
            now = time.monotonic()
            for kind, period in self.periods.items():
                if period > 0 and now >= self._due[kind]:
                    try:
                        self._send_periodic(kind)
                    except RigFault:
                        pass                         # no status yet (the loop ended before its first tick)
                    except Exception:                # a defect must not end the device: count it, serve on
                        self.controller.counters.add("mavlink_internal_errors")
                    self._due[kind] = max(self._due[kind] + period, now)
            wait = max(0.0, min(self._due[k] for k in self.periods if self.periods[k] > 0) - time.monotonic())
            try:
                msg = self.conn.recv_match(blocking=True, timeout=min(wait, 0.02))
                while msg is not None and not self._stop.is_set():
                    self._dispatch(msg, time.monotonic_ns())
                    msg = self.conn.recv_match(blocking=False)
            except OSError:
                self._stop.wait(0.05)             # a peer gone (UDP refused, serial unplugged): keep serving

    def _send(self, name: str, *args, **kwargs) -> None:
        try:
            getattr(self.conn.mav, name + "_send")(*args, **kwargs)
        except OSError:
            self.controller.counters.add("mavlink_send_errors")

    def _send_periodic(self, kind: str) -> None:
        if kind == "heartbeat":
            self._heartbeat()
        elif kind == "status":
            self._attitude_status()
        elif self.manager:
            self._manager_status()

    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._t_boot) * 1000.0) & 0xFFFFFFFF

    # ---- incoming ------------------------------------------------------------------------------
    def _dispatch(self, msg, received_ns: int) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.controller.counters.add("mavlink_bad_data")
            return
        if kind.startswith("UNKNOWN_"):
            self.controller.counters.add("mavlink_unknown")
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (self.sysid, self.compid):
            return                                   # our own message echoed back
        handler = {
            "COMMAND_LONG": self._command, "COMMAND_INT": self._command,
            "GIMBAL_DEVICE_SET_ATTITUDE": self._device_set_attitude,
            "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE": self._autopilot_state,
            "GIMBAL_MANAGER_SET_ATTITUDE": self._manager_set_attitude,
            "GIMBAL_MANAGER_SET_PITCHYAW": self._manager_set_pitchyaw,
            "GIMBAL_MANAGER_SET_MANUAL_CONTROL": self._manager_manual_control,
        }.get(kind)
        if handler is None:
            return                                   # other traffic on the link: not for a gimbal device
        if not self._for_me(msg):
            self.controller.counters.add("mavlink_other_target")
            return
        try:
            handler(msg, received_ns)
        except RigFault:
            pass                                     # the rig stopped: the status says so to everyone
        except Unsupported:
            self.controller.counters.add("mavlink_unsupported")
        except ValueError:
            self._malformed()                        # values the rig refused (controller.live.targets)
        except Exception:                            # a defect must not end the device: count it, serve on
            self.controller.counters.add("mavlink_internal_errors")

    def _for_me(self, msg) -> bool:
        return msg.target_system in (0, self.sysid) and msg.target_component in (0, self.compid)

    def _malformed(self) -> None:
        self.controller.counters.add("mavlink_malformed")

    def _in_control(self, msg) -> bool:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        return self.primary[0] == 0 or sender == self.primary or sender == self.secondary

    # ---- vehicle state -------------------------------------------------------------------------
    def _vehicle_fresh(self) -> bool:
        return time.monotonic() - self._vehicle_t <= VEHICLE_STALE_S

    def _vehicle(self):
        """The vehicle attitude to use (None: never received; the base is level, heading North)."""
        return self.vehicle_q

    def _autopilot_state(self, msg, received_ns: int) -> None:
        q, bad = quat_field(msg.q)
        if bad or q is None:
            self._malformed()
            return
        now = time.monotonic()
        boot_us = int(msg.time_boot_us)
        if self.vehicle_q is not None and self._vehicle_boot_us is not None:
            dt = (boot_us - self._vehicle_boot_us) * 1e-6
            if not 0.0 < dt < 0.5:
                dt = now - self._vehicle_t
            if 0.0 < dt < 0.5:
                self.vehicle_omega = rotvec_from_quat(quat_multiply(quat_conjugate(self.vehicle_q), q)) / dt
            else:
                self.vehicle_omega = np.zeros(3)
        self.vehicle_q, self._vehicle_t, self._vehicle_boot_us = q, now, boot_us
        self._vehicle_ok = bool(msg.estimator_status & M.ESTIMATOR_ATTITUDE)
        if self.setpoint is not None and self.controller.target_seq == self._my_seq:
            self._hold(received_ns)

    # ---- setpoints -----------------------------------------------------------------------------
    def _device_set_attitude(self, msg, received_ns: int) -> None:
        q, bad_q = quat_field(msg.q)
        rates, bad_r = rate_fields((msg.angular_velocity_x, msg.angular_velocity_y, msg.angular_velocity_z))
        if bad_q or bad_r:
            self._malformed()
            return
        self._setpoint(int(msg.flags), q, rates, received_ns)

    def _manager_ok(self, msg) -> bool:
        if not self.manager:
            return False
        if msg.gimbal_device_id not in (0, self.compid):
            self.controller.counters.add("mavlink_other_target")
            return False
        if not self._in_control(msg):
            self.controller.counters.add("mavlink_not_in_control")
            return False
        return True

    def _manager_set_attitude(self, msg, received_ns: int) -> None:
        if not self._manager_ok(msg):
            return
        q, bad_q = quat_field(msg.q)
        rates, bad_r = rate_fields((msg.angular_velocity_x, msg.angular_velocity_y, msg.angular_velocity_z))
        if bad_q or bad_r:
            self._malformed()
            return
        self._setpoint(int(msg.flags) & 0xFFFF, q, rates, received_ns)

    def _manager_set_pitchyaw(self, msg, received_ns: int) -> None:
        if not self._manager_ok(msg):
            return
        values = np.array([msg.pitch, msg.yaw, msg.pitch_rate, msg.yaw_rate], dtype=float)
        if np.any(np.isinf(values)):
            self._malformed()
            return
        self._pitch_yaw(int(msg.flags) & 0xFFFF, *values, received_ns)

    def _manager_manual_control(self, msg, received_ns: int) -> None:
        """A stick's unitless -1..1 (mavlink_frames.from_manual: the rig's angle range, its rate
        limits), then the same rules as GIMBAL_MANAGER_SET_PITCHYAW; outside -1..1 is malformed."""
        if not self._manager_ok(msg):
            return
        values = fr.from_manual(self.manual, msg.pitch, msg.yaw, msg.pitch_rate, msg.yaw_rate)
        self._pitch_yaw(int(msg.flags) & 0xFFFF, *values, received_ns)

    def _pitch_yaw(self, flags: int, pitch, yaw, pitch_rate, yaw_rate, received_ns: int) -> None:
        """Manager pitch/yaw [rad, rad/s]: RETRACT / NEUTRAL whatever the angles (as for the other
        setpoints), else angles (a NaN one keeps that axis's demand, see _demand_in_frame) or rates.
        ValueError for angles past MAX_ANGLE_DEG (a mistake, not an orientation); Unsupported for
        an angle on one axis with a rate only on the other (an attitude to hold and a turn at once:
        no one target of the rig is both)."""
        if max(abs(pitch) if math.isfinite(pitch) else 0.0, abs(yaw) if math.isfinite(yaw) else 0.0) > MAX_ANGLE_RAD:
            raise ValueError(f"pitch/yaw: angles of at most {MAX_ANGLE_DEG:g} deg")
        if flags & (M.GIMBAL_DEVICE_FLAGS_RETRACT | M.GIMBAL_DEVICE_FLAGS_NEUTRAL):
            self._setpoint(flags, None, np.full(3, np.nan), received_ns)
            return
        angled = math.isfinite(pitch) or math.isfinite(yaw)
        if angled and ((math.isfinite(pitch_rate) and not math.isfinite(pitch))
                       or (math.isfinite(yaw_rate) and not math.isfinite(yaw))):
            raise Unsupported("pitch/yaw: an angle on one axis with a rate on the other")
        if angled:
            cur_yaw, cur_pitch, _ = euler_from_quat(self._demand_in_frame(flags), "ZYX")
            q = quat_from_euler([yaw if math.isfinite(yaw) else cur_yaw,
                                 pitch if math.isfinite(pitch) else cur_pitch, 0.0], "ZYX")
            self._setpoint(flags, q, np.full(3, np.nan), received_ns)
        elif math.isfinite(pitch_rate) or math.isfinite(yaw_rate):
            self._setpoint(flags, None, np.array([math.nan, pitch_rate, yaw_rate]), received_ns)

    def _setpoint(self, flags: int, q, rates, received_ns: int) -> None:
        """An attitude or rate setpoint in MAVLink terms (see the module docstring)."""
        c = self.controller
        self.no_manager = False
        if flags & M.GIMBAL_DEVICE_FLAGS_RETRACT:
            self.setpoint = None
            c.retract()
            return
        if flags & M.GIMBAL_DEVICE_FLAGS_NEUTRAL:
            self.setpoint = None
            c.home()
            return
        earth = fr.yaw_is_earth(flags)
        if earth and self.vehicle_q is not None and not self._vehicle_fresh():
            self.controller.counters.add("mavlink_earth_frame_stale")
            return
        vehicle_frame = flags & M.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
        # an attitude written in the vehicle frame but locked is held in the earth frame (below):
        # the status says YAW_LOCK, the flag in effect
        yaw_locked = earth or bool(q is not None and vehicle_frame and flags & M.GIMBAL_DEVICE_FLAGS_YAW_LOCK)
        roll_locked, pitch_locked = fr.locked_axes(flags)
        self.flags = ((M.GIMBAL_DEVICE_FLAGS_ROLL_LOCK if roll_locked else 0)
                      | (M.GIMBAL_DEVICE_FLAGS_PITCH_LOCK if pitch_locked else 0)
                      | (M.GIMBAL_DEVICE_FLAGS_YAW_LOCK if yaw_locked else 0))
        if q is not None:
            if vehicle_frame and flags & M.GIMBAL_DEVICE_FLAGS_YAW_LOCK and self.vehicle_q is not None:
                # lock = behaviour, frame = how the number is written (2022 redesign): a yaw given
                # relative to the heading but locked is held where it points now, in the earth frame
                q = quat_multiply(fr.yaw_quat(fr.yaw_of(self.vehicle_q)), q)
                flags = (flags & ~M.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME) | M.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
            self.setpoint = (q, flags)
            self._hold(received_ns)
        elif np.any(np.isfinite(rates)):
            self.setpoint = None
            c.rate(fr.vec_rig_from_mav(self._body_rate(flags, rates)), received_ns=received_ns)

    def _hold(self, received_ns: int) -> None:
        """Point at the body target of the held setpoint, arriving with the rate at which it turns
        against a turning vehicle."""
        q, flags = self.setpoint
        vq = self._vehicle()
        q_body = fr.body_target(q, flags, vq)
        w_body = fr.target_rate(q, flags, vq, self.vehicle_omega if self._vehicle_fresh() else np.zeros(3))
        omega = fr.vec_rig_from_mav(w_body) if np.any(w_body) else None
        self.controller.point(quat=fr.rig_from_mav(q_body), omega=omega, received_ns=received_ns)
        self._my_seq = self.controller.target_seq

    def _camera_in_frame(self, flags: int) -> np.ndarray:
        """The measured camera attitude in the setpoint's yaw frame (vehicle or earth), MAVLink."""
        return self._in_frame(fr.mav_from_rig(self.controller.status().q), flags)

    def _demand_in_frame(self, flags: int) -> np.ndarray:
        """The camera attitude last asked for, in the setpoint's yaw frame (MAVLink): what a NaN
        angle keeps ("not given": that axis's demand is unchanged). The held MAVLink setpoint while
        it is the rig's latest target, else the rig's own orientation target (one given over JSON
        lines or from Python, or home); the measured attitude only without either (a rate, a
        retract, nothing yet): filling from the measurement mid-move would drop the demand."""
        c = self.controller
        if self.setpoint is not None and c.target_seq == self._my_seq:
            q, sp_flags = self.setpoint
            return self._in_frame(fr.body_target(q, sp_flags, self._vehicle()), flags)
        st = c.status()
        target = st.requested if st.mode == "hold" else st.target if st.mode == "home" else None
        if target is not None and st.target_seq == c.target_seq:
            return self._in_frame(fr.mav_from_rig(target), flags)
        return self._in_frame(fr.mav_from_rig(st.q), flags)

    def _in_frame(self, q_body, flags: int) -> np.ndarray:
        """A camera attitude relative to the body (MAVLink FRD) in the setpoint's yaw frame."""
        vq = self._vehicle()
        q_vf = fr.vehicle_frame_attitude(q_body, vq)
        if fr.yaw_is_earth(flags) and vq is not None:
            return quat_multiply(fr.yaw_quat(fr.yaw_of(vq)), q_vf)
        return q_vf

    def _body_rate(self, flags: int, rates) -> np.ndarray:
        """Euler-angle rates in the setpoint's frame -> the camera's angular velocity relative to
        the vehicle body (FRD, rad/s)."""
        omega_frame = fr.euler_rates_to_omega(self._camera_in_frame(flags), rates)
        vq = self._vehicle()
        if vq is None:
            return omega_frame
        psi = fr.yaw_of(vq)
        w_vehicle = self.vehicle_omega if self._vehicle_fresh() else np.zeros(3)
        omega_earth = omega_frame if fr.yaw_is_earth(flags) else matrix_from_quat(fr.yaw_quat(psi)) @ omega_frame
        if not fr.yaw_is_earth(flags):
            omega_earth = omega_earth + np.array([0.0, 0.0, (matrix_from_quat(vq) @ w_vehicle)[2]])
        return matrix_from_quat(vq).T @ omega_earth - w_vehicle

    # ---- commands ------------------------------------------------------------------------------
    def _ack(self, msg, result: int) -> None:
        self._send("command_ack", msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _command(self, msg, received_ns: int) -> None:
        direct = msg.target_system == self.sysid and msg.target_component == self.compid
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        is_int = msg.get_type() == "COMMAND_INT"
        p += [msg.x, msg.y, msg.z] if is_int else [msg.param5, msg.param6, msg.param7]
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            self._request_message(msg, p[0], direct)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._set_interval(msg, p[0], p[1], direct)
        elif cmd in (M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE) and self.manager:
            if not self._my_device(p[6]):
                self.controller.counters.add("mavlink_other_target")
                if direct:                               # addressed to us: the command protocol wants an answer
                    self._ack(msg, M.MAV_RESULT_FAILED)
                return                                   # (broadcast: another gimbal's manager answers)
            if cmd == M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
                self._pitchyaw_command(msg, p, received_ns)
            else:
                self._configure(msg, p)
        elif direct:
            self._ack(msg, M.MAV_RESULT_UNSUPPORTED)

    def _message_ids(self) -> dict[int, callable]:
        out = {M.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION: self._device_information,
               M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS: self._attitude_status,
               M.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat}
        if self.manager:
            out[M.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION] = self._manager_information
            out[M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS] = self._manager_status
        return out

    def _request_message(self, msg, p1, direct: bool) -> None:
        send = self._message_ids().get(int(round(p1))) if math.isfinite(p1) else None
        if send is None:
            if direct:
                self._ack(msg, M.MAV_RESULT_DENIED)
            return
        self._ack(msg, M.MAV_RESULT_ACCEPTED)
        send()

    def _set_interval(self, msg, p1, p2, direct: bool) -> None:
        kinds = {M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS: ("status", 1.0 / DEFAULT_STATUS_RATE_HZ)}
        if self.manager:
            kinds[M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS] = ("manager", 1.0 / MANAGER_STATUS_HZ)
        kind = kinds.get(int(round(p1))) if math.isfinite(p1) else None
        if kind is None or not math.isfinite(p2) or (p2 < 0 and p2 != -1) or 0 < p2 < 10_000:
            if direct or kind is not None:
                self._ack(msg, M.MAV_RESULT_DENIED)      # unknown id, or faster than 100 Hz
            return
        name, default = kind
        self.periods[name] = 0.0 if p2 == -1 else (default if p2 == 0 else p2 * 1e-6)
        self._due[name] = time.monotonic()
        self._ack(msg, M.MAV_RESULT_ACCEPTED)

    def _my_device(self, device_id) -> bool:
        """param7 of the manager commands (gimbal_device_id): 0 (all gimbals) or this component."""
        return math.isfinite(device_id) and int(round(device_id)) in (0, self.compid)

    def _pitchyaw_command(self, msg, p, received_ns: int) -> None:
        if not self._in_control(msg):
            self.controller.counters.add("mavlink_not_in_control")
            self._ack(msg, M.MAV_RESULT_DENIED)
            return
        values = np.array(p[:4], dtype=float)
        flags = p[4]
        if np.any(np.isinf(values)) or not math.isfinite(flags) or not 0 <= flags <= 0xFFFFFFFF:
            self._malformed()
            self._ack(msg, M.MAV_RESULT_DENIED)
            return
        pitch, yaw, pitch_rate, yaw_rate = np.radians(values)
        try:
            self._pitch_yaw(int(flags) & 0xFFFF, pitch, yaw, pitch_rate, yaw_rate, received_ns)
        except Unsupported:                              # well-formed, but not something the rig does
            self.controller.counters.add("mavlink_unsupported")
            self._ack(msg, M.MAV_RESULT_FAILED)
            return
        except RigFault:
            self._ack(msg, M.MAV_RESULT_FAILED)
            return
        except ValueError:                               # angles or rates past what a target may ask
            self._malformed()
            self._ack(msg, M.MAV_RESULT_DENIED)
            return
        self._ack(msg, M.MAV_RESULT_ACCEPTED)

    def _configure(self, msg, p) -> None:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())

        def pick(sysid, compid, current):
            if not (math.isfinite(sysid) and math.isfinite(compid)):
                return current
            s, c = int(round(sysid)), int(round(compid))
            if s == -1:
                return current                           # leave unchanged
            if s == -2:
                return sender                            # the sender itself
            if s == -3:
                return (0, 0) if current == sender else current   # release if the sender is in control
            if not (0 <= s <= 255 and 0 <= c <= 255):
                raise ValueError("CONFIGURE: a system or component id outside 0..255")
            return (s, c)

        try:
            primary = pick(p[0], p[1], self.primary)
            secondary = pick(p[2], p[3], self.secondary)
        except ValueError:
            self._malformed()
            self._ack(msg, M.MAV_RESULT_DENIED)
            return
        self.primary, self.secondary = primary, secondary
        if self.primary[0]:
            self.no_manager = False
        self._ack(msg, M.MAV_RESULT_ACCEPTED)

    # ---- outgoing ------------------------------------------------------------------------------
    def _heartbeat(self) -> None:
        st = self.controller.status()
        state = M.MAV_STATE_ACTIVE
        if not st.torque:
            state = M.MAV_STATE_STANDBY
        if st.faults or fr.failure_flags(st, self.axes, False) & fr.CRITICAL_FAILURES:
            state = M.MAV_STATE_CRITICAL
        self._send("heartbeat", M.MAV_TYPE_GIMBAL, M.MAV_AUTOPILOT_INVALID, 0, 0, state)

    def _device_information(self) -> None:
        major, minor, patch = FIRMWARE_VERSION
        version = (patch & 0xFF) << 16 | (minor & 0xFF) << 8 | (major & 0xFF)
        lim = self.limits
        self._send("gimbal_device_information", self._boot_ms(), b"gimbal-controller",
                   self.cfg.name.encode()[:32], b"", version, 0, 0, self.caps, 0,
                   lim["roll"][0], lim["roll"][1], lim["pitch"][0], lim["pitch"][1], lim["yaw"][0], lim["yaw"][1],
                   gimbal_device_id=0, cap_flags2=self.caps)

    def _status_flags(self, st) -> int:
        flags = self.flags | M.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
        if self.vehicle_q is None or (self._vehicle_fresh() and self._vehicle_ok):
            flags |= M.GIMBAL_DEVICE_FLAGS_ACCEPTS_YAW_IN_EARTH_FRAME
        if st.mode == "retract":
            flags |= M.GIMBAL_DEVICE_FLAGS_RETRACT
        elif st.mode == "home":
            flags |= M.GIMBAL_DEVICE_FLAGS_NEUTRAL
        return flags

    def _attitude_status(self) -> None:
        st = self.controller.status()
        vq = self._vehicle()
        q_body = fr.mav_from_rig(st.q)
        w_body = fr.vec_mav_from_rig(st.omega)
        q = fr.vehicle_frame_attitude(q_body, vq)
        if vq is None:
            w, delta_yaw, delta_rate = w_body, math.nan, math.nan
        else:
            psi = fr.yaw_of(vq)
            fresh = self._vehicle_fresh()
            w_vehicle = self.vehicle_omega if fresh else np.zeros(3)
            yaw_rate = float((matrix_from_quat(vq) @ w_vehicle)[2])
            w_earth = matrix_from_quat(vq) @ (w_body + w_vehicle)
            w = matrix_from_quat(fr.yaw_quat(-psi)) @ w_earth - np.array([0.0, 0.0, yaw_rate])
            # a stale heading is not known any more (the spec's NaN), though q keeps the last one
            delta_yaw, delta_rate = (psi, yaw_rate) if fresh else (math.nan, math.nan)
        failures = fr.failure_flags(st, self.axes, self.no_manager)
        self._send("gimbal_device_attitude_status", 0, 0, self._boot_ms(), self._status_flags(st), q,
                   float(w[0]), float(w[1]), float(w[2]), failures, delta_yaw=delta_yaw,
                   delta_yaw_velocity=delta_rate, gimbal_device_id=0)

    def _manager_information(self) -> None:
        lim = self.limits
        self._send("gimbal_manager_information", self._boot_ms(), self.caps, self.compid,
                   lim["roll"][0], lim["roll"][1], lim["pitch"][0], lim["pitch"][1], lim["yaw"][0], lim["yaw"][1])

    def _manager_status(self) -> None:
        st = self.controller.status()
        self._send("gimbal_manager_status", self._boot_ms(), self._status_flags(st), self.compid,
                   self.primary[0], self.primary[1], self.secondary[0], self.secondary[1])
