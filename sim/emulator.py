"""A Dynamixel Protocol 2.0 bus on a pseudo-terminal, served by emulated servos.

Any Dynamixel program opens the pty's slave device as if it were a U2D2: our DynamixelBus, the
raw dynamixel-sdk, a user's script. Byte-level behaviour follows the ROBOTIS e-manual: framing,
stuffing both ways, CRC-16, status packets and error byte, broadcast rules, Status Return Level,
Return Delay Time. Packets with a bad CRC (or an unstuffed FF FF FD inside) are ignored. A
host that does not read loses replies (an overrun); it never stalls the bus (_write_out).

Fast Sync/Bulk Read replies are one packet (ID 0xFE) holding, per servo, ``ERR ID DATA`` and,
between servos, a CRC of the packet so far; the last servo's part ends with the packet CRC.

Wire timing (``wire_timing=True``): each byte costs 10 bits at ``baudrate``; an instruction keeps
the bus busy for its length, each reply waits its servo's Return Delay Time and then its own
length, so a client cannot go faster than the wire would let it.

Fault injection (thread-safe, for tests; each takes the servo id):
    corrupt_crc(id, count=1)      next ``count`` replies from that servo carry a bad CRC
    drop_replies(id, count=1)     next ``count`` replies are not sent (the write still happens)
    delay_replies(id, s, count=1) next ``count`` replies are sent ``s`` seconds late
    silence(id, silent=True)      the servo falls off the bus (ignores everything) / comes back
    reshape_replies(id, fn, count=1)  next ``count`` replies carry ``fn(error byte, params) ->
                                  (error byte, params)`` with a valid CRC: a servo answering wrongly
                                  (in a Fast Sync Read reply the params keep their length)
    hardware_error(id, kind)      Servo.hardware_fault(kind): error bit, shutdown, Alert bit
    supply_voltage(volts)         every servo's supply (Servo.supply_voltage): Input Voltage error
    unplug()                      the pty closes, as a U2D2 pulled out (``unplugged`` is then set)
    clear_faults()                forget all pending faults and silences
    injector                      sim.faults.FaultInjector: faults at a time after the first packet,
                                  and a random fraction of replies dropped, corrupted or late
                                  (sim.faults.install schedules the --fault SPECs onto it)

The bus as a desk (sim.desk_bus; ``check_baud=True``, which the command line and the simulated
rigs use): servos answer only at the host's line speed, read from the pty; ID and baud changes
take effect after their reply; servos may share an id (their replies collide); servos plug in
and out (attach/detach); Protocol Type 1 servos speak Protocol 1.0 (sim.protocol1).

Shell: ``python -m sim.emulator --config config/camera_gimbal.toml [--baudrate N]
[--wire-timing] [--physics ideal|mujoco] [--fault SPEC]... [--fault-seed N]`` prints the device
path first, serves until SIGINT/SIGTERM (or until an ``unplug`` fault closes the pty).
With ``--factory`` every servo of the config starts factory-new (ID 1, 57600 bit/s) on a desk
(sim.desk), and ``--servo MODEL --id N --baudrate B [--protocol 1|2]`` serves one servo alone;
then lines on stdin plug servos in and out and turn joints by hand (``help`` lists them).
"""
from __future__ import annotations

import argparse
import os
import select
import sys
import threading
import time
import tty
from collections import defaultdict
from dataclasses import dataclass, field

from controller.stream import sleep_until
from sim import protocol as P
from sim.clock import WallClock
from sim.desk import add_desk_arguments, serve_desk
from sim.desk_bus import DeskBus
from sim.faults import SPEC_SUMMARY, FaultInjector, FaultSpecError, install
from sim.protocol1 import Parser1
from sim.servo import IdealPlant, Plant, Servo
from sim.shell import LinkError, link_problem, linked, stop_on_signal

__all__ = ["Emulator", "servos_from_config", "main"]

OVERRUN_PATIENCE_S = 0.5          # how long a reply waits for a host that does not read [s]
# Baud Rate register value per bit rate (e-manual, X series).
BAUD_REGISTER = {9600: 0, 57600: 1, 115200: 2, 1_000_000: 3, 2_000_000: 4, 3_000_000: 5,
                 4_000_000: 6, 4_500_000: 7}


