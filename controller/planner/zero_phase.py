"""Adaptive zero-phase smoothing of a joint reference (a step of follow()): where a gap-free piece of
the reference breaks a rate limit (noise of a sensor's samples, a tap, a fast swing), it is smoothed
with compact kernels, no lag (the whole log is known), only there, and only as much as it needs.

Level l smooths with a compact kernel of half-width SMOOTH_RADII[l - 1] samples; the output is
raw + sum_l beta_l (f_l - f_{l-1}), where beta_l in [0, 1] is a smooth (kernel-filtered) indicator
of the samples that need level l or more. Each level's filtered positions are the coefficients of
a uniform quintic B-spline, so its samples (position, velocity, acceleration) reproduce it exactly
under the trajectory's quintic Hermite interpolation; the blends keep the derivatives by the product
rule. A sample whose every beta is 0 is the raw reference, bit for bit. Each sample's level is first
the lowest whose own smoothing is feasible around it, then raised where the blend still breaks a
limit. Everything is computed on the stretches that need it, never over a whole feasible log.
"""
from __future__ import annotations

import numpy as np

from controller.planner.feasibility import JERK, JUMP, VELOCITY, feasibility_codes
from controller.planner.limits import Limits
from controller.planner.transitions import RATE_MARGIN

__all__ = ["smooth_piece", "smooth_reference", "level_caps", "SMOOTH_RADII", "SMOOTH_JERK_FRACTION"]

SMOOTH_RADII = (0, 1, 2, 3, 5, 8, 12, 18, 27, 40, 60, 90)  # [samples] kernel half-widths of levels 1..
SMOOTH_JERK_FRACTION = 0.85  # smoothed samples keep this fraction of the jerk limit (1 kHz interpolation)
EDGE_C_S = 0.02  # [s] width of the edge correction of the odd reflection
BUMP_ROUNDS = 0  # rounds of raising the level where the blended output still breaks a limit
LOOK = 3  # [samples] a level counts as feasible at a sample when it is feasible this far around it
LADDER_JERK_FRACTION = 1.0  # the ladder's guess keeps the difference of accelerations this far inside



def _kernel(radius: int):
    """Weights (2r+1,) of the compact kernel (1 - x^2)^4 on |x| < 1, x = k / (r + 1), summing to 1,
    with its first and second derivatives per sample (d/dk, d2/dk2) at the same points."""
    k = np.arange(-radius, radius + 1, dtype=np.float64)
    h = radius + 1.0
    x = k / h
    u = 1.0 - x * x
    w = u ** 4
    s = w.sum()
    return w / s, (4 * u ** 3 * (-2 * x) / h) / s, ((48 * x * x * u ** 2 - 8 * u ** 3) / (h * h)) / s


def _extend(p, v, a, r, dt):
    """p (n, J) padded by r samples each side with a C2 odd reflection (only positions are needed)."""
    tau = np.arange(1, r + 1, dtype=np.float64)[:, None] * dt
    g = tau * tau * np.exp(-tau * tau / (EDGE_C_S * EDGE_C_S))
    r_ = min(r, p.shape[0] - 1)
    lp = 2 * p[0] - p[1:r_ + 1]
    rp = 2 * p[-1] - p[-2:-r_ - 2:-1]
    if r_ < r:  # a piece shorter than the padding: hold the last reflected value
        lp = np.concatenate((lp, np.repeat(lp[-1:], r - r_, axis=0))) if r_ else np.repeat(p[:1], r, axis=0)
        rp = np.concatenate((rp, np.repeat(rp[-1:], r - r_, axis=0))) if r_ else np.repeat(p[-1:], r, axis=0)
    lp = lp + a[0] * g
    rp = rp + a[-1] * g
    return np.concatenate((lp[::-1], p, rp))


def _conv(x, w):
    """Columns of x (m, J) filtered by w (2r+1,), 'valid' part: one convolution of the columns laid
    end to end (each 'valid' part lies inside its own column)."""
    m, J = x.shape
    if J == 1:
        return np.convolve(x[:, 0], w, mode="valid")[:, None]
    full = np.convolve(x.T.reshape(-1), w, mode="valid")  # (J m - 2r,)
    n = m - w.shape[0] + 1
    return np.stack([full[j * m:j * m + n] for j in range(J)], axis=1)


