"""Seeded randomised test of Planner.move (issue 11, ruckig-style): 21,600 moves on the two
bundled rigs and on 24 generated rigs (yaw-pitch-roll, yaw-roll-pitch, proper Euler z-x-z and
tilted axes a1 ⟂ a2 ⟂ a3 with a random mount, random position ranges and unequal per-joint
velocity, acceleration and jerk limits, singularity margins from 0 to 20°).

Starts and targets (targets made from joint states, so every one is reachable and its exact
solutions are known) are drawn from: anywhere inside the limits, exactly at the lock, within
1e-12..1e-6 rad of it (either side), at a joint's stop, at the +-180° wrap of a joint (and
1e-9 rad either side of it), and the start's own orientation turned by a hair. Where the middle
joint cannot reach the lock (the camera gimbal's roll stops at +-45°), lock draws fall back to
anywhere. About half of all moves start or end at or near the lock.

Every case checks every property of the issue's point 1, on the full trajectory:
- it returns (bounded time) with at most the sample count the memory guard allows;
- it starts exactly on the start, at rest, and ends at rest on the target to 1e-9 rad;
- every limit holds at 1 kHz (controller.planner.joint_trajectory.measure, to round-off);
- it lasts at most 1.25 x + 0.05 s the yardstick, computed here with ruckig: the time-optimal,
  jerk-limited, synchronised rest-to-rest move (3 DoF) to the best end solution among both
  branches and the whole turns of each joint next to the start inside the limits; for targets
  exactly at the lock the free split of the outer and inner joints is searched too (golden
  section on ruckig's duration; the split's cost is unimodal);
- a geodesic plan keeps the singularity margin, and the report names its path and why.
Every case checks all of it on the whole trajectory (the full 1 kHz limit check too: no subset
is needed; about 70 s of CPU here; GIMBAL_MOVE_CASES_SCALE=10 runs 216,000). A failure prints
the rig, the case kinds and the exact input.
The worst duration / yardstick ratio (moves of 0.1 s and more) and the worst use of the bound are
printed (pytest -s).
"""
from __future__ import annotations

import math
import os

import numpy as np
import ruckig

from controller.config import load_rig
from controller.kinematics import Gimbal
from controller.planner import Limits, Planner
from controller.planner.joint_trajectory import measure
from controller.rotation import angle_between, quat_from_rotvec

TWO_PI = 2.0 * math.pi
# GIMBAL_MOVE_CASES_SCALE multiplies the case counts (a longer hunt than the suite's, by hand).
SCALE = float(os.environ.get("GIMBAL_MOVE_CASES_SCALE", "1"))
CASES_PER_BUNDLED_RIG = int(3600 * SCALE)
GENERATED_RIGS = 24
CASES_PER_GENERATED_RIG = int(600 * SCALE)
ROUND_OFF = 1e-9  # relative use of a limit allowed above 1 (the plans are exact to round-off)
KINDS = ("anywhere", "lock", "near_lock", "stop", "wrap", "hair")
WEIGHTS = (0.22, 0.2, 0.22, 0.13, 0.13, 0.1)


# --- rigs --------------------------------------------------------------------------------------


def _unit(v):
    return v / np.linalg.norm(v)


