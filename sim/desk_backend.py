"""The desk that `gimbal sim --factory` / `gimbal sim --servo MODEL` serves (entry point group
"gimbal.backends", name "desk" -> ``sim.desk_backend:start``; the controller never imports sim).

``start(rig_config, physics="mujoco"|"ideal", **desk_options)`` makes a sim.desk.Desk
(options as sim.desk.make_desk: factory, servo, servo_id, baudrate, protocol, mount_ticks,
mount_sign, seed, connect) on a wall clock, serves it on a pty with an emulator that checks line
speeds (sim.emulator) and returns a :class:`DeskBackend`: ``port`` (the device path),
``status()`` (one line per servo), ``command(line)`` (a desk command's answer), ``close()``.
Bad options raise sim.desk.DeskError (a ValueError).
"""
from __future__ import annotations

from sim.clock import WallClock
from sim.desk import FACTORY_BAUDRATE, HELP, Desk, make_desk
from sim.emulator import Emulator

__all__ = ["start", "DeskBackend"]


class DeskBackend:
    """A desk being served; see the module docstring."""

    help = HELP

    def __init__(self, rig_config, physics: str = "mujoco", **options):
        self.clock = WallClock()
        self.desk: Desk = make_desk(rig_config, self.clock, physics, **options)
        self.emulator = Emulator([], self.clock, plant=self.desk.plant, baudrate=FACTORY_BAUDRATE, check_baud=True)
        self.port = self.emulator.start()
        self.desk.bind(self.emulator)

    def status(self) -> list[str]:
        return self.desk.status()

    def command(self, line: str) -> str:
        return self.desk.command(line)

    def close(self) -> None:
        """Stop the desk's physics and the emulator (safe to call twice)."""
        self.desk.close()
        self.emulator.stop()

    def __enter__(self) -> "DeskBackend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def start(rig_config, physics: str = "mujoco", **options) -> DeskBackend:
    """Serve a desk for ``rig_config``; see DeskBackend."""
    return DeskBackend(rig_config, physics=physics, **options)
