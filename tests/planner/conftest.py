"""Fixtures of the planner's tests: the bundled rigs with their planners, and the causal baseline."""
from __future__ import annotations

import importlib.util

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
