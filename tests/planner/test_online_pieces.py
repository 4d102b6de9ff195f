"""The online planner's building blocks: per-pose kinematics (controller.planner.pose) against
Gimbal, the profile extrema of controller.planner.profiles against sampling (where ruckig's own
miss turning points), and clamping: pointing first with a boresight (against sweeps of the roll
about the target direction and a joint grid), the nearest orientation without one."""
from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
import ruckig
from hypothesis import given, settings, strategies as st

from controller.config import load_rig
from controller.planner import Planner
from controller.planner.pose import Pose
from controller.planner.profiles import PLAN_FRACTION, Profiles
from controller.rotation import angle_between, quat_apply, quat_from_axis_angle, quat_multiply

ROOT = Path(__file__).resolve().parents[2]
RIGS = ("config/camera_gimbal.toml", "config/attitude_rig.toml")
LOCK_OFFSETS = (0.0, 1e-12, -1e-12, 1e-9, -1e-9, 1e-6, -1e-6)


@functools.lru_cache(maxsize=None)
def _rig(path):
    return load_rig(ROOT / path)


@pytest.fixture(scope="module", params=RIGS, ids=("camera", "attitude"))
def rig(request):
    return _rig(request.param)


def _feasible_rates(rng, lim, scale):
    """Velocity and acceleration a commanded state can have (see test_online.py)."""
    v = rng.uniform(-1, 1, 3) * lim.velocity * scale * PLAN_FRACTION
    a = rng.uniform(-1, 1, 3) * lim.acceleration * scale * PLAN_FRACTION
    room = np.sqrt(2 * lim.jerk * PLAN_FRACTION * np.maximum(lim.velocity * PLAN_FRACTION - np.abs(v), 0.0)) * 0.999
    a = np.where(np.sign(a) == np.sign(v), np.clip(a, -room, room), a)
    return v, a


@settings(max_examples=150, deadline=None)
@given(path=st.sampled_from(RIGS),
       theta=st.lists(st.floats(-7.0, 7.0, allow_nan=False), min_size=3, max_size=3),
       lock=st.sampled_from([None] + list(LOCK_OFFSETS)), base=st.sampled_from([0.0, math.pi]))
def test_pose_matches_the_gimbal(path, theta, lock, base):
    """Pose (plain floats) against Gimbal (numpy): forward, the Jacobian, and both inverse branches
    reproducing the orientation to 1e-12 rad, also at and within 1e-12..1e-6 rad of the lock."""
    rig = _rig(path)
    g = rig.gimbal
    th = np.array(theta)
    if lock is not None:
        th[1] = -g.alpha + base + lock
    pose = Pose(g, rig.boresight)
    q = g.forward(th)
    assert np.allclose(pose.forward(th.tolist()), q, atol=1e-15)
    assert np.allclose(np.array(pose.jacobian_columns(th.tolist())).T, g.jacobian(th), atol=1e-15)
    assert np.allclose(pose.boresight_at(th.tolist()), quat_apply(q, rig.boresight), atol=1e-15)
    b0, b1, beta, sign = pose.inverse(q.tolist())
    for sol in (b0, b1):
        assert angle_between(g.forward(np.array(sol)), q) < 1e-12, (th.tolist(), sol)
    assert pose.margin(b0) == pytest.approx(float(g.singularity_margin(th)), abs=1e-12)


def test_profile_extrema_are_exact(rig):
    """Profiles.evaluate's position extrema (ruckig's, with the turning points it misses added)
    bound a 0.1 ms sampling of each profile and exceed it by no more than sampling can miss."""
    lim = rig.limits
    profiles = Profiles(lim)
    rng = np.random.default_rng(13)
    tight = (lim.high.tolist(), lim.low.tolist())  # bounds that every profile comes near: all exact
    calc, tr, inp = ruckig.Ruckig(1), ruckig.Trajectory(1), ruckig.InputParameter(1)
    ruckig_missed = 0
    for i in range(150):
        v, a = _feasible_rates(rng, lim, rng.choice([0.0, 0.4, 1.0]))
        state = ([0.0, 0.0, 0.0], v.tolist(), a.tolist())
        slots = [(j, float(rng.uniform(-1, 1) * rng.choice([0.01, 0.3, 2.0])), float(rng.choice([0.0, 0.0, rng.uniform(-1, 1)])))
                 for j in rng.integers(0, 3, size=5)]
        for (j, x, vt), (dur, lo, hi) in zip(slots, profiles.evaluate(state, slots, tight)):
            inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [v[j]], [a[j]]
            inp.target_position, inp.target_velocity, inp.target_acceleration = [x], [vt], [0.0]
            inp.max_velocity, inp.max_acceleration = [profiles.vmax[j]], [profiles.amax[j]]
            inp.max_jerk = [profiles.jmax[j]]
            calc.calculate(inp, tr)
            assert dur == pytest.approx(tr.duration, abs=1e-12)
            p = np.array([tr.at_time(t)[0][0] for t in np.linspace(0.0, tr.duration, int(tr.duration / 1e-4) + 2)])
            why = (i, j, x, vt, v[j], a[j])
            assert lo <= p.min() + 1e-12 and hi >= p.max() - 1e-12, why
            assert lo >= p.min() - 1e-7 and hi <= p.max() + 1e-7, why  # a peak between samples: < a dt^2 / 8
            e = tr.position_extrema[0]
            ruckig_missed += e.min > p.min() + 1e-6 or e.max < p.max() - 1e-6
    assert ruckig_missed > 20  # ruckig 0.19's own extrema miss these turning points


