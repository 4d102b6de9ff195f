"""controller.rotation against scipy (the oracle) and against the rotation notes' own statements."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from controller import rotation as r

SEQUENCES = [
    "".join(s) for s in itertools.product("xyz", repeat=3) if s[0] != s[1] and s[1] != s[2]
]
SEQUENCES = SEQUENCES + [s.upper() for s in SEQUENCES]
assert len(SEQUENCES) == 24

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
quats = arrays(np.float64, (4,), elements=finite).filter(lambda q: np.linalg.norm(q) > 1e-3)
angle = st.floats(-np.pi, np.pi, allow_nan=False, allow_infinity=False)


def scipy_rot(q):
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def random_quats(n, seed):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def same_orientation(q0, q1, tol=1e-9):
    return np.all(np.abs(np.abs(np.sum(q0 * q1, axis=-1)) - 1.0) < tol)


# --- the notes ------------------------------------------------------------------------------


@given(angle)
def test_elementary_matrices_are_the_notes(t):
    c, s = np.cos(t), np.sin(t)
    np.testing.assert_allclose(r.R_x(t), [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-15)
    np.testing.assert_allclose(r.R_y(t), [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-15)
    np.testing.assert_allclose(r.R_z(t), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
    for fn, axis in ((r.R_x, "x"), (r.R_y, "y"), (r.R_z, "z")):
        np.testing.assert_allclose(fn(t), Rotation.from_euler(axis, t).as_matrix(), atol=1e-12)


@given(angle, st.floats(-np.pi / 2, np.pi / 2), angle)
def test_notes_upright_closed_form(h, p, rr):
    """The notes' R_z(r) R_x(p) R_y(h), written out element by element, is extrinsic 'yxz'."""
    ch, sh, cp, sp, cr, sr = np.cos(h), np.sin(h), np.cos(p), np.sin(p), np.cos(rr), np.sin(rr)
    closed = np.array(
        [
            [cr * ch - sr * sp * sh, -sr * cp, cr * sh + sr * sp * ch],
            [sr * ch + cr * sp * sh, cr * cp, sr * sh - cr * sp * ch],
            [-cp * sh, sp, cp * ch],
        ]
    )
    np.testing.assert_allclose(r.R_z(rr) @ r.R_x(p) @ r.R_y(h), closed, atol=1e-12)
    np.testing.assert_allclose(r.matrix_from_quat(r.quat_from_euler([h, p, rr], "yxz")), closed, atol=1e-12)


def test_notes_object_space_example():
    """Object space: x 90° then (new) y 45° equals upright space: y 45° then x 90°."""
    body = r.quat_from_euler([90, 45, 0], "XYZ", degrees=True)
    upright = r.quat_from_euler([45, 90, 0], "yxz", degrees=True)
    assert same_orientation(body, upright)
    # and as the notes' matrix products: object space right-multiplies, upright space left-multiplies
    np.testing.assert_allclose(r.R_x(np.pi / 2) @ r.R_y(np.pi / 4), r.matrix_from_quat(body), atol=1e-12)
    np.testing.assert_allclose(r.R_x(np.pi / 2) @ r.R_y(np.pi / 4), r.matrix_from_quat(upright), atol=1e-12)


@given(angle, angle, angle, st.sampled_from([s for s in SEQUENCES if s.isupper()]))
def test_swapping_order_swaps_object_and_upright(a, b, c, seq):
    """The notes' rule: intrinsic 'ABC' (a, b, c) is extrinsic 'cba' with the angles reversed."""
    assert same_orientation(r.quat_from_euler([a, b, c], seq), r.quat_from_euler([c, b, a], seq[::-1].lower()))


