"""Servos on a desk for bring-up: a rig's servos factory-new (or one servo alone), mounted in its
joints wherever their horns happened to be, plugged into an emulated bus and out again, and
turned by hand.

``Desk.factory(rig_config)`` makes one servo per joint of the config, as ROBOTIS ships it (ID 1,
57600 bit/s, Position Control Mode, factory limits; the config's model), mounted so the joint's
zero pose is at physical tick ``mount_ticks[k]`` and turning the joint positive turns the horn
``mount_sign[k]`` (+1 counter-clockwise seen from the horn, the servo's positive direction).
Those are what ``gimbal calibrate`` finds out; by default the ticks are drawn from a seeded random
generator, as a person would mount them. ``Desk.single(model, id, baudrate)`` is one servo alone.

The desk does not own the bus: :meth:`Desk.bind` gives it an emulator (anything with ``attach``,
``detach`` and ``lock``, i.e. sim.emulator.Emulator), and the servos named on creation (or none)
are plugged in. Physics is the ideal plant (each servo follows its own setpoint) or, for a rig,
MuJoCo (sim.plant) with the joints whose servo has torque off held where they are, as a person's
hand or a jig would (an unpowered gimbal would otherwise swing under gravity).

People drive it with lines of text (:meth:`Desk.command`, read from stdin by ``python -m
sim.emulator --factory`` and ``gimbal sim --factory``)::

    connect NAME|all       plug a servo in (it powers up)        disconnect NAME|all
    turn NAME DEG          turn a joint by hand (torque off only)
    status                 each servo: plugged in?, id, baud rate, protocol, torque, angle
    pose                   where the rig really is: joint angles, payload attitude      help
"""
from __future__ import annotations

import math
import random
import sys
import threading
from contextlib import nullcontext
from dataclasses import replace

import numpy as np

from sim.clock import WallClock
from sim.servo import BAUD_BPS, IdealPlant, Servo
from sim.shell import LinkError, linked, stop_on_signal

__all__ = ["Desk", "DeskError", "FACTORY_ID", "FACTORY_BAUDRATE", "HELP", "make_desk", "add_desk_arguments",
           "desk_from_args", "serve_desk", "serve_commands"]

FACTORY_ID = 1                   # e-manual: every X-series servo ships as ID 1 ...
FACTORY_BAUDRATE = 57600         # ... at 57600 bit/s (Baud Rate 1)
TICKS_PER_TURN = 4096
PHYSICS_TICK_S = 0.02            # MuJoCo desks: physics kept up with the wall clock this often [s]
HELP = ("commands: connect NAME|all, disconnect NAME|all, turn NAME DEG (by hand, torque off), "
        "status, pose, help")


class DeskError(ValueError):
    """A desk command that cannot be done (unknown servo, a joint with torque on...)."""


def _baud_register(baudrate: int) -> int:
    for value, bps in BAUD_BPS.items():
        if bps == int(baudrate):
            return value
    raise DeskError(f"{baudrate} bit/s is not a Dynamixel baud rate (one of {', '.join(map(str, BAUD_BPS.values()))})")


class _HeldByHand:
    """A MuJoCo plant whose joints stay where they are while their servo's torque is off."""

    def __init__(self, plant, servos):
        self.plant = plant
        self.rig = plant.rig
        self.servos = servos
        self._held = [False] * len(servos)

    def hold_free_joints(self) -> None:
        for k, servo in enumerate(self.servos):
            held = not servo.torque_enabled
            if held != self._held[k]:
                name = self.rig.joint_names[k]
                (self.rig.lock_joint if held else self.rig.unlock_joint)(name)
                self._held[k] = held

    def advance(self, t: float) -> None:
        self.hold_free_joints()
        self.plant.advance(t)


