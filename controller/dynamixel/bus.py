"""Dynamixel Protocol 2.0 bus driver over ROBOTIS' dynamixel-sdk.

``DynamixelBus(port, baudrate)`` reads and writes control-table items by name, with each servo's
model table (dynamixel-sdk's model files, see controller.dynamixel.control_table), and adds what the SDK
leaves out:

- every status packet's error byte and Alert bit is checked, also in group reads (the SDK's
  GroupSyncRead drops them); an Alert is decoded from Hardware Error Status;
- failures are typed (BusTimeout, BusCRCError, ServoError, ModelMismatch), name the servo id and
  cause, are retried a bounded number of times and counted in ``counters``;
- the SDK sends packets unstuffed (its addStuffing result is discarded), so a packet whose
  parameters hold FF FF FD is framed and stuffed here instead;
- Fast Sync Read falls back to plain Sync Read for servos whose firmware lacks it, or when the
  fast reply fails;
- the SDK's packet timeout (2 x 16 ms LATENCY_TIMER + 2 ms) is replaced by ``timeout_ms``; a
  warning says how to fix an FTDI adapter still at its 16 ms latency timer.

Values are raw register values (signed where the register is); ``bus.model(id)`` converts units.

The errors and counters are in controller.dynamixel.errors, byte stuffing in
controller.dynamixel.packets, the group reads/writes in controller.dynamixel.group, the bring-up
access (line speed, broadcast ping, identity changes) in controller.dynamixel.discovery and the
model control tables in controller.dynamixel.control_table; the package names the public ones.
"""
from __future__ import annotations

import os
import warnings
from contextlib import contextmanager
from typing import Iterable, Iterator, Sequence

from dynamixel_sdk import GroupSyncRead, GroupSyncWrite, PacketHandler
from dynamixel_sdk import robotis_def as D

from controller.dynamixel.errors import (
    ALERT_BIT, ERROR_NAMES, BusCounters, BusCRCError, BusError, BusTimeout, FTDILatencyWarning, ModelMismatch,
    PortError, ServoError)
from controller.dynamixel.discovery import DiscoveryAccess, ServoInfo
from controller.dynamixel.group import FeedbackBlock, GroupAccess
from controller.dynamixel.port import GuardedPortHandler
from controller.dynamixel.packets import needs_stuffing, stuff
from controller.dynamixel.control_table import (
    Item, ModelTable, UnknownModel, decode_hardware_error, decode_value,
    encode_value, model_by_name, model_by_number)

__all__ = ["DynamixelBus", "ServoInfo", "ftdi_latency_ms", "OPERATING_MODES", "HARDWARE_ADVICE"]

OPERATING_MODES = {"position": 3, "extended_position": 4}
# What to do about each Hardware Error Status bit before the reboot that clears it (e-manual).
HARDWARE_ADVICE = {
    "input_voltage": "bring the supply inside the servo's Min/Max Voltage Limit",
    "overheating": "let it cool below its Temperature Limit",
    "encoder": "check the encoder (a persisting error needs service)",
    "electrical_shock": "check the power wiring",
    "overload": "free the joint of the load beyond its output",
}
DRIVE_REVERSE, DRIVE_TIME_BASED = 0x01, 0x04
SYSFS_USB_SERIAL = "/sys/bus/usb-serial/devices"


def ftdi_latency_ms(port: str, sysfs_root: str = SYSFS_USB_SERIAL) -> int | None:
    """The FTDI latency timer [ms] of the USB serial device behind ``port``, None if it has none."""
    name = os.path.basename(os.path.realpath(port))
    path = os.path.join(sysfs_root, name, "latency_timer")
    try:
        with open(path, encoding="ascii") as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return None