def servos_from_config(rig_config, firmware: int = 52) -> list[Servo]:
    """One Servo per joint of a RigConfig (id, model; starts at the joint's zero_ticks)."""
    servos = []
    for joint in rig_config.joints:
        s = Servo(joint.servo_id, joint.servo_model, initial_ticks=joint.zero_ticks, firmware=firmware)
        baud = BAUD_REGISTER.get(int(rig_config.bus.baudrate))
        if baud is not None:
            s.set("Baud Rate", baud)
        servos.append(s)
    return servos


@dataclass
class _Faults:
    corrupt: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    drop: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    delay: dict[int, list[float]] = field(default_factory=lambda: defaultdict(list))
    silent: set[int] = field(default_factory=set)
    reshape: dict[int, list] = field(default_factory=lambda: defaultdict(list))


class Emulator(DeskBus):
    """Serve ``servos`` on a pty. ``clock`` gives simulated time (WallClock if None); ``plant``
    moves the servos (IdealPlant if None) and is advanced to ``clock.now()`` before every packet.
    """

    def __init__(self, servos: list[Servo], clock=None, plant: Plant | None = None,
                 baudrate: int = 1_000_000, wire_timing: bool = False, check_baud: bool = False) -> None:
        if int(baudrate) <= 0:
            raise ValueError(f"Emulator: baudrate must be > 0 bit/s, got {baudrate!r}")
        self.servos = list(servos)
        self.clock = clock if clock is not None else WallClock()
        self._own_plant = plant is None      # attach() adds servos to a plant made here
        self.plant = plant if plant is not None else IdealPlant(self.servos)
        self.check_baud = bool(check_baud)
        self._parser1 = Parser1()
        self.baudrate = int(baudrate)
        self.wire_timing = bool(wire_timing)
        self.byte_time_s = 10.0 / self.baudrate
        self._faults = _Faults()
        self.injector = FaultInjector()
        self.unplugged = threading.Event()
        self._lock = threading.Lock()
        self._parser = P.PacketParser()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._master = self._slave = -1
        self._wake_r = self._wake_w = -1
        self.port: str | None = None
        self.packets_served = 0
        self.replies_sent = 0
        self.last_error: str = ""
        self._bus_free = 0.0
        self._overrun = False             # the host's receive buffer was found full (_write_out)

    # ---- life cycle ---------------------------------------------------------------------------
    def start(self) -> str:
        """Open the pty, start serving in a thread; returns the device path for a client."""
        if self._thread is not None:
            return self.port
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)          # no echo, no line discipline: bytes pass as they are
        tty.setraw(self._master)
        os.set_blocking(self._master, False)     # see _write_out
        self.port = os.ttyname(self._slave)
        self._wake_r, self._wake_w = os.pipe()
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="dxl-emulator", daemon=True)
        self._thread.start()
        return self.port

    def stop(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        os.write(self._wake_w, b"x")
        self._thread.join(timeout=5)
        self._thread = None
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._master = self._slave = self._wake_r = self._wake_w = -1

    def __enter__(self) -> "Emulator":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def lock(self) -> threading.Lock:
        """Held while a packet is served: hold it to change servos between packets."""
        return self._lock

    @property
    def rejected_packets(self) -> int:
        """Packets ignored for a bad CRC, bad length or an unstuffed header inside."""
        return self._parser.rejected

    def servo(self, servo_id: int) -> Servo:
        for s in self.servos:
            if s.id == servo_id:
                return s
        raise KeyError(f"Emulator: no servo with id {servo_id}")

    # ---- fault injection ----------------------------------------------------------------------
    def corrupt_crc(self, servo_id: int, count: int = 1) -> None:
        with self._lock:
            self._faults.corrupt[servo_id] += int(count)

    def drop_replies(self, servo_id: int, count: int = 1) -> None:
        with self._lock:
            self._faults.drop[servo_id] += int(count)

    def delay_replies(self, servo_id: int, seconds: float, count: int = 1) -> None:
        with self._lock:
            self._faults.delay[servo_id] += [float(seconds)] * int(count)

    def silence(self, servo_id: int, silent: bool = True) -> None:
        with self._lock:
            (self._faults.silent.add if silent else self._faults.silent.discard)(servo_id)

    def reshape_replies(self, servo_id: int, fn, count: int = 1) -> None:
        with self._lock:
            self._faults.reshape[servo_id] += [fn] * int(count)

    def _reshaped(self, servo_id: int, error: int, params: bytes) -> tuple[int, bytes]:
        queue = self._faults.reshape.get(servo_id)
        if not queue:
            return error, params
        error, params = queue.pop(0)(error, bytes(params))
        return int(error) & 0xFF, bytes(params)

    def hardware_error(self, servo_id: int, kind: str) -> None:
        with self._lock:
            self.servo(servo_id).hardware_fault(kind)

    def supply_voltage(self, volts: float) -> None:
        """The servos' supply now gives ``volts`` [V] (see Servo.supply_voltage)."""
        with self._lock:
            for s in self.servos:
                s.supply_voltage(volts)

    def unplug(self) -> None:
        """Close the pty, as a U2D2 pulled out: the client's next call fails (EIO / hang-up) and
        the device path goes away; nothing is served after. Safe from any thread."""
        if threading.current_thread() is self._thread:
            self._close_pty()
        elif self._thread is not None and not self.unplugged.is_set():
            os.write(self._wake_w, b"u")

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self._master = self._slave = -1
        self.unplugged.set()

    def _run_due(self, now: float, packet: bool) -> None:
        """Timed faults (``injector``) due by ``now``, each at its own time: the servos and the
        physics are brought to that time first, so the fault happens where it was asked."""
        if packet:
            self.injector.note_packet(now)
        for t, action in self.injector.due(now):
            with self._lock:
                for s in self.servos:
                    s.update(t)
                self.plant.advance(t)
            action()

    def _draw(self, servo_id: int) -> None:
        """The injector's random faults for one reply of ``servo_id``, added to its pending ones."""
        drop, corrupt, delay_s = self.injector.draw()
        if drop:
            self._faults.drop[servo_id] += 1
        if corrupt:
            self._faults.corrupt[servo_id] += 1
        if delay_s:
            self._faults.delay[servo_id].append(delay_s)

    def clear_faults(self) -> None:
        with self._lock:
            self._faults = _Faults()

    # ---- serving ------------------------------------------------------------------------------
    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                # timed faults fire on time even while no packet comes (an unplug at T)
                timeout = 0.02 if self.injector.pending else 0.5
                ready, _, _ = select.select([self._master, self._wake_r], [], [], timeout)
            except (OSError, ValueError):
                return
            if self._wake_r in ready:
                if b"u" in os.read(self._wake_r, 64):
                    self._close_pty()
                return
            if self._master not in ready:
                self._run_due(self.clock.now(), packet=False)
                if self.unplugged.is_set():
                    return
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                # no client has the slave open right now; wait for one
                time.sleep(0.01)
                continue
            t_arrival = time.monotonic()
            for packet in self._parser.feed(data):
                self._run_due(self.clock.now(), packet=True)
                if self.unplugged.is_set():
                    return
                with self._lock:
                    try:
                        self._handle(packet, t_arrival)
                    except Exception as exc:          # never let one packet kill the bus
                        self.last_error = f"packet {packet.raw.hex(' ')}: {type(exc).__name__}: {exc}"
            if any(s.protocol == 1 for s in self.servos):
                for packet1 in self._parser1.feed(data):
                    with self._lock:
                        try:
                            self._handle1(packet1, t_arrival)
                        except Exception as exc:      # never let one packet kill the bus
                            self.last_error = f"Protocol 1.0 packet {packet1}: {type(exc).__name__}: {exc}"

    def _wait_until(self, t: float) -> None:
        sleep_until(time.monotonic, t)

    def _send(self, chunks: list[tuple[Servo | None, bytes]], t_wire_end: float) -> None:
        """Write replies in order, each when its last byte would arrive under wire timing."""
        t = t_wire_end
        for servo, data in chunks:
            if self.wire_timing:
                t = t + (servo.return_delay_s if servo is not None else 0.0) + len(data) * self.byte_time_s
                self._wait_until(t)
            self._write_out(data)
            self.replies_sent += 1
        if self.wire_timing:
            self._bus_free = max(self._bus_free, t)

    def _write_out(self, data: bytes) -> None:
        """Put ``data`` on the line. The servos transmit whether or not the host reads: when the
        host's receive buffer (the pty's) stays full for OVERRUN_PATIENCE_S, what it cannot take
        is lost, an overrun, until it takes a whole reply again; the bus goes on serving (a
        blocking write would stall it, and then the host's own writes)."""
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self._master, view):]
            except BlockingIOError:
                if self._overrun or not select.select([], [self._master], [], OVERRUN_PATIENCE_S)[1]:
                    self._overrun = True
                    return
        self._overrun = False

    def _reply(self, servo: Servo, error: int, params: bytes = b"", as_id: int | None = None) -> bytes | None:
        """A status packet from ``servo`` (under ``as_id``, default its id) after faults are
        applied (None = nothing sent)."""
        sid = servo.id if as_id is None else as_id
        packet = P.build_status(sid, *self._reshaped(sid, servo.error_byte(error), params))
        return self._apply_faults(sid, packet)

    def _apply_faults(self, servo_id: int, packet: bytes) -> bytes | None:
        self._draw(servo_id)
        f = self._faults
        if f.drop.get(servo_id, 0) > 0:
            f.drop[servo_id] -= 1
            return None
        if f.corrupt.get(servo_id, 0) > 0:
            f.corrupt[servo_id] -= 1
            packet = packet[:-1] + bytes([packet[-1] ^ 0xFF])
        if f.delay.get(servo_id):
            seconds = f.delay[servo_id].pop(0)
            self._lock.release()          # let a test inject more faults meanwhile
            try:
                self._stop.wait(seconds)      # a late reply; stop() does not wait for it
            finally:
                self._lock.acquire()
        return packet

    def _handle(self, packet: P.Packet, t_arrival: float) -> None:
        self.packets_served += 1
        now = self.clock.now()
        layers = self._listeners(2)
        for s in self.servos:
            s.update(now)         # clocked state first (a watchdog stop changes the setpoint)
        self.plant.advance(now)
        t_end = t_arrival
        if self.wire_timing:
            t_end = max(t_arrival, self._bus_free) + len(packet.raw) * self.byte_time_s
            self._bus_free = t_end
        out = self._execute(packet, layers[0], now)
        for twins in layers[1:]:          # servos sharing an id with one in layers[0]
            out = self._collide(out, self._execute(packet, twins, now), 4)
        self._send(out, t_end)

    def _execute(self, packet: P.Packet, alive: dict[int, Servo], now: float) -> list:
        """Run ``packet`` on the servos ``alive`` (by id); their replies, in bus order."""
        inst, params, pid = packet.instruction, packet.params, packet.id
        broadcast = pid == P.BROADCAST_ID
        out: list[tuple[Servo | None, bytes]] = []

        def add(servo: Servo, error: int, data: bytes = b"", as_id: int | None = None) -> None:
            r = self._reply(servo, error, data, as_id)
            if r is not None:
                out.append((servo, r))

        if inst in (P.SYNC_READ, P.FAST_SYNC_READ, P.SYNC_WRITE, P.BULK_READ, P.BULK_WRITE,
                    P.FAST_BULK_READ):
            if broadcast:
                self._group(inst, params, alive, now, out, add)
            return out
        targets = sorted(alive.values(), key=lambda s: s.id) if broadcast else (
            [alive[pid]] if pid in alive else [])
        for s in targets:
            s.note_packet(now)
            level = s.status_return_level     # as it was when the packet arrived
            sid = s.id                        # a write of ID is answered under the old one
            if inst == P.PING:
                add(s, 0, s.ping_params())          # Ping answers at every Status Return Level
            elif inst == P.READ:
                if len(params) != 4:
                    err, data = P.DATA_LENGTH_ERROR, b""
                else:
                    err, data = s.read_bytes(params[0] | params[1] << 8, params[2] | params[3] << 8)
                if not broadcast and level >= 1:
                    add(s, err, data)
            elif inst in (P.WRITE, P.REG_WRITE):
                if len(params) < 3:
                    err = P.DATA_LENGTH_ERROR
                elif inst == P.WRITE:
                    err = s.write_bytes(params[0] | params[1] << 8, params[2:], now)
                else:
                    err = s.reg_write(params[0] | params[1] << 8, params[2:])
                if not broadcast and level == 2:
                    add(s, err, as_id=sid)
            elif inst == P.ACTION:
                err = s.action(now)
                if not broadcast and level == 2:
                    add(s, err, as_id=sid)
            elif inst == P.REBOOT:
                if not broadcast and level == 2:
                    add(s, 0)                        # the reply leaves before the reboot
                s.reboot(now)
            elif inst == P.FACTORY_RESET:
                option = params[0] if len(params) == 1 else -1
                if broadcast and option == 0xFF:
                    continue                         # e-manual: never reset every ID at once
                if not broadcast and level == 2:
                    add(s, 0 if option in (0xFF, 0x01, 0x02) else P.DATA_RANGE_ERROR)
                s.factory_reset(option, now)
            elif inst == P.CLEAR:
                err = s.clear(params, now)
                if not broadcast and level == 2:
                    add(s, err)
            elif inst == P.CONTROL_TABLE_BACKUP:
                err, restored = s.backup(params, now)
                if not broadcast and level == 2:
                    add(s, err, as_id=sid)            # the reply leaves before the reboot
                if restored:
                    s.reboot(now)
            elif not broadcast and level == 2:
                add(s, P.INSTRUCTION_ERROR)
        return out

    def _group(self, inst, params, alive, now, out, add) -> None:
        if inst in (P.SYNC_READ, P.FAST_SYNC_READ, P.SYNC_WRITE):
            if len(params) < 5:
                return
            address, length = params[0] | params[1] << 8, params[2] | params[3] << 8
            rest = params[4:]
            if inst == P.SYNC_WRITE:
                step = 1 + length
                if length == 0 or len(rest) % step:
                    return
                for k in range(0, len(rest), step):
                    s = alive.get(rest[k])
                    if s is not None:
                        s.note_packet(now)
                        s.write_bytes(address, rest[k + 1: k + step], now)
                return
            requests = [(i, address, length) for i in rest]
        elif inst == P.BULK_WRITE:
            k = 0
            while k + 5 <= len(params):
                sid, address, length = params[k], params[k + 1] | params[k + 2] << 8, params[k + 3] | params[k + 4] << 8
                data = params[k + 5: k + 5 + length]
                k += 5 + length
                s = alive.get(sid)
                if s is not None and len(data) == length:
                    s.note_packet(now)
                    s.write_bytes(address, data, now)
            return
        else:
            if len(params) % 5:
                return
            requests = [(params[k], params[k + 1] | params[k + 2] << 8, params[k + 3] | params[k + 4] << 8)
                        for k in range(0, len(params), 5)]
        seen: set[int] = set()           # a servo answers once, where its id first appears
        requests = [r for r in requests if not (r[0] in seen or seen.add(r[0]))]
        fast = inst in (P.FAST_SYNC_READ, P.FAST_BULK_READ)
        if not fast:
            for sid, address, length in requests:
                s = alive.get(sid)
                if s is None:
                    continue
                s.note_packet(now)
                if s.status_return_level >= 1:
                    err, data = s.read_bytes(address, length)
                    add(s, err, data if not err else b"")
            return
        self._fast_read(requests, alive, now, out)

    def _fast_read(self, requests, alive, now, out) -> None:
        """One packet for all servos; the chain stops at the first servo that cannot answer."""
        parts: list[tuple[Servo, int, bytes]] = []
        complete = True
        for sid, address, length in requests:
            s = alive.get(sid)
            if s is None or not s.supports_fast_read or s.status_return_level < 1:
                complete = False
                break
            s.note_packet(now)
            err, data = s.read_bytes(address, length)
            err_byte, data = self._reshaped(s.id, s.error_byte(err), data if not err else bytes(length))
            parts.append((s, err_byte, data[:length].ljust(length, b"\0")))
        if not parts:
            return
        n_full = len(requests)
        total_len = 1 + sum(2 + length for _, _, length in requests) + 2 * (n_full - 1) + 2
        body = bytearray([P.STATUS])
        head = P.HEADER + bytes([P.BROADCAST_ID, total_len & 0xFF, total_len >> 8])
        corrupt_any = False
        delay = 0.0
        dropped_at = None
        running, covered = P.crc16(head), 0      # CRC of head + body[:covered], kept up as body grows
        for k, (s, err, data) in enumerate(parts):
            self._draw(s.id)
            f = self._faults
            if f.drop.get(s.id, 0) > 0:
                f.drop[s.id] -= 1
                dropped_at = k
                break
            body += bytes([err, s.id]) + data
            if f.corrupt.get(s.id, 0) > 0:
                # a servo's garbled part shows as a bad packet CRC (the one CRC every reader checks)
                f.corrupt[s.id] -= 1
                corrupt_any = True
            if f.delay.get(s.id):
                delay += f.delay[s.id].pop(0)
            if k < n_full - 1:
                running, covered = P.crc16(body[covered:], running), len(body)
                crc = running
                body += bytes([crc & 0xFF, crc >> 8])
        if dropped_at == 0:
            return
        # No byte stuffing: "Fast Sync Read Status Packet does not perform Byte Stuffing(0xFD)
        # process" (e-manual, Protocol 2.0, Fast Sync Read; the same for Fast Bulk Read). The first
        # servo announces the whole chain's length; a chain that breaks leaves it so.
        packet = head + bytes(body)
        if complete and dropped_at is None:
            crc = P.crc16(body[covered:], running)      # the packet is head + body: continue the CRC
            crc ^= 0xFFFF if corrupt_any else 0
            packet += bytes([crc & 0xFF, crc >> 8])
        if delay:
            self._lock.release()
            try:
                self._stop.wait(delay)
            finally:
                self._lock.acquire()
        out.append((parts[0][0], packet))


