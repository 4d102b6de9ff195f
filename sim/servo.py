"""One Dynamixel X-series servo's behaviour, as the ROBOTIS e-manual describes it.

The control table (addresses, sizes) comes from dynamixel-sdk's model files via
controller.dynamixel.control_table; initial values, access rights and value ranges per model are the
e-manual's (sim/control_table.py, which also holds the table as bytes). A Servo answers
byte-level reads and writes with Protocol 2.0 error numbers, keeps the Present registers, the
bus watchdog and hardware errors, and runs the profile generator (sim/profile.py). Its motion
comes from a pluggable :class:`Plant` that reads :meth:`Servo.setpoint` and calls
:meth:`Servo.report`.

Positions come in two scales:
- physical ticks: the motor shaft's multi-turn position, what a plant moves (continuous);
- register ticks: what Present/Goal Position hold, ``dir * physical + Homing Offset (+ turns
  dropped by Clear/reboot)``; wrapped to one turn [0, 4096) in Position Control Mode.
"""
from __future__ import annotations

import math
import struct
from typing import Protocol

from controller.dynamixel.control_table import (
    BUS_WATCHDOG_S_PER_UNIT, HARDWARE_ERROR_BITS, PROFILE_ACCEL_RPM2_PER_UNIT, RETURN_DELAY_S_PER_UNIT,
    Item, decode_value)
from sim import protocol as P
from sim.control_table import ControlTable
from sim.profile import hold, time_profile, velocity_profile

__all__ = ["Servo", "Plant", "IdealPlant", "HARDWARE_FAULTS", "BAUD_BPS"]

HARDWARE_FAULTS = {name: bit for bit, name in HARDWARE_ERROR_BITS.items()}

# Operating Mode values (e-manual).
CURRENT_MODE, VELOCITY_MODE, POSITION_MODE, EXTENDED_POSITION_MODE = 0, 1, 3, 4
CURRENT_BASED_POSITION_MODE, PWM_MODE = 5, 16
# Drive Mode bits.
DRIVE_REVERSE, DRIVE_TIME_BASED = 0x01, 0x04
# Moving Status bits (its profile type field: sim.profile).
IN_POSITION, PROFILE_ONGOING, FOLLOWING_ERROR = 0x01, 0x02, 0x08
BUS_WATCHDOG_ERROR = 0xFF         # Bus Watchdog value once it has expired
EEPROM_END = 64                   # addresses below Torque Enable(64) are EEPROM
# Baud Rate (8) register value -> line speed [bit/s] (e-manual, X series; also in Protocol 1.0 mode)
BAUD_BPS = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000,
            7: 4_500_000}
FAST_READ_FIRMWARE = 45           # first X-series firmware with Fast Sync/Bulk Read (assumed)
TICKS_PER_TURN = 4096
EXTENDED_LIMIT = 1_048_575        # Goal Position range in Extended Position Mode [ticks]
VELOCITY_TICKS_S_PER_UNIT = 0.229 / 60.0 * TICKS_PER_TURN
ACCEL_TICKS_S2_PER_UNIT = PROFILE_ACCEL_RPM2_PER_UNIT / 3600.0 * TICKS_PER_TURN

GOAL_ITEMS = frozenset({"Goal PWM", "Goal Current", "Goal Velocity", "Goal Position"})
_PRESENT_NAMES = ("Present Position", "Present Velocity", "Present Current", "Present PWM",
                  "Position Trajectory", "Velocity Trajectory", "Moving", "Moving Status")
_GOAL_LIMITS = {"Goal PWM": "PWM Limit", "Goal Current": "Current Limit", "Goal Velocity": "Velocity Limit"}


class Plant(Protocol):
    """Moves servos: brings every servo's motion up to simulated time ``t`` [s]."""

    def advance(self, t: float) -> None: ...


