"""Rotations: the mathematics of the rotation notes (shared/seed/rotation-notes.zh.md) in numpy.

Conventions (DESIGN.md): quaternions are float64 arrays of shape (..., 4), scalar first
(w, x, y, z), Hamilton product, unit norm, active. A quaternion q rotates payload-frame vectors
into the base frame; matrices use the column-vector convention v_base = R @ v_payload. Every
function is vectorised over leading axes; a single orientation is the shape (4,) / (3, 3) case.
Angles are radians unless a ``degrees=True`` flag says otherwise.

Euler sequences are named as scipy names them: uppercase ('ZYX') is intrinsic, each turn about the
already-turned body axes ("object space" in the notes); lowercase ('zyx') is extrinsic, each turn
about the fixed axes ("upright space"). Intrinsic 'ABC' with angles (a, b, c) is the matrix
R_A(a) R_B(b) R_C(c); extrinsic 'abc' is R_c(c) R_b(b) R_a(a). The notes' rule "swapping the
order of object-space and upright-space rotations gives the same transformation" is exactly
intrinsic 'ABC' == extrinsic 'cba' with the angles reversed.

Canonical Euler angles (the notes' "aliasing"): the first and third angles in [-pi, pi], the
middle one in [-pi/2, pi/2] for Tait-Bryan sequences and [0, pi] for proper Euler sequences. At
the lock (middle angle at +-pi/2, or 0/pi for proper Euler) only a sum or difference of the outer
angles is determined; there the third angle is 0 and the first carries the whole turn.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "RotationError",
    "R_x",
    "R_y",
    "R_z",
    "quat_identity",
    "quat_normalize",
    "quat_multiply",
    "quat_conjugate",
    "quat_apply",
    "quat_from_matrix",
    "matrix_from_quat",
    "quat_from_axis_angle",
    "axis_angle_from_quat",
    "quat_from_rotvec",
    "rotvec_from_quat",
    "quat_from_euler",
    "euler_from_quat",
    "quat_from_hpr",
    "hpr_from_quat",
    "dcm_from_bases",
    "look_at",
    "slerp",
    "angle_between",
    "unwrap_angles",
    "wrap_angle",
    "quat_positive",
    "quat_continuous",
    "quat_product",
    "as_float_array",
    "LOCK_TOLERANCE",
]

# The middle Euler angle closer than this to a lock value (radians) counts as the lock.
LOCK_TOLERANCE = 1e-7
# How far a matrix may be from orthonormal (max abs element of R^T R - I) and still be accepted.
MATRIX_TOLERANCE = 1e-6


class RotationError(ValueError):
    """Bad input to a rotation function: names what was expected and what arrived."""


# --- validation at the edge -------------------------------------------------------------------


def as_float_array(value, name: str, tail: tuple[int, ...]) -> np.ndarray:
    """`value` as a finite float64 array whose trailing shape is `tail`; RotationError naming `name`
    and what arrived otherwise."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RotationError(f"Expected `{name}` to be numeric with shape (..., {', '.join(map(str, tail))}), got {value!r}") from exc
    if arr.shape[arr.ndim - len(tail):] != tail or arr.ndim < len(tail):
        shape = ", ".join(map(str, tail))
        raise RotationError(f"Expected `{name}` to have shape (..., {shape}), got {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise RotationError(f"Expected `{name}` to be finite, got NaN or inf in {_describe(arr)}.")
    return arr


def _describe(arr: np.ndarray) -> str:
    if arr.size <= 9:
        return np.array2string(arr, precision=6)
    return f"an array of shape {arr.shape}"


def _as_angles(value, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RotationError(f"Expected `{name}` to be numeric, got {value!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise RotationError(f"Expected `{name}` to be finite, got NaN or inf in {_describe(arr)}.")
    return arr


def _scaled_norm(v: np.ndarray):
    """(v, |v| (..., 1)) over the last axis of the finite array v, where rows with components beyond
    1e154 (whose squares pass the largest float) are first divided by their largest component."""
    with np.errstate(over="ignore"):
        norm = np.linalg.norm(v, axis=-1, keepdims=True)
    big = ~np.isfinite(norm[..., 0])
    if np.any(big):
        v = v.copy()
        v[big] = v[big] / np.max(np.abs(v[big]), axis=-1, keepdims=True)
        norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v, norm


def quat_normalize(q) -> np.ndarray:
    """Unit quaternion(s) (..., 4) from q; raises RotationError (a ValueError) on zero, NaN or inf."""
    q, norm = _scaled_norm(as_float_array(q, "q", (4,)))
    if np.any(norm < 1e-12):
        raise RotationError(f"Expected `q` to be a non-zero quaternion, got norm {float(np.min(norm)):.3g}.")
    return q / norm


def quat_identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    """Identity quaternion(s) of shape shape + (4,)."""
    q = np.zeros(tuple(shape) + (4,))
    q[..., 0] = 1.0
    return q


def quat_positive(q) -> np.ndarray:
    """The same orientations with w >= 0 (q and -q are one orientation)."""
    q = np.asarray(q, dtype=np.float64)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_continuous(q, axis: int = 0) -> np.ndarray:
    """Flip signs along `axis` so that consecutive quaternions have a non-negative dot product."""
    q = np.moveaxis(np.asarray(q, dtype=np.float64), axis, 0).copy()
    if q.shape[0] > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.cumsum(dots < 0.0, axis=0) % 2
        q[1:] *= np.where(flips[..., None] == 1, -1.0, 1.0)
    return np.moveaxis(q, 0, axis)


# --- the notes' elementary matrices ---------------------------------------------------------


def _elementary(theta, i: int) -> np.ndarray:
    theta = _as_angles(theta, "theta")
    c, s = np.cos(theta), np.sin(theta)
    m = np.zeros(theta.shape + (3, 3))
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., j, k] = -s
    m[..., k, j] = s
    return m


def R_x(theta) -> np.ndarray:
    """The notes' R_x(theta) = [[1,0,0],[0,c,-s],[0,s,c]], shape (..., 3, 3)."""
    return _elementary(theta, 0)


def R_y(theta) -> np.ndarray:
    """The notes' R_y(theta) = [[c,0,s],[0,1,0],[-s,0,c]], shape (..., 3, 3)."""
    return _elementary(theta, 1)


def R_z(theta) -> np.ndarray:
    """The notes' R_z(theta) = [[c,-s,0],[s,c,0],[0,0,1]], shape (..., 3, 3)."""
    return _elementary(theta, 2)


# --- products ----------------------------------------------------------------------------------


def quat_product(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p ⊗ q of float64 arrays (..., 4), broadcast, without validation: the inner-loop
    form of quat_multiply for arrays already checked."""
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    out[..., 0] = pw * qw - px * qx - py * qy - pz * qz
    out[..., 1] = pw * qx + px * qw + py * qz - pz * qy
    out[..., 2] = pw * qy - px * qz + py * qw + pz * qx
    out[..., 3] = pw * qz + px * qy - py * qx + pz * qw
    return out


def quat_multiply(p, q) -> np.ndarray:
    """Hamilton product p ⊗ q (apply q first, then p), broadcast over leading axes."""
    return quat_product(as_float_array(p, "p", (4,)), as_float_array(q, "q", (4,)))


def quat_conjugate(q) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    q = as_float_array(q, "q", (4,))
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_apply(q, v) -> np.ndarray:
    """Rotate vectors v (..., 3) by quaternions q (..., 4): R(q) @ v."""
    q = quat_normalize(q)
    v = as_float_array(v, "v", (3,))
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)  # v' = v + w t + u x t, with t = 2 u x v
    return v + q[..., :1] * t + np.cross(u, t)


# --- matrix form --------------------------------------------------------------------------------


def matrix_from_quat(q) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of unit quaternion(s) q (normalised first)."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.stack(
        (
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ),
        axis=-1,
    )
    return m.reshape(m.shape[:-1] + (3, 3))


def _check_rotation_matrix(m: np.ndarray, name: str) -> None:
    gram = np.einsum("...ki,...kj->...ij", m, m)
    err = np.max(np.abs(gram - np.eye(3)), axis=(-2, -1)) if m.size else np.zeros(0)
    det = np.linalg.det(m) if m.size else np.zeros(0)
    if np.any(err > MATRIX_TOLERANCE):
        raise RotationError(
            f"Expected `{name}` to be a rotation matrix (orthonormal within {MATRIX_TOLERANCE:g}), "
            f"got one with |R^T R - I| = {float(np.max(err)):.3g}."
        )
    if np.any(det <= 0.0):
        raise RotationError(f"Expected `{name}` to be a proper rotation (det +1), got det {float(np.min(det)):.3g}.")


def quat_from_matrix(m) -> np.ndarray:
    """Unit quaternion(s) (..., 4), w >= 0, of rotation matrices (..., 3, 3).

    Raises RotationError for matrices that are not rotations within MATRIX_TOLERANCE.
    Uses the largest of the four diagonal combinations (Shepperd) for accuracy everywhere.
    """
    m = as_float_array(m, "matrix", (3, 3))
    _check_rotation_matrix(m, "matrix")
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    candidates = np.stack(
        (
            np.stack((1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01), axis=-1),
            np.stack((m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20), axis=-1),
            np.stack((m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21), axis=-1),
            np.stack((m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22), axis=-1),
        ),
        axis=-2,
    )
    diag = np.stack((m00 + m11 + m22, m00, m11, m22), axis=-1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    return quat_positive(q / np.linalg.norm(q, axis=-1, keepdims=True))


def dcm_from_bases(from_basis, to_basis) -> np.ndarray:
    """The notes' direction-cosine matrix between two coordinate spaces sharing an origin.

    Each basis is (..., 3, 3): three rows of orthonormal unit vectors (its +x, +y, +z), all
    expressed in one common frame. Element [i, j] = dot(to_basis[i], from_basis[j]), the cosine of
    the angle between the i-th axis of the second space and the j-th axis of the first, so that
    coordinates in the first space map to the second: v_to = M @ v_from.
    """
    a = as_float_array(from_basis, "from_basis", (3, 3))
    b = as_float_array(to_basis, "to_basis", (3, 3))
    _check_rotation_matrix(a, "from_basis")
    _check_rotation_matrix(b, "to_basis")
    return np.einsum("...ik,...jk->...ij", b, a)


# --- axis-angle and rotation vector -------------------------------------------------------------


def quat_from_axis_angle(axis, angle, degrees: bool = False) -> np.ndarray:
    """Quaternion of a turn by `angle` about unit `axis` (..., 3) (normalised; zero axis is an error)."""
    axis = as_float_array(axis, "axis", (3,))
    angle = _as_angles(angle, "angle")
    if degrees:
        angle = np.deg2rad(angle)
    norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise RotationError("Expected `axis` to be a non-zero vector, got a zero vector.")
    half = 0.5 * angle[..., None]
    return np.concatenate((np.cos(half), np.sin(half) * axis / norm), axis=-1)


def axis_angle_from_quat(q, degrees: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(axis (..., 3), angle (...)) with angle in [0, pi]; the axis is +x for the identity."""
    rotvec = rotvec_from_quat(q)
    angle = np.linalg.norm(rotvec, axis=-1)
    safe = np.where(angle > 1e-15, angle, 1.0)[..., None]
    axis = np.where(angle[..., None] > 1e-15, rotvec / safe, np.array([1.0, 0.0, 0.0]))
    return axis, (np.rad2deg(angle) if degrees else angle)


def quat_from_rotvec(rotvec, degrees: bool = False) -> np.ndarray:
    """Quaternion of rotation vector(s) (..., 3): direction = axis, length = angle."""
    v = as_float_array(rotvec, "rotvec", (3,))
    if degrees:
        v = np.deg2rad(v)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(a/2)/a, with its series near 0 so small vectors stay exact
    scale = np.where(angle > 1e-6, np.sin(half) / np.where(angle > 1e-6, angle, 1.0), 0.5 - angle**2 / 48.0)
    return np.concatenate((np.cos(half), scale * v), axis=-1)


def rotvec_from_quat(q, degrees: bool = False) -> np.ndarray:
    """Rotation vector(s) (..., 3) of q, angle in [0, pi] (the w >= 0 representative)."""
    q = quat_positive(quat_normalize(q))
    vec = q[..., 1:]
    s = np.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    # near the identity w ~ 1 and angle/s -> 2/w; elsewhere w may be 0, so guard the division
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0 / np.maximum(q[..., :1], 0.5))
    v = scale * vec
    return np.rad2deg(v) if degrees else v


# --- Euler angles --------------------------------------------------------------------------------

_AXIS = {"x": 0, "y": 1, "z": 2}


def _parse_seq(seq) -> tuple[bool, tuple[int, int, int]]:
    """(intrinsic, axes) of a scipy-style sequence name such as 'ZYX' or 'xyz'."""
    if not isinstance(seq, str) or len(seq) != 3 or not (seq.isupper() or seq.islower()):
        raise RotationError(
            f"Expected `seq` to be three axis letters, all uppercase (intrinsic) or all lowercase "
            f"(extrinsic), such as 'ZYX' or 'xyz'; got {seq!r}."
        )
    low = seq.lower()
    if any(c not in _AXIS for c in low) or low[0] == low[1] or low[1] == low[2]:
        raise RotationError(
            f"Expected `seq` to use axes x, y, z with no axis twice in a row (one of the 12 "
            f"sequences such as 'xyz' or 'zxz'); got {seq!r}."
        )
    return seq.isupper(), tuple(_AXIS[c] for c in low)


def _elementary_quat(angle: np.ndarray, axis: int) -> np.ndarray:
    q = np.zeros(angle.shape + (4,))
    q[..., 0] = np.cos(0.5 * angle)
    q[..., 1 + axis] = np.sin(0.5 * angle)
    return q


def quat_from_euler(angles, seq: str, degrees: bool = False) -> np.ndarray:
    """Quaternion(s) of Euler angles (..., 3) in sequence `seq` (scipy naming), w >= 0."""
    intrinsic, axes = _parse_seq(seq)
    angles = as_float_array(angles, "angles", (3,))
    if degrees:
        angles = np.deg2rad(angles)
    q = [_elementary_quat(angles[..., n], axes[n]) for n in range(3)]
    # intrinsic: R = R_1 R_2 R_3; extrinsic: R = R_3 R_2 R_1
    result = quat_product(quat_product(q[0], q[1]), q[2]) if intrinsic else quat_product(quat_product(q[2], q[1]), q[0])
    return quat_positive(result)


def wrap_angle(angle):
    """Wrap radians into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def _intrinsic_euler(q: np.ndarray, axes: tuple[int, int, int], zero_first: bool) -> np.ndarray:
    """Intrinsic Euler angles of unit quaternions q for axes (i, j, k).

    Works on the quaternion directly (no matrix): for R = R_i(a) R_j(b) R_k(c) the components of
    q are products of half-angle sines and cosines, from which the half sum and half difference
    of the outer angles follow by atan2, and the middle angle by an atan2 of two norms; that stays
    accurate right up to the lock, where a matrix-based arcsin loses half its digits.
    At the lock the outer angle named by `zero_first` (the first if True, else the third) is 0.
    """
    i, j, k = axes
    w = q[..., 0]
    qi, qj = q[..., 1 + i], q[..., 1 + j]
    proper = i == k
    if proper:
        k = 3 - i - j
    eps = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    qk = eps * q[..., 1 + k]
    if proper:
        # w = cb cos(s), q_i = cb sin(s), q_j = sb cos(d), eps q_k = sb sin(d)   (s, d half sum / diff)
        u0, u1, v0, v1 = w, qi, qj, qk
        middle = 2.0 * np.arctan2(np.hypot(v0, v1), np.hypot(u0, u1))
        lock_sum = middle < LOCK_TOLERANCE  # middle = 0: only a + c known
        lock_diff = middle > np.pi - LOCK_TOLERANCE  # middle = pi: only a - c known
        c_sign = 1.0
    else:
        # (w + q_j, q_i + eps q_k) = (cb+sb)(cos s, sin s); (w - q_j, q_i - eps q_k) = (cb-sb)(cos d, sin d)
        # with s = (a + eps c)/2, d = (a - eps c)/2 and b the middle angle.
        u0, u1, v0, v1 = w + qj, qi + qk, w - qj, qi - qk
        middle = 2.0 * np.arctan2(np.hypot(u0, u1), np.hypot(v0, v1)) - 0.5 * np.pi
        lock_diff = middle < -0.5 * np.pi + LOCK_TOLERANCE  # b = -pi/2: only the difference known
        lock_sum = middle > 0.5 * np.pi - LOCK_TOLERANCE  # b = +pi/2: only the sum known
        c_sign = eps
    half_sum = np.arctan2(u1, u0)
    half_diff = np.arctan2(v1, v0)
    first = half_sum + half_diff
    third = c_sign * (half_sum - half_diff)
    # Lock: one of the half angles is meaningless; the other carries the whole turn.
    if zero_first:
        third = np.where(lock_sum, c_sign * 2.0 * half_sum, third)
        third = np.where(lock_diff, -c_sign * 2.0 * half_diff, third)
        first = np.where(lock_sum | lock_diff, 0.0, first)
    else:
        first = np.where(lock_sum, 2.0 * half_sum, first)
        first = np.where(lock_diff, 2.0 * half_diff, first)
        third = np.where(lock_sum | lock_diff, 0.0, third)
    return np.stack((wrap_angle(first), middle, wrap_angle(third)), axis=-1)


def euler_from_quat(q, seq: str, degrees: bool = False) -> np.ndarray:
    """Canonical Euler angles (..., 3) of q in sequence `seq` (scipy naming).

    Ranges: first and third in [-pi, pi), middle in [-pi/2, pi/2] (Tait-Bryan) or [0, pi]
    (proper Euler). At the lock the third angle is 0 and the first carries the whole turn.
    """
    intrinsic, axes = _parse_seq(seq)
    q = quat_normalize(q)
    if intrinsic:
        angles = _intrinsic_euler(q, axes, zero_first=False)
    else:
        # extrinsic 'abc' (a, b, c) == intrinsic 'CBA' (c, b, a): reverse, and the lock zero moves
        angles = _intrinsic_euler(q, axes[::-1], zero_first=True)[..., ::-1]
    return np.rad2deg(angles) if degrees else angles


def quat_from_hpr(heading, pitch, bank, degrees: bool = False) -> np.ndarray:
    """The notes' heading-pitch-bank: intrinsic 'YXZ', matrix R_y(h) R_x(p) R_z(b)."""
    h, p, b = np.broadcast_arrays(_as_angles(heading, "heading"), _as_angles(pitch, "pitch"), _as_angles(bank, "bank"))
    return quat_from_euler(np.stack((h, p, b), axis=-1), "YXZ", degrees=degrees)


def hpr_from_quat(q, degrees: bool = False) -> np.ndarray:
    """Canonical heading, pitch, bank (..., 3) of q: heading, bank in [-pi, pi), pitch in [-pi/2, pi/2]."""
    return euler_from_quat(q, "YXZ", degrees=degrees)


# --- pointing -----------------------------------------------------------------------------------


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    v, n = _scaled_norm(v)
    if np.any(n < 1e-12):
        raise RotationError(f"Expected `{name}` to be a non-zero vector, got a zero vector.")
    return v / n


def look_at(direction, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Orientation whose boresight (payload +x) points along `direction` with a level horizon.

    Payload z is the direction closest to `up` that is perpendicular to the boresight. Where the
    direction is parallel to `up` (looking straight up or down) every roll is equally level; the
    answer is then the one reached by tilting from heading 0: the payload z points along the base
    direction "forward" (+x, or +y if up is along x) when looking down, and against it when looking up.
    """
    d = _unit(as_float_array(direction, "direction", (3,)), "direction")
    u = _unit(as_float_array(up, "up", (3,)), "up")
    d, u = np.broadcast_arrays(d, u)
    # The level horizontal axis y = up x d, normalised: a cross product keeps its relative
    # accuracy however close d comes to up (subtracting the up component of d would not).
    y = np.cross(u, d)
    yn = np.linalg.norm(y, axis=-1, keepdims=True)
    parallel = yn < 1e-12
    if np.any(parallel):
        forward = np.where(np.abs(u[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        forward = forward - np.sum(forward * u, axis=-1, keepdims=True) * u
        forward /= np.linalg.norm(forward, axis=-1, keepdims=True)
        sign = -np.sign(np.sum(d * u, axis=-1, keepdims=True))
        y = np.where(parallel, np.cross(sign * forward, d), y)  # z = sign * forward, y = z x d
        yn = np.linalg.norm(y, axis=-1, keepdims=True)
    y = y / yn
    z = np.cross(d, y)
    return quat_from_matrix(np.stack((d, y, z), axis=-1))


# --- interpolation and distance ----------------------------------------------------------------


def slerp(q0, q1, t) -> np.ndarray:
    """Spherical linear interpolation on the shortest arc, whatever the signs of q0 and q1.

    q0, q1: (..., 4); t: (...) fractions (0 -> q0, 1 -> q1), broadcast against the quaternions'
    leading axes, so slerp(q0, q1, np.linspace(0, 1, n)) with single quaternions gives (n, 4).
    """
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    t = _as_angles(t, "t")[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    omega = np.arccos(dot)
    sin_omega = np.sin(omega)
    small = sin_omega < 1e-9
    safe = np.where(small, 1.0, sin_omega)
    w0 = np.where(small, 1.0 - t, np.sin((1.0 - t) * omega) / safe)
    w1 = np.where(small, t, np.sin(t * omega) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def angle_between(q0, q1) -> np.ndarray:
    """Angle (...) in [0, pi] of the rotation that takes orientation q0 to q1."""
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    d = quat_product(quat_conjugate(q0), q1)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def unwrap_angles(angles, axis: int = 0, degrees: bool = False) -> np.ndarray:
    """Remove 2*pi jumps along `axis` so each step is the short way (-170° then 170° is 20°)."""
    a = _as_angles(angles, "angles")
    period = 360.0 if degrees else 2.0 * np.pi
    return np.unwrap(a, axis=axis, period=period)
