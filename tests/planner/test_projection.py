"""The nearest reachable attitude (controller.planner.projection) on a camera gimbal whose yaw turns
+-330 deg (more than a turn, so it takes every angle, but not on every turn) and whose roll stops
at +-45 deg: a yaw reference that runs past its stop is held at the stop, never turned a whole turn
round; where the nearest attitude lies on the other inverse branch, its yaw turn follows that
branch's tracked path, so neighbouring samples never go opposite ways round; and the followed
log's joint reference never jumps a whole turn where the plan announces no unwind, also on a
camera whose yaw has less room to turn (+-200 deg), whose plans keep its limits and the log's clock."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.planner import Limits, Planner
from controller.planner.feasibility import inner_limits
from controller.planner.follow import joint_reference
from controller.planner.joint_trajectory import measure
from controller.planner.projection import project_into_limits
from controller.rotation import angle_between
from sim.sensor_logs import KINDS, sensor_log


@pytest.fixture(scope="module")
def camera(rigs):
    rig, planner = rigs["camera_gimbal"]
    return rig.gimbal, inner_limits(rig.limits), planner


def _err(gimbal, theta, q):
    return angle_between(gimbal.forward(theta), q)


@settings(max_examples=150, deadline=None)
@given(st.floats(-12.0, 12.0), st.sampled_from([-1, 1]), st.floats(-85.0, 85.0), st.floats(-60.0, 150.0))
def test_a_yaw_reference_past_its_stop_is_held_there_and_the_attitude_is_still_the_nearest_so(camera, past_deg,
                                                                                              side, roll_deg,
                                                                                              pitch_deg):
    gimbal, limits, _ = camera
    stop = limits.high[0] if side > 0 else limits.low[0]
    theta0 = np.radians([[0.0, roll_deg, pitch_deg]])
    theta0[0, 0] = stop + side * np.radians(past_deg)  # a few degrees either side of the stop
    q = gimbal.forward(theta0)
    out = project_into_limits(gimbal, q, theta0, limits)
    assert limits.contains(out, tol=1e-9).all()
    yaw = out[0, 0]
    # on theta0's turn (within half a turn of it), or held at the stop: never a whole turn round
    at_stop = min(abs(yaw - limits.low[0]), abs(yaw - limits.high[0])) <= 1e-9  # (the search's rounding)
    assert abs(yaw - theta0[0, 0]) <= np.pi + 1e-9 or at_stop
    # and no worse than theta0 clamped into the limits, a reachable attitude on that turn
    clamped = np.clip(theta0, limits.low, limits.high)
    assert _err(gimbal, out, q)[0] <= _err(gimbal, clamped, q)[0] + 1e-9
    if theta0[0, 0] * side > stop * side and abs(np.radians(roll_deg)) <= limits.high[1] and \
            limits.low[2] <= np.radians(pitch_deg) <= limits.high[2]:
        assert yaw == pytest.approx(stop, abs=1e-9)  # only the yaw was past its stop: it stays at it


def test_a_reference_sweeping_past_the_yaw_stop_and_back_is_continuous(camera):
    # rolled 60 deg (out of reach) while the yaw sweeps 4 deg past its stop and back
    gimbal, limits, _ = camera
    s = np.linspace(0.0, 1.0, 401)
    theta0 = np.zeros((s.size, 3))
    theta0[:, 0] = limits.low[0] + np.radians(3.0) - np.radians(7.0) * np.sin(np.pi * s)
    theta0[:, 1] = np.radians(60.0)
    theta0[:, 2] = np.radians(20.0) + 0.3 * s
    out = project_into_limits(gimbal, gimbal.forward(theta0), theta0, limits)
    assert np.abs(np.diff(out, axis=0)).max() < np.radians(1.0)
    past = theta0[:, 0] < limits.low[0]
    assert past.sum() > 100 and np.all(out[past, 0] == limits.low[0])
    assert np.all(np.abs(out[~past, 0] - theta0[~past, 0]) < np.radians(3.0))


def test_where_the_nearest_attitude_is_on_the_other_branch_its_yaw_turn_follows_that_branch(camera):
    # roll 100-110 deg: both branches are past the roll stop, and the nearest attitude (roll held
    # at 45 deg) lies on the branch whose yaw is half a turn from the reference's; either way round
    # is as near, so without the other branch's tracked path neighbouring samples went both ways
    gimbal, limits, _ = camera
    s = np.linspace(0.0, 1.0, 301)
    joints = np.stack((np.radians(-50.0) - 0.2 * s, np.radians(100.0) + 0.17 * s, np.radians(-50.0) + 0.1 * s), axis=1)
    q = gimbal.forward(joints)
    sols = gimbal.inverse(q)  # (n, 2, 3), both branches
    b = int(np.argmin(np.abs(sols[0, :, 0] - joints[0, 0])))
    here = sols[:, b] + 2 * np.pi * np.round((joints - sols[:, b]) / (2 * np.pi))
    there = sols[:, 1 - b] + 2 * np.pi * np.round((here - sols[:, 1 - b]) / (2 * np.pi))
    there[:, 0] = here[:, 0] + (there[:, 0] - here[:, 0] + np.pi) % (2 * np.pi) - np.pi  # its tracked path
    out = project_into_limits(gimbal, q, here, limits, there)
    assert np.all(out[:, 1] == limits.high[1])
    assert np.abs(np.diff(out[:, 0])).max() < np.radians(1.0)
    np.testing.assert_allclose(out[:, 0], there[:, 0], atol=np.radians(2.0))


def _yaw_range(planner, yaw_deg):
    """The camera's planner with its yaw stops at +-yaw_deg (its other limits as they are)."""
    limits = planner.limits
    position = limits.position.copy()
    position[0] = np.radians([-yaw_deg, yaw_deg])
    return Planner(planner.gimbal, Limits(position, limits.velocity, limits.acceleration, limits.jerk),
                   planner.singularity_margin, planner.rate_hz, planner.boresight, planner.gap_threshold_s)


@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("yaw_deg", [330.0, 200.0])
def test_a_followed_camera_reference_never_jumps_a_turn_where_no_unwind_is_announced(camera, kind, yaw_deg):
    # hand-held logs, mostly out of the camera's reach: the joint reference the chains follow turns
    # its yaw a whole turn only at the state changes follow() announces (unwinds, branch switches),
    # with the bundled +-330 deg yaw and with one that has less room to turn (+-200 deg)
    planner = _yaw_range(camera[2], yaw_deg)
    for seed in range(8):
        log = sensor_log(kind, seed, duration_s=10.0)
        ref, theta, _, _, _, changes = joint_reference(planner, log.t, log.q)
        step = np.abs(np.diff(theta, axis=0))
        step[[k - 1 for k, _, _ in changes]] = 0.0
        step = step[ref.valid[1:] & ref.valid[:-1]]
        assert step.max() < 1.5 * np.pi, (seed, np.degrees(step.max()))


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_a_camera_with_less_yaw_room_follows_hand_held_logs_inside_its_limits_on_their_clock(camera, kind):
    planner = _yaw_range(camera[2], 200.0)
    log = sensor_log(kind, 1, duration_s=10.0)
    traj, report = planner.follow(log.t, log.q)
    usage = measure(traj, planner.limits)
    assert not usage.position_miss.any() and usage.worst() <= 1.005, usage
    assert traj.duration == pytest.approx(log.t[-1] - log.t[0], abs=1e-9)  # on the log's clock
    assert report.time_added_s == 0.0