class DynamixelBus(GroupAccess, DiscoveryAccess):
    """A Protocol 2.0 bus on ``port`` (device path) at ``baudrate`` [bit/s].

    ``timeout_ms``: wait for a status packet beyond its wire time; ``retries``: extra attempts of
    a failed transfer before it raises. Ids are learnt (model, firmware) by ping on first use, or
    declared with :meth:`expect_model`.
    """

    def __init__(self, port: str, baudrate: int = 1_000_000, *, timeout_ms: float = 20.0,
                 retries: int = 2, warn_latency: bool = True) -> None:
        if not isinstance(port, str) or not port:
            raise ValueError(f"DynamixelBus: port must be a device path, got {port!r}")
        if not (isinstance(retries, int) and retries >= 0):
            raise ValueError(f"DynamixelBus: retries must be an integer >= 0, got {retries!r}")
        if not timeout_ms > 0:
            raise ValueError(f"DynamixelBus: timeout_ms must be > 0, got {timeout_ms!r}")
        self.port_name = port
        self.retries = retries
        self.counters = BusCounters()
        self._port = GuardedPortHandler(port)
        self._port.timeout_ms = float(timeout_ms)
        self._ph = PacketHandler(2.0)
        if self._port.getCFlagBaud(int(baudrate)) <= 0:
            raise ValueError(f"DynamixelBus: baud rate {baudrate!r} is not one dynamixel-sdk supports")
        self._port.baudrate = int(baudrate)
        self._port.openPort()             # PortUnavailable (naming the port and the reason) if it fails
        self.baudrate = int(baudrate)
        self._open = True
        self._info: dict[int, ServoInfo] = {}
        self._writers: dict[tuple[int, int], tuple[GroupSyncWrite, tuple[int, ...]]] = {}
        self._readers: dict[tuple[int, int, tuple[int, ...]], GroupSyncRead] = {}
        self._feedback: dict[int, FeedbackBlock] = {}
        self._plans: dict[tuple, object] = {}
        self._fast_split: dict[tuple[int, ...], tuple[tuple[int, ...], tuple[int, ...]]] = {}
        self._reading_hardware: set[int] = set()    # ids whose Hardware Error Status is being read for an Alert
        if warn_latency:
            latency = ftdi_latency_ms(port)
            if latency is not None and latency >= 16:
                name = os.path.basename(os.path.realpath(port))
                warnings.warn(
                    f"{port}: FTDI latency timer is {latency} ms, which caps the loop near 30 Hz; "
                    f"fix: echo 1 | sudo tee {SYSFS_USB_SERIAL}/{name}/latency_timer",
                    FTDILatencyWarning, stacklevel=2)

    # ---- life cycle ---------------------------------------------------------------------------
    def close(self) -> None:
        """Close the port (quietly if it was lost; safe to call more than once)."""
        if self._open:
            self._open = False
            self._port.closePort()

    @property
    def lost(self) -> PortError | None:
        """The PortLost that ended this bus (the device went away), None while the port works."""
        return self._port.lost

    def __enter__(self) -> "DynamixelBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check_open(self) -> None:
        if not self._open:
            raise BusError(None, f"{self.port_name} is closed")
        self._port.raise_if_lost()

    # ---- identification -----------------------------------------------------------------------
    def ping(self, dxl_id: int) -> ServoInfo:
        """Model and firmware of the servo at ``dxl_id``; BusTimeout if nobody answers."""
        self._check_id(dxl_id)

        def attempt():
            tx = [0] * 10          # header, id, length 3, Ping; the SDK adds header and CRC
            tx[4], tx[5], tx[6], tx[7] = dxl_id, 3, 0, D.INST_PING
            rx, result, error = self._ph.txRxPacket(self._port, tx)
            if result == D.COMM_SUCCESS and len(rx) < 14:
                result = D.COMM_RX_CORRUPT
            return result, error, rx

        rx = self._transfer(dxl_id, "ping", attempt, check_alert=False)
        number, firmware = rx[9] | (rx[10] << 8), rx[11]
        try:
            name = model_by_number(number).name
        except UnknownModel:
            name = f"unknown model {number}"
        info = ServoInfo(dxl_id, number, name, firmware)
        if self._info.get(dxl_id) != info:
            self._forget_plans()
        self._info[dxl_id] = info
        return info

    def scan(self, ids: Iterable[int] = range(0, 253)) -> list[ServoInfo]:
        """Every servo answering among ``ids``: one broadcast ping for a wide range, else one
        ping per id. Absent ids are not failures."""
        ids = sorted(set(int(i) for i in ids))
        for i in ids:
            self._check_id(i)
        found: list[ServoInfo] = []
        if len(ids) > 16:
            self._check_open()
            data, result = self._ph.broadcastPing(self._port)
            if result not in (D.COMM_SUCCESS, D.COMM_RX_TIMEOUT, D.COMM_RX_CORRUPT):
                raise BusError(None, f"broadcast ping failed: {self._ph.getTxRxResult(result)}")
            for i in ids:
                if i in data:
                    number, fw = data[i]
                    try:
                        name = model_by_number(number).name
                    except UnknownModel:
                        name = f"unknown model {number}"
                    if self._info.get(i) != ServoInfo(i, number, name, fw):
                        self._forget_plans()
                    self._info[i] = ServoInfo(i, number, name, fw)
                    found.append(self._info[i])
            return found
        saved, self.retries = self.retries, 0
        try:
            for i in ids:
                before = (self.counters.timeouts, self.counters.crc_errors)
                try:
                    found.append(self.ping(i))
                except (BusTimeout, BusCRCError):
                    # an absent id is what a scan looks for, not a bus failure
                    self.counters.timeouts, self.counters.crc_errors = before
        finally:
            self.retries = saved
        return found

    def _forget_plans(self) -> None:
        """A servo's identity changed: cached item/firmware plans no longer hold."""
        self._plans.clear()
        self._fast_split.clear()

    def expect_model(self, dxl_id: int, model_name: str) -> ServoInfo:
        """Ping ``dxl_id``; ModelMismatch unless it is ``model_name`` (e.g. "XM430-W350")."""
        wanted = model_by_name(model_name)
        info = self.ping(dxl_id)
        if info.model_number != wanted.number:
            raise ModelMismatch(dxl_id, f"expected {wanted.name} (model {wanted.number}), "
                                        f"found {info.model_name} (model {info.model_number})")
        return info

    def info(self, dxl_id: int) -> ServoInfo:
        """Cached identification of ``dxl_id`` (pinged on first use)."""
        if dxl_id not in self._info:
            self.ping(dxl_id)
        return self._info[dxl_id]

    def model(self, dxl_id: int) -> ModelTable:
        """Control table and unit conversions of the servo at ``dxl_id``."""
        info = self.info(dxl_id)
        try:
            return model_by_number(info.model_number)
        except UnknownModel as exc:
            raise ModelMismatch(dxl_id, str(exc)) from None

    def _item(self, dxl_id: int, name: str) -> Item:
        return self.model(dxl_id).item(name)

    def _common_item(self, ids: Sequence[int], name: str) -> Item:
        items = {self._item(i, name) for i in ids}
        if len({(it.address, it.size) for it in items}) != 1:
            raise ValueError(f"{name!r} sits at different addresses on servos {list(ids)}; "
                             "use one read per servo")
        return next(iter(items))

    @staticmethod
    def _check_id(dxl_id) -> None:
        if isinstance(dxl_id, bool) or not isinstance(dxl_id, int) or not 0 <= dxl_id <= 252:
            raise ValueError(f"servo id must be an integer 0..252, got {dxl_id!r}")

    def _check_ids(self, ids) -> tuple[int, ...]:
        ids = tuple(ids)
        if not ids:
            raise ValueError("no servo ids given")
        for i in ids:
            self._check_id(i)
        if len(set(ids)) != len(ids):
            raise ValueError(f"servo ids repeat: {list(ids)}")
        return ids

    # ---- transfers ----------------------------------------------------------------------------
    def _comm_error(self, dxl_id, result: int, what: str) -> BusError:
        text = self._ph.getTxRxResult(result)
        if result == D.COMM_RX_TIMEOUT:
            self.counters.timeouts += 1
            return BusTimeout(dxl_id, f"{what}: no status packet within {self._port.timeout_ms:g} ms")
        if result == D.COMM_RX_CORRUPT:
            self.counters.crc_errors += 1
            return BusCRCError(dxl_id, f"{what}: corrupt or incomplete status packet (CRC mismatch)")
        self.counters.tx_failures += 1
        return BusError(dxl_id, f"{what}: {text or f'SDK result {result}'}")

    def _servo_error(self, dxl_id: int, error: int, what: str, values=None,
                     hardware: int | None = None) -> ServoError:
        number = error & 0x7F
        alert = bool(error & ALERT_BIT)
        parts = []
        if number:
            self.counters.servo_errors += 1
            parts.append(ERROR_NAMES.get(number, f"error number {number}"))
        names: tuple[str, ...] = ()
        if alert:
            self.counters.alerts += 1
            if hardware is None and dxl_id not in self._reading_hardware:
                # (that read's reply carries the same error byte: it must neither raise for it nor,
                # finding the model unknown, ping and come back here: once per Alert)
                self._reading_hardware.add(dxl_id)
                try:
                    hardware = self._read_raw(dxl_id, self._item(dxl_id, "Hardware Error Status"),
                                              check_alert=False, check_error=False)
                except PortError:
                    raise                    # the port went: that, not the servo, is the news
                except BusError:
                    hardware = None
                finally:
                    self._reading_hardware.discard(dxl_id)
            names = decode_hardware_error(hardware) if hardware is not None else ()
            advice = "".join(f"{HARDWARE_ADVICE[n]}, " for n in names if n in HARDWARE_ADVICE)
            parts.append("Alert: hardware error " + (", ".join(names) if names else
                                                     "(Hardware Error Status unreadable)" if hardware is None
                                                     else f"(Hardware Error Status reads {hardware})")
                         + f"; {advice}then reboot the servo to clear it")
        return ServoError(dxl_id, f"{what}: " + "; ".join(parts), error_number=number, alert=alert,
                          hardware_errors=names, values=values)

    def _transfer(self, dxl_id, what: str, attempt, *, check_alert: bool = True, check_error: bool = True):
        """Run ``attempt() -> (result, error, value)`` up to 1 + retries times; ServoError for an
        error number in the reply (unless not ``check_error``) or its Alert bit (if ``check_alert``)."""
        self._check_open()
        last: BusError | None = None
        for k in range(1 + self.retries):
            if k:
                self.counters.retries += 1
            self.counters.transfers += 1
            result, error, value = attempt()
            if result == D.COMM_SUCCESS:
                if error & 0x7F == 3 and k < self.retries:      # our packet arrived corrupt: resend
                    self.counters.servo_errors += 1
                    continue
                if check_error and error & 0x7F or (check_alert and error & ALERT_BIT):
                    raise self._servo_error(dxl_id, error, what)
                return value
            last = self._comm_error(dxl_id, result, what)
            if result not in (D.COMM_RX_TIMEOUT, D.COMM_RX_CORRUPT):
                break
        raise last if last is not None else self._servo_error(dxl_id, 3, what)

    def _txrx_stuffed(self, dxl_id: int, inst: int, params: bytes, expect_reply: bool):
        """Frame, stuff and send a packet ourselves (the SDK would send it unstuffed)."""
        self.counters.stuffed_packets += 1
        body = stuff(bytes([inst]) + params)
        length = len(body) + 2
        packet = [0xFF, 0xFF, 0xFD, 0x00, dxl_id, length & 0xFF, length >> 8] + list(body)
        crc = self._ph.updateCRC(0, packet, len(packet))
        packet += [crc & 0xFF, crc >> 8]
        port = self._port
        if port.is_using:
            return D.COMM_PORT_BUSY, 0, None
        port.is_using = True
        port.clearPort()
        if port.writePort(packet) != len(packet):
            port.is_using = False
            return D.COMM_TX_FAIL, 0, None
        if not expect_reply:
            port.is_using = False
            return D.COMM_SUCCESS, 0, None
        port.setPacketTimeout(11)
        while True:
            rx, result = self._ph.rxPacket(port, False)
            if result != D.COMM_SUCCESS or rx[4] == dxl_id:
                break
        return result, (rx[8] if result == D.COMM_SUCCESS else 0), rx

    def _read_raw(self, dxl_id: int, item: Item, check_alert: bool = True, check_error: bool = True) -> int:
        return decode_value(item, self._read_bytes(dxl_id, item.address, item.size, item.name,
                                                   check_alert, check_error))

    def _read_bytes(self, dxl_id: int, address: int, length: int, what: str,
                    check_alert: bool = True, check_error: bool = True) -> bytes:
        def attempt():
            # (the SDK's readTxRx slices the data out of a buffer that still holds the CRC: a reply
            # one byte short read its CRC as data; the packet's own length field says how many)
            # (a packet: FF FF FD 00, id [4], length [5:7], instruction [7], then error [8] and data [9:])
            tx = [0xFF, 0xFF, 0xFD, 0x00, dxl_id, 7, 0, D.INST_READ,
                  address & 0xFF, address >> 8, length & 0xFF, length >> 8, 0, 0]
            rx, result, _ = self._ph.txRxPacket(self._port, tx)
            if result != D.COMM_SUCCESS:
                return result, 0, b""
            error = rx[8]
            count = (rx[5] | rx[6] << 8) - 4                  # less the instruction, error and CRC bytes
            if count != length and (not error & 0x7F or not check_error):
                return D.COMM_RX_CORRUPT, error, b""
            return result, error, bytes(rx[9:9 + length])

        return bytes(self._transfer(dxl_id, f"read {what}", attempt, check_alert=check_alert,
                                    check_error=check_error))

    def _write_bytes(self, dxl_id: int, address: int, data: bytes, what: str) -> None:
        params = bytes([address & 0xFF, address >> 8]) + data

        def attempt():
            if needs_stuffing(D.INST_WRITE, params):
                return self._txrx_stuffed(dxl_id, D.INST_WRITE, params, True)
            result, error = self._ph.writeTxRx(self._port, dxl_id, address, len(data), list(data))
            return result, error, None

        self._transfer(dxl_id, f"write {what}", attempt, check_alert=False)

    # ---- single-servo access ------------------------------------------------------------------
    def read(self, dxl_id: int, item: str, *, allow_alert: bool = False) -> int:
        """Raw value of ``item`` on ``dxl_id`` (signed where the register is). A set Alert bit
        raises ServoError with the decoded hardware error unless ``allow_alert``."""
        self._check_id(dxl_id)
        it = self._item(dxl_id, item)
        return self._read_raw(dxl_id, it, check_alert=not allow_alert and item != "Hardware Error Status")

    def write(self, dxl_id: int, item: str, value: int) -> None:
        """Write raw ``value`` to ``item`` on ``dxl_id``; ValueError (nothing sent) if it does not
        fit the register, ServoError if the servo refuses it."""
        self._check_id(dxl_id)
        it = self._item(dxl_id, item)
        data = encode_value(it, value)
        self._write_bytes(dxl_id, it.address, data, f"{item} = {value}")

    def hardware_errors(self, dxl_id: int) -> tuple[str, ...]:
        """Decoded Hardware Error Status of ``dxl_id`` (empty if none)."""
        return decode_hardware_error(self.read(dxl_id, "Hardware Error Status"))
    # ---- configuration ------------------------------------------------------------------------
    def torque(self, ids: Iterable[int], on: bool) -> None:
        """Torque Enable on every servo of ``ids`` (each write's status checked)."""
        for i in self._check_ids(ids):
            self.write(i, "Torque Enable", 1 if on else 0)

    @contextmanager
    def torque_disabled(self, ids: Iterable[int]) -> Iterator[None]:
        """Torque off for the block (EEPROM writes need it), restored after on the servos that had it."""
        ids = self._check_ids(ids)
        was_on = [i for i in ids if self.read(i, "Torque Enable", allow_alert=True)]
        for i in was_on:
            self.write(i, "Torque Enable", 0)
        try:
            yield
        finally:
            for i in was_on:
                self.write(i, "Torque Enable", 1)

    def reboot(self, dxl_id: int) -> None:
        """Reboot ``dxl_id`` (clears a hardware error shutdown; torque comes back off)."""
        self._check_id(dxl_id)

        def attempt():
            result, error = self._ph.reboot(self._port, dxl_id)
            return result, error, None

        self._transfer(dxl_id, "reboot", attempt, check_alert=False)

    def _ensure(self, dxl_id: int, item: str, value: int) -> None:
        if self.read(dxl_id, item, allow_alert=True) != value:
            self.write(dxl_id, item, value)

    def configure_joint(self, dxl_id: int, *, operating_mode: str = "position", reverse: bool = False,
                        time_based_profile: bool = False, profile_velocity: int = 0,
                        profile_acceleration: int = 0, position_limits: tuple[int, int] | None = None,
                        return_delay_time: int = 0, bus_watchdog: int = 0) -> None:
        """Set a gimbal joint up: Operating Mode ("position" | "extended_position"), Drive Mode
        (``reverse`` direction, ``time_based_profile``), Return Delay Time [2 us units], Min/Max
        Position Limit [ticks] (position mode), Profile Velocity/Acceleration [raw], Bus Watchdog
        [20 ms units, 0 off]. EEPROM items are written with torque off, only where they differ."""
        self._check_id(dxl_id)
        if operating_mode not in OPERATING_MODES:
            raise ValueError(f"servo {dxl_id}: operating_mode must be one of {list(OPERATING_MODES)}, "
                             f"got {operating_mode!r}")
        if not 0 <= bus_watchdog <= 127:
            raise ValueError(f"servo {dxl_id}: bus_watchdog must be 0..127 (x 20 ms), got {bus_watchdog!r}")
        if position_limits is not None:
            low, high = position_limits
            if not low <= high:
                raise ValueError(f"servo {dxl_id}: position_limits low {low} > high {high}")
        drive = (DRIVE_REVERSE if reverse else 0) | (DRIVE_TIME_BASED if time_based_profile else 0)
        with self.torque_disabled([dxl_id]):
            self._ensure(dxl_id, "Operating Mode", OPERATING_MODES[operating_mode])
            self._ensure(dxl_id, "Drive Mode", drive)
            self._ensure(dxl_id, "Return Delay Time", return_delay_time)
            if position_limits is not None:
                self._ensure(dxl_id, "Min Position Limit", int(position_limits[0]))
                self._ensure(dxl_id, "Max Position Limit", int(position_limits[1]))
            self._ensure(dxl_id, "Profile Acceleration", profile_acceleration)
            self._ensure(dxl_id, "Profile Velocity", profile_velocity)
        if self.read(dxl_id, "Bus Watchdog", allow_alert=True) != bus_watchdog:
            self.write(dxl_id, "Bus Watchdog", 0)          # also clears an expired watchdog
            if bus_watchdog:
                self.write(dxl_id, "Bus Watchdog", bus_watchdog)
