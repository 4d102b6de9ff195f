"""controller.live.targets: every orientation form `point` accepts gives the orientation scipy (the
oracle) gives, and every malformed value is a one-line ValueError naming the field."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from controller.live.targets import angular_velocity, numbers, orientation

angles = arrays(np.float64, (3,), elements=st.floats(-179, 179))
SEQS = ["ZYX", "zyx", "XYZ", "yxz", "ZXZ", "xyx"]


def same(q, rot):
    r = Rotation.from_quat(np.asarray(q)[[1, 2, 3, 0]])
    return (r.inv() * rot).magnitude() < 1e-9


@given(angles, st.sampled_from(SEQS))
def test_forms_match_scipy(a, seq):
    rot = Rotation.from_euler(seq, a, degrees=True)
    assert same(orientation(euler=a, seq=seq, degrees=True), rot)
    assert same(orientation(euler=np.radians(a), seq=seq), rot)
    assert same(orientation(quat=list(rot.as_quat()[[3, 0, 1, 2]] * 3.0)), rot)       # normalised
    assert same(orientation(matrix=rot.as_matrix().tolist()), rot)
    h, p, b = a[0], np.clip(a[1], -89, 89), a[2]
    assert same(orientation(hpr=(h, p, b), degrees=True), Rotation.from_euler("YXZ", [h, p, b], degrees=True))


def test_look_at_points_the_boresight_with_a_level_horizon():
    q = orientation(look_at=[1, 1, -1])
    r = Rotation.from_quat(q[[1, 2, 3, 0]])
    assert np.allclose(r.apply([1, 0, 0]), np.array([1, 1, -1]) / np.sqrt(3))
    assert abs(r.apply([0, 1, 0])[2]) < 1e-12                  # the payload's y axis stays horizontal


@pytest.mark.parametrize("kwargs, needle", [
    ({}, "exactly one"), ({"quat": [1, 0, 0, 0], "hpr": [0, 0, 0]}, "exactly one"),
    ({"quat": [0, 0, 0, 0]}, "zero quaternion"), ({"quat": [1, 0, 0]}, "quat: expected 4"),
    ({"quat": [[1, 0, 0, 0]]}, "quat"), ({"quat": "1 0 0 0"}, "quat"), ({"quat": [1, 0, None, 0]}, "quat"),
    ({"euler": [1, 2, 3]}, "needs seq"), ({"euler": [1, 2, 3], "seq": 5}, "needs seq"),
    ({"euler": [1, 2, 3], "seq": "ABC"}, "euler"), ({"hpr": [1, 2, 3], "seq": "ZYX"}, "seq: applies to euler only"),
    ({"hpr": [np.inf, 0, 0]}, "finite"), ({"look_at": [0, 0, 0]}, "non-zero"),
    ({"matrix": [[1, 0, 0], [0, 1, 0]]}, "matrix"), ({"matrix": np.diag([1.0, 1.0, -1.0])}, "matrix"),
    ({"hpr": [1, 2, 3], "degrees": 1}, "degrees"),
])
def test_malformed_targets(kwargs, needle):
    with pytest.raises(ValueError) as err:
        orientation(**kwargs)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_rates_and_numbers():
    assert np.allclose(angular_velocity([0, 0, 90], degrees=True), [0, 0, np.pi / 2])
    for bad in ([0, 0], [0, 0, "1"], [0, 0, float("nan")], None, [True, 0, 0]):
        with pytest.raises(ValueError):
            angular_velocity(bad)
    assert numbers(np.eye(3), (3, 3), "m").shape == (3, 3)