class Desk:
    """Servos on a desk (see the module docstring). ``names`` label the servos (a rig's joint
    names); ``servos`` are sim.servo.Servo; ``plant`` moves them; ``rig_config`` and
    ``mount_ticks`` / ``mount_sign`` (per servo) say how each sits in its joint."""

    def __init__(self, names, servos, plant, clock, *, rig_config=None, mount_ticks=None,
                 mount_sign=None, sim_rig=None, connect=()):
        self.names = tuple(names)
        self.servos = list(servos)
        self.plant = plant
        self.clock = clock
        self.rig_config = rig_config
        n = len(self.servos)
        self.mount_ticks = np.array(mount_ticks if mount_ticks is not None else [s.physical_ticks for s in self.servos],
                                    dtype=float)
        self.mount_sign = np.array(mount_sign if mount_sign is not None else [1] * n, dtype=float)
        self.sim_rig = sim_rig
        self.emulator = None
        self._initial = self._resolve(connect) if connect else []
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None

    # ---- making desks -------------------------------------------------------------------------
    @classmethod
    def factory(cls, rig_config, *, clock, physics: str = "ideal", mount_ticks=None, mount_sign=None,
                seed: int = 0, connect=()) -> "Desk":
        """The config's servos, factory-new, mounted in its joints (see the module docstring);
        the rig starts at its zero pose."""
        joints = rig_config.joints
        rng = random.Random(seed)
        ticks = [rng.randrange(TICKS_PER_TURN) for _ in joints] if mount_ticks is None else list(mount_ticks)
        signs = [1] * len(joints) if mount_sign is None else list(mount_sign)
        if len(ticks) != len(joints) or len(signs) != len(joints):
            raise DeskError(f"mount ticks and signs need one value per joint ({len(joints)})")
        if any(s not in (1, -1) for s in signs):
            raise DeskError(f"mount signs must be 1 or -1, got {signs}")
        # Made under the config's ids so a MuJoCo plant binds each to its joint, then factory-new.
        servos = [Servo(j.servo_id, j.servo_model, initial_ticks=t) for j, t in zip(joints, ticks)]
        sim_rig = None
        if physics == "mujoco":
            from sim.plant import make_mujoco_plant
            mounted = replace(rig_config, joints=tuple(
                replace(j, zero_ticks=t, sign=s) for j, t, s in zip(joints, ticks, signs)))
            mujoco_plant = make_mujoco_plant(mounted, servos, clock)
            sim_rig = mujoco_plant.rig
            plant = _HeldByHand(mujoco_plant, servos)
            plant.hold_free_joints()
        elif physics == "ideal":
            plant = IdealPlant(servos)
        else:
            raise DeskError(f"physics must be 'ideal' or 'mujoco', got {physics!r}")
        for s in servos:
            s.set("ID", FACTORY_ID)
            s.set("Baud Rate", _baud_register(FACTORY_BAUDRATE))
        return cls([j.name for j in joints], servos, plant, clock, rig_config=rig_config, mount_ticks=ticks,
                   mount_sign=signs, sim_rig=sim_rig, connect=connect)

    @classmethod
    def single(cls, model: str, servo_id: int, baudrate: int, *, clock, protocol: int = 2,
               initial_ticks: float = 2048) -> "Desk":
        """One servo alone (named "servo"), at ``servo_id`` and ``baudrate`` [bit/s], speaking
        Protocol ``protocol`` (2, or 1 for Protocol 1.0), plugged in from the start."""
        if protocol not in (1, 2):
            raise DeskError(f"protocol must be 1 or 2, got {protocol!r}")
        try:
            servo = Servo(servo_id, model, initial_ticks=initial_ticks)
        except ValueError as exc:
            raise DeskError(str(exc)) from None
        servo.set("Baud Rate", _baud_register(baudrate))
        servo.set("Protocol Type", protocol)
        return cls(["servo"], [servo], IdealPlant([servo]), clock, connect=("servo",))

    # ---- the bus ------------------------------------------------------------------------------
    def bind(self, emulator) -> None:
        """Use ``emulator``'s bus (it should start with no servos) and plug in the servos named
        on creation; a MuJoCo desk keeps its physics up with the clock from then on."""
        self.emulator = emulator
        for k in self._initial:
            emulator.attach(self.servos[k])
        if self.sim_rig is not None and self._ticker is None:
            self._ticker = threading.Thread(target=self._keep_up, name="desk-physics", daemon=True)
            self._ticker.start()

    def close(self) -> None:
        """Stop the physics thread (the emulator is its owner's to stop)."""
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(timeout=5)
            self._ticker = None

    def _keep_up(self) -> None:
        # Physics advances when a packet arrives; while nobody talks, this keeps it near the
        # clock, so the first packet after a pause is not stuck computing seconds of physics.
        while not self._stop.wait(PHYSICS_TICK_S):
            with self.emulator.lock:
                self.plant.advance(self.clock.now())

    def _resolve(self, names) -> list[int]:
        if isinstance(names, str):
            names = [names]
        out = []
        for name in names:
            if name == "all":
                return list(range(len(self.servos)))
            if name not in self.names:
                raise DeskError(f"no servo {name!r} on the desk (servos: {', '.join(self.names)}, or all)")
            out.append(self.names.index(name))
        return out

    def connected(self) -> list[str]:
        """Names of the servos plugged into the bus."""
        on_bus = self.emulator.servos if self.emulator is not None else []
        return [n for n, s in zip(self.names, self.servos) if any(s is b for b in on_bus)]

    def connect(self, name: str) -> list[str]:
        """Plug the servo ``name`` (or "all") in; returns the names plugged in now."""
        done = []
        for k in self._resolve(name):
            if self.names[k] not in self.connected():
                self.emulator.attach(self.servos[k])
                done.append(self.names[k])
        return done

    def disconnect(self, name: str) -> list[str]:
        """Pull the servo ``name`` (or "all") out; returns the names pulled out now."""
        done = []
        for k in self._resolve(name):
            if self.names[k] in self.connected():
                self.emulator.detach(self.servos[k])
                done.append(self.names[k])
        return done

    # ---- hands --------------------------------------------------------------------------------
    def turn(self, name: str, degrees: float) -> None:
        """Turn joint ``name`` by ``degrees`` by hand (positive: the joint's positive direction).
        DeskError while its servo has torque on (it holds)."""
        if name == "all":
            raise DeskError("turn one joint at a time")
        (k,) = self._resolve(name)
        if not math.isfinite(degrees):
            raise DeskError(f"turn {name}: degrees must be a finite number, got {degrees!r}")
        servo = self.servos[k]
        with self.emulator.lock if self.emulator is not None else nullcontext():
            if servo.torque_enabled:
                raise DeskError(f"{name}: its servo has torque on and holds; turn torque off first")
            if self.sim_rig is not None:
                theta = self.sim_rig.joint_positions()
                theta[k] += math.radians(degrees)
                self.sim_rig.unlock_joint(self.sim_rig.joint_names[k])
                self.sim_rig.set_joint_positions(theta)
                self.sim_rig.lock_joint(self.sim_rig.joint_names[k])
            phys = servo.physical_ticks + self.mount_sign[k] * degrees * TICKS_PER_TURN / 360.0
            servo.report(self.clock.now(), phys, 0.0, 0.0, 0.0)

    def joint_angles(self) -> np.ndarray:
        """Where the joints really are (n,) [rad], from the mounting (what calibration finds)."""
        if self.sim_rig is not None:
            return self.sim_rig.joint_positions()
        phys = np.array([s.physical_ticks for s in self.servos])
        return self.mount_sign * (phys - self.mount_ticks) * (2 * math.pi / TICKS_PER_TURN)

    def payload_quat(self) -> np.ndarray:
        """The payload's real attitude (4,) (w, x, y, z), base <- payload; a rig's desks only."""
        if self.rig_config is None:
            raise DeskError("a single servo has no payload")
        if self.sim_rig is not None:
            return self.sim_rig.payload_quat()
        return self.rig_config.gimbal.forward(self.joint_angles())

    # ---- people -------------------------------------------------------------------------------
    def pose(self) -> str:
        """Where the rig really is: joint angles [deg] and (a rig's desk) the payload attitude."""
        angles = ", ".join(f"{a + 0.0:.2f}" for a in np.degrees(self.joint_angles()))
        if self.rig_config is None:
            return f"pose: {self.names[0]} at {angles} deg"
        q = ", ".join(f"{v:.6f}" for v in self.payload_quat())
        return f"pose: joints {', '.join(self.names)} at [{angles}] deg; payload quaternion (w, x, y, z) [{q}]"

    def status(self) -> list[str]:
        """One line per servo: name, model, plugged in or not, id, baud rate, protocol, torque,
        joint angle."""
        on = set(self.connected())
        angles = np.degrees(self.joint_angles()) + 0.0       # + 0.0: no "-0.0"
        lines = []
        for k, (name, s) in enumerate(zip(self.names, self.servos)):
            lines.append(f"{name}: {s.model} {'connected' if name in on else 'on the desk'}, id {s.id}, "
                         f"{s.baudrate_bps} bit/s, Protocol {s.protocol}.0, torque {'on' if s.torque_enabled else 'off'}, "
                         f"at {angles[k]:.1f} deg")
        return lines

    def command(self, line: str) -> str:
        """Do one text command (module docstring); returns what to print (one or more lines)."""
        words = line.split()
        if not words:
            return ""
        verb, rest = words[0].lower(), words[1:]
        try:
            if verb in ("connect", "disconnect") and len(rest) == 1:
                done = (self.connect if verb == "connect" else self.disconnect)(rest[0])
                state = "connected" if verb == "connect" else "disconnected"
                return f"{state}: {', '.join(done)}" if done else f"nothing to {verb}"
            if verb == "turn" and len(rest) == 2:
                try:
                    degrees = float(rest[1])
                except ValueError:
                    raise DeskError(f"turn {rest[0]}: {rest[1]!r} is not a number of degrees") from None
                self.turn(rest[0], degrees)
                return f"turned {rest[0]} by {degrees:g} deg"
            if verb == "status" and not rest:
                return "\n".join(self.status())
            if verb == "pose" and not rest:
                return self.pose()
            if verb == "help" and not rest:
                return HELP
        except DeskError as exc:
            return f"error: {exc}"
        return f"error: cannot do {line.strip()!r} ({HELP})"



