"""Benchmark: planning time per online re-plan (controller.planner.online) against a bare ruckig
3-DoF `calculate` from the same states, on both bundled rigs.

Cases per rig (seeded): random commanded states (at rest, and moving: sampled from a running
plan, so they are states the controller really commands) to random orientations; states at the
lock and within 1e-9 rad of it, and targets there; states moving into a stop with targets beyond
it (and, on the camera gimbal, targets outside the limits, which are clamped); rate targets,
at the lock too. The baseline fills a ruckig InputParameter from the same state and calculates
to the target's nearest joint solution (found outside the timing).

Times are the thread's CPU time (time.thread_time_ns), so a shared machine's preemption does not
count as planning. Each case is timed --repeat times in a row and its fastest run kept (the
planning work itself; on a busy shared machine the slower runs measure the neighbours), for the
planner and the baseline alike; the single first run's p50/p99 and the wall clock's are printed
beside. Goal: p99 <= 1 ms and p99 <= 100 x ruckig's p50 in the same run. Never part of the tests.

    python bench/online_planning.py [--cases N] [--repeat R] [--seed S]
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import ruckig

from controller.config import load_rig
from controller.planner import Planner
from controller.planner.online import JointState

ROOT = Path(__file__).resolve().parents[1]
RIGS = ("config/camera_gimbal.toml", "config/attitude_rig.toml")
KINDS = ("rest", "moving", "lock state", "lock target", "beyond a stop", "rate", "rate at lock")


def feasible_state(rng, rig, online, lo, hi):
    """A state the controller really commands: a random plan from rest, sampled mid-way."""
    g = rig.gimbal
    start = JointState(rng.uniform(lo, hi), np.zeros(3), np.zeros(3))
    plan = online.to_orientation(start, g.forward(rng.uniform(lo, hi)))
    return JointState(*plan.sample(rng.uniform(0.0, plan.duration)))


def lock_angle(rng, rig):
    g, lim = rig.gimbal, rig.limits
    x = -g.alpha + rng.choice([0.0, math.pi, -math.pi]) + rng.choice([0.0, 1e-12, -1e-9, 1e-9])
    return float(np.clip(x, lim.low[1], lim.high[1]))


def make_cases(rng, rig, online, n):
    """(kind, state, target quaternion or None, omega or None) per case."""
    g, lim = rig.gimbal, rig.limits
    lo, hi = np.maximum(lim.low, -2 * np.pi), np.minimum(lim.high, 2 * np.pi)
    cases = []
    for i in range(n):
        kind = KINDS[i % len(KINDS)]
        state = feasible_state(rng, rig, online, lo, hi) if kind != "rest" else JointState(rng.uniform(lo, hi), np.zeros(3), np.zeros(3))
        target = g.forward(rng.uniform(lo, hi))
        omega = None
        if kind == "lock state":
            th = state.theta.copy()
            th[1] = lock_angle(rng, rig)
            state = JointState(th, state.theta_dot, state.theta_ddot)
        elif kind == "lock target":
            th = rng.uniform(lo, hi)
            th[1] = lock_angle(rng, rig)
            target = g.forward(th)
        elif kind == "beyond a stop":
            # Heading into the stop of the joint with the least room, the target's turn past it.
            j = int(np.argmin(lim.high - lim.low))
            th, v = state.theta.copy(), state.theta_dot.copy()
            th[j] = lim.high[j] - rng.uniform(0.0, 0.4)
            v[j] = rng.uniform(0.2, 0.6) * lim.velocity[j]
            state = JointState(th, v, np.zeros(3))
            goal = th.copy()
            goal[j] = th[j] + rng.uniform(0.5, 1.5)  # beyond the stop: clamped, or the other way round
            target = g.forward(goal) if lim.high[j] - lim.low[j] < 2 * np.pi else g.forward(goal - [0, 0, 0])
            if lim.high[j] - lim.low[j] >= 2 * np.pi:
                target = rng.normal(size=4)
                target /= np.linalg.norm(target)
        elif kind in ("rate", "rate at lock"):
            target = None
            omega = rng.normal(size=3) * rng.choice([0.3, 1.0, 4.0])
            if kind == "rate at lock":
                th = state.theta.copy()
                th[1] = lock_angle(rng, rig)
                state = JointState(th, state.theta_dot, state.theta_ddot)
        cases.append((kind, state, target, omega))
    return cases


def baseline_inputs(rig, cases):
    """The joint target of each case for the bare ruckig call: the nearest joint solution of the
    target (its clamp when outside the limits), or for a rate, the state 0.1 s ahead."""
    online = Planner.from_config(rig).online()
    out = []
    for kind, state, target, omega in cases:
        if target is not None:
            _, theta, _ = online.clamp(target, state.theta)
        else:
            theta = np.clip(state.theta + 0.1 * np.clip(state.theta_dot, -1, 1), rig.limits.low, rig.limits.high)
        out.append(theta.tolist())
    return out


def timed(call, repeat):
    """(fastest CPU time, first CPU time, first wall time) of `repeat` calls, in us."""
    best = first = wall = None
    for r in range(repeat):
        w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        call()
        c1, w1 = time.thread_time_ns(), time.perf_counter_ns()
        if r == 0:
            first, wall, best = c1 - c0, w1 - w0, c1 - c0
        best = min(best, c1 - c0)
    return best / 1e3, first / 1e3, wall / 1e3


def time_ruckig(rig, cases, goals, repeat):
    """The baseline: fill a ruckig InputParameter from the case's state (lists) and calculate
    to its joint goal."""
    lim = rig.limits
    calc, traj = ruckig.Ruckig(3), ruckig.Trajectory(3)
    inp = ruckig.InputParameter(3)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (x.tolist() for x in (lim.velocity, lim.acceleration, lim.jerk))
    inp.target_velocity = [0.0, 0.0, 0.0]
    inp.target_acceleration = [0.0, 0.0, 0.0]
    out = []
    for (kind, state, _, _), goal in zip(cases, goals):
        p, v, a = state.theta.tolist(), state.theta_dot.tolist(), state.theta_ddot.tolist()

        def call():
            inp.current_position, inp.current_velocity, inp.current_acceleration = p, v, a
            inp.target_position = goal
            calc.calculate(inp, traj)
        out.append(timed(call, repeat))
    return np.array(out).T


def time_online(online, cases, repeat):
    out = []
    for kind, state, target, omega in cases:
        if target is None:
            out.append(timed(lambda: online.to_rate(state, omega), repeat))
        else:
            out.append(timed(lambda: online.to_orientation(state, target), repeat))
    return np.array(out).T


def time_retarget(rig, cases, n=300):
    """Planner.retarget (the online plan sampled at 1 kHz, with its PlanReport) on the first n
    orientation cases it accepts (it refuses targets outside the limits and states that cannot
    stop in time); CPU time per call, us."""
    planner = Planner.from_config(rig)
    out = []
    for kind, state, target, omega in cases:
        if target is None:
            continue
        c0 = time.thread_time_ns()
        try:
            planner.retarget(state, target)
        except ValueError:
            continue
        out.append((time.thread_time_ns() - c0) / 1e3)
        if len(out) == n:
            break
    return np.array(out)


def pct(x, q):
    return float(np.percentile(x, q))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=3000, help="re-plans per rig (default 3000)")
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per case, the fastest kept (default 5)")
    parser.add_argument("--seed", type=int, default=10)
    args = parser.parse_args(argv)
    for path in RIGS:
        rig = load_rig(ROOT / path)
        online = Planner.from_config(rig).online()
        rng = np.random.default_rng(args.seed)
        cases = make_cases(rng, rig, online, args.cases)
        goals = baseline_inputs(rig, cases)
        time_online(online, cases[:200], 1)  # warm up both
        time_ruckig(rig, cases[:200], goals[:200], 1)
        r_cpu, r_first, r_wall = time_ruckig(rig, cases, goals, args.repeat)
        o_cpu, o_first, o_wall = time_online(online, cases, args.repeat)
        print(f"{rig.name}: {len(cases)} re-plans, fastest of {args.repeat} runs each (CPU time)")
        print(f"  bare ruckig calculate   p50 {pct(r_cpu, 50):7.1f} us  p99 {pct(r_cpu, 99):7.1f} us   "
              f"(single run p50 {pct(r_first, 50):.1f} p99 {pct(r_first, 99):.1f} us; wall p50 {pct(r_wall, 50):.1f} p99 {pct(r_wall, 99):.1f} us)")
        print(f"  online re-plan          p50 {pct(o_cpu, 50):7.1f} us  p99 {pct(o_cpu, 99):7.1f} us   "
              f"(single run p50 {pct(o_first, 50):.1f} p99 {pct(o_first, 99):.1f} us; wall p50 {pct(o_wall, 50):.1f} p99 {pct(o_wall, 99):.1f} us)")
        kinds = np.array([c[0] for c in cases])
        for kind in KINDS:
            sel = o_cpu[kinds == kind]
            print(f"    {kind:14s} p50 {pct(sel, 50):7.1f} us  p99 {pct(sel, 99):7.1f} us  max {sel.max():7.1f} us")
        ratio = pct(o_cpu, 99) / pct(r_cpu, 50)
        print(f"  ratio online p99 / ruckig p50 = {ratio:.1f}  (goal <= 100)   "
              f"online p99 = {pct(o_cpu, 99) / 1e3:.3f} ms  (goal <= 1 ms)")
        print(f"  ratio online p50 / ruckig p50 = {pct(o_cpu, 50) / pct(r_cpu, 50):.1f};  single runs: "
              f"online p99 / ruckig p50 = {pct(o_first, 99) / pct(r_first, 50):.1f}, online p99 = {pct(o_first, 99) / 1e3:.3f} ms")
        rt = time_retarget(rig, cases)
        print(f"  Planner.retarget (plan + 1 kHz JointTrajectory + PlanReport, {rt.size} calls): "
              f"p50 {pct(rt, 50) / 1e3:.2f} ms  p99 {pct(rt, 99) / 1e3:.2f} ms")


if __name__ == "__main__":
    main()