def _bspline(c, dt):
    """The uniform quintic B-spline with coefficients c (m + 4, J) at its m knots inside: position,
    first and second derivative (m, J) (5-tap stencils as shifted sums)."""
    c0, c1, c2, c3, c4 = c[:-4], c[1:-3], c[2:-2], c[3:-1], c[4:]
    p = (c0 + 26.0 * c1 + 66.0 * c2 + 26.0 * c3 + c4) / 120.0
    v = (-c0 - 10.0 * c1 + 10.0 * c3 + c4) / (24.0 * dt)
    a = (c0 + 2.0 * c1 - 6.0 * c2 + 2.0 * c3 + c4) / (6.0 * dt * dt)
    return p, v, a


def _runs(mask):
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def _spans(mask, join: int = 64):
    """[(start, stop)) of the True runs of mask (n,), runs less than `join` samples apart merged (one
    numpy pass over a span beats many small ones)."""
    out = []
    for s, e in _runs(mask):
        if out and s - out[-1][1] < join:
            out[-1] = (out[-1][0], e)
        else:
            out.append((s, e))
    return out


def _dilate(mask, width: int):
    """(n,) bool: mask grown by `width` samples each side."""
    if width <= 0 or not mask.any():
        return mask.copy()
    n = mask.shape[0]
    c = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(mask, out=c[1:])
    # set samples in [k - width, k + width] for each k: c[min(n, k + width + 1)] - c[max(0, k - width)],
    # by slices (no index arrays)
    upper = np.full(n, c[n])
    m = max(0, n - width)
    upper[:m] = c[width + 1:width + 1 + m]
    lower = np.zeros(n, dtype=np.int64)
    w = min(width, n)
    lower[w:] = c[:n - w]
    return upper - lower > 0


class _Levels:
    """The smoothed levels of one piece (positions p (n, J)), computed lazily on the samples asked for."""

    PAD = SMOOTH_RADII[-1] + 4

    def __init__(self, p, v, a, dt):
        self.n, self.J = p.shape
        self.dt = dt
        self.ext = _extend(p, v, a, self.PAD, dt)
        self.raw = (p, v, a)
        self.vals = {}
        self.have = {}

    def get(self, level: int, want):
        """(P, V, A) (n, J) of `level` (0 = the raw reference), valid wherever `want` (n,) is True."""
        if level == 0:
            return self.raw
        if level not in self.vals:
            self.vals[level] = tuple(np.zeros((self.n, self.J)) for _ in range(3))
            self.have[level] = np.zeros(self.n, dtype=bool)
        todo = want & ~self.have[level]
        if todo.any():
            r = SMOOTH_RADII[level - 1]
            w = _kernel(r)[0] if r > 0 else None
            m = r + 2
            P, V, A = self.vals[level]
            for s, e in _spans(_dilate(todo, 2), 4 * m + 64):
                seg = self.ext[s + self.PAD - m:e + self.PAD + m]
                c = _conv(seg, w) if w is not None else seg
                P[s:e], V[s:e], A[s:e] = _bspline(c, self.dt)
                self.have[level][s:e] = True
        return self.vals[level]


def _blend_spans(indicator, width: int, dt):
    """The blend of an indicator (n,): beta, beta', beta'' of the indicator dilated by `width`
    samples and filtered by the compact kernel of that half-width (beta = 1 wherever the indicator
    is set), as [(start, stop, beta, beta', beta'')] over the spans where beta can be non-zero."""
    n = indicator.shape[0]
    out = []
    if not indicator.any():
        return out
    dil = _dilate(indicator, width).astype(np.float64)
    w, d1, d2 = _kernel(width)
    support = _dilate(indicator, 2 * width)
    idx = np.flatnonzero(support)
    if idx.size > (idx[-1] - idx[0]) // 4:  # dense: one pass over the whole span
        spans = [(int(idx[0]), int(idx[-1]) + 1)]
    else:
        spans = _spans(support, 8 * width + 256)
    for s, e in spans:
        lo, hi = max(0, s - width), min(n, e + width)
        seg = np.concatenate((np.zeros(width - (s - lo)), dil[lo:hi], np.zeros(width - (hi - e))))
        b = np.clip(np.convolve(seg, w, mode="valid"), 0.0, 1.0)
        b1 = np.convolve(seg, d1, mode="valid") / dt
        b2 = np.convolve(seg, d2, mode="valid") / (dt * dt)
        tiny = b < 1e-15
        b[tiny], b1[tiny], b2[tiny] = 0.0, 0.0, 0.0
        out.append((s, e, b, b1, b2))
    return out


