"""The planner's shared steps, tested where they are defined: the quintic Hermite pieces and their
peak jerk, the feasibility codes of a reference, the targets and limits handed to ruckig, and the
straight joint move."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config import load_rig
from controller.planner import JointTrajectory, Limits
from controller.planner.feasibility import (
    ACCELERATION, JERK, JUMP, OK, POSITION, VELOCITY, feasibility_codes)
from controller.planner.joint_trajectory import hermite_coefficients, measure, peak_interval_jerk
from controller.planner.transitions import (
    ACC_PLANNING_FRACTION, JERK_PLANNING_FRACTION, RATE_MARGIN, joint_move, planning_limits, target_rates)

LIMITS = Limits(np.radians([[-180, 180]] * 3), np.radians([200.0] * 3), np.radians([2000.0] * 3),
                np.radians([40000.0] * 3))
finite = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=6, max_size=6), st.floats(0.002, 0.05))
def test_hermite_piece_meets_both_end_states(ends, h):
    p0, v0, a0, p1, v1, a1 = ends
    c = hermite_coefficients(p0, v0, a0, p1, v1, a1, h)
    poly = np.polynomial.Polynomial(c)  # in u = t / h
    assert poly(0.0) == pytest.approx(p0, abs=1e-9)
    assert poly(1.0) == pytest.approx(p1, abs=1e-9)
    assert poly.deriv(1)(1.0) / h == pytest.approx(v1, abs=1e-6)
    assert poly.deriv(2)(1.0) / h ** 2 == pytest.approx(a1, rel=1e-6, abs=1e-3)


def test_peak_interval_jerk_is_the_densely_sampled_jerk():
    rng = np.random.default_rng(3)
    n, dt = 40, 0.005
    p = np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0)
    v = rng.normal(0, 0.5, (n, 3))
    a = rng.normal(0, 20.0, (n, 3))
    traj = JointTrajectory(np.arange(n) * dt, p, v, a)
    peak = peak_interval_jerk(p, v, a, dt)
    # jerk of the interpolant by third differences on a fine grid, per interval
    fine = np.linspace(0, (n - 1) * dt, (n - 1) * 400 + 1)
    _, _, acc = traj.sample(fine)
    jerk = np.abs(np.diff(acc, axis=0) / np.diff(fine)[:, None])
    per_interval = jerk.reshape(n - 1, 400, 3).max(axis=1)
    np.testing.assert_allclose(per_interval, peak, rtol=0.02)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10 ** 6), bump=st.floats(-60.0, 60.0), ulps=st.integers(1, 4))
def test_the_jerk_measured_at_1_khz_is_the_same_for_an_end_a_rounding_error_after_the_grid(seed, bump, ulps):
    """measure(): a trajectory that ends a rounding error after a 1 kHz instant (as a plan's
    `arange(K) * dt` clock often does) is measured as one that ends on it, its last step one whole
    step long. (It once measured a last step of 1e-15 s: the interpolant's jerk at the end instant,
    1.19x the limit on a plan that keeps it at 1 kHz everywhere.) The last interval's end jerk is
    made large by a `bump` [rad/s^2] of the last sample's acceleration."""
    rng = np.random.default_rng(seed)
    n, dt = 201, 0.005
    t = np.arange(n) * dt
    t[-1] = 1.0
    jerk = rng.uniform(-300.0, 300.0, 3)
    p = jerk * t[:, None] ** 3 / 6.0
    v = jerk * t[:, None] ** 2 / 2.0
    a = jerk * t[:, None]
    a[-1] += bump
    limits = Limits(np.tile([-100.0, 100.0], (3, 1)), np.full(3, 1e3), np.full(3, 1e4), np.full(3, 1e3))
    on = measure(JointTrajectory(t, p, v, a), limits)
    late = t.copy()
    late[-1] = 1.0 + ulps * np.spacing(1.0)
    off = measure(JointTrajectory(late, p, v, a), limits)
    np.testing.assert_allclose(off.jerk, on.jerk, rtol=1e-6)
    np.testing.assert_allclose(off.acceleration, on.acceleration, rtol=1e-9)
    # the grid's own steps: away from the bumped end the constant jerk is measured as it is
    assert np.all(on.jerk >= np.abs(jerk) / 1e3 * (1 - 1e-6))


def test_feasibility_codes_name_each_violation():
    n, dt = 50, 0.01
    t = np.arange(n) * dt
    th = np.zeros((n, 3))
    thd = np.zeros((n, 3))
    thdd = np.zeros((n, 3))
    # joint 1: too fast; joint 2: a jump; joint 3 inside everything but past its stop near the end
    thd[10:20, 0] = LIMITS.velocity[0] * 1.01
    th[1:, 0] = np.cumsum(0.5 * dt * (thd[1:, 0] + thd[:-1, 0]))  # the trapezoid the check expects
    th[30:, 1] = 0.5
    th[45:, 2] = np.radians(181.0)
    code = feasibility_codes(LIMITS, th, thd, thdd, dt)
    assert set(np.unique(code[10:20, 0])) == {VELOCITY}
    assert code[30, 1] == JUMP
    assert np.all(code[46:, 2] == POSITION)
    assert np.all(code[:9, :] == OK)
    # an acceleration past its limit, and a jerk hidden between samples
    thdd2 = np.zeros((n, 3))
    thdd2[5, 0] = LIMITS.acceleration[0] * 1.5
    code = feasibility_codes(LIMITS, np.zeros((n, 3)), np.zeros((n, 3)), thdd2, dt)
    assert code[5, 0] == ACCELERATION and code[4, 0] == JERK and code[6, 0] == JERK
    assert np.all(code[:, 1:] == OK) and t.shape == (n,)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=3, max_size=3),
       st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=3, max_size=3))
