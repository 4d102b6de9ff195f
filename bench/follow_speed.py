"""Benchmark: how fast follow() plans a log (issue 12, point 5: at least 1000x real time).

For every log in ../shared/data/logs (each format, read by controller.logs.read_attitude_log) and
the generated 500 Hz hand-held logs of sim.sensor_logs (fast rotations, taps, winding with gaps), on
both rigs: the log's length, follow()'s CPU time (the report's max_exact_speed is searched when
first read, so "with speed" is follow() plus reading it, what `plan --json` / `replay --json` pay) (time.process_time: the machine is shared, wall time
is printed too) and the real-time factor (log seconds per CPU second). The baseline, run in the same
process on the same log: the reference alone (the spline on the control grid, both inverse branches
tracked), the part every plan of the log needs; the ratio follow / reference says what the rest costs.
A numpy figure calibrates the machine.

Run: .venv/bin/python bench/follow_speed.py [--no-shared] [--no-generated] [--duration S] [--profile]
"""
from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller.config import load_rig  # noqa: E402
from controller.logs import read_attitude_log  # noqa: E402
from controller.planner import Planner  # noqa: E402
from controller.planner.reference import grid_reference  # noqa: E402
from controller.planner.threads import one_blas_thread  # noqa: E402
from controller.trajectory import validate_timed_quats  # noqa: E402
from sim.sensor_logs import sensor_log  # noqa: E402

SHARED = ROOT.parent / "shared" / "data" / "logs"
RIGS = ("attitude_rig", "camera_gimbal")
GENERATED = ("fast_rotation", "tapping", "winding_gaps", "mixed", "slow_rotation")


def cpu(fn, repeats=2):
    """(best CPU seconds, wall seconds of that run, result) over `repeats` runs."""
    best = None
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        c, w = time.process_time() - c0, time.perf_counter() - w0
        if best is None or c < best[0]:
            best = (c, w, out)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-shared", action="store_true")
    ap.add_argument("--no-generated", action="store_true")
    ap.add_argument("--duration", type=float, default=60.0, help="length of each generated log [s]")
    ap.add_argument("--profile", action="store_true", help="profile the slowest case")
    args = ap.parse_args()
    x = np.random.default_rng(0).random(1_000_000)
    calib, _, _ = cpu(lambda: np.sin(x), repeats=5)
    print(f"numpy calibration: sin over 1e6 doubles {1e3 * calib:.1f} ms CPU (about 4 ms on an idle 2020s core)")
    cases = []
    if not args.no_shared:
        for path in sorted(p for p in SHARED.rglob("*") if p.is_file() and p.suffix.lower() != ".md"):
            log = read_attitude_log(path).yaw_origin("first")
            cases.append((path.name, log.t, log.q))
    if not args.no_generated:
        for kind in GENERATED:
            g = sensor_log(kind, 0, args.duration, rate_hz=500.0)
            cases.append((f"generated {g.name} 500 Hz", g.t, g.q))
    worst = (np.inf, "")
    for rig_name in RIGS:
        rig = load_rig(ROOT / "config" / f"{rig_name}.toml")
        planner = Planner.from_config(rig)
        for name, times, quats in cases:
            span = float(times[-1] - times[0])
            c, w, (traj, report) = cpu(lambda: planner.follow(times, quats))
            cs, _, _ = cpu(lambda: planner.follow(times, quats)[1].max_exact_speed)
            tt, qq = validate_timed_quats(times, quats, "bench")
            base, _, _ = cpu(lambda: grid_reference(rig.gimbal, tt, qq, rig.rate_hz, rig.gap_threshold_s))
            factor = span / c
            if factor < worst[0]:
                worst = (factor, f"{rig.name} {name}")
            print(f"{rig.name:14s} {name:40s} {times.shape[0]:7d} samples {span:7.1f} s | follow {1e3 * c:8.1f} ms CPU "
                  f"({1e3 * w:8.1f} ms wall) = {factor:7.0f}x real time | with speed {1e3 * cs:8.1f} ms = {span / cs:6.0f}x | reference {1e3 * base:7.1f} ms, "
                  f"follow/reference {c / base:5.1f} | inexact {100 * report.fraction_inexact:5.1f}%", flush=True)
    print(f"slowest: {worst[0]:.0f}x real time ({worst[1]}); goal >= 1000x")
    if args.profile:
        rig_name, name = worst[1].split(" ", 1)
        rig = load_rig(ROOT / "config" / f"{'attitude_rig' if rig_name == 'attitude-rig' else 'camera_gimbal'}.toml")
        times, quats = next((t, q) for n, t, q in cases if n == name)
        prof = cProfile.Profile()
        prof.enable()
        Planner.from_config(rig).follow(times, quats)
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(15)
    return 0


if __name__ == "__main__":
    # one BLAS thread for the whole run: reading a log, generating one or the baseline's products on
    # two threads left OpenBLAS's second thread spinning into the next timed plan, which then
    # counted up to twice its CPU time
    with one_blas_thread():
        raise SystemExit(main())
