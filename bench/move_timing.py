"""Benchmark: Planner.move against TOPP-RA re-timing the same joint path, on both bundled rigs,
with moves at and near the lock on the attitude rig (issue 11, point 3).

For every move: our planning time (Planner.move as users call it, jerk-limited, 1 kHz samples and
the report included; and jerk-unlimited, the problem TOPP-RA solves) and TOPP-RA's (toppra with
its default grid and ParametrizeConstAccel, velocity and acceleration constraints, re-timing the
joint path our jerk-unlimited plan took: spline set-up and compute_trajectory, not its sampling).
Prints per rig the planning time per move (mean and median) of both and the ratio ours/TOPP-RA,
also per kind of move and path taken; the duration ratio ours/TOPP-RA (jerk unlimited; median,
p90) and the worst acceleration overshoot at 1 kHz of each. Times are this process's CPU time
(other work on a shared machine does not count), taken in the same run, interleaved.
Never part of the test run.

    .venv/bin/python bench/move_timing.py [moves per rig, default 200]
"""
import sys
import time

import numpy as np
import toppra
import toppra.algorithm as algo
import toppra.constraint as constraint

from controller.config import load_rig
from controller.planner import Planner
from controller.planner.joint_trajectory import measure
from controller.planner.threads import one_blas_thread

toppra.setup_logging("CRITICAL")
MOVES = int(sys.argv[1]) if len(sys.argv) > 1 else 200


def cases(rig, rng, n):
    """(start, target, kind) moves: random, and on a rig whose middle joint reaches the lock, a
    third from the lock exactly, a third to within 1e-12..1e-6 rad of it."""
    g, lim = rig.gimbal, rig.limits
    lo, hi = np.maximum(lim.low, -np.pi), np.minimum(lim.high, np.pi)
    locks = [k * np.pi - g.alpha for k in (0, 1, -1) if lim.low[1] <= k * np.pi - g.alpha <= lim.high[1]]
    lock = locks[0] if locks else None  # the middle joint's angle at the lock (t2 + alpha = k pi)
    out = []
    for i in range(n):
        start, end = rng.uniform(lo, hi), rng.uniform(lo, hi)
        kind = "random"
        if lock is not None and i % 3 == 1:
            start[1], kind = lock, "from the lock"
        elif lock is not None and i % 3 == 2:
            end[1], kind = lock + rng.choice([-1, 1]) * 10 ** rng.uniform(-12, -6), "to near the lock"
        out.append((start, g.forward(end), kind))
    return out


def toppra_retime(theta, lim):
    """TOPP-RA on the joint path theta (N, 3) (100 waypoints evenly spaced in joint arc length);
    returns (trajectory or None, seconds spent)."""
    arc = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(theta, axis=0), axis=1))))
    keep = np.concatenate(([True], np.diff(arc) > 1e-12))
    arc, th = arc[keep], theta[keep]
    if arc[-1] <= 1e-9:
        return None, 0.0
    su = np.linspace(0, arc[-1], 100)
    way = np.stack([np.interp(su, arc, th[:, j]) for j in range(3)], axis=1)
    t0 = time.process_time()
    path = toppra.SplineInterpolator(np.linspace(0, 1, way.shape[0]), way)
    vc = constraint.JointVelocityConstraint(np.stack((-lim.velocity, lim.velocity), axis=1))
    ac = constraint.JointAccelerationConstraint(np.stack((-lim.acceleration, lim.acceleration), axis=1))
    jt = algo.TOPPRA([vc, ac], path, parametrizer="ParametrizeConstAccel").compute_trajectory()
    return jt, time.process_time() - t0


def run(config):
    rig = load_rig(config)
    planner = Planner.from_config(rig)
    lim = rig.limits.with_jerk(np.inf)
    moves = cases(rig, np.random.default_rng(0), MOVES)
    for start, target, _ in moves[:5]:  # warm up imports and caches
        planner.move(start, target)
    t_ours, t_free, t_topp, ratios, ours_acc, topp_acc, paths = [], [], [], [], [], [], {}
    by_kind = {}  # kind -> ([ours], [TOPP-RA]) planning times
    for start, target, kind in moves:
        t0 = time.process_time()
        _, report = planner.move(start, target)
        t_ours.append(time.process_time() - t0)
        paths[report.path] = paths.get(report.path, 0) + 1
        t0 = time.process_time()
        free, _ = planner.move(start, target, jerk_limited=False)
        t_free.append(time.process_time() - t0)
        ours_acc.append(measure(free, lim).acceleration.max())
        jt, dt = toppra_retime(free.theta, lim)
        if jt is None:
            continue
        t_topp.append(dt)
        by_kind.setdefault(f"{kind}, {report.path}", ([], []))
        by_kind[f"{kind}, {report.path}"][0].append(t_ours[-1])
        by_kind[f"{kind}, {report.path}"][1].append(dt)
        ratios.append(free.duration / jt.duration)
        topp_acc.append(np.max(np.abs(jt(np.arange(0, jt.duration, 1e-3), 2)) / lim.acceleration))
    r = np.array(ratios)
    ms = lambda x: f"{1e3 * np.mean(x):.2f} ms (median {1e3 * np.median(x):.2f})"  # noqa: E731
    kinds = sorted({k for _, _, k in moves})
    print(f"{rig.name}: {len(moves)} moves ({', '.join(kinds)}), paths {paths}; {len(r)} re-timed by TOPP-RA")
    print(f"  planning time per move: ours {ms(t_ours)}, TOPP-RA {ms(t_topp)}, "
          f"ratio ours/TOPP-RA {np.mean(t_ours) / np.mean(t_topp):.2f} (median {np.median(t_ours) / np.median(t_topp):.2f}; goal <= 1)")
    print(f"  jerk-unlimited (the problem TOPP-RA solves): ours {ms(t_free)}, ratio {np.mean(t_free) / np.mean(t_topp):.2f}")
    print(f"  duration ratio ours/TOPP-RA (jerk unlimited): median {np.median(r):.4f}  p90 {np.percentile(r, 90):.4f}  "
          f"(goal: median <= 1.02)")
    for kind, (ours, topp) in sorted(by_kind.items()):
        print(f"    {kind} ({len(ours)}): ours {1e3 * np.mean(ours):.2f} ms, TOPP-RA {1e3 * np.mean(topp):.2f} ms, "
              f"ratio {np.mean(ours) / np.mean(topp):.2f}")
    print(f"  worst acceleration overshoot at 1 kHz: ours {100 * (max(ours_acc) - 1):+.3f}%  TOPP-RA {100 * (max(topp_acc) - 1):+.3f}%")


if __name__ == "__main__":
    # one BLAS thread for the whole run, TOPP-RA and the measures included (Planner.move takes one
    # itself): OpenBLAS's second thread, left spinning after a product outside, counted into the
    # next timed call, whichever planner it was
    with one_blas_thread():
        for config in ("config/camera_gimbal.toml", "config/attitude_rig.toml"):
            run(config)