@given(angle, st.floats(-np.pi / 2, np.pi / 2), angle)
def test_hpr_is_notes_heading_pitch_bank(h, p, b):
    q = r.quat_from_hpr(h, p, b)
    np.testing.assert_allclose(r.matrix_from_quat(q), r.R_y(h) @ r.R_x(p) @ r.R_z(b), atol=1e-12)
    if np.cos(p) > 1e-3:
        np.testing.assert_allclose(r.wrap_angle(r.hpr_from_quat(q) - [h, p, b]), 0.0, atol=1e-9)


def test_direction_cosines_map_coordinates_between_spaces():
    rng = np.random.default_rng(3)
    first = Rotation.random(random_state=rng).as_matrix().T  # rows: basis p, q, r in world coords
    second = Rotation.random(random_state=rng).as_matrix().T  # rows: basis p', q', r'
    m = r.dcm_from_bases(first, second)
    for i, j in itertools.product(range(3), repeat=2):
        assert m[i, j] == pytest.approx(np.dot(second[i], first[j]), abs=1e-15)
    world = rng.normal(size=3)
    coords_first, coords_second = first @ world, second @ world
    np.testing.assert_allclose(m @ coords_first, coords_second, atol=1e-12)
    np.testing.assert_allclose(m[1, 1], np.dot(first[1], second[1]))  # the notes' m22: y with y'


def test_aliasing_360_turns_are_one_orientation():
    q0 = r.quat_from_euler([90, 0, 0], "ZYX", degrees=True)
    q1 = r.quat_from_euler([450, 0, 0], "ZYX", degrees=True)
    assert same_orientation(q0, q1)
    np.testing.assert_allclose(r.euler_from_quat(q1, "ZYX", degrees=True), [90, 0, 0], atol=1e-9)
    # different sequences, one orientation
    q2 = r.quat_from_euler([180, 180, 180], "ZYX", degrees=True)
    assert same_orientation(q2, r.quat_identity())


# --- quaternions and matrices -------------------------------------------------------------


@given(quats, quats)
def test_multiply_matches_matrix_product(p, q):
    pq = r.quat_multiply(r.quat_normalize(p), r.quat_normalize(q))
    np.testing.assert_allclose(r.matrix_from_quat(pq), r.matrix_from_quat(p) @ r.matrix_from_quat(q), atol=1e-12)
    np.testing.assert_allclose(r.matrix_from_quat(q), scipy_rot(q).as_matrix(), atol=1e-12)


@given(quats)
def test_matrix_round_trip(q):
    q = r.quat_normalize(q)
    back = r.quat_from_matrix(r.matrix_from_quat(q))
    assert back[0] >= 0.0
    assert same_orientation(back, q)
    np.testing.assert_allclose(r.matrix_from_quat(r.quat_conjugate(q)), r.matrix_from_quat(q).T, atol=1e-12)


@given(quats)
def test_rotvec_and_axis_angle_round_trip(q):
    q = r.quat_normalize(q)
    v = r.rotvec_from_quat(q)
    assert np.linalg.norm(v) <= np.pi + 1e-12
    # scipy's rotvec of the same orientation (both take the angle in [0, pi])
    vs = scipy_rot(q).as_rotvec()
    if np.linalg.norm(vs) < np.pi - 1e-6:
        np.testing.assert_allclose(v, vs, atol=1e-9)
    assert same_orientation(r.quat_from_rotvec(v), q)
    axis, ang = r.axis_angle_from_quat(q)
    assert same_orientation(r.quat_from_axis_angle(axis, ang), q)


def test_vectorised_over_leading_axes():
    q = random_quats(24, 1).reshape(2, 3, 4, 4)
    assert r.matrix_from_quat(q).shape == (2, 3, 4, 3, 3)
    assert r.euler_from_quat(q, "zxz").shape == (2, 3, 4, 3)
    assert r.quat_from_matrix(r.matrix_from_quat(q)).shape == (2, 3, 4, 4)
    assert r.rotvec_from_quat(q).shape == (2, 3, 4, 3)
    assert r.angle_between(q, q[..., :1, :]).shape == (2, 3, 4)


