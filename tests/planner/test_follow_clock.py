"""A followed log keeps its own clock (issue 12, point 1): sample k plays at log time k / rate,
whatever happened before it; a bridge fits inside its gap or the plan catches up after it, reported,
without shifting the rest; the whole-turn choice is global across gaps, and a multi-turn joint never
unwinds. On generated hand-held logs with capture gaps (sim.sensor_logs) and hand-made cases."""
import numpy as np
import pytest

from controller.planner.follow import MAX_GRID_SAMPLES
from controller.planner.joint_trajectory import measure
from controller.rotation import angle_between, quat_from_euler
from controller.stream import LogTarget
from sim.sensor_logs import sensor_log


def _within_limits(traj, limits):
    usage = measure(traj, limits)
    assert usage.worst() <= 1.005 and not usage.position_miss.any(), usage


def _clock_error(rig, traj, times, quats):
    """Attitude error [deg] of the plan against the log's own clock on the plan's grid."""
    return np.degrees(angle_between(rig.gimbal.forward(traj.theta), LogTarget(times - times[0], quats)(traj.t)))


@pytest.mark.parametrize("rig_name", ["attitude_rig", "camera_gimbal"])
@pytest.mark.parametrize("seed", [0, 1])
def test_the_logs_clock_is_kept_across_capture_gaps(rigs, rig_name, seed):
    rig, planner = rigs[rig_name]
    log = sensor_log("winding_gaps", seed, duration_s=30.0)
    assert len(log.gaps) >= 3
    traj, report = planner.follow(log.t, log.q)
    _within_limits(traj, rig.limits)
    span = log.t[-1] - log.t[0]
    np.testing.assert_allclose(traj.t, np.arange(traj.t.shape[0]) / rig.rate_hz, atol=1e-9)
    assert span - 1 / rig.rate_hz < traj.duration <= span + 1e-9  # it ends with the log, not later
    assert report.time_added_s == 0.0
    found = [(a, b) for a, b, _ in report.gaps_bridged]
    expect = [(a - log.t[0], b - log.t[0]) for a, b in log.gaps if b - a > rig.gap_threshold_s]
    np.testing.assert_allclose(found, expect, atol=1e-9)
    if rig_name == "camera_gimbal":
        return  # (most of a hand-held log is out of the camera's reach: its error is the reach, not the clock)
    # after each gap the plan is on the log at the log's own time, not at a shifted one
    target = LogTarget(log.t - log.t[0], log.q)
    q_plan = rig.gimbal.forward(traj.theta)
    for a, b, late in report.gaps_bridged:
        after = (traj.t >= b + late) & (traj.t < b + late + 3.0)
        own = np.degrees(angle_between(q_plan[after], target(traj.t[after])))
        shifted = np.degrees(angle_between(q_plan[after], target(traj.t[after] - 0.25)))
        assert np.sqrt(np.mean(own ** 2)) < 0.5 * np.sqrt(np.mean(shifted ** 2)), (a, b, late)


def test_a_multi_turn_joint_never_unwinds_across_gaps(rigs):
    # the log winds its heading about -4 turns with capture gaps in between: the attitude rig's
    # yaw (+-255 turns) follows every turn, never turning back, gaps or not
    rig, planner = rigs["attitude_rig"]
    log = sensor_log("winding_gaps", 0, duration_s=40.0)
    traj, report = planner.follow(log.t, log.q)
    assert report.unwinds == []
    assert not any("unwound" in n for n in report.notes)
    yaw = traj.theta[:, 0]
    assert yaw[-1] - yaw[0] < -3.5 * 2 * np.pi  # it wound with the log
    err = _clock_error(rig, traj, log.t, log.q)
    assert np.sqrt(np.mean(err ** 2)) < 10.0


def test_whole_turns_are_chosen_across_a_gap_so_the_unwind_happens_inside_it(rigs):
    # the camera pans to +300 deg, capture is lost for 2.5 s, and the pan goes on to +500 deg: the
    # +-330 deg yaw must turn back once, and the global choice makes that turn inside the gap
    rig, planner = rigs["camera_gimbal"]
    t1 = np.arange(0.0, 6.0, 0.01)
    t2 = np.arange(8.5, 14.0, 0.01)
    yaw = np.concatenate((50.0 * t1, 300.0 + 40.0 * (t2 - 8.5)))
    t = np.concatenate((t1, t2))
    q = quat_from_euler(np.stack((np.radians(yaw), np.zeros_like(t), np.zeros_like(t)), axis=1), "ZYX")
    traj, report = planner.follow(t, q, start_theta=np.zeros(3))
    _within_limits(traj, rig.limits)
    assert len(report.unwinds) == 1
    assert report.gaps_bridged == [(pytest.approx(5.99), pytest.approx(8.5), 0.0)]
    logged = report.exact[-t2.shape[0] + 5:]
    assert logged.all()  # after the gap the pan is followed exactly: the turn was made inside it
    assert np.abs(traj.theta[:, 0]).max() < np.radians(330)


def test_a_bridge_that_cannot_fit_its_gap_catches_up_and_says_so(rigs):
    # across a 0.6 s gap the heading jumps by 170 deg: more than the yaw can turn in 0.6 s at
    # 250 deg/s. The plan heads for it as fast as the limits allow, catches up after the gap, and
    # the log after it still plays at its own time.
    rig, planner = rigs["attitude_rig"]
    t1 = np.arange(0.0, 2.0, 0.005)
    t2 = np.arange(2.6, 6.0, 0.005)
    t = np.concatenate((t1, t2))
    yaw = np.where(t < 2.3, 0.0, np.radians(170.0))
    q = quat_from_euler(np.stack((yaw, np.zeros_like(t), np.zeros_like(t)), axis=1), "ZYX")
    traj, report = planner.follow(t, q)
    _within_limits(traj, rig.limits)
    (a, b, late), = report.gaps_bridged
    assert 0.1 < late < 1.0
    assert any("could not get across it in time" in n for n in report.notes)
    err = _clock_error(rig, traj, t, q)
    assert err[np.searchsorted(traj.t, b)] > 5.0  # behind when the log comes back
    assert err[traj.t >= b + late + 0.05].max() < 1e-6  # then on it, at its own time
    assert traj.duration == pytest.approx(5.995, abs=0.006)


def test_a_log_too_long_for_one_plan_or_shorter_than_a_control_period_is_refused(rigs):
    # two samples a day apart: 17 million samples on the 200 Hz grid, refused by the memory guard,
    # with its figures, before a grid is made (a --speed of 1e-9 once ended in a MemoryError)
    rig, planner = rigs["camera_gimbal"]
    q = quat_from_euler(np.radians([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]]), "ZYX")
    with pytest.raises(ValueError, match=rf"follow: the log spans 86400 s, 1\.73e\+07 samples at 200 Hz, more than the {MAX_GRID_SAMPLES}"):
        planner.follow(np.array([0.0, 86400.0]), q)
    # and one shorter than a control period (two samples a millisecond apart) has nothing to follow
    with pytest.raises(ValueError, match=r"follow: the log spans 0\.001 s, less than one control period \(0\.005 s at 200 Hz\)"):
        planner.follow(np.array([0.0, 0.001]), q)
    traj, _ = planner.follow(np.array([0.0]), q[:1])  # a single sample is held
    assert traj.t.shape == (1,)