class Servo(ControlTable):
    """One emulated X-series servo.

    ``servo_id`` and ``model`` (e.g. "XM430-W350") as on the bus; ``initial_ticks`` the physical
    position at power on (choose a joint's ``zero_ticks`` so it starts at its zero);
    ``firmware`` the Firmware Version register (below 45: no Fast Sync/Bulk Read).

    ``revision`` counts writes to the control table other than Goal Position and the registers
    the servo refreshes itself (UNCOUNTED_ITEMS): a plant may keep what it decoded from the
    registers while it stands. Present registers are computed lazily, when read.
    """

    def __init__(self, servo_id: int = 1, model: str = "XM430-W350", *, initial_ticks: float = 2048,
                 firmware: int = 52, input_voltage_v: float | None = None) -> None:
        super().__init__(model)
        if not 0 <= int(servo_id) <= 252:
            raise ValueError(f"Servo: id must be 0..252, got {servo_id!r}")
        self._dirty = False
        # The decoded registers the servo consults all the time are cached per `revision`.
        self._view_rev = -1
        self._t_updated = None                 # (t, revision) of the last update() that did work
        self._current_ma = 0.0
        self._pwm_raw = 0.0
        ind = sorted(self._indirect)
        self._indirect_span = (ind[0], ind[-1]) if ind else (1, 0)
        # (pack_into, address) of the registers _refresh_present writes; None where the model
        # has no such item
        self._present_slots = tuple(self._fast_put.get(n) for n in _PRESENT_NAMES)
        # bytes read_bytes must bring up to date with _refresh_profile (1), and those it may
        # read after _refresh_motion alone (0); indirect data may point anywhere (1)
        mask = bytearray(len(self._mem))
        for n in _PRESENT_NAMES[4:]:
            if n in self._loc:
                a, e, _, _ = self._loc[n]
                mask[a:e] = b"\x01" * (e - a)
        for a in self._indirect:
            mask[a] = 1
        self._profile_bytes = bytes(mask)
        self._stale_profile = False            # trajectory / moving registers due (motion ones fresh)
        self._t_last = 0.0
        self.firmware = int(firmware)
        self._initial_ticks = float(initial_ticks)
        self._factory_id = int(servo_id)
        self._voltage_raw = None if input_voltage_v is None else int(round(input_voltage_v * 10))
        self._phys = float(initial_ticks)      # last reported physical position [ticks]
        self._phys_vel = 0.0
        self._adjust = 0                       # turns dropped by Clear / reboot [register ticks]
        self._turn_base = 0                    # Position Mode: turn the goal range refers to
        self._profile = hold(0.0, self._phys)
        self._registered: tuple[int, bytes] | None = None
        self._backup: dict[str, int] | None = None     # Control Table Backup's store (flash)
        self._last_comm = 0.0
        self._shutdown_latched = False
        self._defaults_all()
        self.set("ID", int(servo_id))
        self.set("Firmware Version", self.firmware)
        self._mark(0.0)

    # ---- control table ------------------------------------------------------------------------
    def get(self, name: str) -> int:
        """Raw value of item ``name`` (signed where the register is)."""
        if self._dirty or self._stale_profile:
            self._flush()
        return self._get(name)

    def _refresh_view(self) -> None:
        """Decode the registers consulted on every packet and read; valid while `revision` stands."""
        revision = self.revision          # first: a write meanwhile (another thread) leaves it stale
        g = self._get
        self._v_id = g("ID")
        self._v_torque = g("Torque Enable") == 1
        self._v_level = g("Status Return Level")
        self._v_delay = g("Return Delay Time")
        self._v_alert = g("Hardware Error Status") != 0
        self._v_dir = -1 if g("Drive Mode") & DRIVE_REVERSE else 1
        self._v_homing = g("Homing Offset")
        self._v_position_mode = g("Operating Mode") in (POSITION_MODE,)
        self._v_threshold = g("Moving Threshold")
        self._v_watchdog = g("Bus Watchdog")
        self._v_mode = g("Operating Mode")
        self._v_drive = g("Drive Mode")
        self._v_profile = (g("Profile Velocity"), g("Profile Acceleration"))
        self._v_bps = BAUD_BPS.get(g("Baud Rate"))
        self._v_protocol = g("Protocol Type")
        self._view_rev = revision

    @property
    def id(self) -> int:
        if self._view_rev != self.revision:
            self._refresh_view()
        return self._v_id

    @property
    def torque_enabled(self) -> bool:
        if self._view_rev != self.revision:
            self._refresh_view()
        return self._v_torque

    @property
    def status_return_level(self) -> int:
        if self._view_rev != self.revision:
            self._refresh_view()
        return self._v_level

    @property
    def return_delay_s(self) -> float:
        if self._view_rev != self.revision:
            self._refresh_view()
        return self._v_delay * RETURN_DELAY_S_PER_UNIT

    @property
    def baudrate_bps(self) -> int | None:
        """The line speed [bit/s] its Baud Rate register selects (None for a value it lacks)."""
        if self._view_rev != self.revision:
            self._refresh_view()
        return self._v_bps

    @property
    def protocol(self) -> int:
        """Protocol Type (13): 2 (Protocol 2.0, the factory value) or 1 (Protocol 1.0)."""
        if self._view_rev != self.revision:
            self._refresh_view()
        return self._v_protocol

    @property
    def supports_fast_read(self) -> bool:
        return self.firmware >= FAST_READ_FIRMWARE

    @property
    def alert(self) -> bool:
        if self._view_rev != self.revision:
            self._refresh_view()
        return self._v_alert

    def error_byte(self, error: int = 0) -> int:
        """Status packet error byte: ``error`` number plus the Alert bit while a hardware error stands."""
        return error | (P.ALERT if self.alert else 0)

    def ping_params(self) -> bytes:
        return self._get("Model Number").to_bytes(2, "little") + bytes([self._get("Firmware Version")])

    # ---- positions ----------------------------------------------------------------------------
    @property
    def _dir(self) -> int:
        if self._view_rev != self.revision:
            self._refresh_view()
        return self._v_dir

    def _register_continuous(self, phys: float) -> float:
        if self._view_rev != self.revision:
            self._refresh_view()
        return self._v_dir * phys + self._v_homing + self._adjust

    def _phys_from_register(self, reg: float) -> float:
        if self._view_rev != self.revision:
            self._refresh_view()
        return self._v_dir * (reg - self._v_homing - self._adjust)

    @property
    def physical_ticks(self) -> float:
        """Last reported physical (motor) position, multi-turn [ticks]."""
        return self._phys

    @property
    def _position_mode(self) -> bool:
        if self._view_rev != self.revision:
            self._refresh_view()
        return self._v_position_mode

    def setpoint(self, t: float) -> tuple[float, float, float]:
        """The profile generator's desired (position, velocity, acceleration) at ``t`` [s], in
        physical multi-turn ticks, ticks/s and ticks/s^2."""
        return self._profile.sample(t)

    def report(self, t: float, position_ticks: float, velocity_ticks_per_s: float, current_mA: float,
               pwm_raw: float, temperature_c: float | None = None) -> None:
        """The plant's physical state at ``t``: updates the Present registers, Moving, Moving Status."""
        self._phys = float(position_ticks)
        self._phys_vel = float(velocity_ticks_per_s)
        self._current_ma = float(current_mA)
        self._pwm_raw = float(pwm_raw)
        if temperature_c is not None:
            self._put("Present Temperature", int(round(temperature_c)))
        self._t_last = t
        self._dirty = True

    def _mark(self, t: float) -> None:
        """Present registers are due for time ``t``; computed when next read (reads are rarer
        than the plant's and clock's updates)."""
        self._t_last = t
        self._dirty = True

    def _flush(self) -> None:
        if self._dirty:
            self._dirty = self._stale_profile = False
            self._refresh_present(self._t_last)
        elif self._stale_profile:
            self._stale_profile = False
            self._refresh_profile(self._t_last)

    def _refresh_present(self, t: float) -> None:
        self._refresh_motion()
        self._refresh_profile(t)

    def _pack(self, first: int, values: tuple) -> None:
        """Present registers _present_slots[first:] = values, wrapping as set() does."""
        slots = self._present_slots[first:first + len(values)]
        mem = self._mem
        try:
            for slot, value in zip(slots, values):
                if slot is not None:
                    slot[0](mem, slot[1], value)
        except struct.error:              # out of the register's range
            for name, slot, value in zip(_PRESENT_NAMES[first:], slots, values):
                if slot is not None:
                    self.set(name, value)

    def _refresh_motion(self) -> None:
        """Present Position, Velocity, Current, PWM (Input Voltage): the plant's last report."""
        if self._view_rev != self.revision:
            self._refresh_view()
        d = self._v_dir
        position_mode = self._v_position_mode
        reg = d * self._phys + self._v_homing + self._adjust
        if position_mode:
            reg = math.floor(reg) % TICKS_PER_TURN
        position = int(math.floor(reg + 0.5)) if not position_mode else reg
        vel_raw = int(round(d * self._phys_vel / VELOCITY_TICKS_S_PER_UNIT))
        current = (int(round(d * self._current_ma / self.table.current_ma_per_unit))
                   if self._present_slots[2] is not None else 0)
        self._pack(0, (position, vel_raw, current, int(round(d * self._pwm_raw))))
        if self._voltage_raw is not None:
            self._put("Present Input Voltage", self._voltage_raw)

    def _refresh_profile(self, t: float) -> None:
        """Position and Velocity Trajectory, Moving, Moving Status at ``t``."""
        if self._view_rev != self.revision:
            self._refresh_view()
        d, torque = self._v_dir, self._v_torque
        vel_raw = int(round(d * self._phys_vel / VELOCITY_TICKS_S_PER_UNIT))
        profile = self._profile
        p, v, _ = profile.sample(t)
        ongoing = torque and t < profile.t_end
        in_position = torque and not ongoing and abs(profile.goal - self._phys) <= 1.0
        moving = ongoing or abs(vel_raw) > self._v_threshold
        status = profile.kind if torque else 0
        status |= PROFILE_ONGOING if ongoing else 0
        status |= IN_POSITION if in_position else 0
        self._pack(4, (int(round(d * p + self._v_homing + self._adjust)),
                       int(round(d * v / VELOCITY_TICKS_S_PER_UNIT)), int(moving), status))

    # ---- time ---------------------------------------------------------------------------------
    def update(self, t: float) -> None:
        """Bring clocked state to ``t``: Realtime Tick and the bus watchdog."""
        self._put("Realtime Tick", int(t * 1000) % 32768)
        if self._t_updated == (t, self.revision) and self._t_last == t:
            return      # done already at this time (the emulator's second packet of a tick)
        if self._view_rev != self.revision:
            self._refresh_view()
        wd = self._v_watchdog
        if self._v_torque and 1 <= wd <= 127:
            expiry = self._last_comm + wd * BUS_WATCHDOG_S_PER_UNIT
            if t > expiry:
                # stop where the profile was when the watchdog ran out
                p, _, _ = self._profile.sample(expiry)
                self._profile = hold(expiry, p)
                self.set("Bus Watchdog", BUS_WATCHDOG_ERROR)
        self._mark(t)
        self._t_updated = (t, self.revision)

    def note_packet(self, t: float) -> None:
        """A packet for this servo arrived at ``t`` (restarts the bus watchdog)."""
        self.update(t)
        self._last_comm = t

    # ---- hardware errors ----------------------------------------------------------------------
    def hardware_fault(self, kind: str) -> None:
        """Raise a hardware error: ``kind`` one of HARDWARE_FAULTS. Sets its Hardware Error Status
        bit (Alert on every status packet) and, if the Shutdown register selects it, turns torque
        off until reboot."""
        if kind not in HARDWARE_FAULTS:
            raise ValueError(f"hardware_fault: unknown kind {kind!r} (one of {', '.join(HARDWARE_FAULTS)})")
        bit = 1 << HARDWARE_FAULTS[kind]
        self.set("Hardware Error Status", self._get("Hardware Error Status") | bit)
        if self._get("Shutdown") & bit:
            self._shutdown_latched = True
            self._torque_off(self._t_last)

    def supply_voltage(self, volts: float) -> None:
        """The supply now gives ``volts`` [V]: Present Input Voltage reads it (0.1 V units), and
        outside [Min Voltage Limit, Max Voltage Limit] the servo raises its Input Voltage error
        (hardware_fault("input_voltage"): the Alert bit; torque off only if Shutdown selects it)."""
        raw = int(round(float(volts) * 10))
        self._voltage_raw = raw
        self.set("Present Input Voltage", raw)
        if not self._get("Min Voltage Limit") <= raw <= self._get("Max Voltage Limit"):
            self.hardware_fault("input_voltage")

    def _torque_off(self, t: float) -> None:
        self.set("Torque Enable", 0)
        self._profile = hold(t, self._phys)

    # ---- instructions -------------------------------------------------------------------------
    def read_bytes(self, address: int, length: int) -> tuple[int, bytes]:
        """(error number, data) for a Read of ``length`` bytes at ``address``."""
        if self._dirty or self._stale_profile:
            if 1 in self._profile_bytes[max(address, 0): address + length]:
                self._flush()
            elif self._dirty:             # only the motion registers are read: the rest can wait
                self._dirty = False
                self._stale_profile = True
                self._refresh_motion()
        if length < 1 or address < 0 or address + length > len(self._mem):
            return P.ACCESS_ERROR, b""
        lo, hi = self._indirect_span
        if address > hi or address + length <= lo:
            return 0, bytes(self._mem[address: address + length])
        out = bytearray(self._mem[address: address + length])
        for i in range(length):
            a = address + i
            if a in self._indirect:
                target = int.from_bytes(self._mem[self._indirect[a]: self._indirect[a] + 2], "little")
                out[i] = self._mem[target] if 0 <= target < len(self._mem) else 0
        return 0, bytes(out)

    def write_bytes(self, address: int, data: bytes, t: float) -> int:
        """A Write of ``data`` at ``address`` at time ``t``: 0 or the Protocol 2.0 error number.
        All or nothing: a rejected write changes nothing."""
        if not data or address < 0 or address + len(data) > len(self._mem):
            return P.ACCESS_ERROR
        it = self._by_address.get(address)
        if (it is not None and it.address == address and it.size == len(data)
                and address not in self._indirect):
            # one whole item (a goal from a Sync Write, say): the general path below, shortened
            value = int.from_bytes(data, "little", signed=it.signed)
            if it.name == "Goal Position":
                return self._write_goal_position(value, t)
            err = self._check(it.name, value, {it: value})
            if err:
                return err
            self._apply(it.name, value, t)
            self._mark(t)
            return 0
        writes: dict[Item, bytes] = {}
        indirect: dict[int, int] = {}
        i = 0
        while i < len(data):
            a = address + i
            if a in self._indirect:
                target = int.from_bytes(self._mem[self._indirect[a]: self._indirect[a] + 2], "little")
                indirect[target] = data[i]
                i += 1
                continue
            it = self._by_address.get(a)
            if it is None:
                return P.ACCESS_ERROR
            if it.address != a or a + it.size > address + len(data):
                return P.DATA_LENGTH_ERROR
            writes[it] = bytes(data[i: i + it.size])
            i += it.size
        # indirect bytes land on their targets: gather them into whole items
        for target in sorted(indirect):
            it = self._by_address.get(target)
            if it is None or target in self._indirect:
                return P.ACCESS_ERROR
            if it in writes:
                continue
            chunk = bytearray(self._mem[it.address: it.address + it.size])
            for k in range(it.size):
                if it.address + k in indirect:
                    chunk[k] = indirect[it.address + k]
                elif it.size > 1:
                    return P.DATA_LENGTH_ERROR
            writes[it] = bytes(chunk)
        values = {it: decode_value(it, raw) for it, raw in writes.items()}
        for it, value in values.items():
            err = self._check(it.name, value, values)
            if err:
                return err
        for it, value in sorted(values.items(), key=lambda kv: kv[0].address):
            self._apply(it.name, value, t)
        self._mark(t)
        return 0

    def _write_goal_position(self, value: int, t: float) -> int:
        """A Write of Goal Position alone: what _check and _apply do for it, in their order."""
        if self._view_rev != self.revision:
            self._refresh_view()
        spec = self._spec("Goal Position")
        if spec.access != "RW":
            return P.ACCESS_ERROR
        if spec.low is not None and not spec.low <= value <= spec.high:
            return P.DATA_RANGE_ERROR
        if self._v_watchdog == BUS_WATCHDOG_ERROR:
            return P.DATA_RANGE_ERROR       # goals refused until the watchdog error is cleared
        if self._v_mode == POSITION_MODE:
            if not self._get("Min Position Limit") <= value <= self._get("Max Position Limit"):
                return P.DATA_LIMIT_ERROR
        elif not -EXTENDED_LIMIT <= value <= EXTENDED_LIMIT:
            return P.DATA_RANGE_ERROR
        self.set("Goal Position", value)
        if self._v_torque:
            self._new_goal(value, t)
        self._t_last = t
        self._dirty = True
        return 0

    def _check(self, name: str, value: int, batch: dict[Item, int]) -> int:
        spec = self._spec(name)
        if spec.access != "RW":
            return P.ACCESS_ERROR
        item = self._items[name]
        torque_on = self.torque_enabled     # (and the register view up to date)
        if item.address < EEPROM_END and torque_on:
            return P.ACCESS_ERROR           # EEPROM is locked while torque is on
        if spec.low is not None and not spec.low <= value <= spec.high:
            return P.DATA_RANGE_ERROR
        if name == "Operating Mode" and value not in self._modes:
            return P.DATA_RANGE_ERROR
        if name in GOAL_ITEMS and self._v_watchdog == BUS_WATCHDOG_ERROR:
            return P.DATA_RANGE_ERROR       # goals refused until the watchdog error is cleared
        if name == "Torque Enable" and value == 1 and self._shutdown_latched:
            return P.RESULT_FAIL            # shutdown holds torque off until reboot
        if name == "Bus Watchdog" and self._get("Bus Watchdog") == BUS_WATCHDOG_ERROR and value != 0:
            return P.DATA_RANGE_ERROR
        if name == "Goal Position":
            if self._v_mode == POSITION_MODE:
                if not self._get("Min Position Limit") <= value <= self._get("Max Position Limit"):
                    return P.DATA_LIMIT_ERROR
            elif not -EXTENDED_LIMIT <= value <= EXTENDED_LIMIT:
                return P.DATA_RANGE_ERROR
        limits = _GOAL_LIMITS
        if name in limits and abs(value) > self._get(limits[name]):
            return P.DATA_LIMIT_ERROR
        if name == "Profile Velocity" and not self._get("Drive Mode") & DRIVE_TIME_BASED:
            if value > self._get("Velocity Limit"):
                return P.DATA_LIMIT_ERROR
        return 0

    def _apply(self, name: str, value: int, t: float) -> None:
        before = self._get(name) if name == "Torque Enable" else None
        self.set(name, value)
        if name == "Torque Enable" and value != before:
            if value:
                # The servo holds where it is: Goal Position becomes Present Position.
                self._mark(t)
                reg = self._register_continuous(self._phys)
                self._turn_base = int(math.floor(reg / TICKS_PER_TURN)) * TICKS_PER_TURN
                self._profile = hold(t, self._phys)
                self.set("Goal Position", int(round(reg - (self._turn_base if self._position_mode else 0))))
                self._last_comm = t
            else:
                self._torque_off(t)
        elif name == "Goal Position" and self.torque_enabled:
            self._new_goal(value, t)
        elif name == "Bus Watchdog" and value in (0,):
            self._last_comm = t

    def _new_goal(self, goal_reg: int, t: float) -> None:
        reg = goal_reg + (self._turn_base if self._position_mode else 0)
        goal = self._phys_from_register(reg)
        p0, v0, _ = self._profile.sample(t)
        pv, pa = self._v_profile             # (the view is current: _phys_from_register)
        if self._v_drive & DRIVE_TIME_BASED:
            self._profile = time_profile(t, p0, goal, pv / 1000.0, pa / 1000.0)
        else:
            self._profile = velocity_profile(t, p0, v0, goal, pv * VELOCITY_TICKS_S_PER_UNIT,
                                             pa * ACCEL_TICKS_S2_PER_UNIT)

    def reg_write(self, address: int, data: bytes) -> int:
        """Reg Write: hold a write until Action (checked then, as the servo executes it)."""
        if not data or address < 0 or address + len(data) > len(self._mem):
            return P.ACCESS_ERROR
        self._registered = (address, bytes(data))
        self.set("Registered Instruction", 1)
        return 0

    def action(self, t: float) -> int:
        if self._registered is None:
            return P.INSTRUCTION_ERROR
        address, data = self._registered
        self._registered = None
        self.set("Registered Instruction", 0)
        return self.write_bytes(address, data, t)

    def reboot(self, t: float) -> None:
        """Reboot: RAM to its initial values, hardware errors cleared, torque off, multi-turn
        count dropped (Present Position back within one turn)."""
        self._defaults([n for n, it in self._items.items() if it.address >= EEPROM_END])
        self._shutdown_latched = False
        self._registered = None
        self._drop_turns()
        self._profile = hold(t, self._phys)
        self._last_comm = t
        self._mark(t)

    def _drop_turns(self) -> None:
        self._adjust = 0
        reg = self._register_continuous(self._phys)
        self._adjust = -int(math.floor(reg / TICKS_PER_TURN)) * TICKS_PER_TURN

    def factory_reset(self, option: int, t: float) -> int:
        """Factory Reset: 0xFF all, 0x01 all but ID, 0x02 all but ID and Baud Rate."""
        if option not in (0xFF, 0x01, 0x02):
            return P.DATA_RANGE_ERROR
        keep = {0x01: ("ID",), 0x02: ("ID", "Baud Rate"), 0xFF: ()}[option]
        kept = {n: self._get(n) for n in keep}
        self._defaults([n for n in self._items if n not in ("Model Number", "Firmware Version")])
        for n, v in kept.items():
            self.set(n, v)
        self.reboot(t)
        return 0

    def clear(self, params: bytes, t: float) -> int:
        """Clear 0x01 + 44 58 4C 22: drop the multi-turn count; only while standing still."""
        if len(params) != 5 or params[0] != 0x01 or params[1:] != b"\x44\x58\x4c\x22":
            return P.DATA_RANGE_ERROR if params[:1] != b"\x01" else P.INSTRUCTION_ERROR
        if self.get("Moving"):
            return P.RESULT_FAIL
        self._drop_turns()
        self._mark(t)
        return 0

    def backup(self, params: bytes, t: float) -> tuple[int, bool]:
        """Control Table Backup 0x01/0x02 + 43 54 52 4C (firmware 45 on): store the EEPROM area,
        or restore it (the servo then reboots: True). Torque on: Result Fail."""
        if not self.supports_fast_read:          # the same firmware brought both
            return P.INSTRUCTION_ERROR, False
        if len(params) != 5 or params[0] not in (0x01, 0x02) or params[1:] != b"CTRL":
            return (P.DATA_RANGE_ERROR if params[:1] not in (b"\x01", b"\x02") else P.INSTRUCTION_ERROR), False
        if self.torque_enabled or (params[0] == 0x02 and self._backup is None):
            return P.RESULT_FAIL, False
        if params[0] == 0x01:
            self._backup = {n: self._get(n) for n, it in self._items.items()
                            if it.address < EEPROM_END and self._spec(n).access == "RW"}
            return 0, False
        for n, v in self._backup.items():
            self.set(n, v)
        return 0, True


class IdealPlant:
    """Follows each servo's profile setpoint exactly while torque is on; holds when off."""

    def __init__(self, servos: list[Servo]) -> None:
        self.servos = list(servos)
        self._t = 0.0

    def advance(self, t: float) -> None:
        self._t = max(self._t, float(t))
        for s in self.servos:
            if s.torque_enabled:
                p, v, _ = s.setpoint(self._t)
                s.report(self._t, p, v, 0.0, 0.0)
            else:
                s.report(self._t, s.physical_ticks, 0.0, 0.0, 0.0)
