"""Planner.follow on both rigs: loops, unwinding, the lock, a real log; every limit at 1 kHz."""
import numpy as np
import pytest

from controller.config import load_rig
from controller.planner import Planner
from controller.rotation import quat_from_axis_angle, quat_from_euler, quat_multiply
from controller.planner.joint_trajectory import measure

TOL = 1.005


@pytest.fixture(scope="module")
def attitude(project_root):
    rig = load_rig(project_root / "config/attitude_rig.toml")
    return rig, Planner.from_config(rig)


@pytest.fixture(scope="module")
def camera(project_root):
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    return rig, Planner.from_config(rig)


@pytest.fixture(scope="module")
def three_turn_spin(camera):
    """A three-turn pan (30 s, camera rolled 20°) on the camera gimbal's ±330° yaw, followed."""
    rig, planner = camera
    t = np.arange(0.0, 30.0, 0.01)
    yaw = 3 * 2 * np.pi * t / 30.0
    q = quat_from_euler(np.stack((yaw, np.zeros_like(t), np.full_like(t, np.radians(20))), axis=1), "ZYX")
    traj, report = planner.follow(t, q, start_theta=np.zeros(3))
    return rig, traj, report


def _within_limits(traj, limits):
    usage = measure(traj, limits)
    assert usage.velocity.max() <= TOL, usage
    assert usage.acceleration.max() <= TOL, usage
    assert usage.jerk.max() <= TOL, usage
    assert np.all(usage.position_miss == 0.0), usage
    # no joint ever jumps: consecutive samples move no more than the velocity limit allows
    step = np.abs(np.diff(traj.theta, axis=0)) / np.diff(traj.t)[:, None]
    assert np.all(step <= limits.velocity * TOL)


def test_loop_through_vertical_is_tracked_exactly(attitude):
    rig, planner = attitude
    t = np.arange(0.0, 8.0, 0.01)
    pitch = 2 * np.pi * t / 8.0
    q = quat_from_euler(np.stack((np.zeros_like(t), pitch, np.zeros_like(t)), axis=1), "ZYX")
    traj, report = planner.follow(t, q, start_theta=np.zeros(3))
    _within_limits(traj, rig.limits)
    log = report.exact  # includes the lead-in
    assert report.orientation_error_max_deg < 0.01
    # no flip: yaw and roll stay put, pitch climbs monotonically through 90 deg and on to 360
    assert np.max(np.abs(traj.theta[:, [0, 2]])) < 1e-9
    logged = traj.t >= report.time_added_s - 1e-9  # after the lead-in from rest
    assert np.all(np.diff(traj.theta[logged, 1]) >= -1e-12)
    assert traj.theta[-1, 1] > np.radians(350)
    assert log.all()


def test_three_turn_yaw_spin_unwinds_before_the_stop(three_turn_spin):
    rig, traj, report = three_turn_spin
    _within_limits(traj, rig.limits)
    assert np.degrees(np.abs(traj.theta[:, 0])).max() < 330.0 - 30.0  # never near the stop
    assert len(report.unwinds) >= 2 and all(u[1] == "yaw" for u in report.unwinds)
    assert any("unwound" in n for n in report.notes)
    assert 0.0 < report.fraction_inexact < 1.0  # exact except while unwinding


def test_hammerhead_through_the_lock_keeps_limits_and_reports(attitude):
    rig, planner = attitude
    t = np.arange(0.0, 6.0, 0.005)
    up = quat_from_euler(np.stack((np.zeros_like(t), np.radians(90) * np.clip(t / 2, 0, 1), np.zeros_like(t)), axis=1), "ZYX")
    q = quat_multiply(up, quat_from_axis_angle([0.0, 0.0, 1.0], np.pi * np.clip((t - 2.5) / 2, 0, 1)))
    traj, report = planner.follow(t, q, start_theta=np.zeros(3))
    _within_limits(traj, rig.limits)
    assert report.orientation_error_max_deg > 0.1  # cannot be followed exactly, and says so
    assert report.fraction_inexact > 0
    assert report.bound and report.min_singularity_margin_deg < 1.0
    assert report.pointing_error_deg is not None and report.pointing_error_deg.shape == report.orientation_error_deg.shape


