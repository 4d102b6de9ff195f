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