def _generated_rig(rng, kind: str):
    """(name, Planner) of a random rig of `kind` with random limits."""
    if kind == "tilted":
        a1 = _unit(rng.normal(size=3))
        a2 = _unit(np.cross(a1, rng.normal(size=3)))
        a3 = _unit(np.cross(a2, rng.normal(size=3)))
        axes = np.stack((a1, a2, a3))
        mount = quat_from_rotvec(rng.normal(size=3))
    else:
        axes = {"ypr": [[0, 0, 1], [0, 1, 0], [1, 0, 0]], "yrp": [[0, 0, 1], [1, 0, 0], [0, 1, 0]],
                "zxz": [[0, 0, 1], [1, 0, 0], [0, 0, 1]]}[kind]
        mount = None if rng.random() < 0.5 else quat_from_rotvec(rng.normal(scale=0.5, size=3))
    gimbal = Gimbal(axes, mount, names=("outer", "middle", "inner"))
    position = np.empty((3, 2))
    for j in range(3):
        if rng.random() < 0.5:  # multi-turn
            half = rng.uniform(1.2, 6.0) * math.pi
            position[j] = (-half, half)
        else:  # a limited joint, the middle one reaching the lock on most rigs
            centre = -gimbal.alpha if (j == 1 and rng.random() < 0.7) else rng.uniform(-1.0, 1.0)
            width = rng.uniform(1.0, 5.0)
            offset = rng.uniform(-0.4, 0.4) * width
            position[j] = (centre + offset - 0.5 * width, centre + offset + 0.5 * width)
    limits = Limits(position, rng.uniform(2.0, 6.0, 3), rng.uniform(15.0, 60.0, 3), rng.uniform(200.0, 1500.0, 3))
    margin = math.radians(float(rng.choice([0.0, 5.0, 10.0, 20.0])))
    return f"{kind}(axes={np.round(axes, 4).tolist()}, alpha={gimbal.alpha:.4f})", Planner(gimbal, limits, singularity_margin=margin)


def _rigs(project_root):
    rng = np.random.default_rng(20240611)
    rigs = []
    for path in ("config/camera_gimbal.toml", "config/attitude_rig.toml"):
        rigs.append((path, Planner.from_config(load_rig(project_root / path)), CASES_PER_BUNDLED_RIG))
    kinds = ("ypr", "yrp", "zxz", "tilted")
    for k in range(GENERATED_RIGS):
        name, planner = _generated_rig(rng, kinds[k % len(kinds)])
        rigs.append((name, planner, CASES_PER_GENERATED_RIG))
    return rigs


# --- cases -------------------------------------------------------------------------------------


def _locks_in_range(planner):
    """Middle-joint angles of the lock (t2 + alpha a multiple of pi) inside its limits."""
    lo, hi = planner.limits.low[1], planner.limits.high[1]
    alpha = planner.gimbal.alpha
    k = np.arange(math.ceil((lo + alpha) / math.pi), math.floor((hi + alpha) / math.pi) + 1)
    return k * math.pi - alpha


def _draw(rng, planner, kind: str, reference=None) -> np.ndarray:
    """Joint angles (3,) inside the limits, of the given kind."""
    lo, hi = planner.limits.low, planner.limits.high
    wide_lo, wide_hi = np.maximum(lo, -3 * math.pi), np.minimum(hi, 3 * math.pi)
    th = rng.uniform(wide_lo, wide_hi)
    locks = _locks_in_range(planner)
    if kind in ("lock", "near_lock") and locks.size:
        t2 = float(rng.choice(locks))
        if kind == "near_lock":
            t2 += float(rng.choice([-1.0, 1.0])) * 10.0 ** rng.uniform(-12.0, -6.0)
        th[1] = t2
    elif kind == "stop":
        j = int(rng.integers(3))
        th[j] = lo[j] if rng.random() < 0.5 else hi[j]
    elif kind == "wrap":
        for j in range(3):
            if rng.random() < 0.6:
                turns = [x for x in (-math.pi, math.pi, -3 * math.pi, 3 * math.pi) if lo[j] <= x <= hi[j]]
                if turns:
                    th[j] = float(rng.choice(turns)) + float(rng.choice([0.0, 0.0, -1e-9, 1e-9]))
    elif kind == "hair" and reference is not None:
        th = reference + rng.normal(size=3) * 10.0 ** rng.uniform(-12.0, -3.0)
    return np.clip(th, lo, hi)


# --- the yardstick, with ruckig ------------------------------------------------------------------