# --- Euler angles: every convention -----------------------------------------------------------


@pytest.mark.parametrize("seq", SEQUENCES)
def test_euler_agrees_with_scipy(seq):
    q = random_quats(2000, hash(seq) % 1000)
    ours = r.euler_from_quat(q, seq)
    theirs = scipy_rot(q).as_euler(seq)
    middle = ours[:, 1]
    proper = seq[0].lower() == seq[2].lower()
    lo, hi = (0.0, np.pi) if proper else (-np.pi / 2, np.pi / 2)
    assert np.all((middle >= lo) & (middle <= hi))
    assert np.all(np.abs(ours[:, [0, 2]]) <= np.pi)
    np.testing.assert_allclose(r.wrap_angle(ours - theirs), 0.0, atol=1e-9)
    back = r.quat_from_euler(ours, seq)
    np.testing.assert_allclose(r.matrix_from_quat(back), scipy_rot(q).as_matrix(), atol=1e-9)
    np.testing.assert_allclose(
        r.matrix_from_quat(r.quat_from_euler(theirs, seq)), Rotation.from_euler(seq, theirs).as_matrix(), atol=1e-9
    )


@settings(max_examples=200)
@given(st.sampled_from(SEQUENCES), angle, st.floats(-np.pi / 2, np.pi / 2), angle)
def test_euler_round_trip_property(seq, a, b, c):
    proper = seq[0].lower() == seq[2].lower()
    if proper:
        b = b + np.pi / 2  # middle in [0, pi]
    q = r.quat_from_euler([a, b, c], seq)
    np.testing.assert_allclose(r.matrix_from_quat(q), Rotation.from_euler(seq, [a, b, c]).as_matrix(), atol=1e-9)
    angles = r.euler_from_quat(q, seq)
    # the canonical angles describe the same orientation (matrices agree; angles can alias)
    np.testing.assert_allclose(r.matrix_from_quat(r.quat_from_euler(angles, seq)), r.matrix_from_quat(q), atol=1e-9)
    lock = np.cos(b) if not proper else np.sin(b)
    if abs(lock) > 1e-3:
        np.testing.assert_allclose(r.wrap_angle(angles - np.array([a, b, c])), 0.0, atol=1e-8)


@pytest.mark.parametrize("seq", SEQUENCES)
@pytest.mark.parametrize("lock_side", [0, 1])
def test_lock_third_angle_zero_first_carries_turn(seq, lock_side):
    proper = seq[0].lower() == seq[2].lower()
    middle = (0.0, np.pi)[lock_side] if proper else (np.pi / 2, -np.pi / 2)[lock_side]
    rng = np.random.default_rng(7)
    for a, c in rng.uniform(-np.pi, np.pi, size=(20, 2)):
        q = r.quat_from_euler([a, middle, c], seq)
        angles = r.euler_from_quat(q, seq)
        assert angles[2] == 0.0
        assert angles[1] == pytest.approx(middle, abs=1e-7)
        assert np.all(np.isfinite(angles))
        np.testing.assert_allclose(r.matrix_from_quat(r.quat_from_euler(angles, seq)), r.matrix_from_quat(q), atol=1e-9)


def test_degrees_flag():
    q = r.quat_from_euler([30, 20, 10], "ZYX", degrees=True)
    np.testing.assert_allclose(q, r.quat_from_euler(np.radians([30, 20, 10]), "ZYX"))
    np.testing.assert_allclose(r.euler_from_quat(q, "ZYX", degrees=True), [30, 20, 10], atol=1e-9)


# --- interpolation, distance, wrapping, pointing ---------------------------------------------


