"""Planner moves and JointTrajectory (controller.planner): limits at 1 kHz, arrival, start, margin."""
import itertools
import math

import numpy as np
import pytest
import ruckig
from hypothesis import example, given, settings, strategies as st

from controller.config import load_rig
from controller.kinematics import UnreachableError
from controller.planner import JointTrajectory, Limits, Planner, PlanReport
from controller.rotation import angle_between, quat_from_euler
from controller.planner.joint_trajectory import measure
from controller.kinematics import Gimbal
from controller.planner.geodesic import closest_approach
from controller.planner.solutions import exact_solutions, split_window
from controller.planner.straight import (check_plan_length, longest_move_s, rest_to_rest_time, straight_durations,
                                         straight_move)
from controller.planner.timing import HermitePath, parametrize, realise, scaled_timing
from controller.trajectory import SlerpSegment

RIGS = ["config/camera_gimbal.toml", "config/attitude_rig.toml"]
TOL = 1.005  # 0.5 % over a limit at 1 kHz is the most allowed


@pytest.fixture(scope="module", params=RIGS)
def rig(request, project_root):
    return load_rig(project_root / request.param)


def _random_joints(rng, limits, n):
    lo = np.maximum(limits.low, -2 * np.pi)
    hi = np.minimum(limits.high, 2 * np.pi)
    return rng.uniform(lo, hi, size=(n, 3))


def _check_move(planner, start, target, traj, report):
    limits = planner.limits
    usage = measure(traj, limits)
    assert usage.velocity.max() <= TOL, usage
    assert usage.acceleration.max() <= TOL, usage
    assert usage.jerk.max() <= TOL, usage
    assert np.all(usage.position_miss == 0.0)
    assert np.array_equal(traj.theta[0], start)  # start exact
    assert np.all(traj.theta_dot[0] == 0) and np.all(traj.theta_dot[-1] == 0)  # rest to rest
    assert angle_between(planner.gimbal.forward(traj.theta[-1]), target) < 1e-9  # arrival
    if report.path == "geodesic":  # the short arc keeps the margin; joint space has no lock to keep
        assert report.min_singularity_margin_deg >= math.degrees(planner.singularity_margin) - 1e-6
    assert report.duration == pytest.approx(traj.duration)


def _yardstick(planner, start, target):
    """ruckig's synchronised rest-to-rest duration to the best of the target's solutions (both
    branches, whole turns next to the start, inside the limits), the ruckig way: 3 DoF."""
    lim = planner.limits
    inp = ruckig.InputParameter(3)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = lim.velocity.tolist(), lim.acceleration.tolist(), lim.jerk.tolist()
    inp.current_position = list(map(float, start))
    best = math.inf
    for sol in planner.gimbal.inverse(target):
        turns = [[x for x in sol[j] + 2 * np.pi * (np.round((start[j] - sol[j]) / (2 * np.pi)) + np.array([-1, 0, 1]))
                  if lim.low[j] <= x <= lim.high[j]] for j in range(3)]
        for end in itertools.product(*turns):
            inp.target_position = list(end)
            traj = ruckig.Trajectory(3)
            ruckig.Ruckig(3).calculate(inp, traj)
            best = min(best, traj.duration)
    return best


def test_random_moves_keep_every_limit(rig):
    planner = Planner.from_config(rig)
    rng = np.random.default_rng(7)
    starts = _random_joints(rng, rig.limits, 12)
    targets = rig.gimbal.forward(_random_joints(rng, rig.limits, 12))
    for start, target in zip(starts, targets):
        traj, report = planner.move(start, target)
        _check_move(planner, start, target, traj, report)


def test_geodesic_is_followed_exactly(rig):
    planner = Planner.from_config(rig)
    rng = np.random.default_rng(8)
    done = 0
    for start, target in zip(_random_joints(rng, rig.limits, 10), rig.gimbal.forward(_random_joints(rng, rig.limits, 10))):
        traj, report = planner.move(start, target)
        if report.path == "geodesic":
            assert report.orientation_error_max_deg < 1e-4
            done += 1
    assert done >= 3


