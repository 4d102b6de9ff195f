"""A log the rig cannot reach (a sensor mounted sideways, as in EuRoC's IMU frame, replayed on the
camera gimbal whose roll stops at 45 deg and tilt at -45..135 deg): follow() never starts or leaves
outside the joint limits; it holds the nearest reachable attitude (the reach floor), reports the error
and the stop as the departure's cause, and is exact again once the log comes back into reach. A joint
with less than a turn of range has one value per attitude: it never "unwinds"."""
import json

import numpy as np
import pytest

from controller.cli import main
from controller.config import load_rig
from controller.planner import Planner
from controller.planner.feasibility import inner_limits
from controller.planner.joint_trajectory import measure
from controller.planner.projection import project_into_limits
from controller.rotation import angle_between, quat_from_axis_angle, quat_from_euler, quat_multiply
from controller.stream import LogTarget


@pytest.fixture(scope="module")
def camera(project_root):
    rig = load_rig(project_root / "config/camera_gimbal.toml")
    return rig, Planner.from_config(rig)


def _sideways_log(seed, duration_s=8.0, rate_hz=20.0, tilt_deg=-112.0):
    """An IMU mounted on its side (tilted tilt_deg about y), carried around with a slow heading
    sweep and a few degrees of seeded wobble: EuRoC V1_01's attitudes, shortened."""
    rng = np.random.default_rng(seed)
    t = 1000.0 + np.arange(0.0, duration_s, 1.0 / rate_hz)
    f = rng.uniform(0.1, 0.4, 3)
    wobble = np.radians(5.0) * np.sin(2 * np.pi * f[None, :] * (t[:, None] - t[0]) + rng.uniform(0, 6, 3))
    yaw = np.radians(rng.uniform(20, 60)) * np.sin(2 * np.pi * 0.05 * (t - t[0]))
    base = quat_from_euler(np.stack((yaw + wobble[:, 0], np.full_like(t, np.radians(tilt_deg)) + wobble[:, 1],
                                     wobble[:, 2]), axis=1), "ZYX")
    return t, base


def _floor_deg(rig, t, q, grid):
    """The reach floor [deg] (n,): the error of the nearest reachable attitude at each grid time."""
    target = LogTarget(t - t[0], q)(grid)
    theta = project_into_limits(rig.gimbal, target, np.zeros((grid.shape[0], 3)), inner_limits(rig.limits))
    return np.degrees(angle_between(rig.gimbal.forward(theta), target))


def _inside(traj, limits):
    assert limits.contains(traj.theta[:1]).all()  # it starts inside the stops
    usage = measure(traj, limits)
    assert not usage.position_miss.any() and usage.worst() <= 1.005, usage


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_log_out_of_reach_is_held_at_the_nearest_attitude_inside_the_limits(camera, seed):
    rig, planner = camera
    t, q = _sideways_log(seed)
    traj, report = planner.follow(t, q)
    _inside(traj, rig.limits)
    err = np.degrees(angle_between(rig.gimbal.forward(traj.theta), LogTarget(t - t[0], q)(traj.t)))
    floor = _floor_deg(rig, t, q, traj.t)
    assert floor.min() > 40.0  # out of reach everywhere: the check below is not a trivial one
    assert np.all(err >= floor - 1e-6)
    np.testing.assert_allclose(err, floor, atol=0.05)  # a slow log: the plan is the reach floor
    # and it says so (its error is against its own C2 spline through the samples, not their slerp)
    np.testing.assert_allclose(report.orientation_error_deg, err, atol=0.01)
    assert report.max_exact_speed == 0.0 and any("reach" in n for n in report.notes)
    assert [d.cause for d in report.departures] == ["stop"]
    assert report.departures[0].joint in ("roll", "pitch") and report.unwinds == []


