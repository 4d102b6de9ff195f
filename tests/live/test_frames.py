"""controller.live.mavlink_frames: MAVLink FRD/NED <-> the rig's FLU base, setpoint frames, status
frames, limits and flags; pymavlink's own Quaternion (ZYX, roll/pitch/yaw) and scipy are the
oracles, hypothesis the driver."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mav
from pymavlink.quaternion import Quaternion
from scipy.spatial.transform import Rotation

from controller.config import load_rig
from controller.live import mavlink_frames as fr
from controller.live.status import Status
from controller.rotation import angle_between, quat_apply, quat_multiply

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAMERA = load_rig(os.path.join(ROOT, "config", "camera_gimbal.toml"))
ATTITUDE = load_rig(os.path.join(ROOT, "config", "attitude_rig.toml"))

angle = st.floats(-math.pi, math.pi, allow_nan=False)
half = st.floats(-1.5, 1.5, allow_nan=False)
LOCKED_VEHICLE = mav.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | mav.GIMBAL_DEVICE_FLAGS_PITCH_LOCK | mav.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
LOCKED_EARTH = mav.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | mav.GIMBAL_DEVICE_FLAGS_PITCH_LOCK | mav.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME


def mavq(roll, pitch, yaw):
    return np.array(Quaternion([roll, pitch, yaw]).q, dtype=float)


def same(q0, q1, tol=1e-9):
    return float(angle_between(q0, q1)) < tol


def test_pitch_down_in_mavlink_looks_down_on_the_rig():
    q_rig = fr.rig_from_mav(mavq(0.0, math.radians(-30), 0.0))
    forward = quat_apply(q_rig, np.array([1.0, 0.0, 0.0]))      # the camera's boresight, base frame (z up)
    assert forward[2] == pytest.approx(-0.5)                      # 30 deg below the horizon
    # ... and that is +30 deg on the camera gimbal's pitch joint (positive tilts down)
    theta = CAMERA.gimbal.nearest(q_rig, np.zeros(3), CAMERA.limits.position)
    assert np.degrees(theta) == pytest.approx([0.0, 0.0, 30.0], abs=1e-9)
    # MAVLink yaw +right is -yaw on the FLU rig
    theta = CAMERA.gimbal.nearest(fr.rig_from_mav(mavq(0.0, 0.0, math.radians(40))), np.zeros(3), CAMERA.limits.position)
    assert np.degrees(theta) == pytest.approx([-40.0, 0.0, 0.0], abs=1e-9)


@given(angle, half, angle)
def test_the_change_of_basis_is_d_r_d_and_its_own_inverse(roll, pitch, yaw):
    q = mavq(roll, pitch, yaw)
    d = np.diag([1.0, -1.0, -1.0])
    r_rig = Rotation.from_quat(fr.rig_from_mav(q)[[1, 2, 3, 0]]).as_matrix()
    r_mav = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
    assert np.allclose(r_rig, d @ r_mav @ d, atol=1e-12)
    assert np.allclose(fr.mav_from_rig(fr.rig_from_mav(q)), q)
    v = np.array([roll, pitch, yaw])
    assert np.allclose(fr.vec_rig_from_mav(v), d @ v)


@settings(max_examples=60)
@given(angle, half, angle, angle, st.floats(-0.5, 0.5), st.floats(-0.5, 0.5))
def test_locked_vehicle_frame_target_reads_back_as_itself(roll, pitch, yaw, v_yaw, v_pitch, v_roll):
    """Roll/pitch to the horizon, yaw to the heading: the status (vehicle frame) of a camera at the
    body target is the setpoint itself, whatever the vehicle's attitude."""
    q = mavq(roll, pitch, yaw)
    vq = mavq(v_roll, v_pitch, v_yaw)
    body = fr.body_target(q, LOCKED_VEHICLE, vq)
    assert same(fr.vehicle_frame_attitude(body, vq), q)
    # earth frame: the camera's earth attitude is the setpoint
    body = fr.body_target(q, LOCKED_EARTH, vq)
    assert same(quat_multiply(vq, body), q)