# ---- the command line's desk options (python -m sim.emulator; the `gimbal sim` backend) ----------
def add_desk_arguments(parser) -> None:
    """--factory, --servo/--id/--protocol, --mount-ticks, --mount-sign, --seed and --connect on an
    argparse parser (the single servo's speed is the parser's own --baudrate)."""
    parser.add_argument("--factory", action="store_true",
                        help="the config's servos factory-new (ID 1, 57600 bit/s) on a desk; stdin commands plug them in")
    parser.add_argument("--servo", metavar="MODEL", default=None, help="serve one servo alone, of this model")
    parser.add_argument("--id", type=int, default=FACTORY_ID, help=f"--servo: its id (default {FACTORY_ID})")
    parser.add_argument("--protocol", type=int, choices=(1, 2), default=2, help="--servo: Protocol 2 (default) or 1 (1.0)")
    parser.add_argument("--mount-ticks", type=int, nargs="+", metavar="TICKS", default=None,
                        help="--factory: physical tick at each joint's zero pose (default: seeded random)")
    parser.add_argument("--mount-sign", type=int, nargs="+", metavar="SIGN", default=None,
                        help="--factory: +1 or -1 per joint, the horn's turn for a positive joint turn (default all +1)")
    parser.add_argument("--seed", type=int, default=0, help="--factory: seed of the random mounting (default 0)")
    parser.add_argument("--connect", action="append", default=None, metavar="NAME",
                        help="--factory: plug this servo (a joint name, or all) in at start (default none)")


