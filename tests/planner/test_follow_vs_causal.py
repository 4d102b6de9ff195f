"""With the whole log known, the plan is never worse than a follower that sees only the present
(issue 12, point 2; DESIGN "The singularity" 3): against bench/causal_follower.py's baseline, on
generated hand-held logs and the real ones, RMS and p99 attitude error on the log's own clock."""

import numpy as np
import pytest

from controller.config import load_rig
from controller.logs import read_attitude_log
from controller.planner import Planner
from sim.sensor_logs import sensor_log


@pytest.mark.parametrize("rig_name, kind", [("attitude_rig", "slow_rotation"), ("attitude_rig", "winding_gaps"),
                                            ("attitude_rig", "tapping"), ("attitude_rig", "mixed"),
                                            ("camera_gimbal", "tapping")])
def test_the_plan_beats_the_causal_follower_on_hand_held_logs(project_root, plan_vs_causal, rig_name, kind):
    rig = load_rig(project_root / f"config/{rig_name}.toml")
    log = sensor_log(kind, 0, duration_s=20.0)
    (rms, p99), (base_rms, base_p99) = plan_vs_causal(rig, Planner.from_config(rig), log.t, log.q)[:2]
    assert rms <= 0.7 * base_rms and p99 <= base_p99, (rms, base_rms, p99, base_p99)


def test_on_a_camera_gimbal_most_of_a_hand_held_log_is_out_of_reach_and_the_plan_still_wins(project_root,
                                                                                             plan_vs_causal):
    # roll stops at 45 deg, so most attitudes are projected; the yaw (+-330 deg) must turn back a
    # whole turn now and then, which sets the p99 of any follower (both near 172 deg here)
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    log = sensor_log("slow_rotation", 0, duration_s=20.0)
    (rms, p99), (base_rms, base_p99) = plan_vs_causal(rig, Planner.from_config(rig), log.t, log.q)[:2]
    assert rms <= 0.75 * base_rms and p99 <= base_p99 + 2.0, (rms, base_rms, p99, base_p99)


def test_the_plan_beats_the_causal_follower_on_a_real_log_near_the_lock(project_root, plan_vs_causal, shared_logs):
    # broad_01: hand-held, 286 Hz, pitch to +-88 deg; the first 60 s
    rig = load_rig(project_root / "config/attitude_rig.toml")
    log = read_attitude_log(shared_logs / "csv/broad_01_slow_rotation.csv").yaw_origin("first")
    keep = log.t <= 60.0
    (rms, p99), (base_rms, base_p99) = plan_vs_causal(rig, Planner.from_config(rig), log.t[keep], log.q[keep])[:2]
    assert rms <= 0.7 * base_rms and p99 <= 0.7 * base_p99, (rms, base_rms, p99, base_p99)


def test_the_causal_follower_is_the_baseline_it_says(project_root, causal):
    # a slow pan it can follow: on the log after a short lag, and never beyond the limits it was given
    rig = load_rig(project_root / "config/attitude_rig.toml")
    t = np.arange(0.0, 4.0, 0.005)
    from controller.rotation import quat_from_euler
    q = quat_from_euler(np.stack((0.5 * t, 0.0 * t, 0.0 * t), axis=1), "ZYX")
    grid, theta = causal.causal_follow(rig.gimbal, rig.limits, rig.rate_hz, t, q)
    np.testing.assert_allclose(grid, np.arange(grid.shape[0]) / rig.rate_hz)
    err, gap = causal.clock_error(rig.gimbal, grid, theta, t, q)
    assert not gap.any() and err[grid > 1.0].max() < 0.5
    assert np.abs(np.diff(theta, axis=0) / np.diff(grid)[:, None]).max() <= rig.limits.velocity.max() * 1.01
