"""read_log_window: the part of a log to play, its yaw origin and its clock scaled by the speed."""
import numpy as np
import pytest

from controller.logs import LogError, read_log_window
from controller.rotation import euler_from_quat, quat_from_euler


def _csv(tmp_path, yaw0_deg=40.0, n=101, dt=0.05):
    t = np.arange(n) * dt
    q = quat_from_euler(np.stack((np.radians(yaw0_deg) + 0.5 * t, 0.2 * np.sin(t), np.zeros(n)), axis=1), "ZYX")
    path = tmp_path / "log.csv"
    np.savetxt(path, np.column_stack((t, q)), delimiter=",", header="t,qw,qx,qy,qz", comments="", fmt="%.9f")
    return path, t, q


def test_window_cuts_and_scales_the_clock(tmp_path):
    path, t, q = _csv(tmp_path)
    w = read_log_window(path, start=1.0, end=3.0, speed=2.0, yaw_origin="absolute")
    keep = (t >= 1.0 - 1e-9) & (t <= 3.0 + 1e-9)
    np.testing.assert_allclose(w.t, (t[keep] - t[keep][0]) / 2.0, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(w.q * q[keep], axis=1)), 1.0, atol=1e-7)
    assert w.dropped == 0 and w.t[0] == 0.0


def test_a_window_replayed_at_another_speed_rescales_its_clock(tmp_path):
    path, t, _ = _csv(tmp_path)
    w = read_log_window(path, speed=2.0, yaw_origin="absolute")
    assert w.speed == 2.0
    slow = w.at_speed(0.25)
    assert slow.speed == 0.25
    np.testing.assert_allclose(slow.t, t / 0.25, atol=1e-9)
    np.testing.assert_array_equal(slow.q, w.q)
    with pytest.raises(LogError, match="--speed"):
        w.at_speed(-1.0)


def test_yaw_origin_first_starts_at_yaw_zero(tmp_path):
    path, _, _ = _csv(tmp_path, yaw0_deg=40.0)
    w = read_log_window(path)
    assert euler_from_quat(w.q[0], "ZYX", degrees=True)[0] == pytest.approx(0.0, abs=1e-6)
    absolute = read_log_window(path, yaw_origin="absolute")
    assert euler_from_quat(absolute.q[0], "ZYX", degrees=True)[0] == pytest.approx(40.0, abs=1e-6)


@pytest.mark.parametrize("kwargs, needle", [
    ({"speed": 0.0}, "--speed"), ({"speed": float("nan")}, "--speed"), ({"start": 99.0}, "past the end"),
    ({"start": 2.0, "end": 1.0}, "--start"), ({"start": 1.0, "end": 1.01}, "fewer than 2 samples"),
])
def test_bad_windows_name_the_option(tmp_path, kwargs, needle):
    path, _, _ = _csv(tmp_path)
    with pytest.raises(LogError, match=needle):
        read_log_window(path, **kwargs)


def test_a_log_of_one_sample_says_so(tmp_path):
    # (it once said "--start 0 s is past the end", of a command given no --start)
    path, _, _ = _csv(tmp_path, n=1)
    with pytest.raises(LogError, match=r"log\.csv: only one usable attitude sample") as err:
        read_log_window(path)
    assert "--start" not in str(err.value)


@pytest.mark.parametrize("times, needle", [
    (lambda n: np.arange(n)[::-1] * 0.05, r"time never increases: 100 of its samples are no later than the first"),
    (lambda n: np.zeros(n), r"time never increases"),
    (lambda n: np.full(n, np.nan), r"no valid time in 101 samples"),
])
def test_a_log_whose_time_is_unusable_says_it_is_the_time(tmp_path, times, needle):
    # (a clock that runs backwards or stands still said "only one usable attitude sample", and
    # NaN times "no valid quaternion", of a log whose every quaternion was good)
    path, t, q = _csv(tmp_path)
    np.savetxt(path, np.column_stack((times(len(t)), q)), delimiter=",", header="t,qw,qx,qy,qz", comments="",
               fmt="%.9f")
    with pytest.raises(LogError, match=needle):
        read_log_window(path)


def test_a_truncated_log_is_read_up_to_its_cut_when_allowed(tmp_path):
    path, t, _ = _csv(tmp_path)
    path.write_bytes(path.read_bytes()[:-30])                    # the last line cut off mid-row
    with pytest.raises(LogError, match="--allow-truncated"):
        read_log_window(path)
    w = read_log_window(path, allow_truncated=True)
    assert len(w.t) == len(t) - 1


def test_missing_file_is_a_log_error(tmp_path):
    with pytest.raises(LogError, match="nope.csv: file not found"):
        read_log_window(tmp_path / "nope.csv")
    (tmp_path / "loop.ulg").symlink_to(tmp_path / "loop.ulg")       # (once "file not found" too)
    with pytest.raises(LogError, match="loop.ulg: cannot read: Too many levels of symbolic links"):
        read_log_window(tmp_path / "loop.ulg")
