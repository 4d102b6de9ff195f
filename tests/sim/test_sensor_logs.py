"""sim.sensor_logs: the seeded generators of hand-held and flying-sensor logs the replay tests and
benchmarks use are deterministic and hold what they say (rates, gaps, winding, fast rotations)."""
import numpy as np
import pytest

from controller.logs import read_attitude_log
from controller.rotation import quat_conjugate, quat_multiply, rotvec_from_quat
from sim.sensor_logs import KINDS, sensor_log, write_csv


def _rates_dps(log):
    dq = quat_multiply(log.q[1:], quat_conjugate(log.q[:-1]))
    return np.degrees(np.linalg.norm(rotvec_from_quat(dq), axis=1) / np.diff(log.t))


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_a_kind_is_deterministic_unit_and_at_its_rate(kind):
    a, b = sensor_log(kind, 3, 20.0), sensor_log(kind, 3, 20.0)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.q, b.q)
    assert not np.array_equal(a.q, sensor_log(kind, 4, 20.0).q)
    np.testing.assert_allclose(np.linalg.norm(a.q, axis=1), 1.0, atol=1e-12)
    assert 200.0 <= a.rate_hz <= 500.0
    assert a.t[0] > 1.0  # a log's own clock, not 0
    steps = np.diff(a.t)
    assert np.all(steps > 0)
    inside = steps[steps < 1.5 / a.rate_hz]
    np.testing.assert_allclose(inside, 1.0 / a.rate_hz, rtol=1e-9)


def test_capture_gaps_are_between_0_2_and_2_s_and_listed():
    for seed in range(4):
        log = sensor_log("winding_gaps", seed, 60.0)
        steps = np.diff(log.t)
        big = steps[steps > 1.5 / log.rate_hz]
        assert len(log.gaps) == big.size >= 2
        assert np.all((big > 0.19) & (big < 2.01))
        for (a, b), gap in zip(log.gaps, big):
            assert b - a == pytest.approx(gap)


def test_fast_rotations_taps_and_winding_are_there():
    fast = _rates_dps(sensor_log("fast_rotation", 0, 60.0))
    assert np.percentile(fast, 99) > 500.0
    taps = _rates_dps(sensor_log("tapping", 0, 60.0))
    assert np.percentile(taps, 50) < 60.0 and taps.max() > 500.0  # quiet, with sharp taps
    log = sensor_log("winding_gaps", 0, 60.0)
    heading = np.unwrap(2 * np.arctan2(log.q[:, 3], log.q[:, 0]))  # about z (close enough here)
    assert heading[-1] - heading[0] < -3 * 2 * np.pi


def test_a_generated_log_reads_back_as_a_csv(tmp_path):
    log = sensor_log("mixed", 1, 5.0)
    write_csv(log, tmp_path / "mixed.csv")
    back = read_attitude_log(tmp_path / "mixed.csv")
    assert len(back) == log.t.shape[0]
    np.testing.assert_allclose(back.t, log.t - log.t[0], atol=1e-6)
    np.testing.assert_allclose(np.abs(np.sum(back.q * log.q, axis=1)), 1.0, atol=1e-8)


def test_an_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="kind"):
        sensor_log("juggling")
