"""Bring-up of new servos: find them at any baud rate and protocol (scan), give each the id and
settings its joint needs (setup), record each joint's zero and check its sign (calibrate), and
write the results into the rig config's text (config_text). The `gimbal scan --all`, `setup` and
`calibrate` commands sit on top."""
from controller.bringup.calibrate import ZeroPlan, apply_zero, check_servo_mode, measure_sign, plan_zero, positive_direction
from controller.bringup.config_text import ConfigEditError, LineChange, check_editable, check_writable, edit_joint_keys, write_joint_keys
from controller.bringup.errors import BringupError, BringupFault, BringupRefused
from controller.bringup.scan import BAUD_REGISTER, Duplicate, FoundServo, ScanReport, parse_bauds, parse_ids, scan_bus
from controller.bringup.setup import (JointSettings, Step, choose_servo, position_limit_ticks, settings_for, setup_servo,
                                     unplaced)

__all__ = [
    "scan_bus", "ScanReport", "FoundServo", "Duplicate", "parse_bauds", "parse_ids", "BAUD_REGISTER",
    "choose_servo", "unplaced", "setup_servo", "settings_for", "position_limit_ticks", "JointSettings", "Step",
    "plan_zero", "apply_zero", "check_servo_mode", "measure_sign", "positive_direction", "ZeroPlan",
    "edit_joint_keys", "check_editable", "write_joint_keys", "check_writable", "LineChange", "ConfigEditError",
    "BringupError", "BringupRefused", "BringupFault",
]
