"""A recording (CSV or MCAP) played back on the rig's page (`gimbal view RECORDING`): a time
slider, play/pause and speed; the measured rig, the target ghost and the error plot follow the
slider.

    with Playback(cfg, "out/run.mcap", port=8080) as playback:
        playback.seek(12.5)            # what the slider does
        playback.play()                # advance in real time (times `speed`) from a thread
"""
from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np

from controller.recording import Recording, read_recording
from controller.web.page import DEFAULT_HOST, DEFAULT_PORT, RigPage
from controller.web.panels import ERROR_WINDOW_S, Sample

__all__ = ["Playback", "sample_from_row", "PLAY_RATE_HZ", "check_recording_joints", "SHOWN_COLUMNS"]

PLAY_RATE_HZ = 25.0          # page updates while playing [Hz]
# The columns the page shows besides each joint's meas_<joint>_deg.
SHOWN_COLUMNS = ("t_s", "phase", "departure", "target_qw", "target_qx", "target_qy", "target_qz", "error_deg",
                 "margin_deg")


def check_recording_joints(columns: dict, cfg, path) -> Recording:
    """The rows of a recording (read by controller.recording.read_recording) that can be played
    back on the rig `cfg`, as a Recording whose ``notes`` add a line for any rows left out
    (those whose t_s is not a finite number). ValueError naming the file and what is wrong when
    the recording's joints are not the config's, a column the page shows is missing, there are no
    ticks, or t_s does not increase."""
    missing = [n for n in cfg.joint_names if f"meas_{n}_deg" not in columns]
    if missing:
        raise ValueError(f"{path}: no joint {missing[0]!r} of {cfg.name} ({cfg.path}) in this recording; "
                         "give the config it was recorded with (--config)")
    absent = [c for c in SHOWN_COLUMNS if c not in columns]
    if absent:
        raise ValueError(f"{path}: no column{'s' if len(absent) > 1 else ''} {', '.join(map(repr, absent))} "
                         f"(every recording written by --record has {'them' if len(absent) > 1 else 'it'})")
    notes = list(getattr(columns, "notes", ()))
    t = np.asarray(columns["t_s"], dtype=float)
    if len(t) == 0:
        lost = "".join(f"; {n.removeprefix(f'{path}: ')}" for n in notes)
        raise ValueError(f"{path}: the recording has no ticks{lost}")
    finite = np.isfinite(t)
    if not finite.any():
        raise ValueError(f"{path}: t_s is not finite (in any of its {len(t)} rows)")
    if not finite.all():
        notes.append(f"{path}: {int((~finite).sum())} row(s) whose t_s is not finite left out")
        columns = {c: np.asarray(v)[finite] for c, v in columns.items()}
        t = t[finite]
    with np.errstate(over="ignore", invalid="ignore"):
        step = np.diff(t)
        span = float(t[-1] - t[0])
    if not math.isfinite(span):
        # (t_s from -1e308 to 1e308 gave a page with an endless slider, "duration_s": Infinity,
        # which is not JSON, and numpy's overflow warnings)
        raise ValueError(f"{path}: t_s is not a finite span of seconds ({t[0]:g} .. {t[-1]:g}); cannot play it back")
    if np.any(step < 0):
        k = int(np.argmax(step < 0))
        raise ValueError(f"{path}: t_s does not increase (it goes back from {t[k]:g} s to {t[k + 1]:g} s "
                         f"at tick {k + 2})")
    if len(t) > 1 and t[-1] == t[0]:
        raise ValueError(f"{path}: t_s does not increase (all {len(t)} ticks at {t[0]:g} s)")
    return Recording({c: columns[c] for c in columns}, notes)


def sample_from_row(columns: dict, k: int, joint_names) -> Sample:
    """The Sample of row `k` of a recording read by controller.recording.read_recording."""
    theta = np.radians([columns[f"meas_{n}_deg"][k] for n in joint_names])
    target = np.array([columns[f"target_q{c}"][k] for c in "wxyz"], dtype=float)
    departure = str(columns["departure"][k])
    return Sample(t=float(columns["t_s"][k]), theta=theta, target_q=target if np.all(np.isfinite(target)) else None,
                  error_deg=float(columns["error_deg"][k]), margin_deg=float(columns["margin_deg"][k]),
                  mode=str(columns["phase"][k]) + (f" ({departure})" if departure else ""))


