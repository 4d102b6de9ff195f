"""RigController on the simulated rig (MuJoCo behind the Protocol 2.0 emulator, real dynamixel-sdk)
on the virtual clock: targets, clamping, rates and their expiry, retract, faults, determinism,
limits kept while retargeting, and tracking a streamed target. No timed assertions."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from controller.live import RigController, RigFault
from controller.live.loop import payload_rate
from controller.recording import read_recording
from controller.rotation import angle_between, quat_apply, quat_from_euler

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")
ATTITUDE = os.path.join(ROOT, "config", "attitude_rig.toml")


@pytest.fixture
def gimbal(tmp_path):
    with RigController.open(CAMERA, port="sim", clock="virtual", record=tmp_path / "live.csv") as g:
        yield g


def yaw_pitch(yaw_deg, pitch_deg):
    """Base-frame quaternion of a camera turned yaw_deg left and pitch_deg down (FLU base)."""
    return quat_from_euler([yaw_deg, pitch_deg, 0.0], "ZYX", degrees=True)


def vector_angle_deg(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return math.degrees(math.atan2(np.linalg.norm(np.cross(a, b)), float(np.dot(a, b))))


@pytest.mark.parametrize("call, needle", [
    (lambda g: g.point(quat=[0, 0, 0, 0]), "zero quaternion"),
    (lambda g: g.point(quat=[1, 0, 0]), "quat"),
    (lambda g: g.point(euler=[10, 20, 30]), "seq"),
    (lambda g: g.point(euler=[10, 20, 30], seq="ZZZ"), "euler"),
    (lambda g: g.point(hpr=[float("nan"), 0, 0]), "finite"),
    (lambda g: g.point(look_at=[0, 0, 0]), "non-zero"),
    (lambda g: g.point(matrix=np.eye(3) * 2), "matrix"),
    (lambda g: g.point(hpr=[1, 2, 3], look_at=[1, 0, 0]), "exactly one"),
    (lambda g: g.point(), "exactly one"),
    (lambda g: g.point(hpr=["a", 0, 0]), "numbers"),
    (lambda g: g.point(hpr=[True, 0, 0]), "numbers"),
    (lambda g: g.point(hpr=[1, 2, 3], degrees="yes"), "degrees"),
    (lambda g: g.rate([0, 0, float("inf")]), "finite"),
    (lambda g: g.rate([0, 0]), "omega"),
    (lambda g: g.sleep(-1), "seconds"),
])
def test_malformed_values_raise_value_error_in_the_caller_and_move_nothing(gimbal, call, needle):
    before = gimbal.status()
    with pytest.raises(ValueError) as err:
        call(gimbal)
    assert needle in str(err.value) and "\n" not in str(err.value)
    gimbal.sleep(0.2)
    after = gimbal.status()
    assert after.target_seq == before.target_seq == 0
    assert np.array_equal(after.theta_cmd, before.theta_cmd)


def test_point_every_form_is_reached_and_reported(gimbal):
    forms = [dict(hpr=(30, -20, 0), degrees=True), dict(look_at=(1, 1, -1)),
             dict(euler=(0.3, 0.2, 0.1), seq="ZYX"), dict(quat=yaw_pitch(-60, 30)),
             dict(matrix=np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]))]
    for form in forms:
        st = gimbal.point(**form, wait=True, timeout=5)
        assert st.mode == "hold" and not st.moving and not st.clamped
        assert st.error_deg <= 0.5
        assert float(np.degrees(angle_between(st.q, st.target))) == pytest.approx(st.error_deg, abs=1e-6)
    assert st.target_seq == len(forms)


def test_a_target_past_a_stop_is_clamped_and_said_so(gimbal):
    st = gimbal.point(euler=(0, 0, 80), seq="ZYX", degrees=True, wait=True, timeout=5)   # roll 80: the stop is 45
    assert st.clamped and any("limits" in n for n in st.notes)
    assert st.at_limit == (False, True, False)
    assert math.degrees(st.theta[1]) == pytest.approx(45.0, abs=0.3)
    bore = gimbal.config.boresight                       # pointing first: the roll about the boresight gave way
    assert vector_angle_deg(quat_apply(st.requested, bore), quat_apply(st.q, bore)) < 0.5
    st = gimbal.point(look_at=(1, 0, 2), wait=True, timeout=5)   # 63 deg up: the pitch stop is 45 up
    assert st.clamped and st.at_limit == (False, False, True)
    assert vector_angle_deg(quat_apply(st.q, bore), (1, 0, 1)) < 0.5   # as high as it goes
    st = gimbal.point(hpr=(10, 0, 0), degrees=True, wait=True, timeout=5)
    assert not st.clamped and st.at_limit == (False, False, False) and not st.notes


def test_a_rate_turns_the_payload_at_that_rate_and_expires_without_a_refresh(gimbal):
    gimbal.rate((0, 0, 30), degrees=True)
    for _ in range(10):                     # refreshed every 0.1 s for 1 s
        gimbal.sleep(0.1)
        gimbal.rate((0, 0, 30), degrees=True)
    a = gimbal.status()
    gimbal.sleep(0.2)
    b = gimbal.status()
    gimbal.rate((0, 0, 30), degrees=True)
    assert a.mode == b.mode == "rate"
    turned = math.degrees(float(angle_between(a.q, b.q))) / (b.t - a.t)
    assert turned == pytest.approx(30.0, rel=0.03)
    assert np.degrees(b.omega) == pytest.approx([0, 0, 30], abs=1.5)
    timeout = gimbal.config.command_timeout_s
    gimbal.sleep(timeout + 0.25)            # no refresh: expired, braked, holding
    c = gimbal.status()
    assert c.mode == "hold" and not c.moving
    assert any("expired" in n for n in c.notes)
    assert np.max(np.abs(np.degrees(c.omega))) < 0.5


def test_a_rate_into_a_stop_brakes_to_rest_at_it_and_says_so(gimbal):
    for _ in range(25):                     # roll right at 60 deg/s for 2.5 s: the roll stop (45) comes first
        gimbal.rate((60, 0, 0), degrees=True)
        gimbal.sleep(0.1)
    st = gimbal.status()
    assert st.mode == "rate" and st.at_limit == (False, True, False)
    assert math.degrees(st.theta_cmd[1]) == pytest.approx(45.0, abs=1e-6)   # at rest exactly on the stop
    assert math.degrees(abs(st.theta[1])) <= 45.0 + 0.5
    gimbal.rate((-60, 0, 0), degrees=True)  # back the other way: off the stop at once
    gimbal.sleep(0.1)
    st = gimbal.status()
    assert st.at_limit == (False, False, False) and math.degrees(st.theta_cmd[1]) < 45.0


def test_a_stream_of_targets_that_stops_comes_to_rest_at_its_last_target(gimbal):
    sub = gimbal.subscribe(maxsize=10_000)
    for k in range(50):                                  # a target moving at 50 deg/s, streamed at 50 Hz
        gimbal.point(quat=yaw_pitch(1.0 * k, 10.0))
        gimbal.sleep(0.02)
    st = gimbal.wait(timeout=3)
    assert st.mode == "hold" and st.error_deg <= 0.5 and not st.moving
    assert math.degrees(float(angle_between(st.target, yaw_pitch(49.0, 10.0)))) < 1e-6
    yaw = []
    while (s := sub.get(timeout=0)) is not None:
        yaw.append(math.degrees(s.theta_cmd[0]))
    assert max(yaw) < 49.0 + 5.0                         # no run past the end of the stream
    assert yaw[-1] == pytest.approx(49.0, abs=1e-6)


def test_retract_parks_at_the_configured_pose_and_releases_then_a_target_holds_again(gimbal):
    gimbal.point(hpr=(40, 0, 0), degrees=True, wait=True, timeout=5)
    st = gimbal.retract(wait=True, timeout=5)
    assert st.mode == "retract" and not st.torque
    assert np.degrees(st.theta_cmd) == pytest.approx(np.degrees(gimbal.config.retract_pose), abs=1e-6)
    assert all(not s.torque_enabled for s in gimbal.session.backend.servos)
    st = gimbal.point(hpr=(-20, 0, 0), degrees=True, wait=True, timeout=5)
    assert st.torque and st.mode == "hold" and st.error_deg <= 0.5
    st = gimbal.home(wait=True, timeout=5)
    assert st.mode == "home" and np.degrees(st.theta) == pytest.approx([0, 0, 0], abs=0.3)


def test_a_bus_fault_stops_safely_and_is_raised_from_the_next_call(gimbal, tmp_path):
    gimbal.point(quat=yaw_pitch(150, 0))
    gimbal.sleep(0.3)                                    # mid-move
    gimbal.session.backend.emulator.silence(2)
    with pytest.raises(RigFault) as err:
        gimbal.sleep(1.0)
    assert "servo 2" in err.value.reason and "\n" not in err.value.reason
    st = gimbal.status()                                 # status reports, never raises
    assert st.mode == "fault" and st.faults == (err.value.reason,) and st.fault_kind == "timeout"
    with pytest.raises(RigFault):
        gimbal.point(hpr=(0, 0, 0))
    with pytest.raises(RigFault):
        gimbal.rate((0, 0, 0))
    yaw = gimbal.config.joints[0]
    servo = gimbal.session.backend.emulator.servo(yaw.servo_id)   # the others decelerated and hold
    assert servo.torque_enabled and not gimbal.config.torque_off_on_stop
    goal = float(yaw.rad_from_ticks(servo.get("Goal Position")))
    assert yaw.limits[0] <= goal <= yaw.limits[1]
    assert math.degrees(goal) > math.degrees(st.theta_cmd[0])    # it went on decelerating, not froze
    gimbal.close()
    rec = read_recording(tmp_path / "live.csv")          # everything recorded up to the fault is there
    assert len(rec["t_s"]) >= 0.2 * gimbal.config.rate_hz
    assert np.all(np.diff(rec["t_s"]) > 0) and rec["t_s"][-1] <= st.t + 1e-9
    cmd = np.column_stack([rec[f"cmd_{n}_deg"] for n in gimbal.config.joint_names])
    assert np.all(np.isfinite(cmd))


def test_the_subscription_queue_is_bounded_and_the_loop_never_waits_for_it(gimbal):
    sub = gimbal.subscribe(maxsize=2)
    gimbal.sleep(0.5)
    first = sub.get(timeout=0)
    second = sub.get(timeout=0)
    assert sub.get(timeout=0) is None and sub.dropped >= 0.5 * gimbal.config.rate_hz - 3
    assert first.t < second.t == gimbal.status().t
    sub.close()
    assert sub.get(timeout=0) is None


def _script(tmp_path, name):
    """A run with retargets mid-move, a rate and a stop; returns (statuses, recording bytes)."""
    path = tmp_path / name
    out = []
    with RigController.open(CAMERA, port="sim", clock="virtual", record=path) as g:
        g.point(hpr=(60, -20, 0), degrees=True)
        g.sleep(0.15)
        g.point(look_at=(0.2, -1, -0.5))
        g.sleep(0.1)
        out.append(g.status())
        g.rate((0.2, 0, -0.6))
        g.sleep(0.3)
        g.stop()
        g.sleep(0.3)
        out.append(g.status())
    return out, path.read_bytes()


def test_the_same_script_on_the_virtual_clock_gives_the_same_figures(tmp_path):
    a, rec_a = _script(tmp_path, "a.csv")
    b, rec_b = _script(tmp_path, "b.csv")
    assert rec_a == rec_b and len(rec_a) > 1000
    for sa, sb in zip(a, b):
        assert np.array_equal(sa.q, sb.q) and np.array_equal(sa.theta_cmd, sb.theta_cmd)
        assert sa.error_deg == sb.error_deg and sa.t == sb.t


def _sampled(plans, start, end):
    """The commanded joint states of `plans` ((t0, plan) as on_plan saw them) at 1 kHz over
    [start, end): (t (n,), theta, theta_dot, theta_ddot (n, 3))."""
    t_all, th, thd, thdd = [], [], [], []
    for (t0, plan), t1 in zip(plans, [t for t, _ in plans[1:]] + [end]):
        ts = np.arange(math.ceil(max(t0, start) * 1000 - 1e-9), math.ceil(t1 * 1000 - 1e-9)) / 1000.0
        for t in ts:
            p, v, a = plan.sample(t - t0)
            t_all.append(t), th.append(p), thd.append(v), thdd.append(a)
    return np.array(t_all), np.array(th), np.array(thd), np.array(thdd)


@pytest.mark.parametrize("config", [CAMERA, ATTITUDE])
def test_retargeting_mid_move_keeps_every_limit_at_1khz(config, tmp_path):
    """Random targets (orientations far apart, rates, stops) every 20-250 ms: the commanded
    trajectory, sampled at 1 kHz from every plan the loop adopted, keeps every position, rate,
    acceleration and jerk limit; the recording's commanded and measured angles stay inside too."""
    plans = []
    rng = np.random.default_rng(11)
    with RigController.open(config, port="sim", clock="virtual", record=tmp_path / "r.mcap",
                            on_plan=lambda t, p: plans.append((t, p))) as g:
        limits = g.config.limits
        for _ in range(25):
            kind = rng.choice(["point", "point", "point", "rate", "stop"])
            if kind == "point":
                g.point(euler=rng.uniform([-180, -60, -60], [180, 60, 60]), seq="ZYX", degrees=True)
            elif kind == "rate":
                g.rate(rng.uniform(-1.5, 1.5, 3))
            else:
                g.stop()
            g.sleep(float(rng.uniform(0.02, 0.25)))
        end = g.status().t
    t_all, th, thd, thdd = _sampled(plans, 0.0, end)
    assert len(th) >= 1000 * (end - 0.01)
    assert np.all(th >= limits.low - 1e-9) and np.all(th <= limits.high + 1e-9)
    assert np.all(np.abs(thd) <= limits.velocity * (1 + 1e-6))
    assert np.all(np.abs(thdd) <= limits.acceleration * (1 + 1e-6))
    jerk = np.abs(np.diff(thdd, axis=0)) / np.diff(t_all)[:, None]
    assert np.all(jerk <= limits.jerk * 1.02), f"jerk use {np.max(jerk / limits.jerk):.3f}"
    rec = read_recording(tmp_path / "r.mcap")
    names = g.config.joint_names
    for which in ("cmd", "meas"):
        deg = np.column_stack([rec[f"{which}_{n}_deg"] for n in names])
        assert np.all(deg >= np.degrees(limits.low) - 0.5) and np.all(deg <= np.degrees(limits.high) + 0.5), which
    assert len(rec["t_s"]) >= g.config.rate_hz * end - 2


