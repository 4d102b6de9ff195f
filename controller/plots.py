"""Figures (PNG) of runs and plans, drawn with matplotlib's Agg backend (imported on first use;
no display needed).

``write_report(path, rig_config, result)`` for a run (controller.stream.StreamResult): target vs
measured attitude (ZYX yaw, pitch, roll of each, degrees), joint angles against their limits,
orientation and pointing error, and singularity margin, over time (s).
``write_plan_report(path, rig_config, trajectory, plan_report)`` for a plan: joint angles and
rates against their limits, the planned orientation error and the singularity margin.
Both shade the departures the plan announced (controller.planner.departures) and name their cause
(the names that would overlap left out, and then counted); a run's report also shades its lead-in,
its log gaps and its safe stop, with a key. Few samples are drawn with markers, a near-constant
series on a readable scale, and names (a log's path, a rig's) as written.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from controller.kinematics import Gimbal
from controller.planner.paths import track_branches

__all__ = ["write_report", "write_plan_report", "continuous_zyx", "departure_spans"]

DEPARTURE_COLOR = "tab:orange"


def _pyplot():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def _limits_band(ax, t, joint, k, color):
    low, high = np.degrees(joint.limits)
    span = high - low
    if span < 2000:       # multi-turn rigs' limits would flatten the plot
        ax.axhline(low, color=color, lw=0.8, ls=":")
        ax.axhline(high, color=color, lw=0.8, ls=":")


def _style(n: int) -> dict:
    """Line style of a series of `n` samples: a marker on each when there are few (a run of one
    tick or a plan of two samples drew nothing visible as a bare line)."""
    return {"marker": "o", "ms": 3} if n < 20 else {}


def _legend(ax, **kwargs) -> None:
    """A legend, when the axis has labelled artists (an empty run's axes once warned "No artists
    with labels found to put in legend" on stderr)."""
    handles, _ = ax.get_legend_handles_labels()
    if handles:
        ax.legend(**kwargs)


def _min_span(axes, span: float) -> None:
    """Widen each axis's y range to at least `span` (its unit) about its middle: a constant
    attitude, margin or error plotted on its own numerical noise (a ±1e-14° scale) looked like motion."""
    for ax in axes:
        low, high = ax.get_ylim()
        if np.isfinite(low) and np.isfinite(high) and high - low < span:
            mid = 0.5 * (low + high)
            ax.set_ylim(mid - 0.5 * span, mid + 0.5 * span)


def _time_axis(ax, t) -> None:
    """Give a run or plan of one instant (one tick, or samples all at one time) a time axis 0.1 s
    wide about it: a zero-width departure window once set it to a 1e-17 s scale."""
    t = np.asarray(t, dtype=float)
    t = t[np.isfinite(t)]
    if t.size and float(t.max() - t.min()) < 1e-9:
        ax.set_xlim(float(t[0]) - 0.05, float(t[0]) + 0.05)


def _seconds(duration: float) -> str:
    """A duration for a title: "20.00 s", "3600.00 s", "0.001 s"."""
    return f"{duration:.2f} s" if abs(duration) >= 0.1 else f"{duration:.3g} s"


def _title(text: str, limit: int = 110) -> str:
    """`text` as a figure title that fits the figure's width: a longer one (a replay of a log deep
    in folders) loses the middle of its run of characters, not its end (the counts) off the page."""
    return text if len(text) <= limit else text[:limit // 3] + "…" + text[-(limit - limit // 3 - 1):]


def _plain(text: str) -> str:
    """`text` (a log's path, a rig's or joint's name) drawn as it is written: matplotlib reads a
    pair of "$" as mathematics (a log named "run_$5_$x.csv" once ended a finished run's report in an
    internal error), and a legend leaves out a label that starts with "_"."""
    text = str(text).replace("$", r"\$")
    return "\u200b" + text if text.startswith("_") else text


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    return path


def continuous_zyx(target_q, meas_q):
    """ZYX yaw, pitch, roll [deg] of target and measured attitudes, drawn without aliasing.

    Canonical Euler angles jump by 180° (yaw and roll) when pitch passes ±90° and by 360° at
    ±180°; for a plot both jumps hide the motion. The target follows one continuous Euler
    branch (as a yaw-pitch-roll gimbal would), and each measured sample takes the Euler triple
    (branch and multiple of 360°) closest to its target's, so equal attitudes plot as equal.
    """
    zyx = Gimbal([[0, 0, 1], [0, 1, 0], [1, 0, 0]])
    tgt = track_branches(zyx, target_q)[:, 0]
    meas = zyx.nearest(meas_q, tgt)
    return np.degrees(tgt), np.degrees(meas)


def write_report(path, rig_config, result, title: str = "") -> Path:
    """Write the run report PNG to ``path``; returns the path."""
    plt = _pyplot()
    t = result.t
    mk = _style(len(t))
    fig, axes = plt.subplots(4, 1, figsize=(11, 12), sharex=True)
    ticks = f"{result.ticks} tick{'' if result.ticks == 1 else 's'}"
    fig.suptitle(_plain(_title(f"{rig_config.name}: {title}  ({result.exit_reason}, {ticks})")))
    colors = ("tab:blue", "tab:orange", "tab:green")
    ax = axes[0]
    if len(t):
        tgt, meas = continuous_zyx(result.target_q, result.meas_q)
        for k, name in enumerate(("yaw", "pitch", "roll")):
            ax.plot(t, tgt[:, k], color=colors[k], lw=1.0, ls="--", label=f"target {name}", **mk)
            ax.plot(t, meas[:, k], color=colors[k], lw=1.0, label=f"measured {name}", **mk)
    ax.set_ylabel("attitude, ZYX [deg]")
    _legend(ax, loc="upper right", fontsize=7, ncol=3)
    ax = axes[1]
    for k, joint in enumerate(rig_config.joints):
        if len(t):
            ax.plot(t, np.degrees(result.cmd_theta[:, k]), color=colors[k], lw=0.8, ls="--",
                    label=_plain(f"{joint.name} commanded"), **mk)
            ax.plot(t, np.degrees(result.meas_theta[:, k]), color=colors[k], lw=1.0,
                    label=_plain(f"{joint.name} measured"), **mk)
        _limits_band(ax, t, joint, k, colors[k])
    ax.set_ylabel("joint angle [deg] (dotted: limits)")
    _legend(ax, loc="upper right", fontsize=7, ncol=3)
    ax = axes[2]
    if len(t):
        ax.plot(t, np.degrees(result.error), lw=1.0, label="orientation error", **mk)
        if np.any(np.isfinite(result.pointing_error)):
            ax.plot(t, np.degrees(result.pointing_error), lw=1.0, label="pointing error", **mk)
    ax.set_ylabel("error [deg]")
    _legend(ax, loc="upper right", fontsize=7)
    ax = axes[3]
    if len(t):
        ax.plot(t, np.degrees(result.margin), lw=1.0, color="tab:red", label="singularity margin", **mk)
    ax.axhline(math.degrees(rig_config.singularity_margin), color="tab:red", ls=":", lw=0.8, label="configured margin")
    ax.set_ylabel("margin [deg]")
    ax.set_xlabel("time [s]")
    _legend(ax, loc="upper right", fontsize=7)
    _min_span((axes[0], axes[1], axes[3]), 1.0)
    _min_span((axes[2],), 0.01)
    _time_axis(axes[-1], t)
    shades = _shade_phases(axes, result)
    spans = departure_spans(t, result.departure) if len(result.departure) == len(t) else []
    _shade_departures(axes, spans)
    _shade_key(axes[3], shades + _departure_key(spans))
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


# phase of the ticks -> (colour, name in the key)
_PHASE_SHADES = (("stop", "tab:red", "safe stop"), ("lead-in", "0.85", "lead-in move"),
                 ("gap", "tab:purple", "log gap"))


def _shade_phases(axes, result) -> list:
    """Shade the ticks of the safe stop, the lead-in and the log's gaps on every axis; returns a
    legend handle for each kind drawn (the shades once had no key)."""
    from matplotlib.patches import Patch
    if not len(result.t):
        return []
    phase = result.phase.astype(str)
    low, high = axes[0].get_xlim()
    least = 0.002 * (high - low)
    handles = []
    for name, color, label in _PHASE_SHADES:
        m = phase == name
        if m.any():
            edges = np.flatnonzero(np.diff(np.concatenate(([0], m.astype(np.int8), [0]))))
            for a, b in zip(edges[::2], edges[1::2]):
                t0, t1 = result.t[a], result.t[b - 1]
                pad = 0.5 * max(least - (t1 - t0), 0.0)
                for ax in axes:
                    ax.axvspan(t0 - pad, t1 + pad, color=color, alpha=0.15, lw=0)
            handles.append(Patch(color=color, alpha=0.3, lw=0, label=label))
    return handles


def _shade_key(ax, handles) -> None:
    """Add the shades' `handles` to the legend of `ax`."""
    if handles:
        lines, _ = ax.get_legend_handles_labels()
        ax.legend(handles=[*lines, *handles], loc="upper right", fontsize=7)


def _departure_key(spans) -> list:
    from matplotlib.patches import Patch
    return [Patch(color=DEPARTURE_COLOR, alpha=0.36, lw=0, label="planned departure")] if spans else []


def departure_spans(t, labels) -> list[tuple[float, float, str]]:
    """(start, end, cause) of each run of equal non-empty labels (n,) at times t (n,) s: the
    departure windows of a run (StreamResult.departure) or of a plan (PlanReport.departure_labels)."""
    labels = np.asarray(labels, dtype=object)
    spans = []
    k, n = 0, len(labels)
    while k < n:
        if labels[k]:
            j = k
            while j + 1 < n and labels[j + 1] == labels[k]:
                j += 1
            spans.append((float(t[k]), float(t[j]), str(labels[k])))
            k = j + 1
        else:
            k += 1
    return spans


def _shade_departures(axes, spans) -> None:
    """Shade each departure window on every axis and name its cause above the first one."""
    if not spans:
        return
    low, high = axes[0].get_xlim()
    least = 0.002 * (high - low)     # a window of one sample (start == end) is drawn this wide, not invisible
    for t0, t1, cause in spans:
        pad = 0.5 * max(least - (t1 - t0), 0.0)
        for ax in axes:
            ax.axvspan(t0 - pad, t1 + pad, color=DEPARTURE_COLOR, alpha=0.18, lw=0)
    _name_departures(axes[0], spans)


def _name_departures(ax, spans, rows: int = 2, fontsize: float = 7) -> None:
    """Name each window's cause above `ax`, in up to `rows` rows, leaving out a name that would
    overlap one already placed (close windows once printed their names over each other, and a long
    log's hundreds of them a bar of ink); when any are left out, a count of every cause says what
    the shading holds."""
    if not spans:
        return
    low, high = ax.get_xlim()
    width_pt = ax.figure.get_figwidth() * 72.0 * ax.get_position().width
    char = 0.62 * fontsize / width_pt * (high - low)      # one character's width, in time (about)
    ends = [-math.inf] * rows
    left_out = 0
    for t0, t1, cause in spans:
        half = 0.5 * (len(cause) + 1) * char
        mid = min(max(0.5 * (t0 + t1), low + half), high - half)
        for row in range(rows):
            if mid - half >= ends[row]:
                ends[row] = mid + half
                ax.annotate(cause, xy=(mid, 1.0), xycoords=ax.get_xaxis_transform(),
                            xytext=(0, 1 + row * (fontsize + 2)), textcoords="offset points", ha="center",
                            va="bottom", fontsize=fontsize, color="tab:brown", annotation_clip=False)
                break
        else:
            left_out += 1
    if left_out:
        counts: dict[str, int] = {}
        for _, _, cause in spans:
            counts[cause] = counts.get(cause, 0) + 1
        text = f"{len(spans)} departures: " + ", ".join(f"{cause} {n}" for cause, n in
                                                         sorted(counts.items(), key=lambda kv: -kv[1]))
        ax.annotate(text, xy=(0.0, 1.0), xycoords="axes fraction", xytext=(0, 1 + rows * (fontsize + 2)),
                    textcoords="offset points", ha="left", va="bottom", fontsize=fontsize, color="tab:brown",
                    annotation_clip=False)      # (a row above the names: inside the axes it hid the data)


def write_plan_report(path, rig_config, trajectory, plan_report, title: str = "plan") -> Path:
    """Write a plan's PNG to ``path``; returns the path."""
    plt = _pyplot()
    t = trajectory.t
    mk = _style(len(t))
    fig, axes = plt.subplots(4, 1, figsize=(11, 11), sharex=True)
    fig.suptitle(_plain(_title(f"{rig_config.name}: {title}  ({_seconds(trajectory.duration)})")))
    colors = ("tab:blue", "tab:orange", "tab:green")
    for k, joint in enumerate(rig_config.joints):
        axes[0].plot(t, np.degrees(trajectory.theta[:, k]), color=colors[k], label=_plain(joint.name), **mk)
        _limits_band(axes[0], t, joint, k, colors[k])
        axes[1].plot(t, np.degrees(trajectory.theta_dot[:, k]), color=colors[k], label=_plain(joint.name), **mk)
        axes[1].axhline(math.degrees(joint.max_velocity), color=colors[k], ls=":", lw=0.8)
        axes[1].axhline(-math.degrees(joint.max_velocity), color=colors[k], ls=":", lw=0.8)
    axes[0].set_ylabel("joint angle [deg]")
    axes[1].set_ylabel("joint rate [deg/s]")
    _legend(axes[0], loc="upper right", fontsize=7)
    err = np.asarray(plan_report.orientation_error_deg)
    if err.shape == t.shape:
        axes[2].plot(t, err, label="orientation error", **mk)
        point = plan_report.pointing_error_deg
        if point is not None and np.any(np.isfinite(point)):
            axes[2].plot(t, point, label="pointing error", **mk)
    axes[2].set_ylabel("planned error [deg]")
    _legend(axes[2], loc="upper right", fontsize=7)
    margin = np.asarray(plan_report.singularity_margin_deg)
    if margin.shape == t.shape:
        axes[3].plot(t, margin, color="tab:red", **mk)
    axes[3].axhline(math.degrees(rig_config.singularity_margin), color="tab:red", ls=":", lw=0.8)
    axes[3].set_ylabel("singularity margin [deg]")
    axes[3].set_xlabel("time [s]")
    _min_span((axes[0], axes[1], axes[3]), 1.0)
    _min_span((axes[2],), 0.01)
    _time_axis(axes[-1], t)
    if getattr(plan_report, "departures", None):
        spans = departure_spans(t, plan_report.departure_labels(t))
        _shade_departures(axes, spans)
        _shade_key(axes[3], _departure_key(spans))
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out