def test_a_log_that_starts_out_of_reach_comes_back_exactly(camera):
    # rolled 70 deg (past the 45 deg stop) for 2 s, back to level by 4 s, level to 7 s
    rig, planner = camera
    t = np.arange(0.0, 7.0, 0.005)
    roll = np.radians(70.0) * np.clip((4.0 - t) / 2.0, 0.0, 1.0) ** 2
    q = quat_from_euler(np.stack((0.2 * t, 0.0 * t, roll), axis=1), "ZYX")
    traj, report = planner.follow(t, q)
    _inside(traj, rig.limits)
    err = report.orientation_error_deg
    assert err[traj.t < 1.0].min() > 20.0          # held at the stop while out of reach
    assert err[traj.t > 5.0].max() <= 0.02         # exact once back in reach
    assert any(d.cause == "stop" and d.joint == "roll" for d in report.departures)


def test_a_full_tumble_about_the_tilt_axis_never_unwinds_the_limited_tilt(camera):
    # the payload turns a whole turn about its tilt axis (reachable half the time); the tilt's
    # range is 180 deg, so afterwards it is back at its one value for the level attitude
    rig, planner = camera
    t = np.arange(0.0, 8.0, 0.005)
    angle = 2 * np.pi * np.clip((t - 1.0) / 5.0, 0.0, 1.0)
    q = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), angle)
    q = quat_multiply(quat_from_euler(np.array([[0.3, 0.0, 0.0]]), "ZYX"), q)
    traj, report = planner.follow(t, q)
    _inside(traj, rig.limits)
    assert all(u[1] == "yaw" for u in report.unwinds)  # the tilt and roll never turn a whole turn
    assert report.orientation_error_deg[traj.t > 7.5].max() <= 0.02
    assert np.all(np.abs(traj.theta[traj.t > 7.5, 1:]) < 1e-6)  # level: roll and tilt back at 0


def test_replaying_a_sideways_log_on_the_simulated_camera_gimbal_stays_inside_the_limits(tmp_path, capsys,
                                                                                         project_root):
    t, q = _sideways_log(3, duration_s=3.0)
    log = tmp_path / "sideways.csv"
    np.savetxt(log, np.column_stack((t, q)), delimiter=",", header="t,qw,qx,qy,qz", comments="", fmt="%.9f")
    code = main(["--config", str(project_root / "config/camera_gimbal.toml"), "--port", "sim", "--clock", "virtual",
                 "--json", "replay", str(log)])
    out = capsys.readouterr()
    assert code == 0, out.err
    s = json.loads(out.out.splitlines()[-1])
    assert s["exit_reason"] == "done" and s["limit_violations"] == 0 and s["stopped_within_limits"]
    assert s["max_exact_speed"] == 0.0 and s["rms_error_deg"] > 40.0  # reported, not hidden
    assert [d["cause"] for d in s["departures"]] == ["stop"]
    # the whole replay, settling after the end included, is that announced departure: nothing is
    # counted as following error where the plan said the rig cannot follow
    assert s["following_rms_error_deg"] is None


@pytest.mark.parametrize("kind, seed", [(k, s) for k in ("fast_rotation", "mixed") for s in (3, 4, 5)])
def test_a_joint_resting_on_its_stop_leaves_it_when_the_log_does(camera, kind, seed):
    # a fast hand-held log: the tilt is held on a stop wherever the log is out of reach, and its
    # chain must leave the stop as soon as the nearest reachable attitude does (a state resting on
    # the stop a rounding error beyond it once kept a chain there for the rest of the log)
    from controller.planner.follow import joint_reference
    from sim.sensor_logs import sensor_log
    rig, planner = camera
    log = sensor_log(kind, seed, duration_s=20.0)
    traj, _ = planner.follow(log.t, log.q)
    _, th, _, _, _, _ = joint_reference(planner, log.t, log.q)
    lo, hi = inner_limits(rig.limits).low[2], inner_limits(rig.limits).high[2]
    at_stop = (traj.theta[:, 2] <= lo + 1e-6) | (traj.theta[:, 2] >= hi - 1e-6)
    away = np.abs(th[:, 2] - np.clip(traj.theta[:, 2], lo, hi)) > np.radians(10.0)
    assert np.mean(at_stop & away) < 0.02, np.mean(at_stop & away)
    _inside(traj, rig.limits)