@given(angle, half, angle, angle)
def test_frame_rules_of_the_flags(roll, pitch, yaw, heading):
    q = mavq(roll, pitch, yaw)
    vq = mavq(0.0, 0.0, heading)
    vehicle = fr.body_target(q, LOCKED_VEHICLE, vq)
    legacy_follow = fr.body_target(q, 0, vq)            # ArduPilot's flags = 0: yaw follows the vehicle
    legacy_lock = fr.body_target(q, mav.GIMBAL_DEVICE_FLAGS_YAW_LOCK, vq)   # legacy: YAW_LOCK = earth
    earth = fr.body_target(q, LOCKED_EARTH, vq)
    assert same(vehicle, q) and same(legacy_follow, q)            # a level vehicle: body = vehicle frame
    assert same(legacy_lock, earth)
    assert same(quat_multiply(fr.yaw_quat(heading), earth), q)
    # no vehicle state: a level base heading North, every frame the same
    assert same(fr.body_target(q, LOCKED_EARTH, None), q)


def test_follow_axes_add_the_vehicles_angle():
    flags = mav.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME | mav.GIMBAL_DEVICE_FLAGS_ROLL_LOCK   # pitch follows
    vq = mavq(0.0, math.radians(10), 0.0)                       # the vehicle noses up 10 deg
    body = fr.body_target(mavq(0.0, math.radians(-30), 0.0), flags, vq)
    assert math.degrees(Quaternion(list(body)).euler[1]) == pytest.approx(-30.0, abs=1e-9)   # -30 from the nose
    locked = fr.body_target(mavq(0.0, math.radians(-30), 0.0), LOCKED_VEHICLE, vq)
    assert math.degrees(Quaternion(list(locked)).euler[1]) == pytest.approx(-40.0, abs=1e-9)  # -30 from the horizon


