"""A controller for servo-driven 3-axis gimbals: target orientations planned into quaternion
trajectories and singularity-avoiding joint angles, streamed to Dynamixel servos (DESIGN.md).

The main public names are importable from here and load their modules on first use, so
`import controller` stays light (no MuJoCo, matplotlib, pymavlink or rosbags):

    from controller import load_rig, Planner, Rig
"""

__all__ = ["Gimbal", "load_rig", "RigConfig", "Planner", "Limits", "JointTrajectory", "PlanReport", "Rig",
           "DynamixelBus", "read_attitude_log", "AttitudeLog", "Streamer", "RigController"]

# name -> module that defines it
_LAZY = {
    "Gimbal": "controller.kinematics",
    "load_rig": "controller.config",
    "RigConfig": "controller.config",
    "Planner": "controller.planner",
    "Limits": "controller.planner",
    "JointTrajectory": "controller.planner",
    "PlanReport": "controller.planner",
    "Rig": "controller.rig",
    "DynamixelBus": "controller.dynamixel",
    "read_attitude_log": "controller.logs",
    "AttitudeLog": "controller.logs",
    "Streamer": "controller.stream",
    "RigController": "controller.live",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'controller' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
