"""A followed log's first state is one a move from rest can arrive in: a log that starts near a
joint's velocity limit while slowing down (its velocity just before must have been past the
limit), or at a stop moving away from it (it must have come from beyond the stop), starts the plan
from a state a lead-in can end in, so the lead-in from start_theta, and replay's move from where
the joints are (Planner.joint_move to the plan's first state), join the plan without a step in
acceleration and without passing a stop, and the whole move keeps every limit."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.planner.joint_trajectory import measure
from controller.planner.transitions import arrival_rates, planning_limits

RATE = 200.0


def _slowing_log(gimbal, joint, sign, v_frac, decel_dps2, vmax):
    """2 s at 400 Hz: joint `joint` starting at v_frac of its velocity limit (direction `sign`),
    slowing at decel_dps2; the other joints still (inside a camera's reach)."""
    t = np.arange(0.0, 2.0, 1.0 / 400.0)
    v0, a = sign * v_frac * vmax, -sign * np.radians(decel_dps2)
    stop = abs(v0 / a)
    tt = np.minimum(t, stop)
    theta = np.zeros((t.size, 3))
    theta[:, 2] = np.radians(20.0)
    theta[:, joint] += v0 * tt + 0.5 * a * tt * tt
    return t, gimbal.forward(theta)


def _joined_from_rest(planner, t, q, start):
    """The log (t, q) planned with a lead-in from rest at `start` keeps every limit (no step in
    acceleration where they meet, no stop passed); planned on its first sample, the move from rest
    that replay makes to that sample ends exactly in the plan's first state and keeps every limit."""
    traj, _ = planner.follow(t, q, start_theta=start)
    usage = measure(traj, planner.limits)
    assert not usage.position_miss.any() and usage.worst() <= 1.005, usage
    traj, _ = planner.follow(t, q)
    move = planner.joint_move(start, traj.theta[0], traj.theta_dot[0], traj.theta_ddot[0])
    np.testing.assert_allclose(move.theta_dot[-1], traj.theta_dot[0], atol=1e-9)
    np.testing.assert_allclose(move.theta_ddot[-1], traj.theta_ddot[0], atol=1e-9)
    usage = measure(move, planner.limits)
    assert not usage.position_miss.any() and usage.worst() <= 1.005, usage


@settings(max_examples=12, deadline=None)
@given(st.sampled_from([0, 2]), st.sampled_from([-1.0, 1.0]), st.floats(0.97, 0.999), st.floats(900.0, 2300.0))
def test_a_log_that_starts_slowing_from_full_speed_is_joined_from_rest_inside_every_limit(rigs, joint, sign,
                                                                                         v_frac, decel):
    rig, planner = rigs["camera_gimbal"]
    vmax = float(planner.limits.velocity[joint])
    t, q = _slowing_log(rig.gimbal, joint, sign, v_frac, decel, vmax)
    # the log's own first state cannot be arrived in (its velocity a moment before was past the limit)
    pl = planning_limits(planner.limits)
    v0, a0 = np.zeros(3), np.zeros(3)
    v0[joint], a0[joint] = sign * v_frac * vmax, -sign * np.radians(decel)
    _, ta = arrival_rates(pl, v0, a0)
    assert ta[joint] != a0[joint]
    _joined_from_rest(planner, t, q, np.radians([10.0, 0.0, 0.0]))


def test_arrival_rates_clip_only_what_slows_a_joint_faster_than_it_could_have_sped_up(rigs):
    _, planner = rigs["camera_gimbal"]
    pl = planning_limits(planner.limits)
    vmax, jmax = pl.velocity, pl.jerk
    v = np.array([0.99, -0.99, 0.5]) * vmax
    a = np.array([-20.0, 20.0, -3.0])  # slowing (inward), slowing, slowing with room to spare
    tv, ta = arrival_rates(pl, v, a)
    np.testing.assert_array_equal(tv, v)
    room = np.sqrt(2.0 * jmax * (0.999 * vmax - np.abs(v))) * 0.999
    np.testing.assert_allclose(np.abs(ta[:2]), room[:2])
    assert np.sign(ta[0]) == -1 and np.sign(ta[1]) == 1 and ta[2] == a[2]
    # speeding up (outward) is target_rates' business, and at rest nothing is clipped
    tv, ta = arrival_rates(pl, np.zeros(3), np.array([5.0, -5.0, 0.0]))
    np.testing.assert_array_equal(ta, [5.0, -5.0, 0.0])


@settings(max_examples=12, deadline=None)
@given(st.sampled_from([-1.0, 1.0]), st.floats(0.01, 0.5), st.floats(10.0, 120.0), st.floats(0.0, 1000.0))
def test_a_log_that_starts_at_a_stop_moving_away_is_joined_from_rest_without_passing_the_stop(rigs, side, gap_deg,
                                                                                             v_dps, a_dps2):
    # the camera's roll starts a hair inside its stop, already moving away from it: to arrive in
    # that state from rest a move must come from beyond the stop, so the plan starts slower
    rig, planner = rigs["camera_gimbal"]
    stop = float(planner.limits.high[1] if side > 0 else planner.limits.low[1])
    t = np.arange(0.0, 0.25, 1.0 / 400.0)  # (it ends well inside the other stop)
    theta = np.zeros((t.size, 3))
    theta[:, 1] = stop - side * (np.radians(gap_deg) + np.radians(v_dps) * t + 0.5 * np.radians(a_dps2) * t * t)
    _joined_from_rest(planner, t, rig.gimbal.forward(theta), np.zeros(3))
