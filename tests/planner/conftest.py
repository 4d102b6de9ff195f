"""Fixtures of the planner's tests: the bundled rigs with their planners, the causal baseline, and a
plan's figures against it."""
from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from controller.config import load_rig
from controller.planner import Planner


@pytest.fixture(scope="session")
def rigs(project_root):
    """{"attitude_rig" | "camera_gimbal": (RigConfig, Planner)} of the bundled configs."""
    out = {}
    for name in ("attitude_rig", "camera_gimbal"):
        rig = load_rig(project_root / f"config/{name}.toml")
        out[name] = (rig, Planner.from_config(rig))
    return out


@pytest.fixture(scope="session")
def causal(project_root):
    """bench/causal_follower.py, the causal baseline a followed log is measured against (issue 12)."""
    spec = importlib.util.spec_from_file_location("causal_follower", project_root / "bench" / "causal_follower.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def plan_vs_causal(causal):
    """figures(rig, planner, times, quats) -> (plan (rms, p99), baseline (rms, p99) [deg], trajectory,
    report): planner.follow's plan of the log and the causal baseline's, each against the log's own
    clock on the control grid, capture gaps left out (as bench/follow_vs_causal.py measures them)."""
    def figures(rig, planner, times, quats):
        traj, report = planner.follow(times, quats)
        t, base = causal.causal_follow(rig.gimbal, rig.limits, rig.rate_hz, times, quats, rig.gap_threshold_s)
        out = []
        for theta in (traj.sample(t)[0], base):
            err, gap = causal.clock_error(rig.gimbal, t, theta, times, quats, rig.gap_threshold_s)
            out.append((float(np.sqrt(np.mean(err[~gap] ** 2))), float(np.percentile(err[~gap], 99))))
        return out[0], out[1], traj, report
    return figures
