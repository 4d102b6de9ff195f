"""How fast a log can be played exactly (issue 12, point 4): PlanReport.max_exact_speed is the
largest playback speed (<= 1) at which the whole log is followed within 0.05 deg; at that speed the
plan is within 0.05 deg, at 1.2 times it is not (where limits bind)."""
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from controller.logs import read_attitude_log
from controller.rotation import angle_between, quat_from_euler

TOL_DEG = 0.05


def _max_error(rig, planner, times, quats, speed):
    """Max attitude error [deg] of the plan of the log played at `speed` at the log's own samples
    (on its own clock; the plan ends on the last control period, so a last sample past it is left)."""
    t = (times - times[0]) / speed
    traj, report = planner.follow(t, quats)
    inside = t <= traj.t[-1] + 1e-9
    err = np.degrees(angle_between(rig.gimbal.forward(traj.sample(t[inside])[0]), quats[inside]))
    return float(err.max()), report


def _swing(amplitude_deg, freq_hz, rate_hz, seed, duration=6.0):
    """A swing about all three axes, fading in and out (starts and ends at rest)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1.0 / rate_hz)
    env = np.sin(np.pi * t / duration) ** 2
    a = np.radians(amplitude_deg) * env
    e = np.stack((a * np.sin(2 * np.pi * freq_hz * t + rng.uniform(0, 6)),
                  0.3 * a * np.sin(2 * np.pi * 0.7 * freq_hz * t + rng.uniform(0, 6)),
                  0.5 * a * np.sin(2 * np.pi * 1.3 * freq_hz * t + rng.uniform(0, 6))), axis=1)
    return t, quat_from_euler(e, "ZYX")


@settings(max_examples=10, deadline=None)
@given(rig_name=st.sampled_from(["attitude_rig", "camera_gimbal"]), amplitude=st.floats(2.0, 40.0),
       freq=st.floats(0.8, 6.0), rate=st.sampled_from([200.0, 400.0]), seed=st.integers(0, 1000))
# a swing whose pitch breaks the jerk limit by a hair at the found speed: the error steps from 0 to
# degrees there, and the search's grid landed just past the step (3.3 deg as played)
@example(rig_name="attitude_rig", amplitude=4.0, freq=6.0, rate=400.0, seed=1)
def test_at_the_reported_speed_within_the_tolerance_and_not_at_1_2_times_it(rigs, rig_name, amplitude, freq, rate, seed):
    rig, planner = rigs[rig_name]
    t, q = _swing(amplitude, freq, rate, seed)
    err_1, report = _max_error(rig, planner, t, q, 1.0)
    speed = report.max_exact_speed
    assert 0.0 <= speed <= 1.0
    if speed == 1.0:  # nothing binds at the log's own pace
        assert err_1 <= TOL_DEG
        return
    assert err_1 > TOL_DEG  # it binds at the log's own pace, so it is slower
    err_at, _ = _max_error(rig, planner, t, q, speed)
    assert err_at <= TOL_DEG, (speed, err_at)
    if 1.2 * speed <= 1.0:
        err_above, _ = _max_error(rig, planner, t, q, 1.2 * speed)
        assert err_above > TOL_DEG, (speed, err_above)


def test_a_log_the_rig_follows_exactly_plays_at_its_own_pace(rigs):
    rig, planner = rigs["attitude_rig"]
    t, q = _swing(5.0, 0.3, 200.0, 0)
    _, report = planner.follow(t, q)
    assert report.max_exact_speed == 1.0


def test_unreachable_attitudes_are_exact_at_no_speed(rigs):
    # the camera's roll stops at 45 deg: a log rolled 70 deg is 25 deg away at any speed
    rig, planner = rigs["camera_gimbal"]
    t = np.arange(0.0, 4.0, 0.01)
    q = quat_from_euler(np.stack((0.2 * t, np.zeros_like(t), np.full_like(t, np.radians(70.0))), axis=1), "ZYX")
    _, report = planner.follow(t, q)
    assert report.max_exact_speed == 0.0
    assert any("outside the rig's reach" in n for n in report.notes)


def test_a_real_flight_log_at_its_max_exact_speed(rigs, shared_logs):
    rig, planner = rigs["attitude_rig"]
    log = read_attitude_log(shared_logs / "px4/pyulog_sample.ulg").yaw_origin("first")
    keep = log.t <= 10.0
    t, q = log.t[keep], log.q[keep]
    err_1, report = _max_error(rig, planner, t, q, 1.0)
    speed = report.max_exact_speed
    assert 0.05 < speed < 1.0 and err_1 > TOL_DEG
    assert _max_error(rig, planner, t, q, speed)[0] <= TOL_DEG
    assert _max_error(rig, planner, t, q, 1.2 * speed)[0] > TOL_DEG


def test_the_search_is_capped_and_scales_with_the_clock(rigs):
    # played at half speed, the same log is exact up to twice the factor (the cap is the caller's)
    rig, planner = rigs["attitude_rig"]
    t, q = _swing(60.0, 1.5, 200.0, 3)
    _, report = planner.follow(t, q)
    _, slow = planner.follow(2.0 * t, q, max_speed=2.0)
    assert report.max_exact_speed < 0.5
    assert slow.max_exact_speed == pytest.approx(2.0 * report.max_exact_speed, rel=0.05)
    with pytest.raises(ValueError, match="max_speed"):
        planner.follow(t, q, max_speed=0.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_log_with_capture_gaps_has_a_max_exact_speed_gaps_aside(rigs, seed):
    # a hand-held log with motion-capture gaps: slowed down, each bridge fits its gap (which lasts
    # longer), so some speed follows every sample within the tolerance; the gaps do not make it 0
    from sim.sensor_logs import sensor_log
    rig, planner = rigs["attitude_rig"]
    log = sensor_log("winding_gaps", seed, duration_s=15.0)
    assert any(b - a > rig.gap_threshold_s for a, b in log.gaps)
    err_1, report = _max_error(rig, planner, log.t, log.q, 1.0)
    speed = report.max_exact_speed
    assert 0.01 < speed < 1.0 and err_1 > TOL_DEG, (speed, report.notes[-1])
    assert _max_error(rig, planner, log.t, log.q, speed)[0] <= TOL_DEG
    # a bridge's error is not monotone in the speed (how its ruckig segments meet the far side
    # changes with the gap's length), so just above the speed found it can fit again: at 1.5 times
    # it no longer does
    if 1.5 * speed <= 1.0:
        assert _max_error(rig, planner, log.t, log.q, 1.5 * speed)[0] > TOL_DEG


def test_a_found_speed_backs_off_until_the_log_as_played_is_within_the_tolerance():
    """exact_speed.confirmed: a speed just past a step of the error as played backs off until the
    plan at it is within the tolerance; a plan too long to run keeps the search's speed; one no
    back-off confirms says so, and none at all gives 0."""
    from controller.planner.exact_speed import CONFIRM_MAX_SAMPLES, ExactSpeed, confirmed

    def step_at(threshold):  # the error of the log as played: 0 up to the threshold, 3 deg past it
        return lambda speed: 0.0 if speed <= threshold else 3.0

    few = lambda speed: 1000.0 / speed  # noqa: E731
    got = confirmed(ExactSpeed(0.5, "joint 'pitch'"), step_at(0.48), few)
    assert 0.97 * 0.48 < got.speed <= 0.48 and "backed off as played" in got.reason
    assert confirmed(ExactSpeed(0.5, "r"), step_at(0.6), few) == ExactSpeed(0.5, "r")
    assert confirmed(ExactSpeed(0.5, "r"), step_at(0.1), lambda s: CONFIRM_MAX_SAMPLES + 1.0).speed == 0.5
    assert "not confirmed" in confirmed(ExactSpeed(0.5, "r"), step_at(0.05), few).reason
    assert confirmed(ExactSpeed(0.011, "r"), step_at(0.0), few).speed == 0.0