def make_desk(rig_config, clock, physics: str = "ideal", *, factory: bool = False, servo: str | None = None,
              servo_id: int = FACTORY_ID, baudrate: int | None = None, protocol: int = 2, mount_ticks=None,
              mount_sign=None, seed: int = 0, connect=()) -> Desk:
    """The desk of ``--factory`` (the config's servos, factory-new) or ``--servo MODEL`` (one
    servo at ``servo_id`` and ``baudrate``); DeskError on options that do not go together."""
    if factory and servo:
        raise DeskError("give --factory or --servo, not both")
    if servo:
        if baudrate is None:
            raise DeskError("--servo needs --baudrate (its line speed, e.g. 57600)")
        return Desk.single(servo, servo_id, baudrate, clock=clock, protocol=protocol)
    if not factory:
        raise DeskError("a desk needs --factory or --servo MODEL")
    if baudrate is not None:
        raise DeskError(f"--factory servos are at {FACTORY_BAUDRATE} bit/s; --baudrate is for --servo")
    if rig_config is None:
        raise DeskError("--factory needs --config (the rig whose servos are on the desk)")
    return Desk.factory(rig_config, clock=clock, physics=physics, mount_ticks=mount_ticks,
                        mount_sign=mount_sign, seed=seed, connect=tuple(connect or ()))


def desk_from_args(args, rig_config, clock, physics: str) -> Desk:
    """The Desk the options of :func:`add_desk_arguments` ask for; DeskError on bad options."""
    return make_desk(rig_config, clock, physics, factory=args.factory, servo=args.servo, servo_id=args.id,
                     baudrate=args.baudrate, protocol=args.protocol, mount_ticks=args.mount_ticks,
                     mount_sign=args.mount_sign, seed=args.seed, connect=args.connect or ())


def serve_desk(args, rig_config, emulator_class) -> int:
    """``python -m sim.emulator --factory`` / ``--servo``: the desk the options of
    :func:`add_desk_arguments` ask for on an ``emulator_class`` bus (sim.emulator.Emulator, passed
    in: the emulator's command line calls this); stdin lines are desk commands, answered on stdout
    after the device path; serves until SIGINT/SIGTERM. Returns the exit status (2: bad options)."""
    clock = WallClock()
    try:
        desk = desk_from_args(args, rig_config, clock, args.physics)
    except DeskError as exc:
        print(f"sim.emulator: {exc}", file=sys.stderr)
        return 2
    emulator = emulator_class([], clock, plant=desk.plant, baudrate=FACTORY_BAUDRATE, check_baud=True)
    done = stop_on_signal()
    path = emulator.start()
    desk.bind(emulator)
    print(path, flush=True)
    print("\n".join(desk.status()) + "\n" + HELP, file=sys.stderr, flush=True)
    reader = threading.Thread(target=serve_commands, daemon=True,
                              args=(desk, sys.stdin, lambda text: print(text, flush=True)))
    reader.start()
    try:
        with linked(args.link, path):
            while not done.wait(0.2):
                pass
    except LinkError as exc:
        print(f"sim.emulator: {exc}", file=sys.stderr)
        return 2
    finally:
        desk.close()
        emulator.stop()
    return 0


def serve_commands(desk: Desk, lines, write) -> None:
    """Read desk commands from ``lines`` (an iterable of text lines, e.g. sys.stdin) until it
    ends, writing each answer with ``write(text)``."""
    for line in lines:
        answer = desk.command(line)
        if answer:
            write(answer)