def _rates_ok(limits, P, V, A, dt):
    """(m, 3) bool: a cheap, stricter check of a level's rates (velocity, acceleration, and the
    acceleration's differences against LADDER_JERK_FRACTION of the jerk limit): only the ladder's
    first guess uses it; the blended output is checked with feasibility_codes."""
    ok = (np.abs(V) <= RATE_MARGIN * limits.velocity) & (np.abs(A) <= RATE_MARGIN * limits.acceleration)
    if P.shape[0] > 1:
        j = np.abs(np.diff(A, axis=0)) > LADDER_JERK_FRACTION * limits.jerk * dt
        ok[1:] &= ~j
        ok[:-1] &= ~j
    return ok


def _rate_bad(code):
    return (code >= VELOCITY) & (code <= JERK)


def smooth_piece(limits: Limits, p, v, a, dt, bad, cap, couple):
    """Adaptive zero-phase smoothing of one gap-free piece p, v, a (n, 3) [rad, rad/s, rad/s^2] at
    spacing dt (see the module docstring). `bad` (n, 3): samples breaking a rate limit; `cap` (n,) int:
    the highest level allowed at each sample (kernels never reach a jump or the lock); `couple` (n,)
    bool: samples where the outer and inner joints take the same levels (near the lock: smoothing
    t1 and t3 alike smooths t1 + t3 and t1 - t3 alike). Returns (P, V, A (n, 3), smoothed (n, 3)
    bool: differs from the raw reference)."""
    n = p.shape[0]
    smoothed = np.zeros((n, 3), dtype=bool)
    if n < 8 or not bad.any():
        return p, v, a, smoothed
    levels = _Levels(p, v, a, dt)
    check = Limits(limits.position, limits.velocity, limits.acceleration, limits.jerk * SMOOTH_JERK_FRACTION)
    L = len(SMOOTH_RADII)
    top = np.minimum(cap, L)
    need = np.zeros((n, 3), dtype=np.int64)
    # 1. each bad sample: the lowest level whose own smoothing is feasible around it
    open_ = bad & (top[:, None] > 0)
    for level in range(1, L + 1):
        if not open_.any():
            break
        region = _dilate(open_.any(axis=1), SMOOTH_RADII[level - 1] + LOOK + 2)
        P, V, A = levels.get(level, region)
        for s, e in _spans(region, 256):
            ok = _rates_ok(check, P[s:e], V[s:e], A[s:e], dt)
            good = ok.copy()  # feasible LOOK samples either side
            for d in range(1, LOOK + 1):
                good[d:] &= ok[:-d]
                good[:-d] &= ok[d:]
            hit = open_[s:e] & good
            need[s:e][hit] = level
            open_[s:e] &= ~hit
        at_top = open_ & (top[:, None] <= level)
        need[at_top] = level
        open_ &= ~at_top
    need[open_] = np.broadcast_to(top[:, None], need.shape)[open_]
    out = (p, v, a)
    for _ in range(BUMP_ROUNDS + 1):
        if couple.any():
            both = np.maximum(need[:, 0], need[:, 2])
            need[couple, 0] = need[couple, 2] = both[couple]
        out, smoothed = _compose(levels, need, dt, p, v, a)
        code = np.zeros((n, 3), dtype=np.int8)
        region = smoothed.any(axis=1)
        for s, e in _spans(_dilate(region, 1), 256):
            code[s:e] = feasibility_codes(check, out[0][s:e], out[1][s:e], out[2][s:e], dt)
        still = _rate_bad(code) & (need < top[:, None])
        if not still.any():
            break
        need = np.where(still, need + 1, need)
    return out[0], out[1], out[2], smoothed


