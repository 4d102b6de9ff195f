"""Bring-up access of the Dynamixel bus driver: the host's line speed changed on an open port, a
broadcast ping that also counts the bytes that were not an intact status packet (two servos with
one id answering at once), writes whose reply may never come (a new ID or Baud Rate) or must not
be waited for (Status Return Level 0), and forgetting a servo that changed. DiscoveryAccess is a
base of controller.dynamixel.DynamixelBus and relies on its port, packet handler, caches and
transfer helpers; ServoInfo (what a ping tells) lives here so both can use it."""
from __future__ import annotations

import time
from dataclasses import dataclass

from dynamixel_sdk import PortHandler
from dynamixel_sdk import robotis_def as D

from controller.dynamixel.control_table import UnknownModel, encode_value, model_by_number
from controller.dynamixel.errors import BusCRCError, BusError, BusTimeout, PortError

__all__ = ["DiscoveryAccess", "ServoInfo", "sdk_supports_baudrate", "model_name", "PING_STATUS_LENGTH"]

PING_STATUS_LENGTH = 14           # a Protocol 2.0 ping's status packet [bytes]


@dataclass(frozen=True)
class ServoInfo:
    """What a ping tells of a servo: its id, model number and name, and firmware version."""

    id: int
    model_number: int
    model_name: str
    firmware: int


def sdk_supports_baudrate(baudrate: int) -> bool:
    """True if dynamixel-sdk's PortHandler can set ``baudrate`` [bit/s] (it refuses 4.5 Mbit/s,
    which X-series servos offer as Baud Rate 7)."""
    return PortHandler("").getCFlagBaud(int(baudrate)) > 0


def model_name(number: int) -> str:
    """The name of model ``number`` ("XM430-W350"), or "unknown model N"."""
    try:
        return model_by_number(number).name
    except UnknownModel:
        return f"unknown model {number}"


class DiscoveryAccess:
    """The bring-up access of DynamixelBus (see the module docstring)."""

    @property
    def port_handler(self) -> PortHandler:
        """The dynamixel-sdk PortHandler of this bus (for Protocol 1.0 on the same port:
        controller.dynamixel.protocol1)."""
        self._check_open()
        return self._port

    @property
    def timeout_ms(self) -> float:
        """Status packet timeout beyond the wire time [ms]."""
        return self._port.timeout_ms

    def set_baudrate(self, baudrate: int) -> None:
        """Change the host's line speed [bit/s] on the open port (dynamixel-sdk reopens it; the
        servos keep their own Baud Rate). ValueError, the speed unchanged, when dynamixel-sdk cannot
        set it (see :func:`sdk_supports_baudrate`) or the port refuses it; PortError when the port
        cannot be reopened at all.
        What was learnt of the servos is forgotten: another speed may reach other servos."""
        self._check_open()
        baudrate = int(baudrate)
        if not sdk_supports_baudrate(baudrate):
            raise ValueError(f"{self.port_name}: dynamixel-sdk cannot set {baudrate} bit/s (its PortHandler "
                             "accepts up to 4000000, and 4500000 is not among its speeds)")
        previous = self.baudrate
        try:
            self._port.setBaudRate(baudrate)          # reopens the device (PortError if it cannot)
        except PortError as exc:
            try:                                      # a speed this adapter refuses: back to the last one
                self._port.setBaudRate(previous)
            except PortError:
                self._open = False
                raise exc from None
            raise ValueError(f"{self.port_name}: the port refused {baudrate} bit/s ({exc.cause}); "
                             f"it is back at {previous}") from None
        self.baudrate = baudrate
        self._info.clear()
        self._forget_plans()

    def forget(self, dxl_id: int) -> None:
        """Forget what was learnt of ``dxl_id`` (its servo changed id, or was unplugged)."""
        self._info.pop(dxl_id, None)
        self._forget_plans()

    def broadcast_ping(self) -> tuple[list[ServoInfo], int]:
        """One Protocol 2.0 broadcast ping: (the servos whose status packet arrived intact, in the
        order they came, an id listed twice if it came twice; the number of other bytes that came,
        such as the garbage of two servos with one id answering at once). Waits the SDK's full
        budget for 252 replies (about 0.8 s at 1 Mbit/s, 4.4 s at 9600), as it must."""
        self._check_open()
        port = self._port
        tx = [0] * 10
        tx[4], tx[5], tx[6], tx[7] = D.BROADCAST_ID, 3, 0, D.INST_PING
        result = self._ph.txPacket(port, tx)
        if result != D.COMM_SUCCESS:
            port.is_using = False
            raise BusError(None, f"broadcast ping: {self._ph.getTxRxResult(result)}")
        n = D.MAX_ID
        port.setPacketTimeoutMillis(PING_STATUS_LENGTH * n * port.tx_time_per_byte + 3.0 * n + 16.0)
        rx = bytearray()
        try:
            while not port.isPacketTimeout():         # the whole budget: replies come in id order
                chunk = port.readPort(4096)           # (PortLost if the device goes away)
                if chunk:
                    rx += bytes(chunk)
                else:
                    time.sleep(0.001)
        finally:
            port.is_using = False
        found: list[ServoInfo] = []
        garbled, k = 0, 0
        while k < len(rx):
            packet = rx[k: k + PING_STATUS_LENGTH]
            if (len(packet) == PING_STATUS_LENGTH and packet[:4] == b"\xff\xff\xfd\x00" and packet[5:8] == b"\x07\x00\x55"
                    and self._ph.updateCRC(0, list(packet), PING_STATUS_LENGTH - 2) == packet[12] | packet[13] << 8):
                number = packet[9] | packet[10] << 8
                info = ServoInfo(packet[4], number, model_name(number), packet[11])
                found.append(info)
                k += PING_STATUS_LENGTH
            else:
                garbled += 1
                k += 1
        for info in found:
            if self._info.get(info.id) != info:
                self._forget_plans()
            self._info[info.id] = info
        return found, garbled

    def write_once(self, dxl_id: int, item: str, value: int) -> bool:
        """Write ``item`` once, with no retry: True when the servo acknowledged it, False when no
        intact reply came (after a write of ID or Baud Rate the reply may be lost as the change
        takes effect: ping under the new settings to know). ServoError if the servo refused it."""
        saved, self.retries = self.retries, 0
        try:
            self.write(dxl_id, item, value)
            return True
        except (BusTimeout, BusCRCError):
            return False
        finally:
            self.retries = saved

    def write_no_reply(self, dxl_id: int, item: str, value: int) -> None:
        """Send a write and expect no status packet (a servo at Status Return Level 0 or 1 does not
        answer writes): read the item back to know it was taken."""
        self._check_id(dxl_id)
        it = self._item(dxl_id, item)
        data = encode_value(it, value)
        self._check_open()
        result = self._ph.writeTxOnly(self._port, dxl_id, it.address, it.size, list(data))
        if result != D.COMM_SUCCESS:
            raise self._comm_error(dxl_id, result, f"write {item} = {value}")