class Yardstick:
    """Time-optimal jerk-limited synchronised rest-to-rest durations of a rig (ruckig, 3 DoF)."""

    def __init__(self, limits: Limits):
        self.otg = ruckig.Ruckig(3)
        self.traj = ruckig.Trajectory(3)
        self.inp = ruckig.InputParameter(3)
        self.inp.max_velocity = limits.velocity.tolist()
        self.inp.max_acceleration = limits.acceleration.tolist()
        self.inp.max_jerk = limits.jerk.tolist()
        self.limits = limits

    def duration(self, start, end) -> float:
        self.inp.current_position = list(map(float, start))
        self.inp.target_position = list(map(float, end))
        result = self.otg.calculate(self.inp, self.traj)
        assert result in (ruckig.Result.Working, ruckig.Result.Finished), result
        return self.traj.duration

    def best(self, planner, start, target_theta, at_lock: bool) -> float:
        """Shortest straight-move duration from start to any solution of forward(target_theta)."""
        g, lo, hi = planner.gimbal, self.limits.low, self.limits.high
        t1, t2, t3 = target_theta
        branches = [np.array([t1, t2, t3]), np.array([t1 + math.pi, -t2 - 2 * g.alpha, t3 + math.pi])]
        best = math.inf
        lines = set()
        for sol in branches:
            options = []
            for j in range(3):
                base = sol[j] + TWO_PI * round((start[j] - sol[j]) / TWO_PI)
                turns = (base - TWO_PI, base, base + TWO_PI)
                # at the lock the outer and inner joints' turns are filtered after the split moves them
                inside = [x for x in turns if lo[j] - 1e-12 <= x <= hi[j] + 1e-12]
                options.append(list(turns) if at_lock and j != 1 else inside)
            for x1 in options[0]:
                for x2 in options[1]:
                    for x3 in options[2]:
                        end = np.array([x1, x2, x3])
                        if at_lock:
                            # only t1 + s t3 and t2 matter: one search per distinct line
                            s = 1.0 if math.cos(x2 + g.alpha) >= 0.0 else -1.0
                            line = (round(x2, 9), round(x1 + s * x3, 9))
                            if line not in lines:
                                lines.add(line)
                                best = min(best, self._best_split(start, end, g))
                        elif np.all((end >= lo - 1e-12) & (end <= hi + 1e-12)):
                            best = min(best, self.duration(start, np.clip(end, lo, hi)))
        return best

    def _best_split(self, start, end, g) -> float:
        """At the lock only t1 + s t3 is fixed: golden-section search of the shift x of
        (t1 + x, t3 - s x) over the range the limits allow."""
        lo, hi = self.limits.low, self.limits.high
        s = 1.0 if math.cos(end[1] + g.alpha) >= 0.0 else -1.0
        a = max(lo[0] - end[0], end[2] - hi[2] if s > 0 else lo[2] - end[2], -6 * math.pi)
        b = min(hi[0] - end[0], end[2] - lo[2] if s > 0 else hi[2] - end[2], 6 * math.pi)
        if a > b:
            return math.inf  # no split puts both joints inside their limits

        l0, h0, l2, h2 = lo[0], hi[0], lo[2], hi[2]

        def cost(x):
            return self.duration(start, (min(max(end[0] + x, l0), h0), end[1], min(max(end[2] - s * x, l2), h2)))

        r = (math.sqrt(5.0) - 1.0) / 2.0
        c, d = b - r * (b - a), a + r * (b - a)
        fc, fd = cost(c), cost(d)
        for _ in range(32):
            if fc <= fd:
                b, d, fd = d, c, fc
                c = b - r * (b - a)
                fc = cost(c)
            else:
                a, c, fc = c, d, fd
                d = a + r * (b - a)
                fd = cost(d)
        return min(fc, fd)


# --- the test --------------------------------------------------------------------------------


