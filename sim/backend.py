"""The simulated rig the `gimbal` command starts for ``--port sim`` (entry point group
"gimbal.backends", name "sim" -> ``sim.backend:start``; the controller never imports sim).

``start(rig_config, clock="virtual"|"wall", physics="mujoco"|"ideal", faults=(), fault_seed=0)``
builds the config's servos (sim.servo), the physics behind them (MuJoCo: sim.rig.make_mujoco_plant;
or sim.servo.IdealPlant, which follows each servo's setpoint exactly) and the Protocol 2.0 emulator
on a pty (sim.emulator) with ``faults`` (SPECs of sim.faults, e.g. "silent:2@0.5", T on the
backend's clock after the first packet) scheduled, and returns a :class:`SimBackend`:

- ``port``: the pty device path, opened by controller.dynamixel.DynamixelBus like a U2D2;
- ``clock``: ``now()`` -> s and ``sleep_until(t_s)``; the virtual clock jumps to ``t`` at once (the
  streamer then runs as fast as the CPU allows, deterministically); the wall clock sleeps;
- ``emulator``: the sim.emulator.Emulator, for inspection and fault injection in tests;
- ``faults``: the sim.faults.Fault of each SPEC given; ``unplugged``: True once an unplug fault
  closed the pty;
- ``render(path, ...)`` -> a per-tick hook that writes an MP4/GIF of the MuJoCo rig (1280 x 720,
  30 fps, from the model's "track" camera, the payload camera's view inset);
- ``frame_source(camera="payload_camera")`` -> a callable giving frames of the rig as it is now
  (a live page's camera panel: the controller reaches it through its session, never importing sim);
- ``close()``: finish any video, stop the emulator (safe to call twice).
"""
from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from controller.stream import sleep_until  # noqa: E402
from sim.clock import VirtualClock, WallClock  # noqa: E402
from sim.emulator import Emulator, servos_from_config  # noqa: E402
from sim.faults import install, parse_faults  # noqa: E402

__all__ = ["start", "SimBackend", "SteppedVirtualClock", "SleepingWallClock"]


class SteppedVirtualClock(VirtualClock):
    """Virtual time [s] that ``sleep_until`` moves forward instantly (never backwards)."""

    def sleep_until(self, t: float) -> None:
        with self._lock:
            if t > self._t:
                self._t = float(t)


class SleepingWallClock(WallClock):
    """Wall time [s] since creation (time.monotonic); ``sleep_until`` sleeps, spinning the
    last ~1 ms."""

    def sleep_until(self, t: float) -> None:
        sleep_until(self.now, t)


class _VideoHook:
    """Called after every streaming tick with the tick time [s]; each 1/fps it keeps the joint
    state and a caption (rig, clock time, joint angles); :meth:`close` renders the video from
    them (sim.video: the `camera` view, the `inset` camera's in its corner), so filming never
    slows the run."""

    def __init__(self, backend: "SimBackend", path, fps: float, camera: str, width: int, height: int,
                 inset: str | None):
        from sim.render import RenderError

        self.path = Path(path)
        if self.path.suffix.lower() not in (".mp4", ".gif"):
            raise RenderError(f"{self.path}: video must end in .mp4 or .gif")
        if backend.sim_rig is None:
            raise RenderError("--render needs MuJoCo physics (physics='mujoco')")
        self.rig = backend.sim_rig
        model = self.rig.model
        max_w, max_h = int(model.vis.global_.offwidth), int(model.vis.global_.offheight)
        if not (0 < width <= max_w and 0 < height <= max_h):
            raise RenderError(f"frame {width}x{height} px does not fit the model's offscreen buffer "
                              f"{max_w}x{max_h} px ({self.rig.model_path})")
        cameras = _cameras(self.rig)
        for name in (camera, inset):
            if name is not None and name not in cameras:
                raise RenderError(f"no camera {name!r} (cameras: {', '.join(cameras)})")
        if not fps > 0:
            raise RenderError(f"{self.path}: fps must be > 0, got {fps!r}")
        self.camera, self.inset, self.size = camera, inset, (int(width), int(height))
        self.title = f"{backend.config.name} (simulated: MuJoCo behind the Dynamixel bus)"
        self.joint_names = tuple(j.name for j in backend.config.joints)
        self.fps = float(fps)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.states: list[np.ndarray] = []
        self.captions: list[list[str]] = []
        self._next_t = None
        self._closed = False

    @property
    def frames(self) -> int:
        return len(self.states)

    def _keep(self, t: float) -> None:
        angles = "   ".join(f"{n} {a:7.1f}°" for n, a in zip(self.joint_names, np.degrees(self.rig.joint_positions())))
        self.states.append(self.rig.data.qpos.copy())
        self.captions.append([self.title, f"t {t:6.2f} s   {angles}"])

    def __call__(self, t: float) -> None:
        if self._next_t is None:
            self._next_t = t
        if t + 1e-9 >= self._next_t:
            self._keep(t)
            self._next_t += 1.0 / self.fps

    def close(self) -> Path | None:
        if self._closed:
            return None
        self._closed = True
        if not self.states:
            self._keep(0.0)
        from sim.video import render_video

        return render_video(self.path, self.rig.model_path, self.states, self.captions, self.fps, self.camera,
                            self.size[0], self.size[1], self.inset)