def test_move_over_the_top_goes_straight_through_the_lock_in_joint_space(project_root):
    rig = load_rig(project_root / "config/attitude_rig.toml")
    planner = Planner.from_config(rig)
    start = np.radians([0.0, 70.0, 0.0])
    target = quat_from_euler(np.radians([0.0, 110.0, 0.0]), "ZYX")  # geodesic passes over vertical
    traj, report = planner.move(start, target)
    _check_move(planner, start, target, traj, report)
    assert report.path == "joint-space"
    # the pitch joint alone, 70 -> 110 deg through the lock: no 180 deg turn of yaw and roll
    np.testing.assert_allclose(traj.theta[-1], np.radians([0.0, 110.0, 0.0]), atol=1e-12)
    assert np.all(traj.theta[:, [0, 2]] == 0.0)
    assert report.min_singularity_margin_deg < 1e-6  # it does pass the lock, in joint space
    assert traj.duration <= _yardstick(planner, start, target) + 1e-3  # whole milliseconds
    assert any("inside the singularity margin" in n for n in report.notes)
    assert any("no joint rate grows there" in n for n in report.notes)


ISSUE_11_MOVES = [  # (start joints deg, ZYX target deg): each once asked numpy for GiB to PiB
    ((0.0, 0.0, 0.0), (10.0, 90.0, 0.0)),  # gimbal point --euler 10 90 0 from home: 22.8 PiB
    ((0.0, 90.0, 0.0), (30.0, 20.0, 10.0)),  # 3.5 GiB
    ((20.0, 90.0, -20.0), (0.0, 0.0, 0.0)),  # 46 TiB
    ((0.0, 90.0, 0.0), (10.0, 89.9999999, 0.0)),  # 352 MiB
    ((0.0, 90.0, 0.0), (50.0, 90.0, 0.0)),  # took 87 s; the roll joint alone needs about 0.3 s
]


@pytest.mark.parametrize("start_deg, target_deg", ISSUE_11_MOVES)
def test_moves_at_the_lock_are_ordinary(project_root, start_deg, target_deg):
    rig = load_rig(project_root / "config/attitude_rig.toml")
    planner = Planner.from_config(rig)
    start = np.radians(start_deg)
    target = quat_from_euler(np.radians(target_deg), "ZYX")
    traj, report = planner.move(start, target)
    _check_move(planner, start, target, traj, report)
    assert traj.duration <= 1.25 * _yardstick(planner, start, target) + 0.05
    assert traj.t.shape[0] == round(traj.duration * 1000) + 1  # 1 kHz samples, nothing more
    assert report.path == "joint-space" and any("the lock" in n for n in report.notes)


def test_at_the_lock_the_split_between_outer_and_inner_joint_is_chosen_for_time(project_root):
    rig = load_rig(project_root / "config/attitude_rig.toml")
    planner = Planner.from_config(rig)
    # At pitch 90 deg only yaw - roll matters: 50 deg of it, shared as 25 deg each, not 50 on one.
    traj, _ = planner.move(np.radians([0.0, 90.0, 0.0]), quat_from_euler(np.radians([50.0, 90.0, 0.0]), "ZYX"))
    np.testing.assert_allclose(np.degrees(traj.theta[-1]), [25.0, 90.0, -25.0], atol=1e-9)
    assert traj.duration == pytest.approx(rest_to_rest_time(np.radians(25.0), *(x[0] for x in (
        rig.limits.velocity, rig.limits.acceleration, rig.limits.jerk))), abs=1e-3)
    assert traj.duration < 0.25  # the 50 deg on one joint take 0.333 s


def test_the_geodesic_is_preferred_where_it_is_nearly_as_fast(project_root):
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    planner = Planner.from_config(rig)
    start = np.radians([10.0, 5.0, 20.0])
    target = rig.gimbal.forward(np.radians([60.0, -10.0, 45.0]))
    traj, report = planner.move(start, target)
    _check_move(planner, start, target, traj, report)
    assert report.path == "geodesic"
    assert report.orientation_error_max_deg < 1e-6  # on the short arc all along
    best = _yardstick(planner, start, target)
    assert best - 1e-3 <= traj.duration <= 1.25 * best + 0.05
    assert report.time_added_s == pytest.approx(traj.duration - best, abs=2e-3)


@pytest.mark.parametrize("start_deg, end_deg, why", [
    ((60.0, -160.0, 20.0), (-80.0, 140.0, -160.0), "would take longer than the bound"),  # timed, then refused
    ((110.0, -120.0, 80.0), (130.0, -40.0, 20.0), "alone needs more than the bound"),  # refused untimed
])
def test_a_geodesic_slower_than_the_bound_gives_way_to_the_joint_move(project_root, start_deg, end_deg, why):
    # Clear of the lock, but the short arc winds the joints the long way round.
    rig = load_rig(project_root / "config/attitude_rig.toml")
    planner = Planner.from_config(rig)
    start = np.radians(start_deg)
    target = rig.gimbal.forward(np.radians(end_deg))
    traj, report = planner.move(start, target)
    _check_move(planner, start, target, traj, report)
    assert report.path == "joint-space"
    assert any(n.startswith("joint-space: ") and why in n for n in report.notes), report.notes
    assert traj.duration <= _yardstick(planner, start, target) + 1e-3