def test_looking_down_past_vertical_while_panning_is_exact(camera):
    rig, planner = camera
    t = np.arange(0.0, 6.0, 0.01)
    tilt = np.radians(60 + 50 * np.sin(np.pi * t / 6))  # pitch up to 110 deg: past straight down
    pan = np.radians(40) * np.sin(2 * np.pi * t / 6)
    theta = np.stack((pan, np.zeros_like(t), tilt), axis=1)
    q = rig.gimbal.forward(theta)
    traj, report = planner.follow(t, q)  # starts on the first sample
    _within_limits(traj, rig.limits)
    assert report.orientation_error_max_deg < 1e-6
    np.testing.assert_allclose(traj.sample(t[:-1] - t[0])[0], theta[:-1], atol=1e-9)  # keyframes hit exactly


def test_gap_is_bridged_inside_it_and_reported(attitude):
    rig, planner = attitude
    t = np.concatenate((np.arange(0, 2, 0.01), np.arange(4, 6, 0.01)))
    q = quat_from_euler(np.stack((0.3 * t, 0.1 * t, np.zeros_like(t)), axis=1), "ZYX")
    traj, report = planner.follow(t, q)
    _within_limits(traj, rig.limits)
    assert len(report.gaps_bridged) == 1
    a, b, late = report.gaps_bridged[0]
    assert a == pytest.approx(1.99) and b == pytest.approx(4.0) and late == 0.0  # the bridge fits the gap
    # the log's clock: sample k at k / rate, the gap taking its own 2 s; the logged parts exact
    np.testing.assert_allclose(traj.t, np.arange(traj.t.shape[0]) / rig.rate_hz, atol=1e-9)
    assert traj.duration == pytest.approx(5.99, abs=1 / rig.rate_hz)
    logged = (traj.t <= 1.99 + 1e-9) | (traj.t >= 4.0 - 1e-9)
    assert report.orientation_error_deg[logged].max() < 1e-6


def test_real_log_followed_within_limits(attitude, shared_logs):
    rig, planner = attitude
    data = np.loadtxt(shared_logs / "csv/broad_01_slow_rotation.csv", delimiter=",", skiprows=1)
    traj, report = planner.follow(data[:, 0], data[:, 1:5], start_theta=np.zeros(3))
    _within_limits(traj, rig.limits)
    assert traj.duration >= data[-1, 0] - data[0, 0] - 0.01
    assert report.orientation_error_deg.shape == traj.t.shape
    assert np.isfinite(report.orientation_error_rms_deg) and np.isfinite(report.min_singularity_margin_deg)
    # the log reaches pitch +-88 deg: close to the lock, and reported
    assert report.min_singularity_margin_deg < 10.0


def test_follow_bad_input_names_the_sample(attitude):
    _, planner = attitude
    t = np.arange(5.0)
    q = np.tile([1.0, 0, 0, 0], (5, 1))
    bad_t = t.copy()
    bad_t[3] = bad_t[2]
    with pytest.raises(ValueError, match=r"times\[3\]"):
        planner.follow(bad_t, q)
    bad_q = q.copy()
    bad_q[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"quats\[2\]"):
        planner.follow(t, bad_q)
    with pytest.raises(ValueError, match="shape"):
        planner.follow(t, q[:, :3])
    with pytest.raises(ValueError, match="start_theta"):
        planner.follow(t, q, start_theta=[0, 0, np.inf])


def _follow_log(project_root, shared_logs, rig_name, log_name):
    from controller.logs import read_attitude_log

    rig = load_rig(project_root / f"config/{rig_name}.toml")
    log = read_attitude_log(shared_logs / log_name).yaw_origin("first")
    traj, report = Planner.from_config(rig).follow(log.t, log.q)
    _within_limits(traj, rig.limits)
    return traj, report


@pytest.mark.parametrize("rig_name", ["camera_gimbal", "attitude_rig"])
def test_px4_log_is_smoothed_not_chased(project_root, shared_logs, rig_name):
    # ~94 Hz samples with jitter: the exact spline's jerk is far above the limits almost everywhere,
    # a lightly smoothed version is well inside them. Zero-phase smoothing keeps the error small.
    traj, report = _follow_log(project_root, shared_logs, rig_name, "px4/pyulog_sample.ulg")
    assert report.orientation_error_rms_deg <= 0.3
    assert report.pointing_error_rms_deg <= 0.3
    assert report.fraction_inexact < 0.25  # exact wherever the raw reference is feasible
    # the mask is honest: samples reported exact are the log's attitude
    assert np.all(report.orientation_error_deg[report.exact] < 1e-6)
    assert report.orientation_error_max_deg > 1e-3  # and smoothing did change something


