"""Where the reference is feasible, the plan is the reference (issue 12, point 3): generated feasible
paths (a loop through the lock on the attitude rig, a look-down pan on the camera gimbal, a slow
spin, smooth wanderings) at sensor rates of 100-500 Hz are followed within 0.02 deg everywhere
(the control grid and the 1 kHz interpolation), every sample reported exact: no smoothing and no
repair runs where nothing needs it."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.planner.joint_trajectory import measure
from controller.rotation import angle_between, quat_from_euler

EXACT_DEG = 0.02


def _smooth_ramp(u):
    """0 -> 1 over u in [0, 1] with zero rate, acceleration and jerk at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 4 * (35 - 84 * u + 70 * u ** 2 - 20 * u ** 3)


def _check_exact(rig, planner, t, quats, truth):
    """Follow (t, quats) from its first sample; every sample exact, within EXACT_DEG of the log at
    its samples and of `truth(t)` (the path's own attitude, (n, 4) at log times) at 1 kHz."""
    traj, report = planner.follow(t, quats)
    assert report.exact.all(), f"{100 * report.fraction_inexact:.2f}% of samples not exact: {report.bound[:3]}"
    assert report.orientation_error_max_deg <= EXACT_DEG
    ts = np.arange(0.0, traj.duration, 0.001)
    err = np.degrees(angle_between(rig.gimbal.forward(traj.sample(ts)[0]), truth(ts + t[0])))
    assert err.max() <= EXACT_DEG, (float(err.max()), float(ts[int(np.argmax(err))]))
    usage = measure(traj, rig.limits)
    assert usage.worst() <= 1.005 and not usage.position_miss.any()
    assert report.max_exact_speed == 1.0
    np.testing.assert_allclose(traj.t, np.arange(traj.t.shape[0]) / rig.rate_hz, atol=1e-9)  # the log's clock


rates = st.sampled_from([100.0, 200.0, 286.0, 400.0, 500.0])
starts = st.floats(0.0, 1000.0)


@settings(max_examples=12, deadline=None)
@given(rate=rates, t0=starts, yaw=st.floats(-3.0, 3.0), roll=st.floats(-3.0, 3.0), period=st.floats(5.0, 12.0),
       turns=st.integers(1, 2))
def test_a_loop_through_the_lock_is_the_reference(rigs, rate, t0, yaw, roll, period, turns):
    # pitch loops about the body y axis through +-90 deg (the attitude rig's lock) with any fixed yaw
    # and roll: only the pitch joint turns, straight through the lock
    rig, planner = rigs["attitude_rig"]

    def truth(tt):
        u = (tt - t0) / (turns * period)
        pitch = 2 * np.pi * turns * _smooth_ramp(u)
        e = np.stack((np.full_like(tt, yaw), pitch, np.full_like(tt, roll)), axis=1)
        return quat_from_euler(e, "ZYX")

    t = t0 + np.arange(int(turns * period * rate) + 1) / rate
    _check_exact(rig, planner, t, truth(t), truth)


@settings(max_examples=12, deadline=None)
@given(rate=rates, t0=starts, pan=st.floats(-2.5, 2.5), tilt=st.floats(1.3, 2.2), roll=st.floats(-0.6, 0.6),
       duration=st.floats(4.0, 10.0))
def test_a_look_down_pan_on_the_camera_gimbal_is_the_reference(rigs, rate, t0, pan, tilt, roll, duration):
    # the camera tilts from level to looking down (and past it, up to 126 deg) while panning and
    # rolling: exactly where ZYX Euler angles lock and flip; the gimbal's joints just move
    rig, planner = rigs["camera_gimbal"]

    def truth(tt):
        s = _smooth_ramp((tt - t0) / duration)
        theta = np.stack((pan * s, roll * np.sin(np.pi * s), tilt * s), axis=1)
        return rig.gimbal.forward(theta)

    t = t0 + np.arange(int(duration * rate) + 1) / rate
    _check_exact(rig, planner, t, truth(t), truth)


@settings(max_examples=10, deadline=None)
@given(rate=rates, t0=starts, rig_name=st.sampled_from(["attitude_rig", "camera_gimbal"]),
       rate_dps=st.floats(20.0, 120.0), tilt=st.floats(-0.7, 0.7), duration=st.floats(4.0, 10.0))
def test_a_slow_spin_is_the_reference(rigs, rate, t0, rig_name, rate_dps, tilt, duration):
    # a steady spin about the vertical (as many turns as fit the camera's +-330 deg yaw), tilted
    rig, planner = rigs[rig_name]
    if rig_name == "camera_gimbal":
        duration = min(duration, 300.0 / rate_dps + 1.0)  # at most 300 deg from the start: inside +-330
    ramp = 1.0  # [s] to spin up and down

    def turned(x):  # integral of _smooth_ramp from 0 to x
        x = np.clip(x, 0.0, None)
        inner = np.minimum(x, 1.0)
        return np.where(x < 1.0, inner ** 5 * (7 - 14 * inner + 10 * inner ** 2 - 2.5 * inner ** 3), x - 0.5)

    def truth(tt):
        u = tt - t0
        angle = np.radians(rate_dps) * ramp * (turned(u / ramp) - turned((u - duration + ramp) / ramp))
        e = np.stack((angle, np.full_like(tt, tilt), np.full_like(tt, 0.5 * tilt)), axis=1)
        return quat_from_euler(e, "ZYX")

    t = t0 + np.arange(int(duration * rate) + 1) / rate
    _check_exact(rig, planner, t, truth(t), truth)


@settings(max_examples=12, deadline=None)
@given(rate=rates, t0=starts, rig_name=st.sampled_from(["attitude_rig", "camera_gimbal"]), seed=st.integers(0, 10 ** 6))
def test_smooth_joint_motion_inside_the_limits_is_the_reference(rigs, rate, t0, rig_name, seed):
    # random smooth joint paths well inside every rate limit and the stops, away from the lock
    rig, planner = rigs[rig_name]
    rng = np.random.default_rng(seed)
    lim = rig.limits
    f = rng.uniform(0.05, 0.4, (3, 3))  # Hz, three components per joint
    phase = rng.uniform(0, 2 * np.pi, (3, 3))
    # amplitude per component: a third of 60 % of the velocity, acceleration and jerk limits at its frequency
    w = 2 * np.pi * f
    amp = 0.6 / 3 * np.minimum.reduce([lim.velocity[:, None] / w, lim.acceleration[:, None] / w ** 2,
                                       lim.jerk[:, None] / w ** 3])
    centre = 0.5 * (lim.low + lim.high)
    span = np.minimum(lim.high - lim.low, 2.0)
    amp = np.minimum(amp, span[:, None] / 8)
    gimbal = rig.gimbal
    centre[1] = 0.0  # keep the middle joint far from the lock
    duration = 8.0

    def joints(tt):
        u = (tt - t0)[:, None, None]
        return centre + np.sum(amp * np.sin(w * u + phase), axis=-1)

    def truth(tt):
        return gimbal.forward(joints(tt))

    t = t0 + np.arange(int(duration * rate) + 1) / rate
    assert np.all(gimbal.singularity_margin(joints(t)) > np.radians(30))
    _check_exact(rig, planner, t, truth(t), truth)
