"""Tracking a streamed target with live control: targets at 50 Hz along a 0.5 Hz +-30 deg yaw
sine (camera 10 deg down), on both bundled rigs (MuJoCo behind the emulator, virtual clock, so the
figures are the same every run). RMS and max error of the measured attitude against the sine itself
(the lag included), over the last four of eight seconds, with and without the target's own rate
(``point(..., omega=...)``). Baseline in the same run: the error of the stream itself, holding each
target until the next (what a rig that reached every target at once would show).
Usage: .venv/bin/python bench/live_tracking.py [--seconds S]
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from controller.live import RigController  # noqa: E402
from controller.rotation import angle_between, quat_from_euler  # noqa: E402

STREAM_HZ = 50.0
SINE_HZ = 0.5
AMPLITUDE_DEG = 30.0


def sine(t):
    """(target quaternion, its angular velocity [rad/s, base]) at time t [s]."""
    w = 2 * math.pi * SINE_HZ
    q = quat_from_euler([AMPLITUDE_DEG * math.sin(w * t), 10.0, 0.0], "ZYX", degrees=True)
    return q, np.array([0.0, 0.0, math.radians(AMPLITUDE_DEG) * w * math.cos(w * t)])


def run(config: Path, seconds: float, with_rate: bool):
    """(rig errors, hold-baseline errors) [deg] at every tick of the second half."""
    errors, hold = [], []
    with RigController.open(config, port="sim", clock="virtual") as g:
        sub = g.subscribe(maxsize=100_000)
        for k in range(int(seconds * STREAM_HZ)):
            t_sent = k / STREAM_HZ
            q, omega = sine(t_sent)
            g.point(quat=q, omega=omega if with_rate else None)
            g.sleep(1.0 / STREAM_HZ)
            while (st := sub.get(timeout=0)) is not None:
                if st.t >= seconds / 2:
                    want = sine(st.t)[0]
                    errors.append(math.degrees(float(angle_between(want, st.q))))
                    hold.append(math.degrees(float(angle_between(want, q))))
        sub.close()
    return np.array(errors), np.array(hold)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0)
    args = parser.parse_args()
    print(f"live tracking: targets at {STREAM_HZ:g} Hz along a {SINE_HZ:g} Hz +-{AMPLITUDE_DEG:g} deg yaw sine, "
          f"error against the sine over the last {args.seconds / 2:g} s (virtual clock)")
    for name in ("camera_gimbal", "attitude_rig"):
        config = ROOT / "config" / f"{name}.toml"
        for with_rate in (False, True):
            err, hold = run(config, args.seconds, with_rate)
            rms = math.sqrt(float(np.mean(err ** 2)))
            base = math.sqrt(float(np.mean(hold ** 2)))
            label = "targets + rate" if with_rate else "targets only"
            print(f"  {name:<14} {label:<15} RMS {rms:5.2f} deg  max {err.max():5.2f} deg   "
                  f"baseline (holding each target) RMS {base:4.2f} deg   ratio {rms / base:5.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
