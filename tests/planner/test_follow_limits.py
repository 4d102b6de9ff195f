"""Every followed log stays inside every limit, however hard the log (DESIGN "The planner"): seeded
generated hand-held logs of every kind (fast rotations, taps, capture gaps, winding, passes by the
lock) on both rigs, position, velocity, acceleration and jerk checked on the 1 kHz interpolation of
the whole plan. (A ruckig segment that could not arrive in the state it aimed at, and arrived at
rest instead, was once taken to have arrived as aimed: the next segment started from the wrong
acceleration, up to 57 times the jerk limit.)"""
import numpy as np
import pytest

from controller.planner.joint_trajectory import measure
from sim.sensor_logs import KINDS, sensor_log

SEEDS = range(7)


@pytest.mark.parametrize("rig_name", ["attitude_rig", "camera_gimbal"])
@pytest.mark.parametrize("kind", sorted(KINDS))
def test_a_followed_hand_held_log_keeps_every_limit(rigs, rig_name, kind):
    rig, planner = rigs[rig_name]
    worst = []
    for seed in SEEDS:
        log = sensor_log(kind, seed, duration_s=20.0)
        traj, report = planner.follow(log.t, log.q)
        usage = measure(traj, rig.limits)
        assert rig.limits.contains(traj.theta[:1]).all(), (kind, seed)
        assert not usage.position_miss.any(), (kind, seed, usage)
        worst.append((usage.worst(), seed, usage.where))
        assert np.isfinite(report.orientation_error_deg).all(), (kind, seed)
    assert max(w[0] for w in worst) <= 1.005, max(worst, key=lambda w: w[0])


def _rolling(rig, t, roll):
    """The camera gimbal's attitudes with its roll joint at `roll` (n,) rad over times t, yaw and
    tilt held (20 and 10 deg)."""
    held = np.full_like(t, np.radians(20.0)), np.full_like(t, np.radians(10.0))
    return rig.gimbal.forward(np.stack((held[0], roll, held[1]), axis=1))


def _assert_inside(traj, limits, case):
    usage = measure(traj, limits)
    assert not usage.position_miss.any(), (case, np.degrees(usage.position_miss))
    assert usage.worst() <= 1.005, (case, usage)


def test_a_log_that_starts_heading_into_a_stop_stops_before_it(rigs):
    # the log's first sample is a few degrees from the camera's roll stop and moving toward it,
    # faster than the joint could stop there: the plan starts from the fastest state it can still
    # stop from and holds the stop (it once ran 0.6-2.4 deg past it)
    rig, planner = rigs["camera_gimbal"]
    rng = np.random.default_rng(3)
    for _ in range(12):
        room, rate, accel = rng.uniform(1.0, 6.0), rng.uniform(60.0, 200.0), rng.uniform(0.0, 1500.0)
        t = np.arange(0.0, 2.0, 0.004)
        roll = np.maximum(np.radians(-45.0 + room - rate * t - 0.5 * accel * t * t), np.radians(-80.0))
        traj, _ = planner.follow(t, _rolling(rig, t, roll))
        _assert_inside(traj, rig.limits, (room, rate, accel))


def test_a_capture_gap_that_begins_as_the_log_runs_at_a_stop_is_bridged_inside_it(rigs):
    # the camera's roll runs toward its 45 deg stop and the capture is lost just before it gets
    # there: the bridge over the gap starts where the joint can still stop before the stop (it
    # once started at the last sample, too fast to stop, and ran up to 2 deg past it)
    rig, planner = rigs["camera_gimbal"]
    rng = np.random.default_rng(5)
    for _ in range(16):
        rate, cut, gap = rng.uniform(20.0, 120.0), rng.uniform(44.0, 47.0), rng.uniform(0.6, 1.2)
        t = np.arange(0.0, 3.0, 0.004)
        roll = np.radians(30.0 + rate * t)
        lost = t[np.argmax(np.degrees(roll) >= cut)]
        keep = (np.degrees(roll) < cut) | (t > lost + gap)
        roll = np.where(t > lost + gap, np.radians(20.0), roll)
        t, roll = t[keep], roll[keep]
        traj, report = planner.follow(t, _rolling(rig, t, roll))
        assert len(report.gaps_bridged) == 1, (rate, cut, gap)
        _assert_inside(traj, rig.limits, (rate, cut, gap))
