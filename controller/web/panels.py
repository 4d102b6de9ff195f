"""What the page reads out beside the 3D view: the rig's state line, the lock margin (number and
colour), each joint's angle against its limits, and the last 30 s of attitude error as a plot.

    panel = StatusPanel(server.gui, cfg)
    panel.show(Sample(t=..., theta=..., target_q=..., error_deg=..., margin_deg=..., mode="hold"))
"""
from __future__ import annotations

import html
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Sample", "StatusPanel", "margin_colour", "ERROR_WINDOW_S"]

ERROR_WINDOW_S = 30.0        # the error plot shows this much of the past [s]
PLOT_POINTS = 600            # at most this many points in the plot (decimated)


@dataclass
class Sample:
    """One moment of the rig, whatever reports it (a live controller's status, a tick being
    recorded, a row of a recording): t [s], measured joints theta (3,) rad, target attitude (4,)
    or None, attitude error and lock margin [deg] (NaN when unknown), mode or phase, faults."""

    t: float
    theta: np.ndarray
    target_q: np.ndarray | None = None
    error_deg: float = math.nan
    margin_deg: float = math.nan
    mode: str = ""
    faults: tuple = field(default_factory=tuple)
    notes: tuple = field(default_factory=tuple)


def margin_colour(margin_deg: float, limit_deg: float) -> str:
    """How the lock margin reads: "green" well clear (more than twice the config's margin),
    "orange" within twice the margin, "red" inside it."""
    if not math.isfinite(margin_deg):
        return "gray"
    if margin_deg < limit_deg:
        return "red"
    return "orange" if margin_deg < 2 * limit_deg else "green"


class StatusPanel:
    """The read-outs in the page's control panel (viser GUI `gui`) for the rig `cfg`."""

    def __init__(self, gui, cfg):
        from viser import uplot

        self.cfg = cfg
        self.margin_limit_deg = math.degrees(cfg.singularity_margin)
        self.state = gui.add_markdown("**state** —")
        self.margin = gui.add_html(self._margin_html(math.nan))
        with gui.add_folder("Joints (deg, against their limits)"):
            self.joints = []
            for joint in cfg.joints:
                lo, hi = (math.degrees(v) for v in joint.limits)
                lo, hi = max(lo, -720.0), min(hi, 720.0)          # multi-turn joints: a readable scale
                self.joints.append(gui.add_slider(joint.name, min=round(lo), max=round(hi), step=0.1,
                                                  initial_value=0.0, disabled=True))
        self._t: deque = deque()
        self._err: deque = deque()
        self.plot = gui.add_uplot(
            data=(np.zeros(1), np.zeros(1)),
            series=(uplot.Series(label="t [s]"), uplot.Series(label="attitude error [deg]", stroke="#d9480f", width=2)),
            scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
            title=f"attitude error, last {ERROR_WINDOW_S:g} s", aspect=2.0)

    def _margin_html(self, margin_deg: float) -> str:
        colour = margin_colour(margin_deg, self.margin_limit_deg)
        value = "—" if not math.isfinite(margin_deg) else f"{margin_deg:.1f}°"
        return (f'<div class="gimbal-margin" data-colour="{colour}" style="padding:4px 8px;border-radius:6px;'
                f'background:{colour};color:white;font-weight:600">lock margin {value} '
                f'<span style="font-weight:400">(keep-out {self.margin_limit_deg:g}°)</span></div>')

    def show(self, s: Sample) -> None:
        """Update every read-out from the sample `s`."""
        err = "—" if not math.isfinite(s.error_deg) else f"{s.error_deg:.2f}°"
        line = f"**{html.escape(s.mode or 'idle')}** · t {s.t:.2f} s · error {err}"
        if s.faults:
            line += " · **fault:** " + html.escape("; ".join(s.faults))
        elif s.notes:
            line += " · " + html.escape("; ".join(s.notes))
        self.state.content = line
        self.margin.content = self._margin_html(s.margin_deg)
        with np.errstate(over="ignore", invalid="ignore"):    # (a recorded 1e308 rad is shown as not finite)
            degrees = np.degrees(s.theta)
        for slider, angle in zip(self.joints, degrees):
            if math.isfinite(angle):
                slider.value = float(np.clip(round(float(angle), 1), slider.min, slider.max))
        self.remember(s.t, s.error_deg)
        while self._t and self._t[0] < s.t - ERROR_WINDOW_S:
            self._t.popleft()
            self._err.popleft()
        t, e = np.array(self._t), np.array(self._err)
        if len(t) > PLOT_POINTS:
            keep = np.linspace(0, len(t) - 1, PLOT_POINTS).astype(int)
            t, e = t[keep], e[keep]
        self.plot.data = (t, np.nan_to_num(e, nan=0.0))

    def remember(self, t: float, error_deg: float) -> None:
        """Add a past point to the error plot without showing it yet (filling the window behind a
        jump in time)."""
        self._t.append(float(t))
        self._err.append(float(error_deg) if math.isfinite(error_deg) else math.nan)

    def reset_plot(self) -> None:
        """Forget the plotted past (a jump in time: a new recording position)."""
        self._t.clear()
        self._err.clear()
