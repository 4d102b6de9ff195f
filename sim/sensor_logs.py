"""Seeded generators of attitude logs like those of hand-held and flying sensors, the hard inputs
of a replay: 200-500 Hz, fast rotations, motion-capture gaps of 0.2-2 s, multi-turn yaw winding,
taps, measurement noise. For tests and benchmarks (nobody recorded these: they stand in for logs
that are not in ../shared/data).

    log = sensor_log("fast_rotation", seed=3, duration_s=60.0)
    log.t, log.q        # (N,) s from log.t[0] (not 0: logs start at their own clock), (N, 4) w-first
    log.gaps            # [(t_last_before, t_first_after), ...] of the capture gaps, s

The orientation is a smooth function of time, so its rate and acceleration are known bounds of the
motion, not artefacts of integration: q(t) = Rz(yaw_wind(t)) exp(r(t)) q0 (+ taps, + noise), r(t)
a sum of random sinusoidal rotation vectors (slow wander, fast bursts), yaw_wind a steady world-z
winding, taps short damped oscillations about random axes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controller.rotation import quat_from_axis_angle, quat_from_rotvec, quat_multiply

__all__ = ["SensorLog", "sensor_log", "KINDS", "write_csv"]

# What each kind holds: rate [Hz], wander (rms rotation vector rad, max frequency Hz), fast bursts
# (peak rate deg/s, frequency Hz, fraction of time), yaw winding (turns over the log), taps per
# second, gaps (count, min s, max s), noise (deg rms per axis).
KINDS = {
    "slow_rotation": dict(rate=286.0, wander=(2.0, 0.15), burst=(0.0, 0.0, 0.0), wind=0.0, taps=0.0,
                          gaps=(0, 0.0, 0.0), noise=0.003),
    "fast_rotation": dict(rate=500.0, wander=(2.5, 0.3), burst=(900.0, 1.5, 0.35), wind=0.0, taps=0.0,
                          gaps=(0, 0.0, 0.0), noise=0.004),
    "tapping": dict(rate=400.0, wander=(0.6, 0.1), burst=(0.0, 0.0, 0.0), wind=0.0, taps=1.5,
                    gaps=(0, 0.0, 0.0), noise=0.003),
    "winding_gaps": dict(rate=286.0, wander=(0.8, 0.2), burst=(300.0, 1.0, 0.15), wind=-4.2, taps=0.0,
                         gaps=(4, 0.2, 2.0), noise=0.003),
    "mixed": dict(rate=250.0, wander=(1.5, 0.25), burst=(600.0, 2.0, 0.2), wind=2.5, taps=0.5,
                  gaps=(3, 0.2, 1.2), noise=0.006),
}


@dataclass
class SensorLog:
    """A generated log: `kind`, `seed`, t (N,) s (starting at t0, not 0), q (N, 4) unit
    quaternions w-first (sensor -> world, z up), `gaps` [(t_before, t_after)] s, `rate_hz`."""

    kind: str
    seed: int
    t: np.ndarray
    q: np.ndarray
    rate_hz: float
    gaps: list = field(default_factory=list)

    @property
    def name(self) -> str:
        return f"{self.kind}-{self.seed}"

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def _sinusoids(rng, t, count, f_max, rms):
    """(n, 3) sum of `count` random-axis sinusoids with frequencies up to f_max [Hz], scaled to
    `rms` (per component, over the log)."""
    f = rng.uniform(0.1 * f_max, f_max, count)
    phase = rng.uniform(0, 2 * np.pi, count)
    axes = rng.normal(size=(count, 3))
    amp = axes / (1.0 + f[:, None] / f_max)
    out = np.sin(2 * np.pi * f[None, :] * t[:, None] + phase[None, :]) @ amp
    scale = np.sqrt(np.mean(out ** 2))
    return out * (rms / scale if scale > 0 else 0.0)


def _bursts(rng, t, peak_dps, f_hz, fraction):
    """(n, 3) rotation vector of fast shaking bursts: windows (a `fraction` of the time) where the
    sensor oscillates about a random axis at f_hz with peak rate peak_dps [deg/s]."""
    out = np.zeros((t.shape[0], 3))
    if peak_dps <= 0 or fraction <= 0:
        return out
    T = t[-1] - t[0]
    n_bursts = max(1, int(round(fraction * T / 3.0)))
    for _ in range(n_bursts):
        c = rng.uniform(t[0], t[-1])
        w = rng.uniform(1.5, 4.5)
        f = f_hz * rng.uniform(0.6, 1.4)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        amp = np.radians(peak_dps * rng.uniform(0.5, 1.0)) / (2 * np.pi * f)  # rate peak = amp 2 pi f
        u = np.clip((t - c) / w + 0.5, 0.0, 1.0)
        env = np.sin(np.pi * u) ** 2
        out += (amp * env * np.sin(2 * np.pi * f * (t - c)))[:, None] * axis
    return out


def _taps(rng, t, per_s):
    """(n, 3) rotation vector of taps: damped ~15-30 Hz oscillations of 1-6 deg about random axes."""
    out = np.zeros((t.shape[0], 3))
    if per_s <= 0:
        return out
    n_taps = rng.poisson(per_s * (t[-1] - t[0]))
    for c in rng.uniform(t[0], t[-1], n_taps):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        amp = np.radians(rng.uniform(1.0, 6.0))
        f = rng.uniform(15.0, 30.0)
        tau = rng.uniform(0.02, 0.06)
        dt = t - c
        on = (dt >= 0) & (dt < 8 * tau)
        out[on] += (amp * np.exp(-dt[on] / tau) * np.sin(2 * np.pi * f * dt[on]))[:, None] * axis
    return out


def sensor_log(kind: str, seed: int = 0, duration_s: float = 60.0, rate_hz: float | None = None) -> SensorLog:
    """A generated log of `kind` (one of KINDS), seeded, `duration_s` long at `rate_hz` (default the
    kind's own, 250-500 Hz). Deterministic: the same arguments give the same log."""
    if kind not in KINDS:
        raise ValueError(f"sensor_log: kind must be one of {sorted(KINDS)}, got {kind!r}")
    spec = KINDS[kind]
    rng = np.random.default_rng([seed, sorted(KINDS).index(kind)])
    rate = float(spec["rate"] if rate_hz is None else rate_hz)
    n = int(round(duration_s * rate)) + 1
    t0 = float(rng.uniform(10.0, 5000.0))  # logs carry their own clock
    t = t0 + np.arange(n) / rate
    rms, f_max = spec["wander"]
    r = _sinusoids(rng, t - t0, 12, f_max, rms)
    r += _bursts(rng, t - t0, *spec["burst"])
    q = quat_from_rotvec(r)
    tap = _taps(rng, t - t0, spec["taps"])
    if np.any(tap):
        q = quat_multiply(q, quat_from_rotvec(tap))
    if spec["wind"]:
        yaw = 2 * np.pi * spec["wind"] * (t - t0) / (t[-1] - t0)
        yaw += 0.3 * np.sin(2 * np.pi * (t - t0) / 17.0)  # not quite steady
        q = quat_multiply(quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw), q)
    q0 = quat_from_rotvec(rng.normal(scale=0.3, size=3))
    q = quat_multiply(q, q0)
    if spec["noise"] > 0:
        q = quat_multiply(q, quat_from_rotvec(np.radians(spec["noise"]) * rng.normal(size=(n, 3))))
    keep = np.ones(n, dtype=bool)
    gaps = []
    count, g_min, g_max = spec["gaps"]
    for _ in range(count):
        length = rng.uniform(g_min, g_max)
        start = rng.uniform(t[0] + 1.0, t[-1] - 1.0 - length)
        keep &= ~((t > start) & (t < start + length))
    t, q = t[keep], q[keep]
    big = np.flatnonzero(np.diff(t) > 1.5 / rate)
    gaps = [(float(t[i]), float(t[i + 1])) for i in big]
    q = np.where(q[:, :1] < 0, -q, q)
    return SensorLog(kind, int(seed), t, q, rate, gaps)


def write_csv(log: SensorLog, path) -> None:
    """Write `log` as a `t,qw,qx,qy,qz` CSV (s; the format of ../shared/data/logs/csv)."""
    np.savetxt(path, np.column_stack((log.t, log.q)), delimiter=",", header="t,qw,qx,qy,qz", comments="",
               fmt="%.9f")