def test_memory_guard_refuses_plans_longer_than_the_longest_move(project_root):
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    longest = longest_move_s(rig.limits)
    # the yaw joint across its whole 660 deg at 240 deg/s: 2.75 s, plus its ramps
    assert longest == pytest.approx(rest_to_rest_time(np.radians(660.0), np.radians(240.0), np.radians(2400.0),
                                                      np.radians(48000.0)))
    check_plan_length(1.25 * longest + 0.05, 1000.0, rig.limits)  # the longest a move may last: fine
    with pytest.raises(ValueError, match=r"would last 3\.2e\+12 s .*longer than the 3\.675 s"):
        check_plan_length(3.2e12, 1000.0, rig.limits)
    with pytest.raises(ValueError, match="would last nan s"):
        check_plan_length(float("nan"), 1000.0, rig.limits)
    # the timing layer asks the guard before it allocates anything
    grid = np.linspace(0.0, 1.0, 5)
    path = HermitePath(grid, np.outer(grid, [1.0, 0.0, 0.0]), np.tile([1.0, 0.0, 0.0], (5, 1)), np.zeros((5, 3)))
    timing = scaled_timing(parametrize(path, rig.limits), 1e15)
    with pytest.raises(ValueError, match="move plan refused"):
        realise(path, timing, 1000.0, rig.limits)


def test_camera_yaw_takes_the_way_inside_its_stops(project_root):
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    planner = Planner.from_config(rig)
    start = np.radians([320.0, 0.0, 0.0])
    target = quat_from_euler(np.radians([-20.0, 0.0, 0.0]), "ZYX")  # +20 deg would pass the 330 stop
    traj, report = planner.move(start, target)
    _check_move(planner, start, target, traj, report)
    assert np.degrees(traj.theta[:, 0]).max() <= 330.0 + 1e-9
    assert np.degrees(traj.theta[-1, 0]) == pytest.approx(-20.0, abs=1e-6)


def test_unreachable_target_names_the_joint(project_root):
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    planner = Planner.from_config(rig)
    target = quat_from_euler(np.radians([0.0, 0.0, 80.0]), "ZYX")  # 80 deg roll; roll stops at 45
    with pytest.raises(UnreachableError, match="roll") as info:
        planner.move(np.zeros(3), target)
    assert info.value.miss > 0


def test_bad_input_is_a_clear_value_error(project_root):
    planner = Planner.from_config(load_rig(project_root / "config/camera_gimbal.toml"))
    with pytest.raises(ValueError, match="target_q"):
        planner.move(np.zeros(3), [np.nan, 0, 0, 1])
    with pytest.raises(ValueError, match="shape"):
        planner.move(np.zeros(2), [1, 0, 0, 0])
    with pytest.raises(ValueError, match="joint 'roll'.*outside its position limits"):
        planner.move(np.radians([0, 60, 0]), [1, 0, 0, 0])


def test_joint_trajectory_sample_is_consistent_with_its_derivatives(project_root, tmp_path):
    rig = load_rig(project_root / "config/attitude_rig.toml")
    traj, _ = Planner.from_config(rig).move(np.zeros(3), quat_from_euler(np.radians([50, 30, -70]), "ZYX"))
    t = np.linspace(0.01, traj.duration - 0.01, 300)
    h = 1e-5
    th, thd, thdd = traj.sample(t)
    np.testing.assert_allclose((traj.sample(t + h)[0] - traj.sample(t - h)[0]) / (2 * h), thd, atol=1e-6)
    np.testing.assert_allclose((traj.sample(t + h)[1] - traj.sample(t - h)[1]) / (2 * h), thdd, atol=1e-4)
    np.testing.assert_array_equal(traj.sample(traj.t)[0], traj.theta)
    path = tmp_path / "traj.csv"
    traj.to_csv(path)
    header = path.read_text().splitlines()[0]
    assert header.startswith("t_s,") and "_rad_s2" in header
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    np.testing.assert_allclose(data[:, 1:4], traj.theta, rtol=1e-8, atol=1e-9)