def _check(name, planner, yard, start, target_theta, kinds, stats):
    g, limits = planner.gimbal, planner.limits
    target = g.forward(target_theta)
    case = (f"rig {name}, kinds {kinds}: planner.move(np.array({start.tolist()!r}), np.array({target.tolist()!r})) "
            f"[target from joints {target_theta.tolist()!r}, margin {planner.singularity_margin!r}]")
    try:
        traj, report = planner.move(start, target)
    except Exception as exc:  # the failing input, whatever went wrong
        raise AssertionError(f"{case}: {type(exc).__name__}: {exc}") from exc
    assert traj.t.shape[0] <= stats["max_samples"], f"{case}: {traj.t.shape[0]} samples"
    assert np.all(np.isfinite(traj.theta)) and np.all(np.isfinite(traj.theta_dot)) and np.all(np.isfinite(traj.theta_ddot)), case
    assert np.array_equal(traj.theta[0], start), case
    assert not traj.theta_dot[0].any() and not traj.theta_dot[-1].any(), case
    assert not traj.theta_ddot[0].any() and not traj.theta_ddot[-1].any(), case
    arrival = float(angle_between(g.forward(traj.theta[-1]), target))
    assert arrival <= 1e-9, f"{case}: ends {arrival:.3g} rad off the target"
    usage = measure(traj, limits)  # at 1 kHz
    assert usage.worst() <= 1.0 + ROUND_OFF, f"{case}: limit use at 1 kHz {usage}"
    assert np.all(usage.position_miss == 0.0), f"{case}: outside the position limits {usage.position_miss}"
    at_lock = kinds[1] == "lock" and _locks_in_range(planner).size > 0
    best = yard.best(planner, start, target_theta, at_lock)
    bound = 1.25 * best + 0.05
    assert traj.duration <= bound + 1e-9, f"{case}: {traj.duration:.4f} s > 1.25 x {best:.4f} s + 0.05 s ({report.path}; {report.notes})"
    assert report.path in ("geodesic", "joint-space") and report.notes, case
    if report.path == "geodesic":
        assert report.min_singularity_margin_deg >= math.degrees(planner.singularity_margin) - 1e-6, f"{case}: {report.notes}"
    else:
        assert any(n.startswith("joint-space: ") for n in report.notes), f"{case}: {report.notes}"
    if best >= 0.1 and traj.duration / best > stats["worst_ratio"]:  # (shorter: the 0.05 s dominates)
        stats["worst_ratio"], stats["worst_case"] = traj.duration / best, case
    if traj.duration / bound > stats["worst_bound_use"]:
        stats["worst_bound_use"], stats["worst_bound_case"] = traj.duration / bound, case
    stats["cases"] += 1
    stats["paths"][report.path] += 1
    stats["lock"] += any(k in ("lock", "near_lock") for k in kinds) and _locks_in_range(planner).size > 0


def test_random_moves_keep_every_promise_of_issue_11(project_root):
    rng = np.random.default_rng(11)
    stats = {"cases": 0, "worst_ratio": 0.0, "worst_case": "", "worst_bound_use": 0.0, "worst_bound_case": "",
             "paths": {"geodesic": 0, "joint-space": 0}, "lock": 0}
    for name, planner, count in _rigs(project_root):
        yard = Yardstick(planner.limits)
        span = planner.limits.high - planner.limits.low
        longest = max(yard.duration(planner.limits.low, planner.limits.low + span), 0.0)
        stats["max_samples"] = math.ceil((1.25 * longest + 0.05) * 1000.0) + 2
        for _ in range(count):
            k_start, k_target = rng.choice(KINDS, size=2, p=WEIGHTS)
            start = _draw(rng, planner, k_start)
            target_theta = _draw(rng, planner, k_target, reference=start)
            _check(name, planner, yard, start, target_theta, (str(k_start), str(k_target)), stats)
    print(f"\nrandomised moves: {stats['cases']} cases, {stats['lock']} of them starting or ending at or near the lock; "
          f"paths {stats['paths']}\n"
          f"worst duration / yardstick (yardstick >= 0.1 s): {stats['worst_ratio']:.4f} at {stats['worst_case']}\n"
          f"worst duration / (1.25 x yardstick + 0.05 s): {stats['worst_bound_use']:.4f} at {stats['worst_bound_case']}")
    assert stats["cases"] >= 10_000
    assert stats["paths"]["geodesic"] > 1000 and stats["paths"]["joint-space"] > 1000  # both paths exercised
    assert stats["lock"] > 3000