@pytest.mark.parametrize("rig_name", ["camera_gimbal", "attitude_rig"])
def test_ros_bag_followed_closely(project_root, shared_logs, rig_name):
    traj, report = _follow_log(project_root, shared_logs, rig_name, "ros1/robot_localization_test2.bag")
    assert report.orientation_error_rms_deg <= 0.3
    assert np.all(report.orientation_error_deg[report.exact] < 1e-6)


def _runs(mask):
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return list(zip(edges[::2], edges[1::2]))


def test_each_unwind_is_confined_to_the_time_it_physically_needs(three_turn_spin):
    # A three-turn pan on the +-330 deg yaw: three unwinds. Each is a non-causal transition that
    # leaves the reference and rejoins it exactly, taking about a turn at the velocity limit
    # (360 deg against a 36 deg/s pan at 240 deg/s: >= 1.3 s), not the rest of the log.
    rig, traj, report = three_turn_spin
    _within_limits(traj, rig.limits)
    runs = _runs(~report.exact)
    assert len(runs) == len(report.unwinds) == 3
    for s, e in runs:
        length = traj.t[e - 1] - traj.t[s]
        assert 1.3 <= length <= 2.0, (traj.t[s], length)
    assert report.fraction_inexact < 0.25
    # between the unwinds the pan is followed exactly
    assert np.all(report.orientation_error_deg[report.exact] < 1e-6)


def test_spin_about_the_boresight_keeps_pointing(attitude):
    # The attitude rig's boresight (payload x) is its inner (roll) axis. A spin about it at 300 deg/s,
    # beyond roll's 250 deg/s, while the heading and the pitch change slowly: only roll is
    # infeasible, so only roll gives; the pointing direction stays exact while the roll error grows.
    rig, planner = attitude
    t = np.arange(0.0, 6.0, 0.01)
    euler = np.stack((np.radians(20) * t, np.radians(10) * np.sin(t), np.radians(300) * t), axis=1)
    traj, report = planner.follow(t, quat_from_euler(euler, "ZYX"))
    _within_limits(traj, rig.limits)
    assert report.pointing_error_max_deg < 0.01
    err = report.orientation_error_deg
    assert err[200] > err[100] > 10.0 and err.max() > 90.0  # roll lags ever further
    assert report.bound and {b.joint for b in report.bound} == {"roll"}
    assert all(b.limit == "velocity" for b in report.bound)


def test_real_log_error_is_confined_to_the_infeasible_windows(attitude, shared_logs):
    # broad_01 passes pitch +-88 deg: near the lock yaw and roll would need more than 250 deg/s.
    # The planner deviates there (non-causally, every limit kept) and rejoins the log exactly.
    rig, planner = attitude
    data = np.loadtxt(shared_logs / "csv/broad_01_slow_rotation.csv", delimiter=",", skiprows=1)
    traj, report = planner.follow(data[:, 0], data[:, 1:5], start_theta=np.zeros(3))
    _within_limits(traj, rig.limits)
    err = report.orientation_error_deg
    # 4.6 deg with the causal chaser, 2.03 with per-joint repair; 1.86 (pointing 1.01) with the outer
    # and inner joints smoothed and repaired together near the lock (u = t1 + s t3 kept, v = t1 - s t3
    # giving), the repair per stretch chosen pointing first (1.58, pointing 1.23, by orientation alone);
    # 1.89 (pointing 1.43) on the log's clock with localized smoothing and chains (issue 12)
    assert report.orientation_error_rms_deg < 2.0
    assert report.pointing_error_rms_deg < 1.5
    assert np.mean(err > 1.0) < 0.2
    big = _runs(err > 1.0)
    assert max(traj.t[e - 1] - traj.t[s] for s, e in big) < 2.0  # no window lags on for long
    assert report.pointing_error_rms_deg < report.orientation_error_rms_deg
