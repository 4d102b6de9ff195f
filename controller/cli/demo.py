"""The README's main job (`make demo`): the `gimbal` command on the simulated rigs.

1. On the simulated camera gimbal (virtual clock, so it runs faster than real time), a sequence
   the project generates: a smooth pan, a look straight down and past it, a pass toward the roll
   stop (this rig's lock lies beyond it), and a three-turn pan that the ±330° yaw must unwind. Replayed through
   the whole stack (planner -> Dynamixel bus -> pty -> emulator -> MuJoCo), recorded and reported.
2. A short video: the camera gimbal pointing down past vertical.
3. The attitude rig through a generated pass 2° from its lock (pitch 88°) while turning.
4. If ../shared/data is present, a real flight log (PX4 pyulog_sample.ulg) on the attitude rig.

Writes into out/ (git-ignored) and prints where each file is. Runs `controller.cli.main`, the
same entry point as the console script.
"""
from __future__ import annotations

import json
import sys
from contextlib import redirect_stdout
from io import StringIO
from pathlib import Path

import numpy as np

from controller.cli.main import main as gimbal
from controller.figures import departure_lines
from controller.rotation import quat_from_euler

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out"
SHARED_LOG = ROOT.parent / "shared" / "data" / "logs" / "px4" / "pyulog_sample.ulg"
RATE_HZ = 50.0          # keyframe rate of the generated sequence [Hz]