def test_jerk_unlimited_moves_keep_the_other_limits_and_their_own_bound(project_root):
    rig = load_rig(project_root / "config/attitude_rig.toml")
    planner = Planner.from_config(rig)
    free_limits = rig.limits.with_jerk(np.inf)
    rng = np.random.default_rng(11)
    for start, target in zip(_random_joints(rng, rig.limits, 5), rig.gimbal.forward(_random_joints(rng, rig.limits, 5))):
        free, _ = planner.move(start, target, jerk_limited=False)
        usage = measure(free, rig.limits)
        assert usage.velocity.max() <= TOL and usage.acceleration.max() <= TOL
        assert free.duration <= 1.25 * _yardstick(Planner(rig.gimbal, free_limits), start, target) + 0.05


def test_retarget_from_a_moving_state(project_root):
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    planner = Planner.from_config(rig)
    traj, _ = planner.move(np.zeros(3), quat_from_euler(np.radians([120, 10, 40]), "ZYX"))
    state = traj.sample(0.4 * traj.duration)
    target = quat_from_euler(np.radians([-60, -20, 10]), "ZYX")
    new, report = planner.retarget(state, target)
    np.testing.assert_allclose(new.theta[0], state[0], atol=1e-12)
    np.testing.assert_allclose(new.theta_dot[0], state[1], atol=1e-9)
    assert angle_between(rig.gimbal.forward(new.theta[-1]), target) < 1e-6
    usage = measure(new, rig.limits)
    assert usage.worst() <= TOL and np.all(usage.position_miss == 0)
    assert isinstance(report, PlanReport)


def test_retarget_near_a_stop_keeps_the_limits_or_says_it_cannot(project_root):
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    planner = Planner.from_config(rig)
    g = rig.gimbal
    # yaw at 300° turning towards its +330° stop at 200°/s; the target is yaw 320° (or -40°)
    state = (np.radians([300.0, 0.0, 0.0]), np.radians([200.0, 0.0, 0.0]), np.zeros(3))
    target = g.forward(np.radians([320.0, 0.0, 0.0]))
    new, _ = planner.retarget(state, target)
    assert np.all(measure(new, rig.limits).position_miss == 0)
    assert angle_between(g.forward(new.theta[-1]), target) < 1e-6
    # the faster of the two ways to that heading: on, not back a whole turn
    assert np.degrees(new.theta[-1, 0]) == pytest.approx(320.0, abs=1e-6)
    # roll at 40° moving at 220°/s towards its 45° stop cannot stop in time (220²/2/2400 = 10°)
    state = (np.radians([0.0, 40.0, 0.0]), np.radians([0.0, 220.0, 0.0]), np.zeros(3))
    with pytest.raises(UnreachableError, match=r"joint 'roll' cannot reach the target.*cannot stop in time"):
        planner.retarget(state, g.forward(np.radians([0.0, 30.0, 0.0])))


@settings(max_examples=12, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
@example([0.0, 0.06681735836052138, 0.0], [0.25, -1.375, -0.4375])  # once 5% over the jerk limit
def test_move_invariants_property(start_frac, target_euler):
    rig = load_rig("config/attitude_rig.toml")
    planner = Planner.from_config(rig)
    start = np.array(start_frac) * np.pi
    target = quat_from_euler(np.array(target_euler), "ZYX")
    traj, report = planner.move(start, target)
    _check_move(planner, start, target, traj, report)
    assert np.all(np.diff(traj.t) > 0) and traj.duration >= 0
    assert np.all(np.isfinite(traj.theta))


def test_limits_reexported():
    from controller.planner.limits import Limits as L0

    assert Limits is L0
    assert isinstance(JointTrajectory(np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3))).duration, float)


# --- the steps of a move, where they are defined ------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(st.floats(1e-6, 20.0), st.floats(0.1, 10.0), st.floats(1.0, 100.0), st.floats(10.0, 5000.0) | st.just(math.inf))
def test_rest_to_rest_time_is_ruckigs(distance, v, a, j):
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [distance]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
    traj = ruckig.Trajectory(1)
    try:
        ruckig.Ruckig(1).calculate(inp, traj)
    except ruckig.RuckigError:      # ruckig fails on some profile boundaries: ask it a hair inside
        inp.max_jerk = [j * (1 - 1e-12)]
        ruckig.Ruckig(1).calculate(inp, traj)
    assert float(rest_to_rest_time(distance, v, a, j)) == pytest.approx(traj.duration, rel=1e-9)
    assert float(rest_to_rest_time(-distance, v, a, j)) == float(rest_to_rest_time(distance, v, a, j))


