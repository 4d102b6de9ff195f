"""Benchmark: the planned replay (Planner.follow) against the causal baseline (bench/causal_follower.py).

For every log in ../shared/data/logs (each format, read by controller.logs.read_attitude_log, yaw
origin "first" as `gimbal replay` plays it) and the generated hard logs of sim.sensor_logs, on both
rigs: RMS, p99 and max orientation error against the log's own clock on the control grid (capture
gaps left out), of the plan and of the baseline, and the ratios plan / baseline.
Goal (issue 12): RMS and p99 ratios at most 0.7 on every log, never above 1.0. Errors below
FLOOR_DEG count as FLOOR_DEG in the ratios (both followers are then exact for every purpose).
Where the log leaves the rig's reach (a camera gimbal's roll stop) no follower can do better than
the nearest reachable attitude: the line also gives that reach floor's RMS and the RMS ratio of the
error above it ("excess"), which says how much of the difference is the follower's.

Run: .venv/bin/python bench/follow_vs_causal.py [--no-shared] [--no-generated] [--duration S]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from causal_follower import causal_follow, clock_error  # noqa: E402

from controller.config import load_rig  # noqa: E402
from controller.logs import read_attitude_log  # noqa: E402
from controller.planner import Planner  # noqa: E402
from controller.planner.feasibility import inner_limits  # noqa: E402
from controller.planner.projection import project_into_limits  # noqa: E402
from controller.rotation import angle_between  # noqa: E402
from controller.stream import LogTarget  # noqa: E402
from sim.sensor_logs import KINDS, sensor_log  # noqa: E402

SHARED = ROOT.parent / "shared" / "data" / "logs"
RIGS = ("attitude_rig", "camera_gimbal")
# Errors below this count as this in the ratios: a hundredth of a degree is where the log's own
# interpolation (slerp between its samples, against which both are measured, vs the plan's C2
# spline) decides, not the follower; the plan's exactness tolerance is 0.02 deg.
FLOOR_DEG = 0.01


def stats(err):
    return float(np.sqrt(np.mean(err ** 2))), float(np.percentile(err, 99)), float(err.max())


def compare(rig, name, times, quats):
    """One line of the table for the log (times, quats) on `rig`; returns (rms ratio, p99 ratio)."""
    planner = Planner.from_config(rig)
    traj, report = planner.follow(times, quats)
    t, base = causal_follow(rig.gimbal, rig.limits, rig.rate_hz, times, quats, rig.gap_threshold_s)
    plan_theta = traj.sample(t)[0]
    e_plan, gap = clock_error(rig.gimbal, t, plan_theta, times, quats, rig.gap_threshold_s)
    e_base, _ = clock_error(rig.gimbal, t, base, times, quats, rig.gap_threshold_s)
    p, b = stats(e_plan[~gap]), stats(e_base[~gap])
    ratio = [max(x, FLOOR_DEG) / max(y, FLOOR_DEG) for x, y in zip(p, b)]
    target = LogTarget(times - times[0], quats)(t)
    # the floor's joint reference: each joint's mid-range (the projection settles ties by nearness to
    # it; 0 would sit at or past a stop of a joint whose range is off centre)
    middle = np.broadcast_to(0.5 * (rig.limits.low + rig.limits.high), (t.shape[0], 3))
    reach = project_into_limits(rig.gimbal, target, middle, inner_limits(rig.limits))
    floor = np.degrees(angle_between(rig.gimbal.forward(reach), target))[~gap]
    f_rms = stats(floor)[0]
    excess = [stats(np.maximum(e[~gap] - floor, 0.0))[0] for e in (e_plan, e_base)]
    excess_ratio = max(excess[0], FLOOR_DEG) / max(excess[1], FLOOR_DEG)
    late = traj.duration - t[-1]
    print(f"{rig.name:14s} {name:34s} plan rms {p[0]:8.3f} p99 {p[1]:8.3f} max {p[2]:8.3f} | "
          f"causal rms {b[0]:8.3f} p99 {b[1]:8.3f} max {b[2]:8.3f} | ratio rms {ratio[0]:5.2f} p99 {ratio[1]:5.2f} "
          f"max {ratio[2]:5.2f} | reach floor rms {f_rms:7.3f}, excess ratio {excess_ratio:5.2f} | max exact speed {report.max_exact_speed:5.3f} | end {late:+.2f} s", flush=True)
    return ratio[0], ratio[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-shared", action="store_true")
    ap.add_argument("--no-generated", action="store_true")
    ap.add_argument("--duration", type=float, default=60.0, help="length of each generated log [s]")
    ap.add_argument("--seeds", type=int, default=1, help="generated logs per kind")
    args = ap.parse_args()
    print("degrees; errors against the log's own clock on the control grid, gaps left out; "
          f"ratio = plan / causal (errors below {FLOOR_DEG} deg count as {FLOOR_DEG})")
    worst = [0.0, 0.0]
    for rig_name in RIGS:
        rig = load_rig(ROOT / "config" / f"{rig_name}.toml")
        cases = []
        if not args.no_shared:
            for path in sorted(p for p in SHARED.rglob("*") if p.is_file() and p.suffix.lower() != ".md"):
                log = read_attitude_log(path).yaw_origin("first")
                cases.append((path.name, log.t, log.q))
        if not args.no_generated:
            for kind in KINDS:
                for seed in range(args.seeds):
                    g = sensor_log(kind, seed, args.duration)
                    cases.append((f"generated {g.name}", g.t, g.q))
        for name, times, quats in cases:
            r = compare(rig, name, times, quats)
            worst = [max(worst[0], r[0]), max(worst[1], r[1])]
    print(f"worst ratio: rms {worst[0]:.2f}, p99 {worst[1]:.2f} (goal <= 0.7, never above 1.0)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
