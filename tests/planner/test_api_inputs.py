"""The planner's Python API at the edges of its inputs: a quaternion means the same rotation at
any scale; what no rig can do (a state far past the limits, an end rate past them, a time that is
not a number, a speed past any replay's) is a ValueError naming the argument, never an internal
error or a silently different result."""
from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config import load_rig
from controller.planner import MAX_FOLLOW_SPEED, Planner

ROOT = Path(__file__).resolve().parents[2]
CAMERA = load_rig(ROOT / "config" / "camera_gimbal.toml")
PLANNER = Planner.from_config(CAMERA)
TARGET = np.array([0.9, 0.1, 0.2, 0.3]) / np.linalg.norm([0.9, 0.1, 0.2, 0.3])


@settings(max_examples=25, deadline=None)
@given(exponent=st.integers(-300, 300), sign=st.sampled_from([1.0, -1.0]))
def test_a_target_quaternion_is_the_same_rotation_at_any_scale(exponent, sign):
    # (1e200 overflowed the norm and was refused as "zero, NaN or inf")
    with warnings.catch_warnings():
        warnings.simplefilter("error")                    # no overflow warning either
        traj, _ = PLANNER.move(np.zeros(3), sign * 10.0 ** exponent * TARGET)
    ref, _ = PLANNER.move(np.zeros(3), TARGET)
    assert np.array_equal(traj.t, ref.t) and np.allclose(traj.theta, ref.theta, atol=1e-12)


def test_a_log_sample_is_the_same_rotation_at_any_scale():
    # (a sample scaled by 1e300 was called zero, by an internal class: "QuaternionSpline: quats[5] is zero")
    t = np.linspace(0.0, 2.0, 41)
    q = np.column_stack((np.ones(41), np.zeros(41), np.zeros(41), np.linspace(0.0, 0.3, 41)))
    scaled = q.copy()
    scaled[5] *= 1e300
    scaled[9] *= 1e-8
    ref, _ = PLANNER.follow(t, q)
    traj, _ = PLANNER.follow(t, scaled)
    assert np.allclose(traj.theta, ref.theta, atol=1e-12)
    q[5] = 0.0
    with pytest.raises(ValueError, match=r"quats\[5\] is zero, not a rotation"):
        PLANNER.follow(t, q)


@pytest.mark.parametrize("rates, part", [
    (([1e8, 0, 0], [0, 0, 0]), "theta_dot"), (([0, 0, 0], [1e5, 0, 0]), "theta_ddot"),
    (([1e300, 0, 0], [0, 0, 0]), "theta_dot"), (([0, 0, 100.0], [0, 0, 0]), "theta_dot"),
], ids=["1e8 rad/s", "1e5 rad/s2", "1e300 rad/s", "100 rad/s"])
def test_a_state_far_past_the_limits_is_refused_naming_it(rates, part):
    # (1e8 rad/s ended in AttributeError: 'NoneType' object has no attribute 'tolist'; 100 rad/s
    # in a plan of half an hour through the stops)
    state = ([0.5, 0.2, 0.3], *rates)
    for plan in (lambda: PLANNER.retarget(state, TARGET), lambda: PLANNER.online().to_orientation(state, TARGET)):
        with pytest.raises(ValueError, match=rf"state\.{part}: .* past 10 times its limit"):
            plan()


def test_a_state_within_its_limits_still_plans():
    lim = CAMERA.limits
    state = ([0.5, 0.2, 0.3], list(0.9 * lim.velocity), [0.0, 0.0, 0.0])
    plan = PLANNER.online().to_orientation(state, TARGET)
    assert plan.duration > 0 and np.allclose(plan.sample(np.array([0.0]))[0][0], state[0])


@pytest.mark.parametrize("end_dot, end_ddot, message", [
    ([50.0, 0, 0], None, r"end_theta_dot: joint 'yaw' at 50 rad/s is past its limit"),
    ([1e300, 0, 0], None, r"end_theta_dot: joint 'yaw' .* past its limit"),
    ([math.nan, 0, 0], None, r"end_theta_dot: expected three finite numbers"),
    ([0, math.inf, 0], None, r"end_theta_dot: expected three finite numbers"),
    (None, [0, 0, 1e6], r"end_theta_ddot: joint 'pitch' .* past its limit"),
], ids=["50 rad/s", "1e300 rad/s", "NaN", "inf", "1e6 rad/s2"])
def test_joint_move_refuses_an_end_state_it_would_not_arrive_in(end_dot, end_ddot, message):
    # (it clipped the end rate to the limit, and NaN to 0, and returned a move to another state)
    with pytest.raises(ValueError, match=message):
        PLANNER.joint_move(np.zeros(3), [1.0, 0.2, 0.3], end_dot, end_ddot)


def test_joint_move_arrives_in_the_end_state_asked_for():
    v = 0.5 * CAMERA.limits.velocity
    traj = PLANNER.joint_move(np.zeros(3), [1.0, 0.2, 0.3], v)
    assert np.allclose(traj.theta[-1], [1.0, 0.2, 0.3]) and np.allclose(traj.theta_dot[-1], v, atol=1e-6)


@pytest.mark.parametrize("t", [math.nan, None, math.inf, [0.1, -math.inf], "a"], ids=["NaN", "None", "inf", "-inf", "text"])
def test_sampling_at_a_time_that_is_not_a_number_is_refused(t):
    # (NaN and None gave NaN joint angles)
    traj, _ = PLANNER.move(np.zeros(3), TARGET)
    with pytest.raises(ValueError, match=r"sample: t must be"):
        traj.sample(t)


def test_follow_refuses_a_max_speed_past_any_replay():
    # (1e103 was taken, and overflowed only when the report's max_exact_speed was read)
    t = np.linspace(0.0, 1.0, 21)
    q = np.column_stack((np.ones(21), np.zeros((21, 2)), np.linspace(0.0, 0.2, 21)))
    with pytest.raises(ValueError, match=r"max_speed must be a positive number up to 1e\+06"):
        PLANNER.follow(t, q, max_speed=1e103)
    _, report = PLANNER.follow(t, q, max_speed=MAX_FOLLOW_SPEED)
    assert math.isfinite(report.max_exact_speed)


def test_malformed_arguments_are_named():
    with pytest.raises(ValueError, match=r"target_q: expected a quaternion"):
        PLANNER.move(np.zeros(3), "abc")
    with pytest.raises(ValueError, match=r"start_theta: expected three joint angles"):
        PLANNER.move("abc", TARGET)


def test_retarget_takes_a_target_quaternion_at_any_scale_as_move_does():
    # (the online planner's own check refused 1e200, whose norm overflowed, where move took it)
    state = ([0.5, 0.2, 0.3], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    ref, _ = PLANNER.retarget(state, TARGET)
    traj, _ = PLANNER.retarget(state, 1e200 * TARGET)
    assert np.array_equal(traj.t, ref.t) and np.allclose(traj.theta, ref.theta, atol=1e-12)
