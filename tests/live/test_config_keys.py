"""The live-control keys of a rig config: control.command_timeout_s and control.retract_pose_deg,
their defaults and their one-line errors naming file and key."""
from __future__ import annotations

import os
import tomllib

import numpy as np
import pytest

from controller.config import ConfigError, load_rig, rig_from_dict

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAMERA = os.path.join(ROOT, "config", "camera_gimbal.toml")


def _with(**control):
    with open(CAMERA, "rb") as f:
        data = tomllib.load(f)
    data["control"].update(control)
    for key, value in list(data["control"].items()):
        if value is None:
            del data["control"][key]
    return rig_from_dict(data, CAMERA)


def test_the_bundled_configs_and_the_defaults():
    cam = load_rig(CAMERA)
    assert cam.command_timeout_s == 0.5
    assert np.degrees(cam.retract_pose) == pytest.approx([0, 0, 90])
    rig = load_rig(os.path.join(ROOT, "config", "attitude_rig.toml"))
    assert rig.retract_pose is None and rig.command_timeout_s == 0.5
    bare = _with(command_timeout_s=None, retract_pose_deg=None)
    assert bare.command_timeout_s == 0.5 and bare.retract_pose is None
    assert _with(command_timeout_s=2).command_timeout_s == 2.0


@pytest.mark.parametrize("control, needle", [
    ({"command_timeout_s": 0}, "control.command_timeout_s: must be in (0, 60] s"),
    ({"command_timeout_s": -1.0}, "control.command_timeout_s"),
    ({"command_timeout_s": "fast"}, "control.command_timeout_s: expected a number"),
    ({"retract_pose_deg": [0, 0]}, "control.retract_pose_deg: expected a list of 3"),
    ({"retract_pose_deg": [0, 60, 0]}, "control.retract_pose_deg: joint 'roll' at 60 deg is outside its limits"),
    ({"retract_pose_deg": [0, 0, "down"]}, "control.retract_pose_deg"),
])
def test_bad_live_keys_are_one_line_errors_naming_the_key(control, needle):
    with pytest.raises(ConfigError) as err:
        _with(**control)
    assert needle in str(err.value) and str(err.value).startswith(CAMERA) and "\n" not in str(err.value)