@settings(max_examples=60)
@given(angle, st.floats(-1.4, 1.4), angle, st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
def test_euler_rates_move_the_euler_angles_at_those_rates(roll, pitch, yaw, r_rate, p_rate, y_rate):
    q = mavq(roll, pitch, yaw)
    omega = fr.euler_rates_to_omega(q, [r_rate, p_rate, y_rate])
    dt = 1e-6
    step = Rotation.from_rotvec(omega * dt) * Rotation.from_quat(q[[1, 2, 3, 0]])   # omega in the reference frame
    later = step.as_quat()[[3, 0, 1, 2]]
    e0, e1 = np.array(Quaternion(list(q)).euler), np.array(Quaternion(list(later)).euler)
    d = (e1 - e0 + math.pi) % (2 * math.pi) - math.pi
    assert np.allclose(d / dt, [r_rate, p_rate, y_rate], atol=1e-3)


def test_a_turning_vehicle_turns_an_earth_held_target_the_other_way():
    q = mavq(0.0, math.radians(-20), 0.0)
    vq = mavq(0.0, 0.0, math.radians(30))
    w = fr.target_rate(q, LOCKED_EARTH, vq, np.array([0.0, 0.0, 0.4]))     # yawing right at 0.4 rad/s
    assert np.allclose(w, [0.0, 0.0, -0.4], atol=1e-6)
    assert not np.any(fr.target_rate(q, LOCKED_EARTH, vq, np.zeros(3)))


def test_device_limits_and_caps_from_the_configs():
    lim = fr.device_limits(CAMERA)
    assert np.degrees(lim["roll"]) == pytest.approx([-45.0, 45.0])
    assert np.degrees(lim["pitch"]) == pytest.approx([-90.0, 45.0])      # joint -45..135 (down is +) -> up 45, down past 90
    assert np.degrees(lim["yaw"]) == pytest.approx([-180.0, 180.0])      # +-330: every heading
    assert fr.joint_axes(CAMERA) == ("yaw", "roll", "pitch")
    caps = fr.cap_flags(CAMERA)
    for name in ("HAS_ROLL_AXIS", "HAS_PITCH_AXIS", "HAS_YAW_AXIS", "HAS_NEUTRAL", "HAS_RETRACT", "HAS_YAW_LOCK",
                 "SUPPORTS_YAW_IN_EARTH_FRAME"):
        assert caps & getattr(mav, "GIMBAL_DEVICE_CAP_FLAGS_" + name), name
    assert not caps & mav.GIMBAL_DEVICE_CAP_FLAGS_SUPPORTS_INFINITE_YAW
    assert caps < 65536                                                   # fits cap_flags (uint16)
    assert fr.joint_axes(ATTITUDE) == ("yaw", "pitch", "roll")
    assert not fr.cap_flags(ATTITUDE) & mav.GIMBAL_DEVICE_CAP_FLAGS_HAS_RETRACT   # no retract pose configured
    assert np.degrees(fr.device_limits(ATTITUDE)["pitch"]) == pytest.approx([-90.0, 90.0])


def _status(**kw):
    base = dict(t=0.0, mode="hold", q=np.array([1.0, 0, 0, 0]), theta=np.zeros(3), theta_cmd=np.zeros(3),
                omega=np.zeros(3), target=None, requested=None, rate=None, error_deg=0.0, pointing_error_deg=0.0,
                margin_deg=90.0, moving=False, clamped=False, notes=(), at_limit=(False, False, False),
                hardware_errors=((), (), ()), faults=(), torque=True)
    base.update(kw)
    return Status(**base)


def test_failure_flags_from_servo_errors_faults_and_limits():
    axes = fr.joint_axes(CAMERA)
    assert fr.failure_flags(_status(), axes, False) == 0
    assert fr.failure_flags(_status(), axes, True) == mav.GIMBAL_DEVICE_ERROR_FLAGS_NO_MANAGER
    st = _status(hardware_errors=((), ("overload",), ("input_voltage",)))
    assert fr.failure_flags(st, axes, False) == mav.GIMBAL_DEVICE_ERROR_FLAGS_MOTOR_ERROR | mav.GIMBAL_DEVICE_ERROR_FLAGS_POWER_ERROR
    st = _status(at_limit=(False, True, False))                 # the roll joint held at its stop
    assert fr.failure_flags(st, axes, False) == mav.GIMBAL_DEVICE_ERROR_FLAGS_AT_ROLL_LIMIT
    st = _status(faults=("servo 2 timed out",), fault_kind="timeout")
    assert fr.failure_flags(st, axes, False) == mav.GIMBAL_DEVICE_ERROR_FLAGS_COMMS_ERROR
    st = _status(faults=("boom",), fault_kind="internal")
    assert fr.failure_flags(st, axes, False) & fr.CRITICAL_FAILURES


def test_manual_control_spans_the_device_limits_and_the_joint_rate():
    ranges = fr.manual_ranges(CAMERA)                                     # pitch -90..45, yaw +-180, 240 deg/s
    deg = lambda values: np.degrees(np.array(values, dtype=float))
    assert deg(fr.from_manual(ranges, 0.0, 0.0, 0.0, 0.0)) == pytest.approx([0, 0, 0, 0])   # centred: level, ahead
    assert deg(fr.from_manual(ranges, -1.0, 1.0, 1.0, -0.5)) == pytest.approx([-90, 180, 240, -120])
    assert deg(fr.from_manual(ranges, 0.5, -0.25, math.nan, math.nan))[:2] == pytest.approx([22.5, -45])
    assert np.isnan(fr.from_manual(ranges, math.nan, 0.0, math.nan, 0.0)[0])             # NaN stays "not given"
    for bad in (1.01, -2.0, math.inf):
        with pytest.raises(ValueError, match="-1..1"):
            fr.from_manual(ranges, bad, 0.0, math.nan, math.nan)
    assert fr.from_manual({"pitch": (0.2, 1.0, 1.0), "yaw": (-1.0, 1.0, 2.0)}, -1.0, 0.0, 0.0, 1.0) == (0.2, 0.0, 0.0, 2.0)