def test_straight_move_survives_ruckigs_profile_boundary():
    # distance 20 with v = a = j = 10 is exactly where ruckig's step 1 fails
    limits = Limits(np.array([[-50.0, 50.0]] * 3), np.full(3, 10.0), np.full(3, 10.0), np.full(3, 10.0))
    end = np.array([19.999999999999996, 0.0, 0.0])
    traj = straight_move(limits, np.zeros(3), end, 1000.0)
    assert np.array_equal(traj.theta[-1], end) and traj.duration == pytest.approx(4.0, abs=2e-3)
    assert measure(traj, limits).worst() <= 1.0 + 1e-9


def test_straight_move_is_exact_at_1khz_and_straight(project_root):
    rig = load_rig(project_root / "config/attitude_rig.toml")
    start, end = np.radians([10.0, 80.0, -30.0]), np.radians([-70.0, 100.0, 15.0])
    traj = straight_move(rig.limits, start, end, 1000.0)
    assert np.array_equal(traj.theta[0], start) and np.array_equal(traj.theta[-1], end)
    np.testing.assert_allclose(np.diff(traj.t), 1e-3, rtol=1e-9)  # whole periods
    assert measure(traj, rig.limits).worst() <= 1.0 + 1e-9  # the full limits, exactly
    assert traj.duration == pytest.approx(straight_durations(start, end[None], rig.limits)[0], abs=1e-3)
    # equal limits on every joint: phase-synchronised, so a straight line in joint space
    along = (traj.theta - start) @ (end - start) / np.dot(end - start, end - start)
    np.testing.assert_allclose(traj.theta, start + np.outer(along, end - start), atol=1e-9)
    # its velocities and accelerations are the derivatives of its positions
    h = 1e-6
    t = np.linspace(0.01, traj.duration - 0.01, 50)
    np.testing.assert_allclose((traj.sample(t + h)[0] - traj.sample(t - h)[0]) / (2 * h), traj.sample(t)[1], atol=1e-5)


def _lock_gimbals():
    tilted = Gimbal([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.6, 0.8]], mount=quat_from_euler([0.3, -0.2, 1.0], "xyz"))
    return [Gimbal([[0, 0, 1], [0, 1, 0], [1, 0, 0]]), Gimbal([[0, 0, 1], [1, 0, 0], [0, 1, 0]]),
            Gimbal([[0, 0, 1], [1, 0, 0], [0, 0, 1]]), tilted]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(range(4)), st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3), st.sampled_from([0.0, math.pi]),
       st.sampled_from([0.0, 1e-13, -1e-12, 3e-10, -5e-9, 1e-8, -1e-7, 1.5e-7, 1e-6]))
def test_exact_solutions_arrive_at_any_distance_from_the_lock(k, theta, lock, d):
    g = _lock_gimbals()[k]
    theta = np.array(theta)
    theta[1] = lock - g.alpha + d
    q = g.forward(theta)
    sols = exact_solutions(g, q)
    assert np.all(angle_between(g.forward(sols), q) < 1e-14)  # Gimbal.inverse misses by up to 2|d| there
    assert np.all(np.abs(sols[:, [0, 2]]) <= np.pi)


def test_split_window_is_where_the_split_costs_the_tolerance():
    g = _lock_gimbals()[0]
    for d in (1e-9, 1e-7, 1e-5):
        w = split_window(d, 1e-10)
        theta = np.array([0.4, d - g.alpha, -0.2])
        shifted = theta + np.array([w, 0.0, -w])  # beta = d: only t1 + t3 is fixed at the lock
        assert float(angle_between(g.forward(shifted), g.forward(theta))) == pytest.approx(1e-10, rel=1e-4)
    assert split_window(1e-11, 1e-10) == math.inf  # every split arrives within 1e-10 rad
    assert split_window(0.0, 1e-10) == math.inf


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(range(4)), st.lists(st.floats(-3.1, 3.1), min_size=6, max_size=6))
@example(2, [0.0, 5.960464477539063e-08, 0.0, 1.0, 1e-10, 3.0])  # closest inside, 1e-10 rad from the lock
@example(0, [5.960464477539063e-08, 0.0, 0.0, 0.0, 0.0, 1.0])  # an arc at 90 deg margin throughout
def test_closest_approach_of_the_geodesic_is_exact(k, angles):
    g = _lock_gimbals()[k]
    seg = SlerpSegment(g.forward(np.array(angles[:3])), g.forward(np.array(angles[3:])))
    dense = g.margin_of(seg.at(np.linspace(0.0, 1.0, 20001))).min()
    found = closest_approach(g, seg)
    assert found <= dense + 1e-14  # nothing on the arc is closer
    assert found >= dense - seg.angle / 20000 - 1e-12  # and it is on the arc (within the dense grid's spacing)
