"""The JSON schemas of an MCAP recording's channels: Foxglove's own foxglove.FrameTransform (so
Foxglove's 3D panel draws the rig's frames with no set-up) and the project's gimbal.* messages.

Foxglove knows a built-in type by its schema name with the "jsonschema" schema encoding and
"json" messages; the field names and types of foxglove.FrameTransform below are Foxglove's
published ones (timestamp {sec, nsec}, parent_frame_id, child_frame_id, translation {x, y, z}
[m], rotation {x, y, z, w}). Numbers that may be missing (no feedback, no boresight) are
``null`` in the gimbal.* messages, never NaN (JSON has none).
"""
from __future__ import annotations

import json

__all__ = ["FRAME_TRANSFORM", "JOINT_STATES", "TRACKING", "RUN_FIGURES", "schema_bytes", "stamp"]

_NUMBER_OR_NULL = {"type": ["number", "null"]}
_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
         "required": ["sec", "nsec"]}
_VECTOR3 = {"type": "object", "title": "foxglove.Vector3",
            "properties": {k: {"type": "number"} for k in "xyz"}, "required": list("xyz")}
_QUATERNION = {"type": "object", "title": "foxglove.Quaternion",
               "properties": {k: {"type": "number"} for k in "xyzw"}, "required": list("xyzw")}


def _array(items) -> dict:
    return {"type": "array", "items": items}


FRAME_TRANSFORM = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
                   "translation": _VECTOR3, "rotation": _QUATERNION},
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}

JOINT_STATES = {
    "title": "gimbal.JointStates",
    "description": "Every joint at one tick, outer first: the goal sent and the servos' feedback "
                   "(angles in rad, velocity in rad/s, current in mA, the Hardware Error Status byte)",
    "type": "object",
    "properties": {"timestamp": _TIME, "name": _array({"type": "string"}),
                   "commanded_position_rad": _array(_NUMBER_OR_NULL), "position_rad": _array(_NUMBER_OR_NULL),
                   "velocity_rad_s": _array(_NUMBER_OR_NULL), "current_ma": _array(_NUMBER_OR_NULL),
                   "hardware_error": _array({"type": "integer", "minimum": 0, "maximum": 255})},
    "required": ["timestamp", "name", "commanded_position_rad", "position_rad", "velocity_rad_s", "current_ma",
                 "hardware_error"],
}

TRACKING = {
    "title": "gimbal.Tracking",
    "description": "How well the payload follows its target at one tick: phase of the run, the departure the "
                   "plan announced there (empty: follow), whether the tick was late, attitude and pointing "
                   "error and singularity margin in degrees",
    "type": "object",
    "properties": {"timestamp": _TIME, "phase": {"type": "string"}, "departure": {"type": "string"},
                   "late": {"type": "boolean"}, "error_deg": _NUMBER_OR_NULL,
                   "pointing_error_deg": _NUMBER_OR_NULL, "margin_deg": _NUMBER_OR_NULL},
    "required": ["timestamp", "phase", "departure", "late", "error_deg", "pointing_error_deg", "margin_deg"],
}

RUN_FIGURES = {
    "title": "gimbal.RunFigures",
    "description": "The run's figures, as `gimbal --json` prints them (controller.figures.summary)",
    "type": "object",
}


def schema_bytes(schema: dict) -> bytes:
    """The schema as MCAP schema data (UTF-8 JSON text)."""
    return json.dumps(schema, sort_keys=True).encode()


def stamp(t_ns: int) -> dict:
    """A Foxglove time {sec, nsec} for `t_ns` >= 0 nanoseconds."""
    return {"sec": int(t_ns // 1_000_000_000), "nsec": int(t_ns % 1_000_000_000)}
