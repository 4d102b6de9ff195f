"""The page of a rig that is moving now: `gimbal serve --web` (a live controller, with controls and,
on the simulated rig, the payload camera's view) and `gimbal replay --web` (a replay as it plays).

    view = LiveView(controller, host="127.0.0.1", port=8080)   # controller.live.RigController
    ...                                                          # the page follows every status
    view.close()

    watch = TickWatcher(page)        # a replay's ticks (the recorder's write(**tick) calls) on a page

The page is redrawn at up to UPDATE_HZ from the newest status (older ones are skipped, never
queued); "Freeze view" in the page holds the picture while the rig goes on. The camera panel asks
the simulator's frame source (offered by the simulated rig's backend through the controller's
session, so the controller never imports the simulator) for a frame CAMERA_HZ times a second.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from controller.web.controls import ControlPanel
from controller.web.page import DEFAULT_HOST, DEFAULT_PORT, RigPage
from controller.web.panels import Sample

__all__ = ["LiveView", "TickWatcher", "sample_from_status", "UPDATE_HZ", "CAMERA_HZ", "frame_source_of"]

UPDATE_HZ = 30.0          # page redraws per second, at most
CAMERA_HZ = 4.0           # payload camera frames per second


def sample_from_status(st) -> Sample:
    """The Sample of a controller.live Status."""
    return Sample(t=float(st.t), theta=np.asarray(st.theta, dtype=float),
                  target_q=None if st.target is None else np.asarray(st.target, dtype=float),
                  error_deg=float(st.error_deg), margin_deg=float(st.margin_deg), mode=str(st.mode),
                  faults=tuple(st.faults), notes=tuple(st.notes))


def frame_source_of(controller):
    """The payload camera's frame source of a controller on the simulated rig (a callable giving
    (H, W, 3) uint8 frames), or None on real servos: asked of the session's backend by name."""
    backend = getattr(getattr(controller, "session", None), "backend", None)
    make = getattr(backend, "frame_source", None)
    if make is None:
        return None
    try:
        return make()
    except ValueError:                  # a model without a payload camera
        return None


class LiveView:
    """A RigPage following `controller` (a RigController: status(), subscribe(), point, rate,
    home, stop), with its controls and, where `frames` (or the simulated rig) gives one, the
    payload camera's view. WebError for an address it cannot serve on."""

    def __init__(self, controller, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, frames="auto"):
        self.controller = controller
        self.page = RigPage(controller.config, host=host, port=port)
        gui = self.page.server.gui
        self.freeze = gui.add_checkbox("Freeze view", initial_value=False,
                                       hint="hold the picture; the rig and its controls go on")
        self.controls = ControlPanel(self.page, controller)
        self.frames = frame_source_of(controller) if frames == "auto" else frames
        self.camera = None
        if self.frames is not None:
            with gui.add_folder("Payload camera"):
                self.camera = gui.add_image(np.zeros((180, 320, 3), np.uint8), label="payload camera", format="jpeg",
                                            jpeg_quality=80)
        self._stop = threading.Event()
        self._subscription = controller.subscribe(maxsize=4)
        self._threads = [threading.Thread(target=self._follow, name="gimbal-web-status", daemon=True)]
        if self.camera is not None:
            self._threads.append(threading.Thread(target=self._film, name="gimbal-web-camera", daemon=True))
        for thread in self._threads:
            thread.start()

    @property
    def url(self) -> str:
        return self.page.url

    def _follow(self) -> None:
        while not self._stop.is_set():
            st = self._subscription.latest(timeout=0.2)      # the newest status; older ones are skipped
            if st is None:
                if self._subscription.closed:
                    return
                continue
            if not self.freeze.value:
                sample = sample_from_status(st)
                self.page.show(sample)
                self.controls.follow(sample.theta, sample.target_q)
            self._stop.wait(1.0 / UPDATE_HZ)

    def _film(self) -> None:
        try:
            while not self._stop.wait(1.0 / CAMERA_HZ):
                if self.freeze.value or not self.page.server.get_clients():
                    continue
                try:
                    frame = self.frames()
                except Exception as exc:        # a renderer that fails says so once, and the page goes on
                    self.controls.message.content = f"**payload camera:** {exc}"
                    return
                if frame is not None:
                    self.camera.image = frame
        finally:
            # the frames' renderer is closed in this thread, which owns its GL context (freed at exit
            # from another thread, it printed an EGL_BAD_ACCESS traceback at every end of serve --web)
            close = getattr(self.frames, "close", None)
            if callable(close):
                close()

    def close(self) -> None:
        self._stop.set()
        self._subscription.close()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self.controls.close()
        self.page.close()

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TickWatcher:
    """A replay's ticks on `page` (a RigPage), at most UPDATE_HZ redraws a second of wall time:
    give it to controller.session.play (or controller.replay.replay) as a watcher; it takes the
    recorder's ``write(**tick)`` calls."""

    def __init__(self, page):
        self.page = page
        self._last = -1.0

    def write(self, *, t, phase, meas_theta, target_q, error_rad, margin_rad, departure="", **_) -> None:
        now = time.monotonic()
        if now - self._last < 1.0 / UPDATE_HZ:
            return
        self._last = now
        mode = str(phase) + (f" ({departure})" if departure else "")
        self.page.show(Sample(t=float(t), theta=np.asarray(meas_theta, dtype=float),
                              target_q=np.asarray(target_q, dtype=float), error_deg=float(np.degrees(error_rad)),
                              margin_deg=float(np.degrees(margin_rad)), mode=mode))
