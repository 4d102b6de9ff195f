"""The page's controls for a live rig: a rotation gizmo on the target ghost, heading-pitch-bank and
look-at inputs, home and stop buttons, and a rate pad. Every control calls the live controller's
own methods (point, rate, home, stop: controller.live.RigController), the same calls the JSON-lines
server and the MAVLink gimbal make, so the page gets the same validation, clamping and faults.

    controls = ControlPanel(page, controller)      # page: controller.web.page.RigPage
    controls.follow(status)                        # keep the gizmo on the payload and the target

The rate pad is a dead man's handle held by the page that moved it (its "owner"). A rate target
expires after ``control.command_timeout_s`` without a refresh, and the pad refreshes it only on
that page's behalf: every RATE_REFRESH_S the server asks the owner's browser a question (a
localStorage read, viser's public round trip; the page answers it from its render loop) and
re-sends the rate only once the answer is back, within command_timeout_s. So a page that hangs,
loses its network or closes stops refreshing, and its rate expires as any other rate command
does; a page that leaves also stops the rig at once, whoever else is watching. The pad gives way
to every other target: when the controller's latest target (``RigController.target_seq``) is no
longer the pad's own rate (a stop, home, retract, point or rate from JSON lines, MAVLink, Python
or this page's other controls), the pad stops refreshing and its sliders are set back to 0, so
the page shows what the rig does; it turns the rig again only when a page moves a slider again.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np

__all__ = ["ControlPanel", "RATE_REFRESH_S", "GIZMO_HOLD_S", "RATE_MAX_DPS", "HEARTBEAT_KEY"]

RATE_REFRESH_S = 0.2      # the rate pad asks its page and repeats its command this often [s]
GIZMO_HOLD_S = 0.6        # after a drag, the gizmo is left where the user put it this long [s]
RATE_MAX_DPS = 90.0       # the rate pad's range [deg/s]
HEARTBEAT_KEY = "gimbal-rate-pad"   # the localStorage key the pad asks its page for (any answer will do)


class ControlPanel:
    """The controls of `page` (a RigPage) wired to `controller` (point, rate, home, stop,
    target_seq). Each command's outcome (or its one-line error) is shown in the panel; nothing
    raises into viser."""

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
        cfg = getattr(controller, "config", None)
        self.timeout_s = float(getattr(cfg, "command_timeout_s", 0.5))   # a rate's life without a refresh [s]
        self._lock = threading.RLock()
        self._owner = None          # the ClientHandle of the page whose rate the pad holds, or None
        self._seq = 0               # the controller's sequence number of the pad's last rate target
        self._wake = threading.Event()
        self._closed = threading.Event()
        for slider in self.rates:
            slider.on_update(self._rate_moved)
        self._thread = threading.Thread(target=self._keep_rate, name="gimbal-web-rate", daemon=True)
        self._thread.start()
        page.server.on_client_disconnect(self._client_left)

    # ---- commands ------------------------------------------------------------------------------
    def _run(self, what: str, call):
        """call() (a controller command); its result, or None after saying its error in the panel.
        Once the panel is closed (the command is ending), nothing is sent."""
        if self._closed.is_set():
            self.message.content = f"**{what}:** not sent: the rig is stopping"
            return None
        try:
            result = call()
        except Exception as exc:            # ValueError (bad target), RigFault, TimeoutError: say it, never raise
            self.message.content = f"**{what}:** {' '.join(str(exc).split()) or type(exc).__name__}"
            return None
        self.message.content = f"{what}: sent"
        return result

    def _dragged(self) -> None:
        self._dragged_at = time.monotonic()
        q = np.asarray(self.gizmo.wxyz, dtype=float)
        self._run("gizmo", lambda: self.controller.point(quat=q))

    def _stop(self) -> None:
        with self._lock:
            self._release()
            self._run("stop", self.controller.stop)

    # ---- the rate pad --------------------------------------------------------------------------
    def _omega(self) -> np.ndarray:
        return np.array([s.value for s in self.rates], dtype=float)

    def _rate_moved(self, event) -> None:
        """A page moved a slider: that page now holds the pad; the rate is sent at once."""
        if event.client is None:            # the server's own assignment (a reset to 0): not a request
            return
        with self._lock:
            omega = self._omega()
            if not np.any(omega != 0.0):
                if self._owner is not None:
                    self._release(stop="rate 0: stop")
                return
            self._owner = event.client
            seq = self._run("rate", lambda: self.controller.rate(omega, degrees=True))
            if seq is None:                 # refused (bad value, fault): nothing to keep up
                self._owner = None
                return
            self._seq = seq
        self._wake.set()

    def _release(self, stop: str | None = None, note: str | None = None) -> None:
        """The pad lets go: no owner, sliders at 0; with `stop`, stop the rig if its latest target
        is still the pad's rate (never over another source's target)."""
        with self._lock:
            owned, self._owner = self._owner is not None, None
            for slider in self.rates:
                slider.value = 0.0
            if owned and stop and self.controller.target_seq == self._seq:
                self._run(stop, self.controller.stop)
            if note:
                self.message.content = note

    def _client_left(self, client) -> None:
        """A page that goes away must not leave the rig turning: when the pad's own page leaves,
        the rate stops, whoever else is watching."""
        with self._lock:
            if self._owner is not None and self._owner.client_id == client.client_id:
                self._release(stop="rate pad: its page left; stop")

    def _answers(self, client) -> str:
        """Whether `client`'s page answers a round trip within command_timeout_s: "yes", "silent"
        (connected, but no answer: hung, or its network lost) or "gone"."""
        try:
            client.local_storage.get_item(HEARTBEAT_KEY, timeout=self.timeout_s)
            return "yes"
        except TimeoutError:
            return "silent"
        except RuntimeError:                # gone, or it answered that localStorage is blocked (alive)
            return "yes" if client.client_id in self.page.server.get_clients() else "gone"
        except Exception:                   # the server is stopping: nobody to answer
            return "gone"

    def _keep_rate(self) -> None:
        """Refresh the pad's rate while its page answers and the rate is still the latest target."""
        while not self._closed.is_set():
            with self._lock:
                owner = self._owner
            if owner is None:
                self._wake.wait(RATE_REFRESH_S)
                self._wake.clear()
                continue
            asked = time.monotonic()
            answer = self._answers(owner)
            with self._lock:
                if self._closed.is_set() or self._owner is not owner:
                    continue                # let go (or taken by another page) meanwhile
                if self.controller.target_seq != self._seq:
                    self._release(note="rate pad: another command took over; set to 0")
                    continue
                if answer == "silent":     # its last refresh is older than command_timeout_s: expired
                    self._release(note="rate pad: its page stopped answering; the rate expired")
                    continue
                if answer == "gone":
                    self._release(stop="rate pad: its page left; stop")
                    continue
                seq = self._run("rate", lambda: self.controller.rate(self._omega(), degrees=True))
                if seq is None:
                    self._release()
                    continue
                if seq != self._seq + 1:    # another target landed between the check and this refresh
                    self._seq = seq
                    self._release(stop="rate pad: another command took over; stop")
                    continue
                self._seq = seq
            self._closed.wait(max(0.0, asked + RATE_REFRESH_S - time.monotonic()))

    # ---- following the rig ---------------------------------------------------------------------
    def follow(self, theta, target_q) -> None:
        """Keep the gizmo at the payload and, unless the user just dragged it, at the target."""
        pos, q = self.page.model.payload_pose(theta)
        self.gizmo.position = tuple(pos)
        if time.monotonic() - self._dragged_at > GIZMO_HOLD_S:
            self.gizmo.wxyz = tuple(np.asarray(target_q if target_q is not None else q, dtype=float))

    def close(self) -> None:
        self._closed.set()
        self._wake.set()
        self._thread.join(timeout=2.0 + self.timeout_s)
