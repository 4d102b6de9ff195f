"""Fixtures of the planner's tests: the bundled rigs with their planners."""
from __future__ import annotations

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
