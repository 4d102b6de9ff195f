"""Protocol 1.0 on a DynamixelBus's port, as much as bring-up needs: find a servo that speaks it
(ping, model number), read and write one register, so it can be switched to Protocol 2.0.

dynamixel-sdk's Protocol 1.0 handler has no broadcast ping (1.0 has none), so finding servos
means one ping per id; its ``ping`` also reads the Model Number (address 0, 2 bytes). The status
error byte of Protocol 1.0 is a bit field (e-manual): bit 0 input voltage, 1 angle limit, 2
overheating, 3 range, 4 checksum, 5 overload, 6 instruction. An X-series servo in Protocol 1.0
mode keeps its 2.0 control table (addresses below 256) and its Baud Rate encoding.
"""
from __future__ import annotations

from dynamixel_sdk import PacketHandler
from dynamixel_sdk import robotis_def as D

from controller.dynamixel.errors import BusCRCError, BusError, BusTimeout, ServoError

__all__ = ["ping1", "read1", "write1", "ERROR_BITS_1"]

ERROR_BITS_1 = {0: "input voltage", 1: "angle limit", 2: "overheating", 3: "range (value or access refused)",
                4: "checksum", 5: "overload", 6: "instruction"}
_HANDLER = PacketHandler(1.0)


def _check(bus, dxl_id: int, result: int, error: int, what: str) -> None:
    if result == D.COMM_RX_TIMEOUT:
        raise BusTimeout(dxl_id, f"{what} (Protocol 1.0): no status packet within {bus.timeout_ms:g} ms")
    if result == D.COMM_RX_CORRUPT:
        raise BusCRCError(dxl_id, f"{what} (Protocol 1.0): corrupt or incomplete status packet")
    if result != D.COMM_SUCCESS:
        raise BusError(dxl_id, f"{what} (Protocol 1.0): {_HANDLER.getTxRxResult(result)}")
    if error:
        names = [name for bit, name in ERROR_BITS_1.items() if error & (1 << bit)]
        raise ServoError(dxl_id, f"{what} (Protocol 1.0): error {', '.join(names) or error}")


def _id(dxl_id) -> int:
    if isinstance(dxl_id, bool) or not isinstance(dxl_id, int) or not 0 <= dxl_id <= 253:
        raise ValueError(f"Protocol 1.0 servo id must be an integer 0..253, got {dxl_id!r}")
    return dxl_id


def ping1(bus, dxl_id: int) -> int:
    """Model number of the Protocol 1.0 servo at ``dxl_id`` on ``bus`` (a DynamixelBus), one
    attempt; BusTimeout when nobody answers, BusCRCError when the reply is garbled."""
    model, result, error = _HANDLER.ping(bus.port_handler, _id(dxl_id))
    _check(bus, dxl_id, result, error, "ping")
    return int(model)


def read1(bus, dxl_id: int, address: int, size: int) -> int:
    """Unsigned value of ``size`` (1, 2 or 4) bytes at ``address`` of a Protocol 1.0 servo."""
    port = bus.port_handler
    reader = {1: _HANDLER.read1ByteTxRx, 2: _HANDLER.read2ByteTxRx, 4: _HANDLER.read4ByteTxRx}[size]
    value, result, error = reader(port, _id(dxl_id), address)
    _check(bus, dxl_id, result, error, f"read address {address}")
    return int(value)


def write1(bus, dxl_id: int, address: int, size: int, value: int) -> None:
    """Write ``value`` (``size`` 1, 2 or 4 bytes) at ``address`` of a Protocol 1.0 servo;
    ServoError when it refuses, BusTimeout/BusCRCError when no intact reply comes."""
    port = bus.port_handler
    writer = {1: _HANDLER.write1ByteTxRx, 2: _HANDLER.write2ByteTxRx, 4: _HANDLER.write4ByteTxRx}[size]
    result, error = writer(port, _id(dxl_id), address, int(value))
    _check(bus, dxl_id, result, error, f"write address {address} = {value}")