class Playback:
    """The recording at `path` on a RigPage for `cfg` at `host`:`port` (0: a free port).
    Raises what read_recording raises, ValueError when it cannot be played back
    (check_recording_joints: before any server starts), and controller.web.page.WebError for an
    address it cannot serve on. ``notes``: what was left out of a damaged recording, one line each."""

    def __init__(self, cfg, path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT):
        self.cfg = cfg
        self.path = path
        self.columns = check_recording_joints(read_recording(path), cfg, path)
        self.notes = self.columns.notes
        self.t = np.asarray(self.columns["t_s"], dtype=float)
        self.duration = float(self.t[-1] - self.t[0])
        steps = np.diff(self.t)
        steps = steps[steps > 0]
        step = max(round(float(np.median(steps)), 4), 1e-4) if len(steps) else 0.01
        self.page = RigPage(cfg, host=host, port=port, title=f"{cfg.name}: {Path(path).name}")
        gui = self.page.server.gui
        with gui.add_folder("Playback"):
            self.slider = gui.add_slider("time [s]", min=0.0, max=max(self.duration, step), step=step,
                                         initial_value=0.0)
            self.play_button = gui.add_button("Play", icon=None)
            self.speed = gui.add_number("speed [x]", initial_value=1.0, min=0.1, max=10.0, step=0.1)
        self.slider.on_update(lambda _: self._slider_moved())
        self.play_button.on_click(lambda _: self.toggle())
        self._playing = threading.Event()
        self._stop = threading.Event()
        self._moving_slider = False
        self._index = -1
        self._thread = threading.Thread(target=self._run, name="gimbal-playback", daemon=True)
        self._thread.start()
        self.seek(0.0)

    @property
    def url(self) -> str:
        return self.page.url

    def index_at(self, t_rel: float) -> int:
        """The row shown at `t_rel` s from the first tick (the last row at or before it)."""
        return int(np.clip(np.searchsorted(self.t, self.t[0] + t_rel, side="right") - 1, 0, len(self.t) - 1))

    def seek(self, t_rel: float) -> None:
        """Show the recording at `t_rel` s from its first tick, the error plot over the 30 s before."""
        k = self.index_at(t_rel)
        if not self._moving_slider and abs(float(self.slider.value) - t_rel) > 1e-6:
            self._moving_slider = True          # the slider shows where we are, without seeking again
            try:
                self.slider.value = round(float(np.clip(t_rel, 0.0, self.duration)), 4)
            finally:
                self._moving_slider = False
        jump = abs(k - self._index) > 1
        self._index = k
        if jump:
            self.page.panel.reset_plot()
            first = self.index_at(max(0.0, t_rel - ERROR_WINDOW_S))
            rows = np.unique(np.linspace(first, k, min(k - first + 1, 300)).astype(int))
            for j in rows[:-1]:                 # the plot's past, without drawing every pose
                self.page.panel.remember(float(self.t[j]), float(self.columns["error_deg"][j]))
        self.page.show(sample_from_row(self.columns, k, self.cfg.joint_names))

    def _slider_moved(self) -> None:
        if not self._moving_slider:
            self.seek(float(self.slider.value))

    def play(self) -> None:
        self._playing.set()
        self.play_button.label = "Pause"

    def pause(self) -> None:
        self._playing.clear()
        self.play_button.label = "Play"

    def toggle(self) -> None:
        self.pause() if self._playing.is_set() else self.play()

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(1.0 / PLAY_RATE_HZ):
            now = time.monotonic()
            if self._playing.is_set():
                t_rel = float(self.slider.value) + (now - last) * float(self.speed.value)
                if t_rel >= self.duration:
                    t_rel = self.duration
                    self.pause()
                self.seek(t_rel)
            last = now

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.page.close()

    def __enter__(self) -> "Playback":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
