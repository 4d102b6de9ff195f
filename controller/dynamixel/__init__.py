"""Dynamixel Protocol 2.0 over dynamixel-sdk: the bus driver, its typed errors and the servos'
control tables. The package's public names; the work is in its modules."""
from controller.dynamixel.bus import DynamixelBus, ServoInfo, ftdi_latency_ms
from controller.dynamixel.control_table import (
    HARDWARE_ERROR_BITS, Item, ModelTable, UnknownItem, UnknownModel, decode_hardware_error, model_by_name,
    model_by_number)
from controller.dynamixel.errors import (
    BusCounters, BusCRCError, BusError, BusTimeout, FTDILatencyWarning, ModelMismatch, PortError, PortLost,
    PortUnavailable, ServoError)
from controller.dynamixel.discovery import sdk_supports_baudrate
from controller.dynamixel.group import FEEDBACK_ITEMS
from controller.dynamixel.packets import stuff, unstuff
from controller.dynamixel.protocol1 import ping1, read1, write1

__all__ = [
    "DynamixelBus", "ServoInfo", "BusCounters", "BusError", "BusTimeout", "BusCRCError",
    "ServoError", "ModelMismatch", "PortError", "PortLost", "PortUnavailable", "FTDILatencyWarning",
    "ftdi_latency_ms", "FEEDBACK_ITEMS",
    "HARDWARE_ERROR_BITS", "stuff", "unstuff", "Item", "ModelTable", "UnknownItem", "UnknownModel",
    "decode_hardware_error", "model_by_name", "model_by_number", "sdk_supports_baudrate", "ping1", "read1", "write1",
]