@given(quats, quats, st.floats(0.0, 1.0), st.booleans())
def test_slerp_shortest_arc_any_sign(q0, q1, t, flip):
    q0, q1 = r.quat_normalize(q0), r.quat_normalize(q1)
    q1s = -q1 if flip else q1
    total = r.angle_between(q0, q1)
    assert total <= np.pi + 1e-12
    qt = r.slerp(q0, q1s, t)
    assert same_orientation(r.slerp(q0, q1, t), qt)
    np.testing.assert_allclose(r.angle_between(q0, qt), t * total, atol=1e-7)
    np.testing.assert_allclose(r.angle_between(qt, q1), (1 - t) * total, atol=1e-7)


def test_slerp_vectorised_over_t_and_endpoints():
    q0, q1 = random_quats(2, 11)
    path = r.slerp(q0, q1, np.linspace(0, 1, 5))
    assert path.shape == (5, 4)
    assert same_orientation(path[0], q0) and same_orientation(path[-1], q1)
    assert same_orientation(r.slerp(q0, q0, 0.3), q0)  # zero-length arc is finite


@given(quats, quats)
def test_angle_between_is_scipy_magnitude(q0, q1):
    expected = (scipy_rot(q0).inv() * scipy_rot(q1)).magnitude()
    assert r.angle_between(q0, q1) == pytest.approx(expected, abs=1e-7)


def test_unwrap_short_way():
    np.testing.assert_allclose(r.unwrap_angles([-170.0, 170.0], degrees=True), [-170.0, -190.0])
    a = np.radians([170, -170, -150, 170, -170])
    steps = np.diff(r.unwrap_angles(a))
    assert np.all(np.abs(steps) <= np.pi)
    np.testing.assert_allclose(np.degrees(steps), [20, 20, -40, 20], atol=1e-9)


@given(arrays(np.float64, (3,), elements=st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 1e-3))
def test_look_at_points_boresight_with_level_horizon(d):
    q = r.look_at(d)
    m = r.matrix_from_quat(q)
    np.testing.assert_allclose(m[:, 0], d / np.linalg.norm(d), atol=1e-9)
    # level horizon: payload y horizontal, payload z has the largest possible up component
    assert abs(m[2, 1]) < 1e-9
    if np.linalg.norm(np.cross(d, [0, 0, 1])) > 1e-6:
        assert m[2, 2] >= 0.0
        np.testing.assert_allclose(m[2, 2], np.sqrt(max(0.0, 1 - m[2, 0] ** 2)), atol=1e-9)


def test_look_at_straight_down_and_up_is_defined():
    down = r.look_at([0, 0, -1])
    up = r.look_at([0, 0, 1])
    for q, x, z in ((down, [0, 0, -1], [1, 0, 0]), (up, [0, 0, 1], [-1, 0, 0])):
        m = r.matrix_from_quat(q)
        assert np.all(np.isfinite(m))
        np.testing.assert_allclose(m[:, 0], x, atol=1e-12)
        np.testing.assert_allclose(m[:, 2], z, atol=1e-12)
    # the same as tilting the camera from heading 0 (continuity with nearby directions)
    near = r.look_at([1e-4, 0, -1])
    assert r.angle_between(near, down) < 1e-3


# --- bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad, match",
    [
        ([0, 0, 0, 0], "non-zero"),
        ([np.nan, 0, 0, 1], "finite"),
        ([np.inf, 0, 0, 1], "finite"),
        ([1, 0, 0], r"shape \(\.\.\., 4\), got \(3,\)"),
        ("abcd", "numeric"),
    ],
)
def test_bad_quaternions_raise(bad, match):
    for fn in (r.quat_normalize, r.matrix_from_quat, r.rotvec_from_quat, lambda q: r.euler_from_quat(q, "ZYX")):
        with pytest.raises(ValueError, match=match):
            fn(bad)


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 10 ** 6), exponent=st.floats(-6.0, 308.0))
def test_a_quaternion_normalises_the_same_at_any_scale(seed, exponent):
    # (components beyond 1e154 once squared to inf: `gimbal point --quat 1 0 0 1e308` ended in an
    # internal error; a batch keeps its ordinary rows as they were)
    q = r.quat_normalize(np.random.default_rng(seed).normal(size=4))
    big = q * 10.0 ** exponent / 2.0
    np.testing.assert_allclose(r.quat_normalize(big), q, rtol=0, atol=1e-15)
    both = r.quat_normalize(np.stack((q, big)))
    np.testing.assert_array_equal(both[0], r.quat_normalize(q))
    np.testing.assert_allclose(both[1], q, rtol=0, atol=1e-15)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10 ** 6), exponent=st.floats(-6.0, 307.0))
