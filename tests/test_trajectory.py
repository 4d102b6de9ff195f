"""Quaternion trajectories: slerp segments and the C2 spline (controller.trajectory)."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.linalg import solve_banded
from scipy.spatial.transform import Rotation

from controller.rotation import angle_between, quat_from_rotvec, quat_multiply
from controller.trajectory import QuaternionSpline, SlerpSegment, solve_tridiagonal


def _random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _smooth_keyframes(rng, n):
    t = np.cumsum(rng.uniform(0.05, 0.3, n))
    rv = np.cumsum(rng.normal(scale=0.3, size=(n, 3)), axis=0)
    q = quat_from_rotvec(rv)
    q *= rng.choice([-1.0, 1.0], size=(n, 1))  # random signs must not matter
    return t, q


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 64, 1001])
def test_tridiagonal_matches_banded_solver(n):
    rng = np.random.default_rng(n)
    a, c = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    b = 2.5 + rng.uniform(0, 1, n)
    d = rng.normal(size=(n, 4))
    ab = np.zeros((3, n))
    ab[0, 1:], ab[1], ab[2, :-1] = c[:-1], b, a[1:]
    np.testing.assert_allclose(solve_tridiagonal(a, b, c, d), solve_banded((1, 1), ab, d), atol=1e-12)


def test_slerp_segment_is_the_geodesic():
    rng = np.random.default_rng(1)
    for q0, q1 in zip(_random_quats(rng, 20), _random_quats(rng, 20)):
        seg = SlerpSegment(q0, -q1, duration=2.0)  # sign of the input irrelevant
        q, w, wd = seg.sample(np.linspace(0, 2, 11))
        assert angle_between(q[0], q0) < 1e-12 and angle_between(q[-1], q1) < 1e-9
        total = angle_between(q0, q1)
        np.testing.assert_allclose(angle_between(q[:-1], q[1:]), total / 10, atol=1e-9)  # uniform, shortest arc
        np.testing.assert_allclose(np.linalg.norm(w, axis=1), total / 2.0, atol=1e-12)
        assert np.all(wd == 0)


def test_spline_hits_keyframes_and_ignores_signs():
    rng = np.random.default_rng(2)
    t, q = _smooth_keyframes(rng, 30)
    spline = QuaternionSpline(t, q)
    qs, _, _ = spline.sample(t)
    assert np.max(angle_between(qs, q)) < 1e-12
    flipped = QuaternionSpline(t, q * np.where(np.arange(30) % 3 == 0, -1.0, 1.0)[:, None])
    tt = np.linspace(t[0], t[-1], 500)
    assert np.max(angle_between(flipped.sample(tt)[0], spline.sample(tt)[0])) < 1e-12


def test_spline_c2_by_central_differences_at_knots():
    rng = np.random.default_rng(3)
    t, q = _smooth_keyframes(rng, 12)
    spline = QuaternionSpline(t, q)
    h = 1e-6
    for tk in t[1:-1]:
        ql, wl, wdl = spline.sample(tk - h)
        qr, wr, wdr = spline.sample(tk + h)
        _, w, wd = spline.sample(tk)
        # Continuous: the jump across the knot is O(h), not O(1).
        assert np.max(np.abs(wl - wr)) < 4 * h * (np.max(np.abs(wd)) + 1.0)  # omega
        assert np.max(np.abs(wdl - wdr)) < 1e-3 * (np.max(np.abs(wd)) + 1.0)  # omega_dot
        # omega is the derivative of q: q(t+h) = exp(omega 2h) q(t-h)
        pred = quat_multiply(quat_from_rotvec(w * 2 * h), ql)
        assert angle_between(pred, qr) < 1e-9
        _, w_l2, _ = spline.sample(tk - 1e-6)
        _, w_r2, _ = spline.sample(tk + 1e-6)
        np.testing.assert_allclose((w_r2 - w_l2) / 2e-6, wd, rtol=1e-4, atol=1e-3)


def test_spline_omega_matches_finite_difference_of_scipy_rotation():
    rng = np.random.default_rng(4)
    t, q = _smooth_keyframes(rng, 20)
    spline = QuaternionSpline(t, q)
    tt = np.linspace(t[0] + 0.01, t[-1] - 0.01, 200)
    h = 1e-6
    r_plus = Rotation.from_quat(spline.sample(tt + h)[0], scalar_first=True)
    r_minus = Rotation.from_quat(spline.sample(tt - h)[0], scalar_first=True)
    w_fd = (r_plus * r_minus.inv()).as_rotvec() / (2 * h)  # base-frame angular velocity
    np.testing.assert_allclose(spline.sample(tt)[1], w_fd, atol=1e-5)


def test_spline_bad_input_names_the_sample():
    t = np.array([0.0, 1.0, 1.0, 2.0])
    q = np.tile([1.0, 0, 0, 0], (4, 1))
    with pytest.raises(ValueError, match=r"times\[2\]"):
        QuaternionSpline(t, q)
    q[1] = np.nan
    with pytest.raises(ValueError, match=r"quats\[1\]"):
        QuaternionSpline(np.arange(4.0), q)
    with pytest.raises(ValueError, match="shape"):
        QuaternionSpline(np.arange(4.0), q[:, :3])
    # not numbers: a ValueError that names what (numpy's own message alone named neither)
    with pytest.raises(ValueError, match=r"`times` must be numbers \(seconds\): could not convert string to float: 'a'"):
        QuaternionSpline(["a", "b"], q[:2])
    with pytest.raises(ValueError, match=r"`quats` must be numbers \(w, x, y, z\)"):
        QuaternionSpline(np.arange(2.0), [["w", 0, 0, 0], [1, 0, 0, 0]])


@settings(max_examples=25, deadline=None)
@given(st.integers(min_value=2, max_value=40), st.integers(min_value=0, max_value=2**31))
def test_spline_unit_norm_and_keyframes_property(n, seed):
    rng = np.random.default_rng(seed)
    t, q = _smooth_keyframes(rng, n)
    spline = QuaternionSpline(t, q)
    qs, w, wd = spline.sample(np.linspace(t[0], t[-1], 97))
    np.testing.assert_allclose(np.linalg.norm(qs, axis=1), 1.0, atol=1e-12)
    assert np.all(np.isfinite(w)) and np.all(np.isfinite(wd))
    assert np.max(angle_between(spline.sample(t)[0], q)) < 1e-10