def _load_rig(path: str):
    from controller.config import load_rig
    return load_rig(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.emulator",
                                     description="Serve an emulated Dynamixel bus on a pty.")
    parser.add_argument("--config", default=None, help="rig TOML file (servo ids and models; needed but with --servo)")
    parser.add_argument("--baudrate", type=int, default=None,
                        help="bit/s the servos are set to (default: the config's); with --servo, that servo's")
    parser.add_argument("--wire-timing", action="store_true", help="charge each byte its wire time")
    parser.add_argument("--physics", choices=("ideal", "mujoco"), default="ideal")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help=f"inject a fault (repeatable): {SPEC_SUMMARY}; see sim/faults.py")
    parser.add_argument("--fault-seed", type=int, default=0, metavar="N",
                        help="seed of the random faults (crc, drop, late); default 0")
    parser.add_argument("--link", default=None, metavar="PATH", help="also make PATH a symlink to the device")
    add_desk_arguments(parser)
    args = parser.parse_args(argv)
    problem = link_problem(args.link)
    if problem:
        print(f"sim.emulator: {problem}", file=sys.stderr)
        return 2
    rig = None
    if args.config is not None or not args.servo:
        if args.config is None:
            print("sim.emulator: --config is required (or --servo MODEL for one servo alone)", file=sys.stderr)
            return 2
        try:
            rig = _load_rig(args.config)
        except (OSError, ValueError) as exc:
            print(f"sim.emulator: bad config {args.config}: {exc}", file=sys.stderr)
            return 2
    if args.factory or args.servo:
        if args.fault:
            print("sim.emulator: --fault serves a configured rig; it does not go with --factory or --servo",
                  file=sys.stderr)
            return 2
        return serve_desk(args, rig, Emulator)
    baudrate = args.baudrate if args.baudrate is not None else int(rig.bus.baudrate)
    if baudrate not in BAUD_REGISTER:
        print(f"sim.emulator: --baudrate must be a Dynamixel baud rate ({', '.join(map(str, BAUD_REGISTER))}), "
              f"got {baudrate}", file=sys.stderr)
        return 2
    servos = servos_from_config(rig)
    for s in servos:
        s.set("Baud Rate", BAUD_REGISTER[baudrate])
    clock = WallClock()
    plant = None
    if args.physics == "mujoco":
        try:
            from sim.plant import make_mujoco_plant
        except ImportError:
            print("sim.emulator: MuJoCo physics is not available yet (sim.rig.make_mujoco_plant "
                  "is missing); use --physics ideal", file=sys.stderr)
            return 2
        plant = make_mujoco_plant(rig, servos, clock)
    emulator = Emulator(servos, clock, plant=plant, baudrate=baudrate, wire_timing=args.wire_timing,
                        check_baud=True)
    try:
        install(emulator, args.fault, seed=args.fault_seed)
    except FaultSpecError as exc:
        print(f"sim.emulator: --fault: {exc}", file=sys.stderr)
        return 2
    done = stop_on_signal()               # before the path is out: a quick SIGTERM still ends cleanly
    path = emulator.start()
    print(path, flush=True)
    try:
        with linked(args.link, path):
            while not done.wait(0.2):
                if emulator.unplugged.is_set():
                    print(f"sim.emulator: {path} closed (unplug fault)", file=sys.stderr, flush=True)
                    break
    except LinkError as exc:
        print(f"sim.emulator: {exc}", file=sys.stderr)
        return 2
    finally:
        emulator.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
