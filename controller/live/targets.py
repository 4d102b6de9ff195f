"""What a live target may be, validated at the edge: an orientation in any form `gimbal point`
accepts (quaternion, Euler angles with their sequence, heading-pitch-bank, a look-at direction, a
rotation matrix) or a payload angular velocity, each to plain radians and unit quaternions.

Every function raises ValueError with a one-line message naming the field and what was wrong;
nothing here touches the rig. Quaternions are (w, x, y, z), payload -> base; angular velocity is
(3,) in the base frame (x forward, y left, z up).
"""
from __future__ import annotations

from numbers import Real

import numpy as np

from controller.planner.rates import MAX_PAYLOAD_RATE
from controller.rotation import RotationError, quat_from_euler, quat_from_hpr, quat_from_matrix, quat_normalize
from controller.rotation import look_at as look_at_direction

__all__ = ["numbers", "one_line", "angles", "orientation", "angular_velocity", "TARGET_FORMS", "MAX_ANGLE_DEG"]

# The orientation forms, in the order they are documented.
TARGET_FORMS = ("quat", "euler", "hpr", "look_at", "matrix")
# [deg] the largest Euler or heading-pitch-bank angle a target may give (2,778 turns): an
# orientation is a few turns at most; one past this is a mistake of unit or of typing (at 1e20 deg
# rounding alone picks the attitude), refused rather than pointed at
MAX_ANGLE_DEG = 1e6


def numbers(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    """`value` as a finite float array of `shape`; ValueError naming `name` otherwise (booleans,
    strings and nested lists of the wrong size are refused, as a JSON client may send them)."""
    def walk(v, dims):
        if not dims:
            if isinstance(v, bool) or not isinstance(v, Real):
                raise ValueError(f"{name}: expected numbers, got {type(v).__name__} {v!r}")
            try:
                return float(v)
            except OverflowError:                  # an integer past the largest float
                raise ValueError(f"{name}: expected finite numbers, got an integer too large for a float") from None
        if isinstance(v, np.ndarray):
            v = v.tolist()
        if not isinstance(v, (list, tuple)) or len(v) != dims[0]:
            got = f"{len(v)} values" if isinstance(v, (list, tuple)) else f"{type(v).__name__} {v!r}"
            raise ValueError(f"{name}: expected {' x '.join(map(str, shape))} numbers, got {got}")
        return [walk(x, dims[1:]) for x in v]

    arr = np.array(walk(value, tuple(shape)), dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite numbers, got {one_line(arr)}")
    return arr


def one_line(arr) -> str:
    """An array for a one-line message (a matrix's rows side by side)."""
    return np.array2string(np.asarray(arr), precision=6, max_line_width=10**6).replace("\n", "")


def angles(value, name: str, degrees: bool) -> np.ndarray:
    """Three finite angles (deg if `degrees`, else rad) of at most MAX_ANGLE_DEG each; ValueError
    naming `name` otherwise."""
    a = numbers(value, (3,), name)
    top = MAX_ANGLE_DEG if degrees else np.radians(MAX_ANGLE_DEG)
    if np.abs(a).max() > top:
        raise ValueError(f"{name}: angles of at most {top:.10g} {'deg' if degrees else 'rad'} "
                         f"({MAX_ANGLE_DEG / 360:.0f} turns), got {one_line(a)}")
    return a


def orientation(*, quat=None, euler=None, seq=None, hpr=None, look_at=None, matrix=None,
                degrees: bool = False) -> np.ndarray:
    """The unit quaternion (4,) of exactly one target form: ``quat`` (w, x, y, z), ``euler`` (3,)
    with ``seq`` (scipy naming: 'ZYX' intrinsic, 'zyx' extrinsic), ``hpr`` (heading, pitch, bank:
    intrinsic YXZ of the rotation notes), ``look_at`` (a base-frame direction for the boresight,
    horizon level), ``matrix`` (3, 3) rotation. ``degrees`` applies to euler and hpr."""
    given = {k: v for k, v in (("quat", quat), ("euler", euler), ("hpr", hpr), ("look_at", look_at),
                               ("matrix", matrix)) if v is not None}
    if len(given) != 1:
        what = ", ".join(given) if given else "none"
        raise ValueError(f"target: give exactly one of {', '.join(TARGET_FORMS)} (got {what})")
    if seq is not None and "euler" not in given:
        raise ValueError("seq: applies to euler only")
    if not isinstance(degrees, bool):
        raise ValueError(f"degrees: expected true or false, got {degrees!r}")
    form, value = next(iter(given.items()))
    try:
        if form == "quat":
            q = numbers(value, (4,), "quat")
            if np.abs(q).max() < 1e-9:      # (not the norm: it overflows for huge, valid components)
                raise ValueError("quat: the zero quaternion is not an orientation")
            return quat_normalize(q)
        if form == "euler":
            a = angles(value, "euler", degrees)
            if not isinstance(seq, str) or not seq:
                raise ValueError("euler: needs seq, e.g. 'ZYX' (intrinsic yaw, pitch, roll)")
            return quat_from_euler(a, seq, degrees=degrees)
        if form == "hpr":
            h, p, b = angles(value, "hpr", degrees)
            return quat_from_hpr(h, p, b, degrees=degrees)
        if form == "look_at":
            d = numbers(value, (3,), "look_at")
            if np.abs(d).max() < 1e-9:
                raise ValueError("look_at: needs a non-zero direction")
            return look_at_direction(d)
        m = numbers(value, (3, 3), "matrix")
        return quat_from_matrix(m)
    except RotationError as exc:
        raise ValueError(f"{form}: {exc}") from None



def angular_velocity(omega, degrees: bool = False) -> np.ndarray:
    """Payload angular velocity (3,) [rad/s] in the base frame from ``omega`` (deg/s if
    ``degrees``); ValueError when it is not three finite numbers of at most MAX_PAYLOAD_RATE."""
    if not isinstance(degrees, bool):
        raise ValueError(f"degrees: expected true or false, got {degrees!r}")
    w = numbers(omega, (3,), "omega")
    w = np.radians(w) if degrees else w
    if np.abs(w).max() > MAX_PAYLOAD_RATE:
        top = f"{np.degrees(MAX_PAYLOAD_RATE):.0f} deg/s" if degrees else f"{MAX_PAYLOAD_RATE:g} rad/s"
        raise ValueError(f"omega: at most {top} about each axis, got {one_line(np.asarray(omega, float))}")
    return w