def test_a_rate_through_the_lock_is_followed_without_a_spike():
    """The attitude rig 5 deg from its lock, told to pitch through it while yawing: re-planned
    every tick, the joints stay inside their rate limits, the payload never turns much faster
    than asked (no spike from the ill-conditioned inverse) and the pitch (pointing) rate is kept."""
    plans = []
    with RigController.open(ATTITUDE, port="sim", clock="virtual", on_plan=lambda t, p: plans.append((t, p))) as g:
        gim, lim = g.config.gimbal, g.config.limits
        lock = next(x for x in (-gim.alpha, math.pi - gim.alpha, -math.pi - gim.alpha) if lim.low[1] <= x <= lim.high[1])
        st = g.point(quat=gim.forward([0.3, lock - math.radians(5), 0.2]), wait=True, timeout=5)
        jac = gim.jacobian(st.theta)
        omega = 0.6 * jac[:, 1] + 0.3 * jac[:, 0]           # pitch towards and through the lock, and yaw
        start = g.status().t
        for _ in range(60):
            g.rate(omega)
            g.sleep(0.02)
        end = g.status().t
        assert g.status().mode == "rate"
    t, th, thd, thdd = _sampled([p for p in plans if p[0] >= start - 1e-9], start, end)
    assert len(t) >= 1000 * (end - start) - 2
    margin = np.degrees(gim.singularity_margin(th))
    assert margin.min() < 1.0 and margin[-1] > 20.0          # through the lock and out the other side
    assert np.all(np.abs(thd) <= lim.velocity * (1 + 1e-6)) and np.all(np.abs(thdd) <= lim.acceleration * (1 + 1e-6))
    payload = np.array([payload_rate(gim.axes, a, b) for a, b in zip(th, thd)])
    assert np.max(np.linalg.norm(payload, axis=1)) <= 1.2 * np.linalg.norm(omega)   # (6% over at worst, passing the lock)
    steady = t >= start + 0.2                                # after the ramp up
    assert np.all(np.abs(thd[steady, 1] - 0.6) < 0.06)      # the pitch rate held through the lock


@pytest.mark.parametrize("config", [CAMERA, ATTITUDE])
def test_a_50hz_stream_along_a_sine_is_tracked(config):
    """Targets at 50 Hz along a 0.5 Hz +-30 deg yaw sine; RMS error of the measured attitude
    against the sine itself (lag included) over the last two periods."""
    errors = []
    with RigController.open(config, port="sim", clock="virtual") as g:
        for k in range(300):                                 # 6 s
            t = k / 50.0
            g.point(quat=yaw_pitch(30 * math.sin(math.pi * t), 10.0))
            g.sleep(0.02)
            st = g.status()
            if st.t >= 2.0:
                want = yaw_pitch(30 * math.sin(math.pi * st.t), 10.0)
                errors.append(math.degrees(float(angle_between(want, st.q))))
    rms = math.sqrt(float(np.mean(np.square(errors))))
    print(f"\n{os.path.basename(config)}: 50 Hz targets on a 0.5 Hz +-30 deg sine: RMS error {rms:.2f} deg "
          f"(max {max(errors):.2f} deg)")
    assert rms < 2.5
