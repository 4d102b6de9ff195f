"""Fast passes by the lock in a followed log (issue 12, point 2): where the middle joint can go
through the lock, a tumble that passes close to it goes on through onto the other branch, as a
follower that sees only the present does, instead of asking the outer and inner joints for a flip
of half a turn in a fraction of a second. Seeded random tumbles on the attitude rig."""
import numpy as np
import pytest

from controller.planner.feasibility import inner_limits
from controller.planner.follow import reaches_lock
from controller.planner.joint_trajectory import measure
from controller.rotation import quat_from_axis_angle, quat_multiply

EXACT_DEG = 0.05


def _tumble(rng, rate_hz=250.0):
    """A tumble about an axis tilted eps from the pitch axis: it passes eps from the lock every half
    turn. Returns (t, q, eps [deg], rate [deg/s], duration [s])."""
    eps, rate, yaw0, dur = rng.uniform(1.5, 3.0), rng.uniform(130.0, 220.0), rng.uniform(-180.0, 180.0), rng.uniform(3.0, 6.0)
    sign = rng.choice([-1.0, 1.0])
    t = np.arange(0.0, dur, 1.0 / rate_hz)
    e = np.radians(eps)
    axis = np.broadcast_to(np.array([np.sin(e), sign * np.cos(e), 0.0]), (t.size, 3))
    q = quat_multiply(quat_from_axis_angle([0.0, 0.0, 1.0], np.radians(yaw0)), quat_from_axis_angle(axis, np.radians(rate) * t))
    return t, q, eps, rate, dur


def test_only_a_rig_whose_middle_joint_reaches_the_lock_goes_through_it(rigs):
    assert reaches_lock(rigs["attitude_rig"][0].gimbal, inner_limits(rigs["attitude_rig"][0].limits))
    assert not reaches_lock(rigs["camera_gimbal"][0].gimbal, inner_limits(rigs["camera_gimbal"][0].limits))


@pytest.mark.parametrize("seed", range(6))
def test_a_fast_tumble_past_the_lock_goes_through_it(rigs, seed):
    rig, planner = rigs["attitude_rig"]
    t, q, eps, rate, dur = _tumble(np.random.default_rng([12, seed]))
    traj, report = planner.follow(t, q)
    err = report.orientation_error_deg
    case = f"seed {seed}: eps {eps:.2f} deg, {rate:.0f} deg/s for {dur:.1f} s"
    # the middle joint turns with the log (through the lock), never back and forth inside +-90 deg
    pitch = traj.sample(traj.t)[0][:, 1]
    assert np.degrees(np.ptp(pitch)) >= 0.97 * rate * dur, case
    assert any("branch switch" in n for n in report.notes), case
    # the error is what passing through the lock costs, about the closest approach: a flip of the
    # outer and inner joints by half a turn each, which staying on one branch asks for, is not
    # made (such a plan misses by tens of degrees at every pass)
    assert np.percentile(err, 99) <= eps + 0.5 and err.max() <= 10.0, (case, float(np.percentile(err, 99)), float(err.max()))
    # the multi-turn joints never unwind at a change of branch, and every limit holds
    assert report.unwinds == [], case
    use = measure(traj, rig.limits, rate_hz=1000.0)
    assert max(use.velocity.max(), use.acceleration.max(), use.jerk.max()) <= 1.0 + 1e-9, case


def test_slowed_down_the_same_tumble_is_followed_exactly_and_says_how_fast(rigs):
    # played slowly enough the flip at each pass is within the joints' limits: max_exact_speed is
    # searched on the reference that stays on its branch, and at that speed the plan is exact
    rig, planner = rigs["attitude_rig"]
    t, q, eps, rate, dur = _tumble(np.random.default_rng([12, 0]))
    t, q = t[t <= 2.0], q[t <= 2.0]
    _, report = planner.follow(t, q)
    speed = report.max_exact_speed
    assert 0.0 < speed < 1.0, report.notes
    _, slow = planner.follow(t / speed, q)
    assert slow.orientation_error_deg.max() <= EXACT_DEG, (speed, float(slow.orientation_error_deg.max()))


@pytest.mark.parametrize("seed", [4, 9])
def test_a_pass_by_the_lock_into_a_spin_too_fast_to_win_back_goes_through_it(rigs, plan_vs_causal, seed):
    # 20 s hand-held logs: a pass 14 deg from the lock (seed 9, at 4.94 s) where staying on the
    # branch asks a flip that leaves the inner joint 0.36 s behind, going through 0.24 s, and the
    # reference then spins on at about 300 deg/s, over the joints' 250: the lag is never won back, so
    # the pass goes through (priced by the square of the lag for as long as it lasts). Staying had
    # made these plans worse than the causal baseline (1.08x RMS and 1.49x p99; 1.04x p99)
    from controller.planner.follow import joint_reference
    from sim.sensor_logs import sensor_log
    rig, planner = rigs["attitude_rig"]
    log = sensor_log("fast_rotation", seed, duration_s=20.0)
    (rms, p99), (base_rms, base_p99), traj, _ = plan_vs_causal(rig, planner, log.t, log.q)
    assert rms <= 0.8 * base_rms and p99 <= 0.8 * base_p99, (seed, rms, base_rms, p99, base_p99)
    if seed == 9:
        changes = joint_reference(planner, log.t, log.q)[-1]
        assert any(switched and abs(k / rig.rate_hz - 4.94) < 0.1 for k, switched, _ in changes), changes
    use = measure(traj, rig.limits)
    assert use.worst() <= 1.005 and not use.position_miss.any(), (seed, use)