class _FrameSource:
    """frame() -> (H, W, 3) uint8 from a camera of the rig, posed at the joints' latest values."""

    def __init__(self, sim_rig, camera: str, width: int, height: int):
        import mujoco

        self.rig, self.camera, self.size = sim_rig, camera, (width, height)
        self.model = sim_rig.model
        self.data = mujoco.MjData(self.model)
        self.renderer = None

    def __call__(self) -> np.ndarray:
        import mujoco

        if self.renderer is None:                   # made in the calling thread, which then owns it
            self.renderer = mujoco.Renderer(self.model, height=self.size[1], width=self.size[0])
        self.data.qpos[:] = self.rig.data.qpos     # a copy: the physics thread keeps stepping its own
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        self.renderer.update_scene(self.data, camera=self.camera)
        return self.renderer.render().copy()

    def close(self) -> None:
        """Free the renderer: call it from the thread that made it (its GL context is that thread's)."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None


class SimBackend:
    """A running simulated rig; see the module docstring. ``sim_rig`` is the MuJoCo SimRig (None
    with ideal physics)."""

    def __init__(self, rig_config, clock: str = "virtual", physics: str = "mujoco",
                 wire_timing: bool = False, initial_theta=None, faults=(), fault_seed: int = 0):
        if clock not in ("virtual", "wall"):
            raise ValueError(f"sim backend: clock must be 'virtual' or 'wall', got {clock!r}")
        if physics not in ("mujoco", "ideal"):
            raise ValueError(f"sim backend: physics must be 'mujoco' or 'ideal', got {physics!r}")
        self.faults = parse_faults(faults)          # FaultSpecError (a ValueError) before anything starts
        self.config = rig_config
        self.clock = SteppedVirtualClock() if clock == "virtual" else SleepingWallClock()
        self.clock_kind = clock
        self.physics = physics
        self.servos = servos_from_config(rig_config)
        self.plant = None
        self.sim_rig = None
        if physics == "mujoco":
            from sim.plant import make_mujoco_plant
            options = {} if initial_theta is None else {"initial_theta": initial_theta}
            self.plant = make_mujoco_plant(rig_config, self.servos, self.clock, **options)
            self.sim_rig = self.plant.rig
        self.emulator = Emulator(self.servos, self.clock, plant=self.plant,
                                 baudrate=int(rig_config.bus.baudrate), wire_timing=wire_timing,
                                 check_baud=True)     # servos answer only at their own baud rate
        install(self.emulator, self.faults, seed=int(fault_seed))
        self.port = self.emulator.start()
        self._videos: list[_VideoHook] = []

    @property
    def unplugged(self) -> bool:
        """True once an unplug fault closed the pty."""
        return self.emulator.unplugged.is_set()

    def render(self, path, fps: float = 30.0, camera: str = "track", width: int = 1280,
               height: int = 720, inset: str | None = "auto"):
        """A hook ``hook(t_s)`` to call after each streaming tick: writes a frame of the rig
        every 1/fps s of clock time to ``path`` (.mp4 or .gif), finished by :meth:`close`. The
        frame is `camera`'s view (default "track", 1280 x 720 at 30 fps) with the `inset`
        camera's view in its corner ("auto": the model's "payload_camera" where it has one;
        None: no inset) and a caption."""
        if inset == "auto":
            inset = "payload_camera" if self.sim_rig is not None and "payload_camera" in _cameras(self.sim_rig) else None
        hook = _VideoHook(self, path, fps, camera, width, height, inset)
        self._videos.append(hook)
        return hook

    def frame_source(self, camera: str = "payload_camera", width: int = 320, height: int = 180):
        """A callable ``frame()`` -> (height, width, 3) uint8: the rig as it is now, seen from
        `camera` (for a live page's camera panel). It renders from its own copy of the joint
        state, in the thread that calls it (an OpenGL context belongs to one thread), so it never
        disturbs the physics. RenderError (a ValueError) when the model has no such camera or
        there is no MuJoCo physics."""
        from sim.render import RenderError

        if self.sim_rig is None:
            raise RenderError("a camera view needs MuJoCo physics (physics='mujoco')")
        if camera not in _cameras(self.sim_rig):
            raise RenderError(f"{self.sim_rig.model_path}: no camera {camera!r}")
        return _FrameSource(self.sim_rig, camera, width, height)

    def close(self) -> list[Path]:
        """Finish videos (returns their paths) and stop the emulator. An OSError writing a video
        (a full disk, a closed pipe to the encoder) is raised after every other video is finished
        and the emulator stopped."""
        paths, failed = [], None
        try:
            for hook in self._videos:
                try:
                    p = hook.close()
                except OSError as exc:
                    failed = failed or exc
                    continue
                if p is not None:
                    paths.append(p)
        finally:
            self._videos = []
            self.emulator.stop()
        if failed is not None:
            raise failed
        return paths

    def __enter__(self) -> "SimBackend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _cameras(sim_rig) -> tuple[str, ...]:
    m = sim_rig.model
    return tuple(m.camera(i).name for i in range(m.ncam))


def start(rig_config, clock: str = "virtual", physics: str = "mujoco", **options) -> SimBackend:
    """Start the simulated rig of ``rig_config``; see SimBackend."""
    return SimBackend(rig_config, clock=clock, physics=physics, **options)