def test_without_a_boresight_the_nearest_orientation():
    """The camera gimbal's limits without its boresight: a target outside them is clamped to the
    nearest reachable orientation, no farther than a 3° joint grid's best."""
    rig = _rig("config/camera_gimbal.toml")
    planner = Planner(rig.gimbal, rig.limits, singularity_margin=rig.singularity_margin, rate_hz=rig.rate_hz, boresight=None)
    online = planner.online()
    g, lim = rig.gimbal, rig.limits
    grid = np.stack(np.meshgrid(*(np.radians(np.arange(np.degrees(lo), np.degrees(hi) + 1e-9, 3.0)) for lo, hi in lim.position),
                                indexing="ij"), -1).reshape(-1, 3)
    grid_q = g.forward(grid)
    rng = np.random.default_rng(11)
    clamped = 0
    for i in range(60):
        target = rng.normal(size=4)
        target /= np.linalg.norm(target)
        q, theta, notes = online.clamp(target, np.zeros(3))
        assert lim.contains(theta, tol=1e-12) and angle_between(g.forward(theta), q) < 1e-12
        if notes:
            clamped += 1
            assert "nearest reachable orientation" in notes[0]
            assert angle_between(q, target) <= angle_between(grid_q, target).min() + 1e-9, (i, target.tolist())
        else:
            assert angle_between(q, target) < 1e-9
    assert clamped > 20


def _reachable_mask(g, lim, q):
    """(N,) True where some joint solution of q (N, 4) fits the limits (vectorised oracle)."""
    sols = g.inverse(q)  # (N, 2, 3)
    k_lo = np.ceil((lim.low - 1e-9 - sols) / (2 * np.pi))
    k_hi = np.floor((lim.high + 1e-9 - sols) / (2 * np.pi))
    return np.any(np.all(k_lo <= k_hi, axis=-1), axis=-1)


def test_clamped_targets_keep_the_boresight_on_target():
    """Camera gimbal targets outside the limits: where some reachable pose puts the boresight on
    the target direction (a sweep of the roll about it says), the clamp does, with the roll about
    it no further off than the sweep's best (0.25° grid); elsewhere its pointing error is no
    larger than a 2° joint grid's best. (The plans to clamped targets: test_online.py.)"""
    rig = _rig("config/camera_gimbal.toml")
    online = Planner.from_config(rig).online()
    g, lim, b = rig.gimbal, rig.limits, rig.boresight
    rng = np.random.default_rng(9)
    rolls = np.radians(np.arange(-180.0, 180.0, 0.25))
    grid = np.stack(np.meshgrid(*(np.radians(np.arange(np.degrees(lo), np.degrees(hi) + 1e-9, 2.0)) for lo, hi in lim.position),
                                indexing="ij"), -1).reshape(-1, 3)
    grid_b = quat_apply(g.forward(grid), b)
    kept = short = 0
    for i in range(150):
        target = rng.normal(size=4)
        target /= np.linalg.norm(target)
        q, theta, notes = online.clamp(target, np.radians([0.0, 10.0, 20.0]))
        assert lim.contains(theta, tol=1e-12) and angle_between(g.forward(theta), q) < 1e-12
        if not notes:
            assert angle_between(q, target) < 1e-9
            continue
        assert len(notes) == 1 and "\n" not in notes[0]
        d = quat_apply(target, b)
        got = quat_apply(q, b)
        err = math.acos(min(1.0, float(got @ d)))
        swept = quat_multiply(quat_from_axis_angle(d, rolls), target)
        ok = _reachable_mask(g, lim, swept)
        if ok.any():
            kept += 1
            assert err < 1e-7, (i, target.tolist(), err, notes)
            assert "pointing kept" in notes[0]
            best_roll = np.abs(rolls[ok]).min()
            assert angle_between(q, target) <= best_roll + 1e-9, (i, target.tolist())
        else:
            short += 1
            best = np.arccos(np.clip(grid_b @ d, -1, 1)).min()
            assert err <= best + 1e-9, (i, target.tolist(), err, best)
            assert "short" in notes[0]
    assert kept > 30 and short > 10
