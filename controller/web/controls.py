"""The page's controls for a live rig: a rotation gizmo on the target ghost, heading-pitch-bank and
look-at inputs, home and stop buttons, and a rate pad. Every control calls the live controller's
own methods (point, rate, home, stop: controller.live.RigController), the same calls the JSON-lines
server and the MAVLink gimbal make, so the page gets the same validation, clamping and faults.

    controls = ControlPanel(page, controller)      # page: controller.web.page.RigPage
    controls.follow(status)                        # keep the gizmo on the payload and the target
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np

__all__ = ["ControlPanel", "RATE_REFRESH_S", "GIZMO_HOLD_S", "RATE_MAX_DPS"]

RATE_REFRESH_S = 0.2      # the rate pad repeats its command this often (a rate expires after 0.5 s)
GIZMO_HOLD_S = 0.6        # after a drag, the gizmo is left where the user put it this long [s]
RATE_MAX_DPS = 90.0       # the rate pad's range [deg/s]


class ControlPanel:
    """The controls of `page` (a RigPage) wired to `controller` (point, rate, home, stop). Each
    command's outcome (or its one-line error) is shown in the panel; nothing raises into viser."""

    def __init__(self, page, controller):
        self.page = page
        self.controller = controller
        scene, gui = page.server.scene, page.server.gui
        pos, _ = page.model.payload_pose(np.zeros(3))
        self.gizmo = scene.add_transform_controls("/target_gizmo", scale=0.12, disable_axes=True,
                                                  disable_sliders=True, depth_test=False, position=tuple(pos))
        self.gizmo.on_update(lambda _: self._dragged())
        self._dragged_at = -math.inf
        with gui.add_folder("Point"):
            self.hpr = [gui.add_number(label, initial_value=0.0, min=-360.0, max=360.0, step=0.5)
                        for label in ("heading [deg]", "pitch [deg]", "bank [deg]")]
            gui.add_button("Point at HPR").on_click(lambda _: self._run(
                "point hpr", lambda: self.controller.point(hpr=[h.value for h in self.hpr], degrees=True)))
            self.look = gui.add_vector3("look at (x, y, z)", initial_value=(1.0, 0.0, -0.5), step=0.1)
            gui.add_button("Look at").on_click(lambda _: self._run(
                "look at", lambda: self.controller.point(look_at=tuple(self.look.value))))
        with gui.add_folder("Rate pad (payload, base frame)"):
            self.rates = [gui.add_slider(label, min=-RATE_MAX_DPS, max=RATE_MAX_DPS, step=1.0, initial_value=0.0)
                          for label in ("about x (roll) [deg/s]", "about y (tilt) [deg/s]", "about z (pan) [deg/s]")]
        self.home_button = gui.add_button("Home")
        self.home_button.on_click(lambda _: self._run("home", self.controller.home))
        self.stop_button = gui.add_button("Stop", color="red")
        self.stop_button.on_click(lambda _: self._stop())
        self.message = gui.add_markdown("")
        self._rate_active = False
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._refresh_rate, name="gimbal-web-rate", daemon=True)
        self._thread.start()
        page.server.on_client_disconnect(lambda _: self._client_left())

    # ---- commands ------------------------------------------------------------------------------
    def _run(self, what: str, call) -> bool:
        try:
            call()
        except Exception as exc:            # ValueError (bad target), RigFault, TimeoutError: say it, never raise
            self.message.content = f"**{what}:** {' '.join(str(exc).split()) or type(exc).__name__}"
            return False
        self.message.content = f"{what}: sent"
        return True

    def _dragged(self) -> None:
        self._dragged_at = time.monotonic()
        q = np.asarray(self.gizmo.wxyz, dtype=float)
        self._run("gizmo", lambda: self.controller.point(quat=q))

    def _stop(self) -> None:
        self._rate_active = False
        for slider in self.rates:
            slider.value = 0.0
        self._run("stop", self.controller.stop)

    def _client_left(self) -> None:
        """A page that goes away must not leave the rig turning: the rate pad stops with it."""
        if self._rate_active and not self.page.server.get_clients():
            self._stop()

    def _refresh_rate(self) -> None:
        while not self._closed.wait(RATE_REFRESH_S):
            omega = np.array([s.value for s in self.rates], dtype=float)
            if np.any(omega != 0.0):
                self._rate_active = self._run("rate", lambda: self.controller.rate(omega, degrees=True))
            elif self._rate_active:
                self._rate_active = False
                self._run("rate 0: stop", self.controller.stop)

    # ---- following the rig ---------------------------------------------------------------------
    def follow(self, theta, target_q) -> None:
        """Keep the gizmo at the payload and, unless the user just dragged it, at the target."""
        pos, q = self.page.model.payload_pose(theta)
        self.gizmo.position = tuple(pos)
        if time.monotonic() - self._dragged_at > GIZMO_HOLD_S:
            self.gizmo.wxyz = tuple(np.asarray(target_q if target_q is not None else q, dtype=float))

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=2.0)