def _smooth(u):
    """0 -> 1 with zero slope at both ends (u in [0, 1])."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _sequence(segments) -> tuple[np.ndarray, np.ndarray]:
    """(t (N,) s, q (N, 4)) through segments (duration s, start ZYX deg, end ZYX deg), each eased."""
    times, angles = [], []
    t0 = 0.0
    for duration, a, b in segments:
        n = int(round(duration * RATE_HZ))
        u = np.arange(n) / n
        s = _smooth(u)[:, None]
        angles.append(np.array(a, float) + s * (np.array(b, float) - np.array(a, float)))
        times.append(t0 + u * duration)
        t0 += duration
    angles.append(np.array([segments[-1][2]], float))
    times.append(np.array([t0]))
    return np.concatenate(times), quat_from_euler(np.concatenate(angles), "ZYX", degrees=True)


def camera_sequence() -> tuple[np.ndarray, np.ndarray]:
    """The generated camera-gimbal sequence, yaw-pitch-roll ZYX in degrees per segment: pan 0 -> 90;
    look down to 90 (where ZYX Euler angles lock) and past it to 120; back up, then tilt to 80 while
    rolling 40 (toward the roll stop: this rig's own lock, roll ±90°, lies beyond its ±45° roll
    limits); level; a three-turn pan."""
    return _sequence([
        (3.0, (0, 0, 0), (90, 0, 0)),
        (2.5, (90, 0, 0), (90, 90, 0)),
        (2.0, (90, 90, 0), (90, 120, 0)),
        (2.5, (90, 120, 0), (90, 30, 0)),
        (3.0, (90, 30, 0), (140, 80, 40)),
        (2.5, (140, 80, 40), (140, 0, 0)),
        (12.0, (140, 0, 0), (140 + 1080, 0, 0)),
        (1.0, (140 + 1080, 0, 0), (140 + 1080, 0, 0)),
    ])


def lock_sequence() -> tuple[np.ndarray, np.ndarray]:
    """The attitude rig past its lock: pitch to 80°, then a 120° heading change while pitch rises
    to 88° (2° from the lock, where the yaw and roll joints need rates ~1/sin(2°) = 29x the
    payload's), then level again."""
    return _sequence([
        (2.0, (0, 0, 0), (0, 80, 0)),
        (3.0, (0, 80, 0), (60, 88, 0)),
        (3.0, (60, 88, 0), (120, 80, 0)),
        (2.0, (120, 80, 0), (120, 0, 0)),
        (1.0, (120, 0, 0), (120, 0, 0)),
    ])


def _run(argv, label) -> dict:
    buf = StringIO()
    with redirect_stdout(buf):
        code = gimbal(argv)
    lines = buf.getvalue().strip().splitlines()
    summary = json.loads(lines[-1]) if lines else {}
    if code != 0:
        print(f"{label}: exit {code} ({summary.get('error') or summary.get('fault') or 'see above'})", file=sys.stderr)
    return summary


def _print(label, s) -> None:
    def f(key):
        v = s.get(key)
        return "n/a" if v is None else f"{v:.3f}°"
    print(f"== {label}: {s.get('exit_reason')}, {s.get('samples', 0)} samples over {s.get('duration_s', 0):.1f} s")
    departures = s.get("departures") or []
    outside = " outside the planned departures below" if departures else ""
    print(f"   following error (target vs what the servos report{outside}) rms {f('following_rms_error_deg')}, "
          f"p99 {f('following_p99_error_deg')}, max {f('following_max_error_deg')}; "
          f"servo tracking rms {f('tracking_rms_error_deg')}")
    for line in departure_lines(departures):
        print(f"   departures (what physics forbids): {line}")
    if departures:
        print(f"   whole run, departures included: rms {f('rms_error_deg')}, p99 {f('p99_error_deg')}, "
              f"max {f('max_error_deg')}")
    print(f"   min singularity margin {f('min_singularity_margin_deg')}, limit violations {s.get('limit_violations')}, "
          f"late ticks {s.get('late_ticks')}")
    for key in ("recording", "report", "video"):
        if s.get(key):
            print(f"   {key}: {s[key]}")


def main() -> int:
    OUT.mkdir(exist_ok=True)
    t, q = camera_sequence()
    seq_csv = OUT / "camera_sequence.csv"
    np.savetxt(seq_csv, np.column_stack((t, q)), delimiter=",", header="t,qw,qx,qy,qz", comments="", fmt="%.9f")
    print(f"generated sequence ({t[-1]:.0f} s: pan, look down and past, toward the roll stop, three-turn pan): {seq_csv}")
    camera = str(ROOT / "config" / "camera_gimbal.toml")
    common = ["--port", "sim", "--clock", "virtual", "--json"]
    s = _run(["--config", camera] + common + ["replay", str(seq_csv), "--yaw-origin", "absolute",
                                              "--record", str(OUT / "camera_sequence_recording.mcap"),
                                              "--report", str(OUT / "camera_sequence_report.png"),
                                              "--render", str(OUT / "camera_sequence.mp4")],
             "camera sequence")
    _print("camera gimbal, generated sequence (video; MCAP recording for Foxglove)", s)
    failed = s.get("exit_reason") != "done"
    s = _run(["--config", camera] + common + ["point", "--euler", "90", "120", "0", "--seq", "ZYX",
                                              "--record", str(OUT / "camera_look_down_recording.csv")],
             "camera point")
    _print("camera gimbal, point down past vertical", s)
    failed = failed or s.get("exit_reason") != "done"
    attitude = str(ROOT / "config" / "attitude_rig.toml")
    t, q = lock_sequence()
    lock_csv = OUT / "attitude_lock_sequence.csv"
    np.savetxt(lock_csv, np.column_stack((t, q)), delimiter=",", header="t,qw,qx,qy,qz", comments="", fmt="%.9f")
    s = _run(["--config", attitude] + common + ["replay", str(lock_csv), "--yaw-origin", "absolute",
                                                "--record", str(OUT / "attitude_lock_recording.csv"),
                                                "--report", str(OUT / "attitude_lock_report.png")],
             "attitude rig lock pass")
    _print("attitude rig, generated pass 2° from the lock", s)
    failed = failed or s.get("exit_reason") != "done"
    if SHARED_LOG.exists():
        s2 = _run(["--config", attitude] + common +
                  ["replay", str(SHARED_LOG), "--end", "40",
                   "--record", str(OUT / "attitude_rig_pyulog_recording.csv"),
                   "--report", str(OUT / "attitude_rig_pyulog_report.png")], "attitude rig replay")
        _print(f"attitude rig, real PX4 flight log {SHARED_LOG.name} (first 40 s)", s2)
        failed = failed or s2.get("exit_reason") != "done"
    else:
        print(f"(no real logs at {SHARED_LOG.parent}: skipped the attitude-rig replay)")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
