"""The guide through an infeasible stretch of a joint reference (a step of follow()): the reference
smoothed with a zero-phase compact kernel (no lag: the whole log is known), blended in from the
stretch's ends, with the smallest kernel that brings it inside the rate limits; and which side of
the lock the outer and inner joints are near (there they are smoothed together).

Only samples inside an infeasible stretch are ever touched: a feasible reference is never smoothed.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["lock_side", "choose_guide", "smooth_run", "smoothed", "blend_weights", "COUPLE_MARGIN_DEG", "RADII", "GUIDE_VELOCITY_FRACTION",
           "GUIDE_ACCELERATION_FRACTION", "GUIDE_JERK_FRACTION"]

COUPLE_MARGIN_DEG = 40.0  # [deg] below this margin the outer and inner joints share their stretches
RADII = (1, 2, 3, 5, 8, 12, 18, 27, 40, 60, 90, 135, 200)  # [samples] kernel half-widths tried in turn
# A guide counts as inside the limits at these fractions (the chain that follows it keeps the rest).
GUIDE_VELOCITY_FRACTION = 0.97
GUIDE_ACCELERATION_FRACTION = 0.9
GUIDE_JERK_FRACTION = 0.6
EDGE_SAMPLES = 2  # extra samples of exact reference kept between a stretch's blend and its anchors


def lock_side(gimbal, theta, margin_deg):
    """(n,) int: s = +1 (beta near 0: t1 + t3 matters) or -1 (beta near pi: t1 - t3) where the
    singularity margin of theta (n, 3) is below margin_deg, else 0."""
    beta = theta[:, 1] + gimbal.alpha
    near = gimbal.singularity_margin(theta) < np.radians(margin_deg)
    return np.where(near, np.where(np.cos(beta) >= 0.0, 1, -1), 0).astype(np.int8)


@lru_cache(maxsize=None)
def _kernel(radius: int) -> np.ndarray:
    """Weights (2r+1,) of the compact kernel (1 - x^2)^4 on |x| < 1, x = k / (r + 1), summing to 1
    (one read-only array per radius: the planner asks for the same few thousands of times)."""
    x = np.arange(-radius, radius + 1, dtype=np.float64) / (radius + 1.0)
    w = (1.0 - x * x) ** 4
    w /= w.sum()
    w.flags.writeable = False
    return w


def _blend(n: int, ramp: int, first: int = 0, last: int | None = None) -> np.ndarray:
    """(n,) weights rising smoothly 0 -> 1 over `ramp` samples from each end (EDGE_SAMPLES of 0 first);
    only those of samples first..last (inclusive, default all) when given."""
    k = np.arange(first, n if last is None else last + 1, dtype=np.float64)
    d = np.minimum(k, n - 1 - k) - EDGE_SAMPLES
    u = np.clip(d / max(ramp, 1), 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))  # C2 smoothstep


def smoothed(r, a: int, b: int, radius: int, lo: int, hi: int) -> np.ndarray:
    """r (K, ...) over samples a..b filtered by the kernel of `radius`; samples lo..hi (inclusive)
    bound the piece r is defined on, and beyond them the filter sees r's odd reflection (a piece
    shorter than the kernel gets the widest kernel it can reflect)."""
    radius = max(0, min(radius, hi - lo))
    if radius == 0:
        return r[a:b + 1].copy()
    lo_pad = max(lo, a - radius)
    hi_pad = min(hi, b + radius)
    seg = r[lo_pad:hi_pad + 1]
    left = radius - (a - lo_pad)
    right = radius - (hi_pad - b)
    if left > 0:
        seg = np.concatenate((2 * seg[0] - seg[left:0:-1], seg))
    if right > 0:
        seg = np.concatenate((seg, 2 * seg[-1] - seg[-2:-right - 2:-1]))
    w = _kernel(radius)
    if seg.ndim == 1:
        return np.convolve(seg, w, mode="valid")
    return np.stack([np.convolve(seg[:, j], w, mode="valid") for j in range(seg.shape[1])], axis=1)


def blend_weights(n: int, radius: int) -> np.ndarray:
    """(n,) weights of a stretch's guide: 0 at its ends, rising smoothly to 1 `radius` samples in."""
    return _blend(n, radius)


def smooth_run(r, a: int, b: int, radius: int, lo: int, hi: int, part=None) -> np.ndarray:
    """The guide (b - a + 1, ...) over samples a..b of r (K, ...): r + w (K_radius * r - r), w rising
    from 0 at a and b to 1 `radius` samples inside (see `smoothed` for lo, hi); only its samples
    part = (c0, c1) (inclusive, inside a..b) when given (the same values: each sample of the guide
    depends only on r around it)."""
    c0, c1 = (a, b) if part is None else part
    raw = r[c0:c1 + 1]
    beta = _blend(b - a + 1, radius, c0 - a, c1 - a)
    return raw + (beta[:, None] if raw.ndim > 1 else beta) * (smoothed(r, c0, c1, radius, lo, hi) - raw)


def _violation(g, dt, vmax, amax, jmax):
    """Worst ratio of the guide's finite-difference velocity, acceleration and jerk (g (m, J)) to the
    guide fractions of the limits (vmax, amax, jmax (J,)); <= 1 means inside."""
    if g.shape[0] < 4:
        return np.inf
    v = np.abs(np.diff(g, axis=0)) / dt
    a = np.abs(np.diff(g, 2, axis=0)) / (dt * dt)
    j = np.abs(np.diff(g, 3, axis=0)) / (dt * dt * dt)
    return float(max((v / (GUIDE_VELOCITY_FRACTION * vmax)).max(), (a / (GUIDE_ACCELERATION_FRACTION * amax)).max(),
                     (j / (GUIDE_JERK_FRACTION * jmax)).max()))


def choose_guide(r, s: int, e: int, lo: int, hi: int, dt: float, vmax, amax, jmax):
    """The stretch and kernel for the infeasible samples s..e (inclusive) of the reference positions
    r (K, J) (the joints J smoothed together), inside the piece lo..hi: the smallest radius in RADII
    whose guide over s - 2 radius .. e + 2 radius is, on s..e, inside the guide fractions of the limits (vmax,
    amax, jmax (J,)), else the one that came nearest (a steady excess no kernel removes: the chain
    that follows the guide falls behind and catches up). Returns (a, b, radius)."""
    def attempt(i):
        radius = RADII[i]
        pad = 2 * radius + EDGE_SAMPLES + 1
        a, b = max(lo, s - pad), min(hi, e + pad)
        g = smooth_run(r, a, b, radius, lo, hi, (max(a, s - 3), min(b, e + 3)))  # on the stretch
        return _violation(g, dt, vmax, amax, jmax), a, b, radius

    # the violation falls with the radius (until a steady excess no kernel removes): bisect for the
    # smallest feasible radius, keeping the best seen when none is
    tried = {}
    lo_i, hi_i = 0, len(RADII) - 1
    while lo_i <= hi_i:
        mid = (lo_i + hi_i) // 2
        tried[mid] = attempt(mid)
        if tried[mid][0] <= 1.0:
            hi_i = mid - 1
        else:
            lo_i = mid + 1
    ok = [i for i, x in tried.items() if x[0] <= 1.0]
    pick = min(ok) if ok else min(tried, key=lambda i: tried[i][0])
    return tried[pick][1], tried[pick][2], tried[pick][3]