def test_look_at_does_not_depend_on_the_length_of_the_direction(seed, exponent):
    # (a direction of 1e308 once made a NaN matrix: "Expected `matrix` to be finite")
    d = np.random.default_rng(seed).normal(size=3)
    np.testing.assert_allclose(r.look_at(d * 10.0 ** exponent / 3.0), r.look_at(d), rtol=0, atol=1e-12)


def test_bad_matrices_and_sequences_raise():
    with pytest.raises(ValueError, match="rotation matrix"):
        r.quat_from_matrix(np.diag([1.0, 1.0, 1.1]))
    with pytest.raises(ValueError, match="proper rotation"):
        r.quat_from_matrix(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3, 3\)"):
        r.quat_from_matrix(np.eye(4))
    for seq in ("ZYZx", "Zyx", "xxy", "abc", 3):
        with pytest.raises(ValueError, match="seq"):
            r.quat_from_euler([0, 0, 0], seq)
    with pytest.raises(ValueError, match="shape"):
        r.quat_from_euler([0, 0], "xyz")
    with pytest.raises(ValueError, match="non-zero"):
        r.quat_from_axis_angle([0, 0, 0], 1.0)
    with pytest.raises(ValueError, match="non-zero"):
        r.look_at([0, 0, 0])
    with pytest.raises(ValueError, match="finite"):
        r.slerp([1, 0, 0, 0], [1, 0, 0, 0], np.nan)
    assert issubclass(r.RotationError, ValueError)


@given(quats, arrays(np.float64, (3,), elements=finite))
def test_quat_apply_is_the_matrix(q, v):
    np.testing.assert_allclose(r.quat_apply(q, v), r.matrix_from_quat(q) @ v, atol=1e-12)
    np.testing.assert_allclose(r.quat_apply(q, v), scipy_rot(q).apply(v), atol=1e-12)


@pytest.mark.parametrize("tilt", [0.0, 1e-15, 1.34e-8, 1e-6, 1e-3])
@pytest.mark.parametrize("vertical", [1.0, -1.0])
def test_look_at_accurate_right_up_to_vertical(tilt, vertical):
    d = np.array([tilt, 0.0, vertical])
    m = r.matrix_from_quat(r.look_at(d))
    np.testing.assert_allclose(m[:, 0], d / np.linalg.norm(d), atol=1e-12)
    assert abs(m[2, 1]) < 1e-12  # level horizon
    # continuous with the straight-up/down answer (payload z along -+x)
    np.testing.assert_allclose(m[:, 2], [-vertical, 0.0, 0.0], atol=tilt + 1e-12)


@given(quats, quats)
def test_quat_product_is_the_checked_multiply(p, q):
    np.testing.assert_allclose(r.quat_product(p, q), r.quat_multiply(p, q), atol=1e-15)


def test_as_float_array_names_what_was_wrong():
    np.testing.assert_array_equal(r.as_float_array([[1, 2, 3]], "v", (3,)), [[1.0, 2.0, 3.0]])
    with pytest.raises(r.RotationError, match=r"`v` to have shape \(\.\.\., 3\), got \(2,\)"):
        r.as_float_array([1, 2], "v", (3,))
    with pytest.raises(r.RotationError, match="finite"):
        r.as_float_array([1, np.nan, 3], "v", (3,))
    with pytest.raises(r.RotationError, match="numeric"):
        r.as_float_array("abc", "v", (3,))