def test_target_rates_can_be_held(v, a):
    v, a = np.array(v), np.array(a)
    tv, ta = target_rates(LIMITS, v, a)
    assert np.all(np.abs(tv) <= RATE_MARGIN * LIMITS.velocity + 1e-12)
    assert np.all(np.abs(ta) <= RATE_MARGIN * LIMITS.acceleration + 1e-12)
    # an acceleration pushing |v| outward leaves room to ramp to zero before the velocity limit
    outward = (np.sign(ta) == np.sign(tv)) & (ta != 0)
    room = (RATE_MARGIN * LIMITS.velocity - np.abs(tv))
    need = ta ** 2 / (2 * LIMITS.jerk)
    assert np.all(need[outward] <= room[outward] + 1e-9)


def test_target_rates_replace_non_finite_by_zero():
    tv, ta = target_rates(LIMITS, np.array([np.nan, np.inf, 1.0]), np.array([np.inf, 0.0, np.nan]))
    assert tv[0] == 0.0 and tv[1] == 0.0 and ta[0] == 0.0 and ta[2] == 0.0


def test_planning_limits_keep_position_and_velocity():
    pl = planning_limits(LIMITS)
    np.testing.assert_array_equal(pl.position, LIMITS.position)
    np.testing.assert_array_equal(pl.velocity, LIMITS.velocity)
    np.testing.assert_allclose(pl.acceleration, ACC_PLANNING_FRACTION * LIMITS.acceleration)
    np.testing.assert_allclose(pl.jerk, JERK_PLANNING_FRACTION * LIMITS.jerk)


@pytest.mark.parametrize("rig_name", ["camera_gimbal", "attitude_rig"])
def test_joint_move_ends_exactly_and_keeps_every_limit(project_root, rig_name):
    rig = load_rig(project_root / "config" / f"{rig_name}.toml")
    rng = np.random.default_rng(11)
    for _ in range(5):
        start = rng.uniform(rig.limits.low, rig.limits.high) * 0.5
        end = rng.uniform(rig.limits.low, rig.limits.high) * 0.5
        traj = joint_move(rig.limits, start, end, rig.rate_hz)
        np.testing.assert_array_equal(traj.theta[0], start)
        np.testing.assert_array_equal(traj.theta[-1], end)
        assert np.all(traj.theta_dot[0] == 0) and np.abs(traj.theta_dot[-1]).max() < 1e-9
        usage = measure(traj, rig.limits)
        assert usage.worst() <= 1.0 + 1e-6 and not usage.position_miss.any()
    still = joint_move(rig.limits, np.zeros(3), np.zeros(3), rig.rate_hz)
    assert still.t.shape == (2,) and still.duration == pytest.approx(1 / rig.rate_hz)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10 ** 6))
def test_segments_are_sampled_as_ruckig_samples_them_in_their_order(seed):
    """evaluate_segments: every sample of every segment as ruckig's own at_time gives it (the
    vectorised cubic phases, a brake pre-phase first where a profile starts faster than the limits
    hold), segment by segment in the order given, with and without such a pre-phase."""
    from controller.planner.chain import SegmentPlanner, evaluate_segments

    rng = np.random.default_rng(seed)
    dt, vmax, amax, jmax = 0.005, 3.0, 30.0, 600.0
    planner = SegmentPlanner(vmax, amax, jmax)
    segs, k0 = [], 0
    for _ in range(int(rng.integers(1, 7))):
        n = int(rng.integers(1, 12))
        # a start faster than the limit makes ruckig brake first (the path sampled with ruckig)
        v0 = float(rng.choice([rng.uniform(-0.9, 0.9) * vmax, rng.choice([-1.0, 1.0]) * 1.3 * vmax]))
        traj = planner.plan(0.0, v0, 0.0, float(rng.uniform(-0.2, 0.2)), 0.0, 0.0, n * dt)
        segs.append((k0, n, traj))
        k0 += int(rng.integers(0, 2 * n))  # (segments of other joints may overlap in samples)
    idx, p, v, a = evaluate_segments(segs, dt)
    want = [(k + i, traj.at_time(i * dt)) for k, n, traj in segs for i in range(1, n + 1)]
    assert idx.tolist() == [k for k, _ in want]
    got = np.stack((p, v, a), axis=1)
    np.testing.assert_allclose(got, [[x[0] for x in s] for _, s in want], rtol=0, atol=1e-9)