def _compose(levels, need, dt, p, v, a):
    """raw + sum_l beta_l (f_l - f_{l-1}) per joint, with the product rule for the derivatives,
    computed only over the spans each blend reaches."""
    n = p.shape[0]
    cols = [[np.ascontiguousarray(x[:, j]) for x in (p, v, a)] for j in range(3)]
    touched = np.zeros((n, 3), dtype=bool)
    for level in range(1, int(need.max()) + 1):
        width = 2 * SMOOTH_RADII[level - 1] + 12
        for j in range(3):
            spans = _blend_spans(need[:, j] >= level, width, dt)
            if not spans:
                continue
            want = np.zeros(n, dtype=bool)
            for s, e, b, _, _ in spans:
                want[s:e] = b > 0
            f1 = levels.get(level, want)
            f0 = levels.get(level - 1, want)
            P, V, A = cols[j]
            for s, e, b, b1, b2 in spans:
                on = b > 0
                dp = np.where(on, f1[0][s:e, j] - f0[0][s:e, j], 0.0)
                dv = np.where(on, f1[1][s:e, j] - f0[1][s:e, j], 0.0)
                da = np.where(on, f1[2][s:e, j] - f0[2][s:e, j], 0.0)
                P[s:e] += b * dp
                V[s:e] += b1 * dp + b * dv
                A[s:e] += b2 * dp + 2 * b1 * dv + b * da
                touched[s:e, j] |= on
    out = tuple(np.stack([cols[j][i] for j in range(3)], axis=1) for i in range(3))
    untouched = ~touched
    for x, raw in zip(out, (p, v, a)):
        x[untouched] = raw[untouched]
    return out, touched


def level_caps(hard) -> np.ndarray:
    """(n,) int: the highest level whose kernel and blend stay clear of every `hard` (n,) sample (a
    jump, a non-finite rate: nothing is smoothed across them)."""
    n = hard.shape[0]
    cap = np.full(n, len(SMOOTH_RADII), dtype=np.int64)
    h = np.flatnonzero(hard)
    if h.size == 0:
        return cap
    idx = np.arange(n)
    pos = np.searchsorted(h, idx)
    dist = np.minimum(np.abs(idx - h[np.clip(pos - 1, 0, h.size - 1)]), np.abs(h[np.clip(pos, 0, h.size - 1)] - idx))
    cap[:] = 0
    for level, r in enumerate(SMOOTH_RADII, start=1):
        cap[dist > r + 2 * (2 * r + 12) + 2] = level
    return cap


def smooth_reference(limits: Limits, piece, th, thd, thdd, code, couple, dt):
    """smooth_piece over every gap-free piece (`piece` (K,), -1 in gaps) of the reference th, thd,
    thdd (K, 3), where its feasibility `code` (K, 3) names a rate limit; `couple` (K,) bool as in
    smooth_piece. Returns (th, thd, thdd, smoothed (K, 3) bool)."""
    out = [th.copy(), thd.copy(), thdd.copy()]
    smoothed = np.zeros(th.shape, dtype=bool)
    rate = _rate_bad(code)
    if not rate.any():
        return out[0], out[1], out[2], smoothed
    for s, e in _runs(piece >= 0):
        for pc in np.unique(piece[s:e]):
            sel = np.flatnonzero(piece[s:e] == pc) + s
            a, b = int(sel[0]), int(sel[-1]) + 1
            if not rate[a:b].any():
                continue
            finite = np.isfinite(thd[a:b]).all(axis=1) & np.isfinite(thdd[a:b]).all(axis=1)
            hard = (code[a:b] == JUMP).any(axis=1) | ~finite
            pv = np.where(np.isfinite(thd[a:b]), thd[a:b], 0.0)
            pa = np.where(np.isfinite(thdd[a:b]), thdd[a:b], 0.0)
            P, V, A, sm = smooth_piece(limits, th[a:b], pv, pa, dt, rate[a:b], level_caps(hard), couple[a:b])
            keep = ~sm | ~finite[:, None]
            out[0][a:b] = np.where(keep, th[a:b], P)
            out[1][a:b] = np.where(keep, thd[a:b], V)
            out[2][a:b] = np.where(keep, thdd[a:b], A)
            smoothed[a:b] = sm & ~keep
    return out[0], out[1], out[2], smoothed
